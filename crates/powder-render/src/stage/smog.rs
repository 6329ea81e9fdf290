//! Smog: its extinction and light on the grid once per frame, then a march along each
//! view ray.

use super::{rgb, slab, Stage, GROUND_AMBIENT, SKY_AMBIENT, SUN, SUN_DIR};
use crate::volume::Volume;
use crate::SMOG;
use glam::Vec3;
use rayon::prelude::*;

/// Smog march step, cells.
const STEP: f32 = 1.0;
/// Bricks of BRICK^3 cells are skipped whole where they and their neighbours hold no smog.
const BRICK: usize = 4;
/// Optical depth per cell below which smog counts as none.
const CLEAR: f32 = 1e-6;

/// Smog prepared for one frame.
pub(super) struct SmogField {
    /// Extinction (1/m) and the sunlight reaching each cell centre (smog transmittance
    /// times the particles' and colliders' shadow), interleaved for one fetch.
    pair: Volume<[f32; 2]>,
    /// Opacity (1 - transmittance) of smog alone towards the sun, for surfaces (their own
    /// shadow map lookup is sharper); zero, so clear, outside the domain.
    pub(super) opacity: Volume<f32>,
    /// Bricks with no smog in them or next to them.
    empty: Vec<bool>,
    bricks: [usize; 3],
    lo: Vec3,
    hi: Vec3,
}

impl Stage {
    /// Extinction, light and empty bricks of a smog frame; `None` when it holds no smog.
    pub(super) fn smog_field(&self, rho: &Volume<f32>, shadow: &[f32]) -> Option<SmogField> {
        let [nx, ny, nz] = self.n;
        let dx = self.dx;
        let k = self.opts.extinction;
        let sigma = |i: usize, j: usize, kk: usize| k * rho.data[rho.index(i, j, kk)].max(0.0);

        // Bounds of the cells with smog, one cell wider for the trilinear reach.
        let mut lo = [usize::MAX; 3];
        let mut hi = [0usize; 3];
        for i in 0..nx {
            for j in 0..ny {
                for kk in 0..nz {
                    if sigma(i, j, kk) * dx > CLEAR {
                        for (a, c) in [i, j, kk].into_iter().enumerate() {
                            lo[a] = lo[a].min(c);
                            hi[a] = hi[a].max(c);
                        }
                    }
                }
            }
        }
        if lo[0] == usize::MAX {
            return None;
        }
        let lo_p = Vec3::new(lo[0] as f32, lo[1] as f32, lo[2] as f32) - Vec3::ONE;
        let hi_p = Vec3::new(hi[0] as f32, hi[1] as f32, hi[2] as f32) + Vec3::splat(2.0);
        let (lo_p, hi_p) = ((lo_p * dx).max(Vec3::ZERO), (hi_p * dx).min(self.size));

        // Optical depth towards the sun, by a sweep from the top slice down: the point one
        // slice up along the sun ray is found by bilinear interpolation in that slice.
        let l = SUN_DIR.normalize();
        let ds = dx / l.y;
        let (sx, sz) = (l.x / l.y, l.z / l.y);
        let mut tau = vec![0.0f32; nx * ny * nz];
        let mut above = vec![0.0f32; nx * nz];
        let mut sig_above = vec![0.0f32; nx * nz];
        for j in (0..ny).rev() {
            let sig_here: Vec<f32> = (0..nx * nz).map(|ik| sigma(ik / nz, j, ik % nz)).collect();
            let cur: Vec<f32> = (0..nx * nz)
                .into_par_iter()
                .map(|ik| {
                    let (i, kk) = (ik / nz, ik % nz);
                    let s = sig_here[ik];
                    if j == ny - 1 {
                        return s * 0.5 * ds;
                    }
                    let (fi, fk) = (i as f32 + sx, kk as f32 + sz);
                    // The sun ray left through a side wall before the slice above: no smog there.
                    if fi < -0.5 || fk < -0.5 || fi > nx as f32 - 0.5 || fk > nz as f32 - 0.5 {
                        return s * 0.5 * ds;
                    }
                    let (fi, fk) = (
                        fi.clamp(0.0, (nx - 1) as f32),
                        fk.clamp(0.0, (nz - 1) as f32),
                    );
                    let (i0, k0) = (
                        (fi as usize).min(nx.saturating_sub(2)),
                        (fk as usize).min(nz.saturating_sub(2)),
                    );
                    let (i1, k1) = ((i0 + 1).min(nx - 1), (k0 + 1).min(nz - 1));
                    let (a, b) = (fi - i0 as f32, fk - k0 as f32);
                    let bil = |f: &[f32]| {
                        let v = |i: usize, kk: usize| f[i * nz + kk];
                        (v(i0, k0) * (1.0 - a) + v(i1, k0) * a) * (1.0 - b)
                            + (v(i0, k1) * (1.0 - a) + v(i1, k1) * a) * b
                    };
                    bil(&above) + 0.5 * (s + bil(&sig_above)) * ds
                })
                .collect();
            for (ik, t) in cur.iter().enumerate() {
                tau[ik / nz + nx * (j + ny * (ik % nz))] = *t;
            }
            above = cur;
            sig_above = sig_here;
        }

        let opacity = Volume {
            n: self.n,
            dx,
            data: tau.par_iter().map(|t| 1.0 - (-t).exp()).collect(),
        };
        let pair = Volume {
            n: self.n,
            dx,
            data: (0..nx * ny * nz)
                .into_par_iter()
                .map(|c| {
                    let (i, j, kk) = (c % nx, (c / nx) % ny, c / (nx * ny));
                    let p = (Vec3::new(i as f32, j as f32, kk as f32) + Vec3::splat(0.5)) * dx;
                    let vis = self.light.lit(shadow, p, self.light.texel);
                    [sigma(i, j, kk), (1.0 - opacity.data[c]) * vis]
                })
                .collect(),
        };

        let bricks = [nx.div_ceil(BRICK), ny.div_ceil(BRICK), nz.div_ceil(BRICK)];
        let empty = (0..bricks[0] * bricks[1] * bricks[2])
            .into_par_iter()
            .map(|b| {
                let bi = [
                    b / (bricks[1] * bricks[2]),
                    (b / bricks[2]) % bricks[1],
                    b % bricks[2],
                ];
                let range = |a: usize| {
                    let n = self.n[a];
                    (bi[a] * BRICK).saturating_sub(1)..((bi[a] + 1) * BRICK + 1).min(n)
                };
                !range(0).any(|i| range(1).any(|j| range(2).any(|kk| sigma(i, j, kk) * dx > CLEAR)))
            })
            .collect();
        Some(SmogField {
            pair,
            opacity,
            empty,
            bricks,
            lo: lo_p,
            hi: hi_p,
        })
    }

