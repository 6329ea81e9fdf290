//! Sand as a fluid (Alg. 1 lines 5-6, Eq. 7-12; Zhu and Bridson 2005): after projection,
//! each Material cell is rigid if friction can stop its deformation within one step;
//! 6-connected rigid cells move as rigid bodies, the rest feel the frictional stress.

use crate::grid::{Label, MacGrid};
use crate::params::Material;
use glam::Vec3;
use rayon::prelude::*;

/// Symmetric 3x3 as `[xx, yy, zz, xy, xz, yz]`.
pub type Sym = [f32; 6];

#[inline]
fn sym_index(a: usize, b: usize) -> usize {
    match (a.min(b), a.max(b)) {
        (0, 0) => 0,
        (1, 1) => 1,
        (2, 2) => 2,
        (0, 1) => 3,
        (0, 2) => 4,
        _ => 5,
    }
}

/// Frobenius norm of a symmetric tensor.
#[inline]
pub fn frobenius(s: &Sym) -> f32 {
    (s[0] * s[0] + s[1] * s[1] + s[2] * s[2] + 2.0 * (s[3] * s[3] + s[4] * s[4] + s[5] * s[5])).sqrt()
}

/// No group.
const NONE: u32 = u32::MAX;

/// Buffers reused across steps.
#[derive(Default)]
pub struct GranularScratch {
    rigid: Vec<bool>,
    sigma: Vec<Sym>,
    group: Vec<u32>,
    stack: Vec<usize>,
}

/// What the yield test found.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GranularReport {
    pub rigid_cells: u32,
    pub groups: u32,
}

/// Eq. 7: `D = (grad u + grad u^T) / 2` at the centre of cell `c`, by central differences
/// over Material neighbours (one-sided where a neighbour is not Material, so the free
/// surface and the walls add no false shear).
pub fn strain_rate(g: &MacGrid, c: [usize; 3]) -> Sym {
    let inv_dx = 1.0 / g.dx;
    let mut grad = [[0.0f32; 3]; 3]; // grad[a][b] = d u_a / d x_b
    for a in 0..3 {
        let f = &g.vel[a];
        let mut hi = c;
        hi[a] += 1;
        grad[a][a] = (f.at(hi[0], hi[1], hi[2]) - f.at(c[0], c[1], c[2])) * inv_dx;
        for b in (0..3).filter(|&b| b != a) {
            let centre = |q: [usize; 3]| crate::boundary::cell_centre(g, a, q);
            let material = |q: [usize; 3]| g.label[g.cell(q[0], q[1], q[2])] == Label::Fluid;
            let mut lo = c;
            let mut up = c;
            let has_lo = c[b] > 0 && {
                lo[b] -= 1;
                material(lo)
            };
            let has_up = c[b] + 1 < g.n[b] && {
                up[b] += 1;
                material(up)
            };
            grad[a][b] = match (has_lo, has_up) {
                (true, true) => (centre(up) - centre(lo)) * 0.5 * inv_dx,
                (true, false) => (centre(c) - centre(lo)) * inv_dx,
                (false, true) => (centre(up) - centre(c)) * inv_dx,
                (false, false) => 0.0,
            };
        }
    }
    let d = |a: usize, b: usize| 0.5 * (grad[a][b] + grad[b][a]);
    [d(0, 0), d(1, 1), d(2, 2), d(0, 1), d(0, 2), d(1, 2)]
}

/// Eq. 7-12 on the projected grid velocity. `pressure` is the projection's, Pa.
pub fn apply(grid: &mut MacGrid, scratch: &mut GranularScratch, material: &Material, dt: f32) -> GranularReport {
    let cells = grid.cell_count();
    let rho = material.density;
    let sin_phi = material.friction_angle.to_radians().sin();
    let dx = grid.dx;
    scratch.rigid.resize(cells, false);
    scratch.sigma.resize(cells, [0.0; 6]);
    scratch.group.resize(cells, NONE);

    // Eq. 8-10: frictional and rigid stress, and the yield test.
    {
        let g = &*grid;
        scratch.rigid.par_iter_mut().zip(scratch.sigma.par_iter_mut()).enumerate().for_each(|(c, (rigid, sigma))| {
            *rigid = false;
            *sigma = [0.0; 6];
            if g.label[c] != Label::Fluid {
                return;
            }
            let d = strain_rate(g, g.cell_coords(c));
            let norm_d = frobenius(&d);
            let p = g.pressure[c].max(0.0);
            // |sigma_rigid|_F = rho |D|_F dx^2 / dt; friction supplies up to sqrt(3) sin(phi) p + c.
            let rigid_scale = rho * dx * dx / dt;
            // Signs: Eq. 12 adds `dt / rho div(sigma)`, and for that to resist deformation
            // (as friction must) the stress points along +D. The paper's minus signs in
            // Eq. 8-9 belong to Zhu and Bridson's opposite stress convention; taken with
            // Eq. 12 as printed they would speed shear up. Only magnitudes enter Eq. 10.
            if rigid_scale * norm_d <= 3f32.sqrt() * sin_phi * p + material.cohesion {
                *rigid = true;
                *sigma = d.map(|x| rigid_scale * x);
            } else if norm_d > 0.0 && p > 0.0 {
                let s = sin_phi * p / (norm_d * (1.0f32 / 3.0).sqrt());
                *sigma = d.map(|x| s * x);
            }
        });
    }

    let (groups, refs) = flood_fill(grid, scratch);
    project_rigid_groups(grid, &scratch.group, groups, &refs);
    apply_frictional_stress(grid, &scratch.sigma, &scratch.group, dt / rho);
    GranularReport { rigid_cells: scratch.rigid.iter().filter(|&&r| r).count() as u32, groups }
}

