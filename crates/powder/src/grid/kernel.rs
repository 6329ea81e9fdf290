//! The trilinear kernel `N(x)` of Eq. 3-6 on a face lattice, and its gradient.

use super::{face_offset, FaceField};
use glam::{Vec3, Vec3A};

/// The 8 nodes around a point on one lattice: base node, and per-axis fraction in [0, 1].
#[derive(Clone, Copy, Debug)]
pub struct Stencil {
    pub base: [usize; 3],
    pub frac: Vec3,
}

impl Stencil {
    /// Stencil of `x` (m) on lattice `axis` with node dims `dims`. Points within half a
    /// cell of a wall clamp to the outermost nodes, so weights always sum to one.
    #[inline]
    pub fn new(x: Vec3, inv_dx: f32, axis: usize, dims: [usize; 3]) -> Self {
        Self::with_offset(x, inv_dx, face_offset(axis), dims)
    }

    /// Stencil on the lattice of cell centres (dims = cells).
    #[inline]
    pub fn cell_centred(x: Vec3, inv_dx: f32, dims: [usize; 3]) -> Self {
        Self::with_offset(x, inv_dx, Vec3::splat(0.5), dims)
    }

    /// Stencil on a lattice whose node `(0, 0, 0)` sits at `offset` cells from the origin.
    #[inline]
    pub fn with_offset(x: Vec3, inv_dx: f32, offset: Vec3, dims: [usize; 3]) -> Self {
        let s = x * inv_dx - offset;
        let mut base = [0usize; 3];
        let mut frac = Vec3::ZERO;
        for d in 0..3 {
            // floor(clamp(s)) = clamp(floor(s)) for an integer `hi`, and on values >= 0
            // truncation is floor: no libm `floorf` call in the hottest loops. (NaN goes
            // to 0 as before.)
            (base[d], frac[d]) = axis_stencil(s[d], dims[d].saturating_sub(2) as f32);
        }
        Self { base, frac }
    }

    /// Per-axis weights `[[1 - fx, fx], [1 - fy, fy], [1 - fz, fz]]`: corner `(di, dj, dk)`
    /// weighs `w[0][di] * w[1][dj] * w[2][dk]`, as `weight` computes.
    #[inline]
    pub fn axis_weights(&self) -> [[f32; 2]; 3] {
        let f = self.frac;
        [[1.0 - f.x, f.x], [1.0 - f.y, f.y], [1.0 - f.z, f.z]]
    }

    /// Weight of corner `(di, dj, dk)` (each 0 or 1).
    #[inline]
    pub fn weight(&self, di: usize, dj: usize, dk: usize) -> f32 {
        let f = self.frac;
        let wx = if di == 0 { 1.0 - f.x } else { f.x };
        let wy = if dj == 0 { 1.0 - f.y } else { f.y };
        let wz = if dk == 0 { 1.0 - f.z } else { f.z };
        wx * wy * wz
    }

    /// Position of corner `(di, dj, dk)`, m.
    #[inline]
    pub fn node_pos(&self, di: usize, dj: usize, dk: usize, dx: f32, axis: usize) -> Vec3 {
        (Vec3::new(
            (self.base[0] + di) as f32,
            (self.base[1] + dj) as f32,
            (self.base[2] + dk) as f32,
        ) + face_offset(axis))
            * dx
    }
}

/// Base node and fraction along one axis: `Stencil::with_offset` for one component `s`
/// (already `x * inv_dx - offset`) with `hi = dim - 2` of its lattice.
#[inline(always)]
fn axis_stencil(s: f32, hi: f32) -> (usize, f32) {
    // `s.max(0.0)` is never NaN and the clamp keeps it below 2^31: the i32 conversion is
    // one instruction where usize's saturating one is a dozen (so is f32 to usize).
    let b = s.max(0.0).min(hi) as i32;
    (b as usize, (s - b as f32).clamp(0.0, 1.0))
}

