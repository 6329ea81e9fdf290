//! Checkpoints: the whole dynamic state of a `Simulation` as bytes, so that a run stopped
//! after any frame continues bit for bit as if it had never stopped.
//!
//! Saved is everything a later substep reads that the scene does not give again: the
//! particles (in store order, which the cell sort depends on), the clock and counters, the
//! ledger, the emitters' credit, the grain pressure (warm start of the next projection),
//! the cell labels (the wind's exposure test reads the last substep's), and the smog's
//! density, velocity, projection pressure (its warm start) and band (where it moves: the
//! next step rests the faces that left it). The rest of the state is
//! rebuilt within each substep before it is read, or comes from the scene (solids are
//! rasterised again at the start of a substep when colliders move).
//!
//! Format, version 2, all little-endian, floats as their IEEE bits:
//!
//! ```text
//! magic "PWDRCKPT" (8 bytes), version u32, scene hash u64
//! frame u32, time f64, steps u64, next_id u32
//! ledger: grains, dust, smog, dissipated, outflow, initial (6 x f64)
//! grid cells n: 3 x u64
//! arrays, each a u64 element count then the elements:
//!   emitter credit f64; particle x (3 f32), v (3 f32), c (9 f32, column-major), m f32,
//!   kind u8, id u32; grain pressure f32; labels u8; smog rho f64; smog u, v, w f32;
//!   smog pressure f64; smog band u8
//! smog region and last rested region: lo, hi (6 x u64 each)
//! checksum u64 of every byte before it
//! ```
//!
//! The library touches no files: callers write these bytes atomically themselves.

use crate::grid::{Label, Region};
use crate::particles::{Kind, Particles};
use crate::sim::Simulation;
use glam::{Mat3, Vec3};

/// First bytes of every checkpoint.
pub const MAGIC: &[u8; 8] = b"PWDRCKPT";
/// Bumped whenever the layout or the set of saved fields changes.
pub const VERSION: u32 = 2;

/// Why a checkpoint cannot be restored.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("not a powder checkpoint (it does not start with `PWDRCKPT`)")]
    NotACheckpoint,
    #[error("checkpoint format version {found}; this powder reads version {VERSION}")]
    Version { found: u32 },
    #[error("the checkpoint is cut short: it ends at byte {at} but needs {len}")]
    Truncated { at: usize, len: usize },
    #[error("the checkpoint is damaged (its checksum does not match)")]
    Corrupt,
    #[error("the checkpoint was made with a different scene (scene hash {found:016x}, this scene {expected:016x})")]
    SceneChanged { found: u64, expected: u64 },
    #[error("the checkpoint does not fit this scene: {what}")]
    Mismatch { what: String },
}

/// What a checkpoint says about itself, readable without a `Simulation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Header {
    pub version: u32,
    pub scene_hash: u64,
    /// Frames finished when it was taken.
    pub frame: u32,
    /// Simulated time, s.
    pub time: f64,
}

/// A 64-bit hash of `bytes` (the scene hash and the checksum): FNV-style over 8-byte
/// words, with a rotation so high bits reach low ones. Each step is a bijection of the
/// state, so any single changed word changes the result. Not cryptographic.
pub fn hash64(bytes: &[u8]) -> u64 {
    const PRIME: u64 = 0x0000_0100_0000_01B3;
    let mut h: u64 = 0xCBF2_9CE4_8422_2325 ^ bytes.len() as u64;
    let mut words = bytes.chunks_exact(8);
    for w in &mut words {
        let w = u64::from_le_bytes(w.try_into().expect("8 bytes"));
        h = (h ^ w).wrapping_mul(PRIME).rotate_left(29);
    }
    let mut tail = [0u8; 8];
    tail[..words.remainder().len()].copy_from_slice(words.remainder());
    h = (h ^ u64::from_le_bytes(tail)).wrapping_mul(PRIME);
    // Final mix (splitmix64's).
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^ (h >> 29)
}