/// Labels 6-connected rigid cells with group ids; returns the count and each group's
/// reference point (mean cell centre), m.
fn flood_fill(grid: &MacGrid, s: &mut GranularScratch) -> (u32, Vec<Vec3>) {
    s.group.fill(NONE);
    let mut refs = Vec::new();
    let n = grid.n;
    for seed in 0..grid.cell_count() {
        if !s.rigid[seed] || s.group[seed] != NONE {
            continue;
        }
        let id = refs.len() as u32;
        let mut sum = Vec3::ZERO;
        let mut count = 0u32;
        s.stack.clear();
        s.stack.push(seed);
        s.group[seed] = id;
        while let Some(c) = s.stack.pop() {
            let [i, j, k] = grid.cell_coords(c);
            sum += Vec3::new(i as f32, j as f32, k as f32) + 0.5;
            count += 1;
            let mut visit = |q: usize| {
                if s.rigid[q] && s.group[q] == NONE {
                    s.group[q] = id;
                    s.stack.push(q);
                }
            };
            if i > 0 {
                visit(c - 1);
            }
            if i + 1 < n[0] {
                visit(c + 1);
            }
            if j > 0 {
                visit(c - n[0]);
            }
            if j + 1 < n[1] {
                visit(c + n[0]);
            }
            if k > 0 {
                visit(c - n[0] * n[1]);
            }
            if k + 1 < n[2] {
                visit(c + n[0] * n[1]);
            }
        }
        refs.push(sum / count as f32 * grid.dx);
    }
    (refs.len() as u32, refs)
}

/// The group a face belongs to: that of a rigid cell on either side, unless it touches a
/// solid (whose velocity it keeps).
#[inline]
fn face_group(g: &MacGrid, group: &[u32], a: usize, f: [usize; 3]) -> u32 {
    let (lo, hi) = g.face_sides(a, f);
    if lo == Label::Solid || hi == Label::Solid {
        return NONE;
    }
    if f[a] < g.n[a] {
        let id = group[g.cell(f[0], f[1], f[2])];
        if id != NONE {
            return id;
        }
    }
    if f[a] > 0 {
        let mut c = f;
        c[a] -= 1;
        return group[g.cell(c[0], c[1], c[2])];
    }
    NONE
}

/// Rigid-motion basis of component `a` at offset `r`: `u_a = phi . [u_bar; omega]`,
/// since `(omega x r)_a = omega . (r x e_a)`.
#[inline]
fn basis(a: usize, r: Vec3) -> [f64; 6] {
    let mut e = Vec3::ZERO;
    e[a] = 1.0;
    let rx = r.cross(e);
    let mut phi = [0.0f64; 6];
    phi[a] = 1.0;
    phi[3] = rx.x as f64;
    phi[4] = rx.y as f64;
    phi[5] = rx.z as f64;
    phi
}

/// Eq. 11: each group's face velocities become the rigid motion `u_bar + omega x (x - x_bar)`
/// closest to them in the face-mass norm (a 6x6 least-squares solve). Being a projection in
/// that norm, it keeps each group's linear and angular momentum exactly.
fn project_rigid_groups(grid: &mut MacGrid, group: &[u32], groups: u32, refs: &[Vec3]) {
    if groups == 0 {
        return;
    }
    let mut gram = vec![[0.0f64; 36]; groups as usize];
    let mut rhs = vec![[0.0f64; 6]; groups as usize];
    for a in 0..3 {
        let dims = grid.vel[a].dims;
        let off = crate::grid::face_offset(a);
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let id = face_group(grid, group, a, [i, j, k]);
                    if id == NONE {
                        continue;
                    }
                    let idx = grid.vel[a].idx(i, j, k);
                    let m = grid.mass[a].data[idx] as f64;
                    if m == 0.0 {
                        continue;
                    }
                    let r = (Vec3::new(i as f32, j as f32, k as f32) + off) * grid.dx - refs[id as usize];
                    let phi = basis(a, r);
                    let u = grid.vel[a].data[idx] as f64;
                    let (gm, rh) = (&mut gram[id as usize], &mut rhs[id as usize]);
                    for p in 0..6 {
                        rh[p] += m * u * phi[p];
                        for q in 0..6 {
                            gm[p * 6 + q] += m * phi[p] * phi[q];
                        }
                    }
                }
            }
        }
    }
    let motion: Vec<[f64; 6]> = gram.iter().zip(&rhs).map(|(g, r)| solve_psd6(g, r)).collect();
    for a in 0..3 {
        let dims = grid.vel[a].dims;
        let off = crate::grid::face_offset(a);
        let mut vel = std::mem::take(&mut grid.vel[a].data);
        let g = &*grid;
        vel.par_chunks_mut(dims[0] * dims[1]).enumerate().for_each(|(k, row)| {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let id = face_group(g, group, a, [i, j, k]);
                    if id == NONE {
                        continue;
                    }
                    let r = (Vec3::new(i as f32, j as f32, k as f32) + off) * g.dx - refs[id as usize];
                    let phi = basis(a, r);
                    let sol = &motion[id as usize];
                    row[i + dims[0] * j] = (0..6).map(|p| phi[p] * sol[p]).sum::<f64>() as f32;
                }
            }
        });
        grid.vel[a].data = vel;
    }
}

