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
//! The library touches no files: callers stream these bytes into a file atomically
//! themselves (`write_checkpoint`) and stream them back (`restore_checkpoint_from`).

use crate::grid::{Label, Region};
use crate::particles::{Kind, Particles};
use crate::sim::Simulation;
use glam::{Mat3, Vec3};
use std::io::{self, Read, Write};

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
    #[error("cannot read the checkpoint: {0}")]
    Read(#[from] io::Error),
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
    let mut h = Hasher64::new(bytes.len() as u64);
    h.update(bytes);
    h.finish()
}

const PRIME: u64 = 0x0000_0100_0000_01B3;

/// `hash64` fed in pieces, so that a checkpoint is hashed as it streams. The length of
/// the whole input enters first, so it must be known in advance.
struct Hasher64 {
    h: u64,
    /// Bytes of a word not yet complete, `n` of them.
    tail: [u8; 8],
    n: usize,
}

impl Hasher64 {
    fn new(len: u64) -> Self {
        Self {
            h: 0xCBF2_9CE4_8422_2325 ^ len,
            tail: [0; 8],
            n: 0,
        }
    }

    fn word(&mut self, w: [u8; 8]) {
        self.h = (self.h ^ u64::from_le_bytes(w))
            .wrapping_mul(PRIME)
            .rotate_left(29);
    }

    fn update(&mut self, mut bytes: &[u8]) {
        if self.n > 0 {
            let k = (8 - self.n).min(bytes.len());
            self.tail[self.n..self.n + k].copy_from_slice(&bytes[..k]);
            self.n += k;
            bytes = &bytes[k..];
            if self.n < 8 {
                return;
            }
            self.word(self.tail);
            self.n = 0;
        }
        let mut words = bytes.chunks_exact(8);
        for w in &mut words {
            self.word(w.try_into().expect("8 bytes"));
        }
        let rest = words.remainder();
        self.tail[..rest.len()].copy_from_slice(rest);
        self.n = rest.len();
    }

    fn finish(mut self) -> u64 {
        self.tail[self.n..].fill(0);
        let mut h = (self.h ^ u64::from_le_bytes(self.tail)).wrapping_mul(PRIME);
        // Final mix (splitmix64's).
        h ^= h >> 31;
        h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^ (h >> 29)
    }
}

impl Simulation {
    /// The length of `checkpoint`'s bytes.
    pub fn checkpoint_len(&self) -> usize {
        let cells = self.grid.cell_count();
        let faces: usize = self.smog.vel.iter().map(|f| f.data.len()).sum();
        HEADER
            + 8
            + 4
            + 6 * 8
            + 3 * 8
            + ARRAYS * 8
            + 8 * self.emitter_credit.len()
            + self.particles.len() * (12 + 12 + 36 + 4 + 1 + 4)
            + cells * (4 + 1 + 8 + 8)
            + faces * 4
            + cells
            + 2 * 6 * 8
            + 8
    }

    /// The state as checkpoint bytes. `scene_hash` identifies the scene the run was built
    /// from (`hash64` of its text); `restore_checkpoint` refuses a different one.
    pub fn checkpoint(&self, scene_hash: u64) -> Vec<u8> {
        let mut w = Vec::with_capacity(self.checkpoint_len());
        self.write_checkpoint(scene_hash, &mut w)
            .expect("a Vec takes every byte");
        w
    }