impl Simulation {
    /// The state as checkpoint bytes. `scene_hash` identifies the scene the run was built
    /// from (`hash64` of its text); `restore_checkpoint` refuses a different one.
    pub fn checkpoint(&self, scene_hash: u64) -> Vec<u8> {
        let p = &self.particles;
        let cells = self.grid.cell_count();
        let faces: usize = self.smog.vel.iter().map(|f| f.data.len()).sum();
        let size = 8
            + 4
            + 8
            + 4
            + 8
            + 8
            + 4
            + 6 * 8
            + 3 * 8
            + 14 * 8
            + 8 * self.emitter_credit.len()
            + p.len() * (12 + 12 + 36 + 4 + 1 + 4)
            + cells * (4 + 1 + 8 + 8)
            + faces * 4
            + cells
            + 2 * 6 * 8
            + 8;
        let mut w = Vec::with_capacity(size);
        w.extend_from_slice(MAGIC);
        put_u32(&mut w, VERSION);
        put_u64(&mut w, scene_hash);
        put_u32(&mut w, self.frame);
        put_f64(&mut w, self.time);
        put_u64(&mut w, self.steps);
        put_u32(&mut w, self.next_id);
        let l = &self.ledger;
        for x in [l.grains, l.dust, l.smog, l.dissipated, l.outflow, l.initial] {
            put_f64(&mut w, x);
        }
        for n in self.grid.n {
            put_u64(&mut w, n as u64);
        }
        put_array(&mut w, &self.emitter_credit, |w, &x| put_f64(w, x));
        put_array(&mut w, &p.x, |w, x| put_vec3(w, *x));
        put_array(&mut w, &p.v, |w, v| put_vec3(w, *v));
        put_array(&mut w, &p.c, |w, c| {
            c.to_cols_array().iter().for_each(|&x| put_f32(w, x))
        });
        put_array(&mut w, &p.m, |w, &m| put_f32(w, m));
        put_array(&mut w, &p.kind, |w, &k| w.push(k as u8));
        put_array(&mut w, &p.id, |w, &id| put_u32(w, id));
        put_array(&mut w, &self.grid.pressure, |w, &x| put_f32(w, x));
        put_array(&mut w, &self.grid.label, |w, &l| w.push(l as u8));
        put_array(&mut w, &self.smog.rho, |w, &x| put_f64(w, x));
        for f in &self.smog.vel {
            put_array(&mut w, &f.data, |w, &x| put_f32(w, x));
        }
        put_array(&mut w, &self.smog.p, |w, &x| put_f64(w, x));
        // The band where the smog moves: the next step rests the faces that left it.
        put_array(&mut w, &self.smog.band, |w, &b| w.push(u8::from(b)));
        for r in [self.smog.region, self.smog.rested] {
            for x in r.lo.into_iter().chain(r.hi) {
                put_u64(&mut w, x as u64);
            }
        }
        let sum = hash64(&w);
        put_u64(&mut w, sum);
        debug_assert_eq!(w.len(), size);
        w
    }