/// `axis_stencil` on three components at once, as the base node (an integer, as f32) and
/// the fraction. The same values lane by lane: SSE's `max(a, b)` is `b` unless `a > b`, so
/// `max(s, 0)` is `+0` for NaN and for `-0` as `f32::max` then `as i32` make it, and
/// `min(1, max(0, f))` keeps a NaN or `-0` fraction as `f32::clamp` does.
#[inline(always)]
fn axis_stencils(s: Vec3A, hi: Vec3A) -> (Vec3A, Vec3A) {
    // Below 2^23, `trunc` is the i32 round trip.
    let b = s.max(Vec3A::ZERO).min(hi).trunc();
    (b, Vec3A::ONE.min(Vec3A::ZERO.max(s - b)))
}

/// `axis_stencil` with the base as u32, in float operations that vectorise (the
/// saturating `as i32` took a third of the lanes' stencil).
#[inline(always)]
fn axis_stencil_u32(s: f32, hi: f32) -> (u32, f32) {
    let v = s.max(0.0).min(hi);
    // `v as i32 as f32` on [0, 2^23): adding 2^23 rounds to an integer; a step down
    // where it rounded up.
    let r = (v + 8_388_608.0) - 8_388_608.0;
    let b = if r > v { r - 1.0 } else { r };
    (to_index(b) as u32, (s - b).clamp(0.0, 1.0))
}

/// An integer-valued f32 in [0, 2^23) as usize, without a float conversion: adding 2^23
/// puts it in the mantissa exactly.
#[inline(always)]
fn to_index(b: f32) -> usize {
    ((b + 8_388_608.0).to_bits() - 0x4b00_0000) as usize
}

/// What `MacStencil::new` needs of the grid, computed once per pass.
#[derive(Clone, Copy, Debug)]
pub struct MacKernel {
    inv_dx: f32,
    /// Per axis, `dims - 2` (as `Stencil`) of the lattice on nodes and of those on centres.
    hi: [[f32; 2]; 3],
    /// The same, one lane per axis: `[on nodes, on centres]`.
    hi_lanes: [Vec3A; 2],
}

impl MacKernel {
    /// `dims` are the three lattices' node dims (`FaceField::dims`).
    pub fn new(inv_dx: f32, dims: [[usize; 3]; 3]) -> Self {
        let hi = |n: usize| n.saturating_sub(2) as f32;
        let hi: [[f32; 2]; 3] = [0, 1, 2].map(|d| [hi(dims[d][d]), hi(dims[(d + 1) % 3][d])]);
        let lanes = |k: usize| Vec3A::new(hi[0][k], hi[1][k], hi[2][k]);
        Self {
            inv_dx,
            hi,
            hi_lanes: [lanes(0), lanes(1)],
        }
    }

    /// The stencils of `x` on the three lattices: per axis, on nodes and on centres.
    #[inline(always)]
    pub fn stencil(&self, x: Vec3) -> MacStencil {
        let s = Vec3A::from(x) * self.inv_dx;
        let (bn, fnode) = axis_stencils(s, self.hi_lanes[0]);
        let (bc, fc) = axis_stencils(s - Vec3A::splat(0.5), self.hi_lanes[1]);
        let index = |b: Vec3A| [to_index(b.x), to_index(b.y), to_index(b.z)];
        MacStencil {
            base: [index(bn), index(bc)],
            base_f: [bn, bc],
            w: [[Vec3A::ONE - fnode, fnode], [Vec3A::ONE - fc, fc]],
        }
    }

    /// The stencil of `x` on lattice `a` alone: `stencil(x).lattice(a)` in half the work.
    #[inline(always)]
    pub fn lattice_stencil(&self, x: Vec3, a: usize) -> ([usize; 3], [[f32; 2]; 3]) {
        let mut base = [0; 3];
        let mut w = [[0.0; 2]; 3];
        for d in 0..3 {
            let s = x[d] * self.inv_dx;
            let (b, f) = if d == a {
                axis_stencil(s - 0.0, self.hi[d][0])
            } else {
                axis_stencil(s - 0.5, self.hi[d][1])
            };
            base[d] = b;
            w[d] = [1.0 - f, f];
        }
        (base, w)
    }