    /// `checkpoint`'s bytes streamed into `out` a chunk at a time, so that no copy of the
    /// whole state is made (26 MB at Throwing's size).
    pub fn write_checkpoint(&self, scene_hash: u64, out: &mut dyn Write) -> io::Result<()> {
        // Taken between frames, where the smog has always stepped (`[smog] step_every`):
        // its clock need not be saved.
        debug_assert_eq!(self.smog_lag, crate::sim::SmogLag::default());
        let p = &self.particles;
        let size = self.checkpoint_len();
        let mut w = Encoder {
            buf: Vec::with_capacity(CHUNK + 64),
            hash: Hasher64::new(size as u64 - 8),
            out,
            written: 0,
        };
        let b = &mut w.buf;
        b.extend_from_slice(MAGIC);
        put_u32(b, VERSION);
        put_u64(b, scene_hash);
        put_u32(b, self.frame);
        put_f64(b, self.time);
        put_u64(b, self.steps);
        put_u32(b, self.next_id);
        let l = &self.ledger;
        for x in [l.grains, l.dust, l.smog, l.dissipated, l.outflow, l.initial] {
            put_f64(b, x);
        }
        for n in self.grid.n {
            put_u64(b, n as u64);
        }
        w.array(&self.emitter_credit, |w, &x| put_f64(w, x))?;
        w.array(&p.x, |w, x| put_vec3(w, *x))?;
        w.array(&p.v, |w, v| put_vec3(w, *v))?;
        w.array(&p.c, |w, c| {
            c.to_cols_array().iter().for_each(|&x| put_f32(w, x))
        })?;
        w.array(&p.m, |w, &m| put_f32(w, m))?;
        w.array(&p.kind, |w, &k| w.push(k as u8))?;
        w.array(&p.id, |w, &id| put_u32(w, id))?;
        w.array(&self.grid.pressure, |w, &x| put_f32(w, x))?;
        w.array(&self.grid.label, |w, &l| w.push(l as u8))?;
        w.array(&self.smog.rho, |w, &x| put_f64(w, x))?;
        for f in &self.smog.vel {
            w.array(&f.data, |w, &x| put_f32(w, x))?;
        }
        w.array(&self.smog.p, |w, &x| put_f64(w, x))?;
        // The band where the smog moves: the next step rests the faces that left it.
        w.array(&self.smog.band, |w, &b| w.push(u8::from(b)))?;
        for r in [self.smog.region, self.smog.rested] {
            for x in r.lo.into_iter().chain(r.hi) {
                put_u64(&mut w.buf, x as u64);
            }
        }
        w.flush()?;
        let sum = w.hash.finish();
        w.out.write_all(&sum.to_le_bytes())?;
        debug_assert_eq!(w.written + 8, size as u64);
        Ok(())
    }

    /// Replaces the dynamic state with the one in `bytes`, which must have been made from
    /// the scene with hash `scene_hash` and a grid of this size. On an error nothing is
    /// changed. Params and colliders stay as built from the scene.
    pub fn restore_checkpoint(
        &mut self,
        bytes: &[u8],
        scene_hash: u64,
    ) -> Result<Header, CheckpointError> {
        self.restore_checkpoint_from(&mut &bytes[..], bytes.len() as u64, scene_hash)
    }

    /// `restore_checkpoint` from `len` bytes read from `src` (a file: its length), decoded
    /// as they stream in, so that the file is never held whole beside the decoded state.
    /// The checksum is checked before anything changes, and a damaged checkpoint is
    /// reported as such rather than by the first field it spoils.
    pub fn restore_checkpoint_from(
        &mut self,
        src: &mut dyn Read,
        len: u64,
        scene_hash: u64,
    ) -> Result<Header, CheckpointError> {
        if len < (HEADER + 8) as u64 {
            // Too short to hold a header and a checksum: `read_header` says why.
            let mut bytes = Vec::new();
            src.take(len).read_to_end(&mut bytes)?;
            return Err(read_header(&bytes)
                .err()
                .unwrap_or(CheckpointError::Truncated {
                    at: bytes.len(),
                    len: HEADER + 8,
                }));
        }
        let mut r = Reader::new(src, len - 8);
        let header = r.header()?;
        let state = if header.scene_hash != scene_hash {
            Err(CheckpointError::SceneChanged {
                found: header.scene_hash,
                expected: scene_hash,
            })
        } else {
            self.decode(&mut r)
        };
        r.finish()?;
        let state = state?;

        // Everything read and checked: only now change the state.
        self.frame = header.frame;
        self.time = header.time;
        self.steps = state.steps;
        self.next_id = state.next_id;
        let l = &mut self.ledger;
        [l.grains, l.dust, l.smog, l.dissipated, l.outflow, l.initial] = state.ledger;
        self.emitter_credit = state.emitter_credit;
        self.particles = state.particles;
        self.grid.pressure = state.pressure;
        self.grid.label = state.label;
        self.smog.rho = state.rho;
        for (f, data) in self.smog.vel.iter_mut().zip(state.smog_vel) {
            f.data = data;
        }
        self.smog.p = state.smog_p;
        self.smog.band = state.band;
        [self.smog.region, self.smog.rested] = state.regions;
        self.smog.refresh_spans();
        // As every frame ends (a checkpoint is taken between frames); a run restored in the
        // middle of a frame would otherwise keep its lag.
        self.smog_lag = crate::sim::SmogLag::default();
        self.ends_frame = true;
        self.frame_failed = false;
        Ok(header)
    }

