//! Struct-of-arrays particle store.

use glam::{Mat3, Vec3};

/// What a particle is (DESIGN §1). The discriminant is the PLY `kind` byte.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Grain = 0,
    Dust = 1,
}

/// The buffers [`Particles::permute_but_c`] gathers into and swaps in, kept across calls:
/// after one they hold the old positions or velocities, ids and kinds, which the next
/// overwrites (the cell sort keeps its keys in `words` in between).
#[derive(Clone, Debug, Default)]
pub struct Spare {
    pub vectors: Vec<Vec3>,
    pub words: Vec<u32>,
    pub kinds: Vec<Kind>,
}

/// One `Vec` per attribute, all the same length.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Particles {
    /// Position, m.
    pub x: Vec<Vec3>,
    /// Velocity, m/s.
    pub v: Vec<Vec3>,
    /// APIC affine matrix: row `a` is the paper's `c_pa` (Eq. 4, 6), 1/s. Stored so that
    /// `c.row(a).dot(x_face - x_p)` is the affine part of component `a`. Within a substep,
    /// from its sort to its transfer back to the particles (Alg. 1 lines 3-9), in the order
    /// before the sort (see `transfer::sort_by_cell_but_c`).
    pub c: Vec<Mat3>,
    /// Mass, kg.
    pub m: Vec<f32>,
    pub kind: Vec<Kind>,
    /// Stable identity across frames; a new particle gets a new id.
    pub id: Vec<u32>,
}

impl Particles {
    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    pub fn push(&mut self, x: Vec3, v: Vec3, m: f32, kind: Kind, id: u32) {
        self.x.push(x);
        self.v.push(v);
        self.c.push(Mat3::ZERO);
        self.m.push(m);
        self.kind.push(kind);
        self.id.push(id);
    }

    /// Appends all of `other`.
    pub fn append(&mut self, other: &mut Particles) {
        self.x.append(&mut other.x);
        self.v.append(&mut other.v);
        self.c.append(&mut other.c);
        self.m.append(&mut other.m);
        self.kind.append(&mut other.kind);
        self.id.append(&mut other.id);
    }

    /// Keeps the particles for which `keep[p]` is true, in order.
    pub fn retain_mask(&mut self, keep: &[bool]) {
        fn filter<T: Copy>(v: &mut Vec<T>, keep: &[bool]) {
            let mut k = keep.iter();
            v.retain(|_| *k.next().unwrap());
        }
        filter(&mut self.x, keep);
        filter(&mut self.v, keep);
        filter(&mut self.c, keep);
        filter(&mut self.m, keep);
        filter(&mut self.kind, keep);
        filter(&mut self.id, keep);
    }

    /// `retain_mask` in parallel, dropping the particles marked in `remove`: the kept ones
    /// are gathered through `order` into `spare`'s buffers, which are swapped in (a serial
    /// `retain` moves the whole store, about 100 MB in the Explosion). `c` is compacted in
    /// place, so that no spare holds a copy of it (36 B a particle).
    pub fn remove_marked(&mut self, remove: &[bool], order: &mut Vec<u32>, spare: &mut Spare) {
        use rayon::prelude::*;
        order.clear();
        order.par_extend(
            (0..remove.len() as u32)
                .into_par_iter()
                .filter(|&p| !remove[p as usize]),
        );
        self.permute_but_c(order.len(), |p| order[p] as usize, spare);
        self.compact_c(remove);
    }

    /// Drops the matrices marked in `remove`, in place (the other attributes are gathered
    /// by `permute_but_c`).
    pub(crate) fn compact_c(&mut self, remove: &[bool]) {
        // One mark per particle, as `retain_mask` takes its mask.
        let mut marks = remove.iter();
        self.c.retain(|_| !*marks.next().unwrap());
    }

    /// Reorders every attribute so that particle `p` becomes the `order[p]`-th old one: the
    /// five of [`permute_but_c`](Self::permute_but_c) through `spare`, `c` into a new buffer
    /// (the step's sort and removals do not move `c` this way).
    pub fn permute_into(&mut self, order: &[u32], spare: &mut Spare) {
        self.permute_but_c(order.len(), |p| order[p] as usize, spare);
        self.c = order.iter().map(|&p| self.c[p as usize]).collect();
    }