    /// `lattice_stencil` of `N` points at once (`x` by component, lane by lane): per lane
    /// the index of the base node in lattice `a` of `dims`, and the weights by axis. The
    /// same arithmetic per lane, written lane-wise so that it vectorises.
    #[inline(always)]
    pub fn lattice_stencils<const N: usize>(
        &self,
        x: &[[f32; N]; 3],
        a: usize,
        dims: [usize; 3],
    ) -> ([u32; N], [[[f32; N]; 2]; 3]) {
        let mut base = [[0u32; N]; 3];
        let mut w = [[[0.0f32; N]; 2]; 3];
        for d in 0..3 {
            let (off, hi) = if d == a {
                (0.0, self.hi[d][0])
            } else {
                (0.5, self.hi[d][1])
            };
            for q in 0..N {
                let s = x[d][q] * self.inv_dx - off;
                let (b, f) = axis_stencil_u32(s, hi);
                base[d][q] = b;
                w[d][0][q] = 1.0 - f;
                w[d][1][q] = f;
            }
        }
        // Lattices hold under 2^32 nodes (checked by `gather8_lanes`'s caller).
        let (nx, ny) = (dims[0] as u32, dims[1] as u32);
        let mut at = [0u32; N];
        for q in 0..N {
            at[q] = base[0][q] + nx * (base[1][q] + ny * base[2][q]);
        }
        (at, w)
    }

    /// The trilinear interpolation of the three lattices at `x` (as `Stencil` per lattice).
    #[inline(always)]
    pub fn interpolate(&self, vel: &[FaceField; 3], x: Vec3) -> Vec3 {
        let st = self.stencil(x);
        // One lattice at a time: measured faster than the three in the lanes of a `Vec3A`.
        // Spelled out: neither `[0, 1, 2].map(..)` nor a closure was inlined.
        Vec3::new(
            st.interpolate(&vel[0], 0),
            st.interpolate(&vel[1], 1),
            st.interpolate(&vel[2], 2),
        )
    }
}

/// The stencils of one point on all three face lattices of a MAC grid. Lattice `a` sits on
/// the nodes along axis `a` and on the cell centres along the others, so two per-axis
/// stencils serve all three: 6 computations instead of 9. Same arithmetic as `Stencil`.
#[derive(Clone, Copy, Debug)]
pub struct MacStencil {
    /// Base node per axis: `[on nodes, on centres]`.
    base: [[usize; 3]; 2],
    /// `base` as f32, one lane per axis.
    base_f: [Vec3A; 2],
    /// Weights `[k = 0, k = 1]`, one lane per axis: `[on nodes, on centres]`.
    w: [[Vec3A; 2]; 2],
}

impl MacStencil {
    /// Weights `[k = 0, k = 1]` along axis `d`, one lane per lattice (`Vec3A` lane `a` is
    /// lattice `a`'s `axis_weights()[d][k]`).
    #[inline(always)]
    pub fn lanes(&self, d: usize) -> [Vec3A; 2] {
        let ([n0, n1], [c0, c1]) = (self.w[0], self.w[1]);
        [Self::by_lattice(d, n0, c0), Self::by_lattice(d, n1, c1)]
    }

    /// Base node along axis `d`, one lane per lattice, as f32 (exact below 2^24).
    #[inline(always)]
    pub fn base_lanes(&self, d: usize) -> Vec3A {
        Self::by_lattice(d, self.base_f[0], self.base_f[1])
    }

    /// Lane `a` is lane `d` of `n` (on nodes) where `a == d`, else of `c` (on centres).
    #[inline(always)]
    fn by_lattice(d: usize, n: Vec3A, c: Vec3A) -> Vec3A {
        match d {
            0 => Vec3A::new(n.x, c.x, c.x),
            1 => Vec3A::new(c.y, n.y, c.y),
            _ => Vec3A::new(c.z, c.z, n.z),
        }
    }