    /// The fields after the header, checked against this simulation's sizes.
    fn decode(&self, r: &mut Reader) -> Result<Decoded, CheckpointError> {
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
        let emitter_credit = r.array(None, 8, "emitter credit", |r| r.f64())?;
        let x = r.array(None, 12, "particle positions", |r| r.vec3())?;
        let count = Some(x.len());
        let v = r.array(count, 12, "particle velocities", |r| r.vec3())?;
        let c = r.array(count, 36, "particle matrices", |r| {
            let mut a = [0.0; 9];
            for x in &mut a {
                *x = r.f32()?;
            }
            Ok(Mat3::from_cols_array(&a))
        })?;
        let m = r.array(count, 4, "particle masses", |r| r.f32())?;
        let kind = r.array(count, 1, "particle kinds", |r| match r.u8()? {
            0 => Ok(Kind::Grain),
            1 => Ok(Kind::Dust),
            k => Err(CheckpointError::Mismatch {
                what: format!("particle kind {k} is neither grain (0) nor dust (1)"),
            }),
        })?;
        let id = r.array(count, 4, "particle ids", |r| r.u32())?;
        let cells = Some(self.grid.cell_count());
        let pressure = r.array(cells, 4, "grain pressure", |r| r.f32())?;
        let label = r.array(cells, 1, "cell labels", |r| match r.u8()? {
            0 => Ok(Label::Fluid),
            1 => Ok(Label::Air),
            2 => Ok(Label::Solid),
            l => Err(CheckpointError::Mismatch {
                what: format!("cell label {l} is not one of 0, 1, 2"),
            }),
        })?;
        let rho = r.array(cells, 8, "smog density", |r| r.f64())?;
        let mut smog_vel = Vec::with_capacity(3);
        for (a, name) in ["smog velocity u", "smog velocity v", "smog velocity w"]
            .into_iter()
            .enumerate()
        {
            let len = Some(self.smog.vel[a].data.len());
            smog_vel.push(r.array(len, 4, name, |r| r.f32())?);
        }
        let smog_p = r.array(cells, 8, "smog pressure", |r| r.f64())?;
        let band = r.array(cells, 1, "smog band", |r| match r.u8()? {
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
        if r.at != r.body {
            return Err(CheckpointError::Mismatch {
                what: format!("{} bytes left over after the last field", r.body - r.at),
            });
        }
        Ok(Decoded {
            steps,
            next_id,
            ledger,
            emitter_credit,
            particles: Particles {
                x,
                v,
                c,
                m,
                kind,
                id,
            },
            pressure,
            label,
            rho,
            smog_vel,
            smog_p,
            band,
            regions,
        })
    }
}

/// Bytes of the header: magic, version, scene hash, frame, time.
const HEADER: usize = 8 + 4 + 8 + 4 + 8;
/// Length-prefixed arrays in a checkpoint.
const ARRAYS: usize = 15;
/// Bytes encoded (or read) at a time.
const CHUNK: usize = 1 << 16;

/// A checkpoint's fields after the header, read but not yet applied.
struct Decoded {
    steps: u64,
    next_id: u32,
    ledger: [f64; 6],
    emitter_credit: Vec<f64>,
    particles: Particles,
    pressure: Vec<f32>,
    label: Vec<Label>,
    rho: Vec<f64>,
    smog_vel: Vec<Vec<f32>>,
    smog_p: Vec<f64>,
    band: Vec<bool>,
    regions: [Region; 2],
}

/// Checks magic, version, length and checksum, and returns the header.
pub fn read_header(bytes: &[u8]) -> Result<Header, CheckpointError> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(CheckpointError::NotACheckpoint);
    }
    let mut r = Slice { bytes, at: 8 };
    let version = r.u32()?;
    if version != VERSION {
        return Err(CheckpointError::Version { found: version });
    }
    let scene_hash = r.u64()?;
    let frame = r.u32()?;
    let time = f64::from_bits(r.u64()?);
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

/// Encodes into a small buffer and hands it, hashed, to `out` whenever it fills.
struct Encoder<'a> {
    buf: Vec<u8>,
    hash: Hasher64,
    out: &'a mut dyn Write,
    /// Bytes handed to `out` so far.
    written: u64,
}

impl Encoder<'_> {
    fn flush(&mut self) -> io::Result<()> {
        self.hash.update(&self.buf);
        self.out.write_all(&self.buf)?;
        self.written += self.buf.len() as u64;
        self.buf.clear();
        Ok(())
    }

    /// A length-prefixed array.
    fn array<T>(&mut self, items: &[T], mut put: impl FnMut(&mut Vec<u8>, &T)) -> io::Result<()> {
        put_u64(&mut self.buf, items.len() as u64);
        for x in items {
            put(&mut self.buf, x);
            if self.buf.len() >= CHUNK {
                self.flush()?;
            }
        }
        Ok(())
    }
}