    /// Transmittance and in-scattered light of the smog along `o + t d` for view depths
    /// `t` up to `z_end` (`d` has forward component 1).
    pub(super) fn march(&self, f: &SmogField, o: Vec3, d: Vec3, z_end: f32) -> (f32, Vec3) {
        let (t0, t1) = slab(o, d, f.lo, f.hi);
        let (mut s, t1) = (t0.max(0.0), t1.min(z_end));
        // Also false for NaN bounds (a ray parallel to a face).
        if s >= t1 || s.is_nan() || t1.is_nan() {
            return (1.0, Vec3::ZERO);
        }
        let dn = d.length();
        let h = STEP * self.dx / dn;
        let brick = self.dx * BRICK as f32;
        let scatter = rgb(SMOG) * self.opts.smog_albedo;
        let ambient = 0.5 * (SKY_AMBIENT + GROUND_AMBIENT);
        // Sunlight scattered by a thick cloud is about half what a matte surface facing
        // the sun sends back (isotropic phase function against Lambert's cosine).
        let sun = SUN * 0.65;
        let mut trans = 1.0f32;
        let mut light = Vec3::ZERO;
        while s < t1 {
            // Steps on a grid fixed along the ray from the camera, so that neighbouring
            // pixels sample in phase wherever their skips end: no seams at brick faces.
            let mut e = ((s / h).floor() + 1.0) * h;
            if e <= s + 1e-3 * h {
                // Rounding left `s` just below a grid point: take the next one.
                e += h;
            }
            let e = e.min(t1);
            let p = o + d * (0.5 * (s + e));
            let b = (p / brick).as_uvec3();
            let b = [
                (b.x as usize).min(f.bricks[0] - 1),
                (b.y as usize).min(f.bricks[1] - 1),
                (b.z as usize).min(f.bricks[2] - 1),
            ];
            if f.empty[(b[0] * f.bricks[1] + b[1]) * f.bricks[2] + b[2]] {
                let blo = Vec3::new(b[0] as f32, b[1] as f32, b[2] as f32) * brick;
                let (_, exit) = slab(o, d, blo, blo + Vec3::splat(brick));
                // On to the brick's far side, never past it (the next may hold smog). Where
                // rounding puts that behind us, step as usual.
                if exit > s + 1e-3 * h {
                    s = exit;
                    continue;
                }
            }
            let [sigma, sun_here] = f.pair.sample(p);
            if sigma > 0.0 {
                let a = 1.0 - (-sigma * (e - s) * dn).exp();
                light += scatter * (sun * sun_here + ambient) * (trans * a);
                trans *= 1.0 - a;
                if trans < 1e-4 {
                    return (0.0, light);
                }
            }
            s = e;
        }
        (trans, light)
    }
}