    /// The trilinear interpolation of `f`, lattice `a`'s field.
    #[inline(always)]
    pub fn interpolate(&self, f: &FaceField, a: usize) -> f32 {
        let (base, w) = self.lattice(a);
        trilinear(&gather8(&f.data, f.dims, base), &w)
    }

    /// Base node and per-axis weights (as `Stencil::axis_weights`) on lattice `a`.
    #[inline(always)]
    pub fn lattice(&self, a: usize) -> ([usize; 3], [[f32; 2]; 3]) {
        let v = |d: usize| usize::from(d != a);
        let w = |d: usize| {
            let [w0, w1] = self.w[v(d)];
            [w0[d], w1[d]]
        };
        (
            [self.base[v(0)][0], self.base[v(1)][1], self.base[v(2)][2]],
            [w(0), w(1), w(2)],
        )
    }
}

/// The 8 values around `base` in an x-fastest array of `dims`, in the order
/// `(di, dj, dk)` with `di` fastest.
#[inline(always)]
pub fn gather8(data: &[f32], dims: [usize; 3], base: [usize; 3]) -> [f32; 8] {
    let at = base[0] + dims[0] * (base[1] + dims[1] * base[2]);
    let (sy, sz) = (dims[0], dims[0] * dims[1]);
    let r = |o: usize| -> [f32; 2] { [data[at + o], data[at + o + 1]] };
    let (a, b, c, d) = (r(0), r(sy), r(sz), r(sy + sz));
    [a[0], a[1], b[0], b[1], c[0], c[1], d[0], d[1]]
}

/// `gather8` for `N` base nodes at once, given by index: `out[c][q]` is value `c` of
/// lane `q`.
#[inline(always)]
pub fn gather8_lanes<const N: usize>(
    data: &[f32],
    dims: [usize; 3],
    at: &[u32; N],
) -> [[f32; N]; 8] {
    let (sy, sz) = (dims[0], dims[0] * dims[1]);
    let mut out = [[0.0; N]; 8];
    for q in 0..N {
        // One bounds check per lane: the 8 offsets lie within this slice.
        let v = &data[at[q] as usize..][..sy + sz + 2];
        let o = [0, 1, sy, sy + 1, sz, sz + 1, sy + sz, sy + sz + 1];
        for c in 0..8 {
            out[c][q] = v[o[c]];
        }
    }
    out
}

/// `trilinear` of `N` lanes at once (`v` from `gather8_lanes`, `w` by axis and side):
/// per lane the same products summed in the same order.
#[inline(always)]
pub fn trilinear_lanes<const N: usize>(v: &[[f32; N]; 8], w: &[[[f32; N]; 2]; 3]) -> [f32; N] {
    let mut u = [0.0; N];
    for dk in 0..2 {
        for dj in 0..2 {
            for di in 0..2 {
                let c = di + 2 * dj + 4 * dk;
                for q in 0..N {
                    let wjk = w[1][dj][q] * w[2][dk][q];
                    u[q] += w[0][di][q] * wjk * v[c][q];
                }
            }
        }
    }
    u
}