    /// Replaces the dynamic state with the one in `bytes`, which must have been made from
    /// the scene with hash `scene_hash` and a grid of this size. On an error nothing is
    /// changed. Params and colliders stay as built from the scene.
    pub fn restore_checkpoint(
        &mut self,
        bytes: &[u8],
        scene_hash: u64,
    ) -> Result<Header, CheckpointError> {
        let header = read_header(bytes)?;
        if header.scene_hash != scene_hash {
            return Err(CheckpointError::SceneChanged {
                found: header.scene_hash,
                expected: scene_hash,
            });
        }
        let body = &bytes[..bytes.len() - 8];
        // Past `read_header`: the length is enough for the header and the checksum.
        let mut r = Reader {
            bytes: body,
            at: 8 + 4 + 8 + 4 + 8,
        };
        let steps = r.u64()?;
        let next_id = r.u32()?;
        let mut ledger = [0.0; 6];
        for x in &mut ledger {
            *x = r.f64()?;
        }
        let mut n = [0usize; 3];
        for x in &mut n {
            *x = r.u64()? as usize;
        }
        if n != self.grid.n {
            return Err(CheckpointError::Mismatch {
                what: format!("its grid is {n:?} cells, the scene's {:?}", self.grid.n),
            });
        }
        let emitter_credit = r.array(None, "emitter credit", |r| r.f64())?;
        let x = r.array(None, "particle positions", |r| r.vec3())?;
        let count = Some(x.len());
        let v = r.array(count, "particle velocities", |r| r.vec3())?;
        let c = r.array(count, "particle matrices", |r| {
            let mut a = [0.0; 9];
            for x in &mut a {
                *x = r.f32()?;
            }
            Ok(Mat3::from_cols_array(&a))
        })?;
        let m = r.array(count, "particle masses", |r| r.f32())?;
        let kind = r.array(count, "particle kinds", |r| match r.u8()? {
            0 => Ok(Kind::Grain),
            1 => Ok(Kind::Dust),
            k => Err(CheckpointError::Mismatch {
                what: format!("particle kind {k} is neither grain (0) nor dust (1)"),
            }),
        })?;
        let id = r.array(count, "particle ids", |r| r.u32())?;
        let cells = Some(self.grid.cell_count());
        let pressure = r.array(cells, "grain pressure", |r| r.f32())?;
        let label = r.array(cells, "cell labels", |r| match r.u8()? {
            0 => Ok(Label::Fluid),
            1 => Ok(Label::Air),
            2 => Ok(Label::Solid),
            l => Err(CheckpointError::Mismatch {
                what: format!("cell label {l} is not one of 0, 1, 2"),
            }),
        })?;
        let rho = r.array(cells, "smog density", |r| r.f64())?;
        let mut smog_vel = Vec::with_capacity(3);
        for (a, name) in ["smog velocity u", "smog velocity v", "smog velocity w"]
            .into_iter()
            .enumerate()
        {
            let len = Some(self.smog.vel[a].data.len());
            smog_vel.push(r.array(len, name, |r| r.f32())?);
        }
        let smog_p = r.array(cells, "smog pressure", |r| r.f64())?;
        let band = r.array(cells, "smog band", |r| match r.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            b => Err(CheckpointError::Mismatch {
                what: format!("smog band flag {b} is neither 0 nor 1"),
            }),
        })?;
        let mut regions = [Region::default(); 2];
        for region in &mut regions {
            for a in 0..6 {
                let x = r.u64()? as usize;
                if x > self.grid.n[a % 3] {
                    return Err(CheckpointError::Mismatch {
                        what: format!("a smog region bound {x} lies beyond the grid"),
                    });
                }
                if a < 3 {
                    region.lo[a] = x;
                } else {
                    region.hi[a - 3] = x;
                }
            }
        }
        if r.at != body.len() {
            return Err(CheckpointError::Mismatch {
                what: format!("{} bytes left over after the last field", body.len() - r.at),
            });
        }

        // Everything read and checked: only now change the state.
        self.frame = header.frame;
        self.time = header.time;
        self.steps = steps;
        self.next_id = next_id;
        let l = &mut self.ledger;
        [l.grains, l.dust, l.smog, l.dissipated, l.outflow, l.initial] = ledger;
        self.emitter_credit = emitter_credit;
        self.particles = Particles {
            x,
            v,
            c,
            m,
            kind,
            id,
        };
        self.grid.pressure = pressure;
        self.grid.label = label;
        self.smog.rho = rho;
        for (f, data) in self.smog.vel.iter_mut().zip(smog_vel) {
            f.data = data;
        }
        self.smog.p = smog_p;
        self.smog.band = band;
        [self.smog.region, self.smog.rested] = regions;
        self.smog.refresh_spans();
        self.frame_failed = false;
        Ok(header)
    }
}