/// The header's fields from a whole checkpoint in memory.
struct Slice<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Slice<'_> {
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

    fn u32(&mut self) -> Result<u32, CheckpointError> {
        Ok(u32::from_le_bytes(self.take()?))
    }

    fn u64(&mut self) -> Result<u64, CheckpointError> {
        Ok(u64::from_le_bytes(self.take()?))
    }
}

/// Reads the body of a checkpoint (all but its last 8 bytes, the checksum) from a stream
/// through a small buffer, hashing every byte as it comes in.
struct Reader<'a> {
    src: &'a mut dyn Read,
    buf: Box<[u8]>,
    /// Unread bytes are `buf[pos..end]`.
    pos: usize,
    end: usize,
    /// Bytes of the body taken from `src` so far, and consumed by the fields.
    loaded: u64,
    at: usize,
    /// Length of the body.
    body: usize,
    hash: Hasher64,
}

impl<'a> Reader<'a> {
    fn new(src: &'a mut dyn Read, body: u64) -> Self {
        Self {
            src,
            buf: vec![0; CHUNK].into_boxed_slice(),
            pos: 0,
            end: 0,
            loaded: 0,
            at: 0,
            body: usize::try_from(body).unwrap_or(usize::MAX),
            hash: Hasher64::new(body),
        }
    }

    /// Fills `out` from `src`; fewer bytes than asked for means the source ended early.
    fn fill(src: &mut dyn Read, out: &mut [u8]) -> Result<usize, CheckpointError> {
        let mut got = 0;
        while got < out.len() {
            match src.read(&mut out[got..]) {
                Ok(0) => break,
                Ok(k) => got += k,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e.into()),
            }
        }
        Ok(got)
    }

    /// Keeps the unread bytes and loads more of the body behind them.
    fn refill(&mut self) -> Result<(), CheckpointError> {
        self.buf.copy_within(self.pos..self.end, 0);
        self.end -= self.pos;
        self.pos = 0;
        let want = (self.buf.len() - self.end).min((self.body as u64 - self.loaded) as usize);
        let got = Self::fill(self.src, &mut self.buf[self.end..self.end + want])?;
        self.hash.update(&self.buf[self.end..self.end + got]);
        self.end += got;
        self.loaded += got as u64;
        if got < want {
            return Err(CheckpointError::Truncated {
                at: self.loaded as usize,
                len: self.body + 8,
            });
        }
        Ok(())
    }

    fn take<const N: usize>(&mut self) -> Result<[u8; N], CheckpointError> {
        let end = self.at + N;
        if end > self.body {
            return Err(CheckpointError::Truncated {
                at: self.body,
                len: end,
            });
        }
        if self.end - self.pos < N {
            self.refill()?;
        }
        let b = self.buf[self.pos..self.pos + N]
            .try_into()
            .expect("N bytes");
        self.pos += N;
        self.at = end;
        Ok(b)
    }

    /// Magic, version, scene hash, frame and time.
    fn header(&mut self) -> Result<Header, CheckpointError> {
        if self.take::<8>()? != *MAGIC {
            return Err(CheckpointError::NotACheckpoint);
        }
        let version = self.u32()?;
        if version != VERSION {
            return Err(CheckpointError::Version { found: version });
        }
        Ok(Header {
            version,
            scene_hash: self.u64()?,
            frame: self.u32()?,
            time: self.f64()?,
        })
    }

    /// Loads (and hashes) the rest of the body, then reads the checksum after it; `Corrupt`
    /// where they differ, whatever the fields said.
    fn finish(mut self) -> Result<(), CheckpointError> {
        while self.loaded < self.body as u64 {
            self.pos = self.end;
            self.refill()?;
        }
        let mut sum = [0u8; 8];
        if Self::fill(self.src, &mut sum)? < 8 {
            return Err(CheckpointError::Truncated {
                at: self.body,
                len: self.body + 8,
            });
        }
        if self.hash.finish() != u64::from_le_bytes(sum) {
            return Err(CheckpointError::Corrupt);
        }
        Ok(())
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

    /// A length-prefixed array of items of `size` bytes each; `expected` is the length it
    /// must have, where known.
    fn array<T>(
        &mut self,
        expected: Option<usize>,
        size: usize,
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
        let left = (self.body - self.at) as u64;
        if len.saturating_mul(size as u64) > left {
            return Err(CheckpointError::Truncated {
                at: self.body,
                len: self.at.saturating_add(len as usize),
            });
        }
        let mut out = Vec::with_capacity(len as usize);
        for _ in 0..len {
            out.push(item(self)?);
        }
        Ok(out)
    }
}