    /// Reorders every attribute but `c` so that particle `p` becomes the `index(p)`-th old
    /// one, `len` of them, gathering into `spare`'s buffers and swapping them in, so that no
    /// allocation is made once `spare` has grown to the store's size. (Permuting in place by
    /// cycles saves that second copy, but its scattered moves made the sort 1.4x slower at
    /// 240k particles and 5x at 1.45M.) `c` stays as it was: the step's sort leaves it for
    /// the transfer to read through the order (`transfer::sort_by_cell_but_c`).
    ///
    /// Two passes, a chunk of particles at a time: positions, masses and kinds, then
    /// velocities and ids, each into the buffer the pass before freed. So the spare holds
    /// one vector and one word a particle (17 B), not a copy of all five (33 B), for one
    /// more read of `index` (five passes read it five times and forked five times).
    /// `spare` keeps its lengths from the last call, so that resizing it writes only the
    /// particles added since.
    pub fn permute_but_c(
        &mut self,
        len: usize,
        index: impl Fn(usize) -> usize + Sync,
        spare: &mut Spare,
    ) {
        use rayon::prelude::*;
        const CHUNK: usize = 4096;
        spare.vectors.resize(len, Vec3::ZERO);
        spare.words.resize(len, 0);
        spare.kinds.resize(len, Kind::Grain);
        let src = &*self;
        spare
            .vectors
            .par_chunks_mut(CHUNK)
            .zip(spare.words.par_chunks_mut(CHUNK))
            .zip(spare.kinds.par_chunks_mut(CHUNK))
            .enumerate()
            .for_each(|(chunk, ((x, m), kind))| {
                let first = chunk * CHUNK;
                for q in 0..x.len() {
                    let p = index(first + q);
                    x[q] = src.x[p];
                    m[q] = src.m[p].to_bits();
                    kind[q] = src.kind[p];
                }
            });
        std::mem::swap(&mut self.x, &mut spare.vectors);
        std::mem::swap(&mut self.kind, &mut spare.kinds);
        // The masses' bits become the masses, and their old buffer the next pass's words.
        let m = bytemuck::allocation::cast_vec(std::mem::take(&mut spare.words));
        spare.words = bytemuck::allocation::cast_vec(std::mem::replace(&mut self.m, m));
        spare.vectors.truncate(len);
        spare.words.truncate(len);
        let src = &*self;
        spare
            .vectors
            .par_chunks_mut(CHUNK)
            .zip(spare.words.par_chunks_mut(CHUNK))
            .enumerate()
            .for_each(|(chunk, (v, id))| {
                let first = chunk * CHUNK;
                for q in 0..v.len() {
                    let p = index(first + q);
                    v[q] = src.v[p];
                    id[q] = src.id[p];
                }
            });
        std::mem::swap(&mut self.v, &mut spare.vectors);
        std::mem::swap(&mut self.id, &mut spare.words);
    }

    /// `self = src`, copied in parallel into the buffers `self` already has (the retry
    /// snapshot takes one every substep).
    pub fn copy_from(&mut self, src: &Particles) {
        copy_into(&mut self.x, &src.x);
        copy_into(&mut self.v, &src.v);
        copy_into(&mut self.c, &src.c);
        copy_into(&mut self.m, &src.m);
        copy_into(&mut self.kind, &src.kind);
        copy_into(&mut self.id, &src.id);
    }

    /// Total mass, kg, summed in f64.
    pub fn total_mass(&self) -> f64 {
        self.m.iter().map(|&m| m as f64).sum()
    }

    /// Total mass of one kind, kg.
    pub fn mass_of(&self, kind: Kind) -> f64 {
        let [grains, dust] = self.mass_by_kind();
        match kind {
            Kind::Grain => grains,
            Kind::Dust => dust,
        }
    }

    /// Total mass of the grains and of the dust, kg, in one parallel pass. Summed by
    /// fixed chunks in order, so the bits do not depend on the thread count.
    pub fn mass_by_kind(&self) -> [f64; 2] {
        use rayon::prelude::*;
        let chunk = |(m, k): (&[f32], &[Kind])| {
            use crate::ledger::{fold_lanes, SUM_LANES};
            let mut lanes = [[0.0f64; SUM_LANES]; 2];
            let (m8, k8) = (m.chunks_exact(SUM_LANES), k.chunks_exact(SUM_LANES));
            let rest = m8.remainder().iter().zip(k8.remainder());
            for (m, k) in m8.zip(k8) {
                for l in 0..SUM_LANES {
                    let (m, dust) = (m[l] as f64, k[l] == Kind::Dust);
                    lanes[0][l] += if dust { 0.0 } else { m };
                    lanes[1][l] += if dust { m } else { 0.0 };
                }
            }
            let mut sum = lanes.map(|l| fold_lanes(&l));
            for (&m, &k) in rest {
                sum[(k == Kind::Dust) as usize] += m as f64;
            }
            sum
        };
        self.m
            .par_chunks(4096)
            .zip(self.kind.par_chunks(4096))
            .map(chunk)
            .collect::<Vec<_>>()
            .iter()
            .fold([0.0; 2], |s, c| [s[0] + c[0], s[1] + c[1]])
    }

