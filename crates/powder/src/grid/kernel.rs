//! The trilinear kernel `N(x)` of Eq. 3-6 on a face lattice, and its gradient.

use super::face_offset;
use glam::Vec3;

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
            let hi = dims[d].saturating_sub(2) as f32;
            // floor(clamp(s)) = clamp(floor(s)) for an integer `hi`, and on values >= 0
            // truncation is floor: no libm `floorf` call in the hottest loops. (NaN goes
            // to 0 as before.)
            let b = (s[d].max(0.0).min(hi) as usize) as f32;
            base[d] = b as usize;
            frac[d] = (s[d] - b).clamp(0.0, 1.0);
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