/// Solves the 6x6 normal equations `G x = r` (G symmetric positive semi-definite) by
/// Gaussian elimination with full pivoting. Directions with no support (a pivot below
/// `1e-12` of the largest diagonal, e.g. rotation of a single cell about an axis) get zero:
/// any solution of consistent normal equations gives the same projection.
pub fn solve_psd6(g: &[f64; 36], r: &[f64; 6]) -> [f64; 6] {
    let mut a = *g;
    let mut b = *r;
    let mut perm = [0usize, 1, 2, 3, 4, 5];
    let scale = (0..6).map(|i| a[i * 6 + i]).fold(0.0f64, f64::max);
    let mut rank = 6;
    for col in 0..6 {
        // Largest remaining diagonal as pivot (symmetric pivoting keeps symmetry).
        let (mut best, mut bv) = (col, a[col * 6 + col]);
        for d in col + 1..6 {
            if a[d * 6 + d] > bv {
                best = d;
                bv = a[d * 6 + d];
            }
        }
        if bv <= 1e-12 * scale || bv <= 0.0 {
            rank = col;
            break;
        }
        if best != col {
            for k in 0..6 {
                a.swap(col * 6 + k, best * 6 + k);
            }
            for k in 0..6 {
                a.swap(k * 6 + col, k * 6 + best);
            }
            b.swap(col, best);
            perm.swap(col, best);
        }
        let piv = a[col * 6 + col];
        for row in col + 1..6 {
            let f = a[row * 6 + col] / piv;
            if f == 0.0 {
                continue;
            }
            for k in col..6 {
                a[row * 6 + k] -= f * a[col * 6 + k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut y = [0.0f64; 6];
    for row in (0..rank).rev() {
        let mut s = b[row];
        for k in row + 1..rank {
            s -= a[row * 6 + k] * y[k];
        }
        y[row] = s / a[row * 6 + row];
    }
    let mut x = [0.0f64; 6];
    for (i, &p) in perm.iter().enumerate() {
        x[p] = y[i];
    }
    x
}

/// Eq. 12: `u += dt / rho div(sigma_f)` on faces outside the rigid groups that have a
/// Material side and no Solid side. `k = dt / rho`.
fn apply_frictional_stress(grid: &mut MacGrid, sigma: &[Sym], group: &[u32], k: f32) {
    let n = grid.n;
    let inv_dx = 1.0 / grid.dx;
    for a in 0..3 {
        let dims = grid.vel[a].dims;
        let mut vel = std::mem::take(&mut grid.vel[a].data);
        let g = &*grid;
        let s_at = |c: [isize; 3], comp: usize| -> f32 {
            if (0..3).any(|d| c[d] < 0 || c[d] >= n[d] as isize) {
                return 0.0;
            }
            sigma[g.cell(c[0] as usize, c[1] as usize, c[2] as usize)][comp]
        };
        vel.par_chunks_mut(dims[0] * dims[1]).enumerate().for_each(|(kk, row)| {
            for jj in 0..dims[1] {
                for ii in 0..dims[0] {
                    let f = [ii, jj, kk];
                    let (lo, hi) = g.face_sides(a, f);
                    if lo == Label::Solid || hi == Label::Solid || (lo != Label::Fluid && hi != Label::Fluid) {
                        continue;
                    }
                    if face_group(g, group, a, f) != NONE {
                        continue;
                    }
                    let h = [ii as isize, jj as isize, kk as isize];
                    let mut l = h;
                    l[a] -= 1;
                    let aa = sym_index(a, a);
                    let mut div = (s_at(h, aa) - s_at(l, aa)) * inv_dx;
                    for b in (0..3).filter(|&b| b != a) {
                        let ab = sym_index(a, b);
                        let shift = |c: [isize; 3], d: isize| {
                            let mut q = c;
                            q[b] += d;
                            q
                        };
                        let edge = |d: isize| {
                            0.25 * (s_at(l, ab) + s_at(h, ab) + s_at(shift(l, d), ab) + s_at(shift(h, d), ab))
                        };
                        div += (edge(1) - edge(-1)) * inv_dx;
                    }
                    row[ii + dims[0] * jj] += k * div;
                }
            }
        });
        grid.vel[a].data = vel;
    }
}