    /// Total linear momentum `sum m v`, kg m/s, in f64.
    pub fn momentum(&self) -> [f64; 3] {
        let mut p = [0.0f64; 3];
        for (m, v) in self.m.iter().zip(&self.v) {
            p[0] += (*m * v.x) as f64;
            p[1] += (*m * v.y) as f64;
            p[2] += (*m * v.z) as f64;
        }
        p
    }

    pub fn count_of(&self, kind: Kind) -> usize {
        self.kind.iter().filter(|k| **k == kind).count()
    }
}

/// `dst = src`, reusing `dst`'s allocation, in parallel.
pub fn copy_into<T: Copy + Send + Sync>(dst: &mut Vec<T>, src: &[T]) {
    use rayon::prelude::*;
    dst.truncate(src.len());
    let have = dst.len();
    dst.extend_from_slice(&src[have..]);
    dst.par_iter_mut().zip(src).for_each(|(d, s)| *d = *s);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `permute_into` through a reused spare equals a gather into a fresh store, for a
    /// permutation with long cycles, short ones and fixed points.
    #[test]
    fn permute_into_a_spare_is_a_gather() {
        // Several of the gather's chunks.
        let n = 10_000u32;
        let mut p = Particles::default();
        for i in 0..n {
            let f = i as f32;
            p.push(
                Vec3::new(f, -f, 2.0 * f),
                Vec3::splat(f + 0.5),
                f,
                Kind::Grain,
                i,
            );
            p.c[i as usize] = Mat3::from_diagonal(Vec3::splat(f));
            if i % 3 == 0 {
                p.kind[i as usize] = Kind::Dust;
            }
        }
        // The first 10 stay; the rest are shuffled (Fisher-Yates with an LCG).
        let mut order: Vec<u32> = (0..n).collect();
        let mut s = 12345u64;
        for i in (11..n as usize).rev() {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            order.swap(i, 10 + (s >> 33) as usize % (i - 9));
        }
        let expected = Particles {
            x: order.iter().map(|&i| p.x[i as usize]).collect(),
            v: order.iter().map(|&i| p.v[i as usize]).collect(),
            c: order.iter().map(|&i| p.c[i as usize]).collect(),
            m: order.iter().map(|&i| p.m[i as usize]).collect(),
            kind: order.iter().map(|&i| p.kind[i as usize]).collect(),
            id: order.iter().map(|&i| p.id[i as usize]).collect(),
        };
        // A spare shorter than the store, and one longer (as after removals).
        for spare_len in [1, n + 500] {
            let mut spare = Spare::default();
            for i in 0..spare_len {
                spare.vectors.push(Vec3::NAN);
                spare.words.push(i);
                spare.kinds.push(Kind::Dust);
            }
            let mut q = p.clone();
            q.permute_into(&order, &mut spare);
            assert_eq!(q, expected, "spare of {spare_len}");
        }
    }

    /// `remove_marked` keeps what `retain_mask` keeps, in the same order, every attribute.
    #[test]
    fn remove_marked_is_retain_mask() {
        let mut p = Particles::default();
        for i in 0..20_000u32 {
            let f = i as f32;
            let kind = if i % 5 == 0 { Kind::Dust } else { Kind::Grain };
            p.push(Vec3::new(f, 1.0, -f), Vec3::splat(-f), 0.5 * f, kind, i);
            p.c[i as usize] = Mat3::from_diagonal(Vec3::splat(f));
        }
        let remove: Vec<bool> = (0..20_000u64)
            .map(|i| (i.wrapping_mul(2654435761) >> 7) % 7 < 2)
            .collect();
        let mut expected = p.clone();
        expected.retain_mask(&remove.iter().map(|r| !r).collect::<Vec<_>>());
        let (mut order, mut spare) = (Vec::new(), Spare::default());
        p.remove_marked(&remove, &mut order, &mut spare);
        assert!(expected.len() < 16_000 && expected.len() > 12_000);
        assert_eq!(p, expected);
    }
}