/// Trilinear interpolation of `v` (from `gather8`) with weights `w`, summed in the order of
/// the loops `dk, dj, di` as everywhere else (results are bit-identical to those loops).
#[inline(always)]
pub fn trilinear(v: &[f32; 8], w: &[[f32; 2]; 3]) -> f32 {
    let mut u = 0.0;
    for dk in 0..2 {
        for dj in 0..2 {
            let wjk = w[1][dj] * w[2][dk];
            for di in 0..2 {
                u += w[0][di] * wjk * v[di + 2 * dj + 4 * dk];
            }
        }
    }
    u
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `MacKernel::stencil`, vectorised, gives `Stencil::new`'s bases and weights to the
    /// bit on every lattice: inside, on nodes and cell centres, at and past the walls, at
    /// `-0.0` (the transfers' bit-identity rests on this).
    #[test]
    fn mac_stencil_is_the_scalar_stencil() {
        let n = [7, 5, 6];
        let dims = [0, 1, 2].map(|a| {
            let mut d = n;
            d[a] += 1;
            d
        });
        let dx = 0.1f32;
        let kernel = MacKernel::new(1.0 / dx, dims);
        let mut s = 7u64;
        let mut coord = |d: usize| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let r = (s >> 40) as f32 / (1u64 << 24) as f32;
            match (s >> 33) % 6 {
                0 => ((s >> 36) % (n[d] as u64 + 1)) as f32 * dx,
                1 => ((s >> 36) % n[d] as u64) as f32 * dx + 0.5 * dx,
                2 => -0.0,
                3 => (r - 0.5) * dx * (n[d] as f32 + 4.0),
                _ => r * dx * n[d] as f32,
            }
        };
        for _ in 0..20_000 {
            let x = Vec3::new(coord(0), coord(1), coord(2));
            let st = kernel.stencil(x);
            for (a, &d) in dims.iter().enumerate() {
                let want = Stencil::new(x, 1.0 / dx, a, d);
                let (base, w) = st.lattice(a);
                assert_eq!(base, want.base, "{x:?} lattice {a}");
                let bits = |w: [[f32; 2]; 3]| w.map(|p| p.map(f32::to_bits));
                assert_eq!(bits(w), bits(want.axis_weights()), "{x:?} lattice {a}");
                // The lanes P2G and G2P use: lane `a` is lattice `a`'s.
                for d in 0..3 {
                    let lanes = st.lanes(d);
                    assert_eq!([lanes[0][a], lanes[1][a]].map(f32::to_bits), bits(w)[d]);
                    assert_eq!(st.base_lanes(d)[a], base[d] as f32);
                }
            }
        }
    }

    /// `lattice_stencils`, `gather8_lanes` and `trilinear_lanes`, 8 points at a time, give
    /// the bits of `lattice_stencil`, `gather8` and `trilinear` point by point: inside, past
    /// the walls, at `-0.0` and at NaN.
    #[test]
    fn lanes_are_the_scalar_stencil_and_interpolation() {
        const N: usize = 8;
        let n = [7, 5, 6];
        let dx = 0.1f32;
        let mut s = 3u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        for a in 0..3 {
            let mut dims = n;
            dims[a] += 1;
            let data: Vec<f32> = (0..dims.iter().product::<usize>())
                .map(|_| next() - 0.5)
                .collect();
            let kernel = MacKernel::new(1.0 / dx, [0, 1, 2].map(|d| if d == a { dims } else { n }));
            for _ in 0..2_000 {
                let mut x = [[0.0; N]; 3];
                for (d, x) in x.iter_mut().enumerate() {
                    for v in x.iter_mut() {
                        let r = next();
                        *v = match (r * 1e4) as u32 % 7 {
                            0 => -0.0,
                            1 => f32::NAN,
                            2 => (r - 0.5) * dx * (n[d] as f32 + 4.0),
                            3 => ((r * 97.0) as usize % (n[d] + 1)) as f32 * dx,
                            _ => r * dx * n[d] as f32,
                        };
                    }
                }
                let (at, w) = kernel.lattice_stencils(&x, a, dims);
                let v = trilinear_lanes(&gather8_lanes(&data, dims, &at), &w);
                for q in 0..N {
                    let p = Vec3::new(x[0][q], x[1][q], x[2][q]);
                    let (base, wq) = kernel.lattice_stencil(p, a);
                    let want_at = base[0] + dims[0] * (base[1] + dims[1] * base[2]);
                    assert_eq!(at[q] as usize, want_at, "{p:?} lattice {a}");
                    for d in 0..3 {
                        let got = [w[d][0][q], w[d][1][q]].map(f32::to_bits);
                        assert_eq!(got, wq[d].map(f32::to_bits), "{p:?} lattice {a}");
                    }
                    let want = trilinear(&gather8(&data, dims, base), &wq);
                    assert_eq!(v[q].to_bits(), want.to_bits(), "{p:?} lattice {a}");
                }
            }
        }
    }
}