/// Checks magic, version, length and checksum, and returns the header.
pub fn read_header(bytes: &[u8]) -> Result<Header, CheckpointError> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(CheckpointError::NotACheckpoint);
    }
    let mut r = Reader { bytes, at: 8 };
    let version = r.u32()?;
    if version != VERSION {
        return Err(CheckpointError::Version { found: version });
    }
    let scene_hash = r.u64()?;
    let frame = r.u32()?;
    let time = r.f64()?;
    // The checksum is the last 8 bytes.
    if bytes.len() < r.at + 8 {
        return Err(CheckpointError::Truncated {
            at: bytes.len(),
            len: r.at + 8,
        });
    }
    let (body, sum) = bytes.split_at(bytes.len() - 8);
    if hash64(body) != u64::from_le_bytes(sum.try_into().expect("8 bytes")) {
        return Err(CheckpointError::Corrupt);
    }
    Ok(Header {
        version,
        scene_hash,
        frame,
        time,
    })
}

fn put_u32(w: &mut Vec<u8>, x: u32) {
    w.extend_from_slice(&x.to_le_bytes());
}

fn put_u64(w: &mut Vec<u8>, x: u64) {
    w.extend_from_slice(&x.to_le_bytes());
}

fn put_f32(w: &mut Vec<u8>, x: f32) {
    put_u32(w, x.to_bits());
}

fn put_f64(w: &mut Vec<u8>, x: f64) {
    put_u64(w, x.to_bits());
}

fn put_vec3(w: &mut Vec<u8>, v: Vec3) {
    put_f32(w, v.x);
    put_f32(w, v.y);
    put_f32(w, v.z);
}

fn put_array<T>(w: &mut Vec<u8>, items: &[T], mut put: impl FnMut(&mut Vec<u8>, &T)) {
    put_u64(w, items.len() as u64);
    for x in items {
        put(w, x);
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], CheckpointError> {
        let end = self.at + N;
        let b = self
            .bytes
            .get(self.at..end)
            .ok_or(CheckpointError::Truncated {
                at: self.bytes.len(),
                len: end,
            })?;
        self.at = end;
        Ok(b.try_into().expect("N bytes"))
    }

    fn u8(&mut self) -> Result<u8, CheckpointError> {
        Ok(self.take::<1>()?[0])
    }

    fn u32(&mut self) -> Result<u32, CheckpointError> {
        Ok(u32::from_le_bytes(self.take()?))
    }

    fn u64(&mut self) -> Result<u64, CheckpointError> {
        Ok(u64::from_le_bytes(self.take()?))
    }

    fn f32(&mut self) -> Result<f32, CheckpointError> {
        Ok(f32::from_bits(self.u32()?))
    }

    fn f64(&mut self) -> Result<f64, CheckpointError> {
        Ok(f64::from_bits(self.u64()?))
    }

    fn vec3(&mut self) -> Result<Vec3, CheckpointError> {
        Ok(Vec3::new(self.f32()?, self.f32()?, self.f32()?))
    }

    /// A length-prefixed array; `expected` is the length it must have, where known.
    fn array<T>(
        &mut self,
        expected: Option<usize>,
        what: &str,
        mut item: impl FnMut(&mut Self) -> Result<T, CheckpointError>,
    ) -> Result<Vec<T>, CheckpointError> {
        let len = self.u64()?;
        if let Some(e) = expected {
            if len != e as u64 {
                return Err(CheckpointError::Mismatch {
                    what: format!("{what}: {len} entries where {e} were expected"),
                });
            }
        }
        // A length beyond what is left is damage, not a reason to allocate.
        if len > (self.bytes.len() - self.at) as u64 {
            return Err(CheckpointError::Truncated {
                at: self.bytes.len(),
                len: self.at.saturating_add(len as usize),
            });
        }
        (0..len).map(|_| item(self)).collect()
    }
}
