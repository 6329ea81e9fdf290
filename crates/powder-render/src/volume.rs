//! Fields on the domain's cells: cell (i, j, k) has its centre at
//! `((i + 0.5) dx, (j + 0.5) dx, (k + 0.5) dx)`, stored x fastest (`i + nx (j + ny k)`),
//! the solver's layout, which `powder_io::read_npy_f32` returns.

use glam::Vec3;

#[derive(Clone, Debug, PartialEq)]
pub struct Volume<T> {
    pub n: [usize; 3],
    pub dx: f32,
    pub data: Vec<T>,
}

/// Trilinear interpolation needs `Copy` values that scale and add.
pub trait Lerp: Copy + Default {
    fn mix(a: Self, b: Self, t: f32) -> Self;
}

impl Lerp for f32 {
    #[inline]
    fn mix(a: Self, b: Self, t: f32) -> Self {
        a + (b - a) * t
    }
}

impl Lerp for [f32; 2] {
    #[inline]
    fn mix(a: Self, b: Self, t: f32) -> Self {
        [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]
    }
}

impl<T: Lerp> Volume<T> {
    pub fn new(n: [usize; 3], dx: f32) -> Self {
        Self {
            n,
            dx,
            data: vec![T::default(); n[0] * n[1] * n[2]],
        }
    }

    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.n[0] * (j + self.n[1] * k)
    }

    /// The domain's far corner, m.
    pub fn size(&self) -> Vec3 {
        Vec3::new(self.n[0] as f32, self.n[1] as f32, self.n[2] as f32) * self.dx
    }

    /// Trilinear value at `p`: the edge cells' values out to the domain's faces, the
    /// default (zero) outside the domain.
    #[inline]
    pub fn sample(&self, p: Vec3) -> T {
        let g = p / self.dx;
        if g.x < 0.0
            || g.y < 0.0
            || g.z < 0.0
            || g.x > self.n[0] as f32
            || g.y > self.n[1] as f32
            || g.z > self.n[2] as f32
        {
            return T::default();
        }
        let axis = |g: f32, n: usize| {
            let c = (g - 0.5).clamp(0.0, (n - 1) as f32);
            let i0 = (c as usize).min(n.saturating_sub(2));
            let i1 = (i0 + 1).min(n - 1);
            (i0, i1, c - i0 as f32)
        };
        let (i0, i1, fx) = axis(g.x, self.n[0]);
        let (j0, j1, fy) = axis(g.y, self.n[1]);
        let (k0, k1, fz) = axis(g.z, self.n[2]);
        let v = |i, j, k| self.data[self.index(i, j, k)];
        let x00 = T::mix(v(i0, j0, k0), v(i1, j0, k0), fx);
        let x10 = T::mix(v(i0, j1, k0), v(i1, j1, k0), fx);
        let x01 = T::mix(v(i0, j0, k1), v(i1, j0, k1), fx);
        let x11 = T::mix(v(i0, j1, k1), v(i1, j1, k1), fx);
        T::mix(T::mix(x00, x10, fy), T::mix(x01, x11, fy), fz)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trilinear_between_centres_edge_values_out_to_the_faces_zero_outside() {
        let mut v = Volume::<f32>::new([4, 2, 2], 0.5);
        for i in 0..4 {
            for j in 0..2 {
                for k in 0..2 {
                    let at = v.index(i, j, k);
                    v.data[at] = i as f32;
                }
            }
        }
        assert_eq!(v.sample(Vec3::new(0.25, 0.5, 0.5)), 0.0);
        assert!((v.sample(Vec3::new(0.5, 0.5, 0.5)) - 0.5).abs() < 1e-6);
        assert!((v.sample(Vec3::new(1.75, 0.1, 0.9)) - 3.0).abs() < 1e-6);
        assert_eq!(v.sample(Vec3::new(1.95, 0.5, 0.5)), 3.0);
        assert_eq!(v.sample(Vec3::new(2.01, 0.5, 0.5)), 0.0);
        assert_eq!(v.sample(Vec3::new(1.0, -0.01, 0.5)), 0.0);
    }
}
