//! Boundary conditions: particles kept out of solids and inside the walls, material that
//! leaves through open sides, solid faces, and the Coulomb friction of Eq. 18.

use crate::granular::{FaceRow, NO_GROUP};
use crate::grid::region::RowSpans;
use crate::grid::{cell_index, cell_stride, inner_faces, Label, MacGrid};
use crate::particles::Particles;
use crate::solids::{Collider, Placed};
use glam::Vec3;
use rayon::prelude::*;

/// How far inside the domain walls particles are kept, in cells.
const WALL_MARGIN: f32 = 1e-3;

/// Alg. 1 line 1: `x += dt v`, then push particles that ended inside a collider back to
/// its surface along the SDF gradient, keep them inside the walls, and remove those that
/// crossed an open side. Returns the mass removed, kg.
pub fn advect_particles(
    particles: &mut Particles,
    grid: &MacGrid,
    colliders: &[Collider],
    time: f32,
    dt: f32,
) -> f64 {
    let size = grid.size();
    let margin = WALL_MARGIN * grid.dx;
    let open = grid.open;
    let h = 0.25 * grid.dx;
    let (lo, hi) = free_box(grid);
    let colliders: Vec<_> = colliders.iter().map(|c| c.at(time)).collect();
    let keep: Vec<bool> = particles
        .x
        .par_iter_mut()
        .zip(particles.v.par_iter_mut())
        .map(|(x, v)| {
            *x += *v * dt;
            let mut moved = push_out(x, v, &colliders, margin, h);
            for a in 0..3 {
                if x[a] < margin {
                    if open[2 * a] && x[a] < 0.0 {
                        return false;
                    }
                    if !open[2 * a] {
                        x[a] = margin;
                        v[a] = v[a].max(0.0);
                        moved = true;
                    }
                } else if x[a] > size[a] - margin {
                    if open[2 * a + 1] && x[a] > size[a] {
                        return false;
                    }
                    if !open[2 * a + 1] {
                        x[a] = size[a] - margin;
                        v[a] = v[a].min(0.0);
                        moved = true;
                    }
                }
            }
            // Pushed out through a wall, or from one collider into another: find the
            // nearest free point instead.
            if moved && !colliders.is_empty() {
                escape(x, v, &colliders, lo, hi, grid.dx);
            }
            // A non-finite particle stays, for the step's safety check to catch.
            true
        })
        .collect();
    if keep.iter().all(|&k| k) {
        return 0.0;
    }
    let removed: f64 = particles
        .m
        .iter()
        .zip(&keep)
        .filter(|(_, k)| !**k)
        .map(|(&m, _)| m as f64)
        .sum();
    particles.retain_mask(&keep);
    removed
}

/// Moves a point inside a collider to its surface (plus `margin`) along the SDF gradient
/// (central differences of step `h`); the solid takes the approaching part of `v`.
/// Returns whether it was inside one.
#[inline]
fn push_out(x: &mut Vec3, v: &mut Vec3, colliders: &[Placed], margin: f32, h: f32) -> bool {
    let mut pushed = false;
    for col in colliders {
        // Far from the solid: a hand of 20 capsules cost Interaction 3 a sixth of its
        // substep in SDFs of particles nowhere near it.
        if !col.may_contain(*x) {
            continue;
        }
        let d = col.sdf(*x);
        if d < 0.0 {
            pushed = true;
            let n = col.normal(*x, h);
            *x -= n * (d - margin);
            let vn = (*v - col.velocity_at(*x)).dot(n);
            if vn < 0.0 {
                *v -= n * vn;
            }
        }
    }
    pushed
}

/// The box particles may occupy: within `WALL_MARGIN` cells of closed walls, up to the
/// open sides.
fn free_box(grid: &MacGrid) -> (Vec3, Vec3) {
    let (size, margin) = (grid.size(), WALL_MARGIN * grid.dx);
    let mut lo = Vec3::ZERO;
    let mut hi = size;
    for a in 0..3 {
        if !grid.open[2 * a] {
            lo[a] = margin;
        }
        if !grid.open[2 * a + 1] {
            hi[a] = size[a] - margin;
        }
    }
    (lo, hi)
}

/// Whether `x` is inside any collider.
#[inline]
fn in_solid(x: Vec3, colliders: &[Placed]) -> bool {
    colliders.iter().any(|c| c.sdf(x) < 0.0)
}

/// Cells searched by `escape` before it gives up: quarter-cell steps up to 4, then whole
/// cells up to this.
const ESCAPE_CELLS: usize = 16;

/// For a particle still inside a collider after the push-out (whose normal led through a
/// closed wall, or into another collider): moves it to the nearest free point of the box
/// `lo..hi` found along the 26 axis and diagonal directions, and takes away the part of its
/// velocity going back in.
fn escape(x: &mut Vec3, v: &mut Vec3, colliders: &[Placed], lo: Vec3, hi: Vec3, dx: f32) {
    if !x.is_finite() || !in_solid(*x, colliders) {
        return;
    }
    let distances = (1..=16)
        .map(|q| q as f32 * 0.25 * dx)
        .chain((5..=ESCAPE_CELLS).map(|c| c as f32 * dx));
    for dist in distances {
        for dk in -1i32..=1 {
            for dj in -1i32..=1 {
                for di in -1i32..=1 {
                    let d = Vec3::new(di as f32, dj as f32, dk as f32);
                    if d == Vec3::ZERO {
                        continue;
                    }
                    let dir = d.normalize();
                    let y = (*x + dir * dist).clamp(lo, hi);
                    if !in_solid(y, colliders) {
                        *x = y;
                        let vn = v.dot(dir);
                        if vn < 0.0 {
                            *v -= dir * vn;
                        }
                        return;
                    }
                }
            }
        }
    }
}

/// Pushes new particles (the transitions' dust, placed with jitter) out of the colliders
/// as the advection does for all particles.
pub fn push_out_of_solids(
    particles: &mut Particles,
    grid: &MacGrid,
    colliders: &[Collider],
    time: f32,
) {
    if colliders.is_empty() {
        return;
    }
    let (margin, h) = (WALL_MARGIN * grid.dx, 0.25 * grid.dx);
    let (lo, hi) = free_box(grid);
    let colliders: Vec<_> = colliders.iter().map(|c| c.at(time)).collect();
    particles
        .x
        .par_iter_mut()
        .zip(particles.v.par_iter_mut())
        .for_each(|(x, v)| {
            if push_out(x, v, &colliders, margin, h) {
                *x = x.clamp(lo, hi);
                escape(x, v, &colliders, lo, hi, grid.dx);
            }
        });
}

/// Sets every face with a Solid side to the solid's velocity (zero for the walls and static
/// colliders, the collider's own for moving ones): `u . n = u_solid . n`, so that the
/// projection pushes the sand in front of a moving collider (DESIGN §2 step 4).
pub fn enforce_solid_faces(grid: &mut MacGrid) {
    for a in 0..3 {
        let mut vel = std::mem::take(&mut grid.vel[a].data);
        let g = &*grid;
        let (n, label, cs) = (g.n, &g.label, cell_stride(g.n, a));
        // A face outside the faces of `near` has no mass, so the transfer left it at rest.
        g.near.for_each_row(
            &mut vel,
            Some(a),
            g.vel[a].dims,
            g.active_faces(a),
            |_, f0, row| {
                let at = |q: usize| [f0[0] + q, f0[1], f0[2]];
                let (q0, q1) = inner_faces(n, a, f0[a], row.len());
                if q0 < q1 {
                    // Between two cells: the labels by slices, the rare solid face alone.
                    let (m, h) = (q1 - q0, cell_index(n, f0) + q0);
                    let (ll, lh) = (&label[h - cs..][..m], &label[h..][..m]);
                    for (t, u) in row[q0..q1].iter_mut().enumerate() {
                        if ll[t] == Label::Solid || lh[t] == Label::Solid {
                            *u = g.solid_face_velocity(a, at(q0 + t));
                        }
                    }
                }
                for q in (0..q0).chain(q1.max(q0)..row.len()) {
                    let (lo, hi) = g.face_sides(a, at(q));
                    if lo == Label::Solid || hi == Label::Solid {
                        row[q] = g.solid_face_velocity(a, at(q));
                    }
                }
            },
        );
        grid.vel[a].data = vel;
    }
}

/// Lets the sand leave the domain's walls: a wall face whose cell's other face along the
/// same axis moves away from the wall takes that face's velocity, for the particles' G2P
/// only (the next transfer and the smog set walls anew). A wall's face holds 0, and a
/// grain up against it puts most of its stencil there: a grain thrown against the ceiling
/// kept only its cell's lower face's share of each step's fall, about `-0.14 g dt`, and
/// crept off for the best part of a second (the Explosion's grains hung up to frame 32).
/// The wall still stops what moves into it: `u . n <= 0` rather than `u . n = 0`.
///
/// Only faces of `near`'s rows within the active faces change, as everywhere else: the
/// next transfer clears those. Only the active faces' part of each wall is visited.
pub fn separate_at_walls(grid: &mut MacGrid) {
    let n = grid.n;
    for a in 0..3 {
        let faces = grid.active_faces(a);
        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
        for (side, wall, inner) in [(0, 0, 1), (1, n[a], n[a] - 1)] {
            let active = (faces.lo[a]..faces.hi[a]).contains(&wall);
            if grid.open[2 * a + side] || n[a] < 2 || !active {
                continue;
            }
            // The cell between the wall and the inner face.
            let cell = if side == 0 { 0 } else { n[a] - 1 };
            for q in faces.lo[c]..faces.hi[c].min(n[c]) {
                for p in faces.lo[b]..faces.hi[b].min(n[b]) {
                    let mut f = [0; 3];
                    (f[a], f[b], f[c]) = (cell, p, q);
                    if grid.label[grid.cell(f[0], f[1], f[2])] == Label::Solid {
                        continue;
                    }
                    let field = &mut grid.vel[a];
                    f[a] = inner;
                    let u = field.data[field.idx(f[0], f[1], f[2])];
                    f[a] = wall;
                    let (lo, hi) = grid.near.row(Some(a), f[1], f[2]);
                    let leaves = if side == 0 { u > 0.0 } else { u < 0.0 };
                    if leaves && (lo..hi).contains(&f[0]) {
                        let at = field.idx(f[0], f[1], f[2]);
                        field.data[at] = u;
                    }
                }
            }
        }
    }
}

/// Eq. 18, the Coulomb frictional boundary: on the faces of every Material cell that
/// touches a solid, the tangential velocity (relative to the solid) loses at most `mu`
/// times the normal velocity the solid removed in this step:
/// `u_T <- max(0, 1 - mu du_n / |u_T|) u_T`.
///
/// `du_n` is the normal impulse per unit mass the solid delivered to the cell: the
/// pressure it pushed back with, `dt p / (rho dx)`, plus the approach speed it took from
/// the wall face itself (in `vel_old`, weighted by that face's share of the cell's mass).
/// Using the normal velocity after the wall condition (zero) would make friction vanish.
pub fn apply_friction(grid: &mut MacGrid, group: &[u32], density: f32, dt: f32) {
    let n = grid.n;
    let g = &*grid;
    let factor = |ijk: [usize; 3]| cell_factor(g, ijk, density, dt);
    // Which cells may touch a solid, so that the others (most of a heap) take the factor
    // 1 without its six tests: per row, a wall beyond it along y or z or a Solid cell in
    // the rows beside it (tested in bytes, which vectorises); per cell, a wall or a Solid
    // cell beyond it along x.
    let wall = |side: usize| !g.open[side];
    let solid = |c: usize| g.label[c] == Label::Solid;
    let row_touches = |j: usize, k: usize, lo: usize, hi: usize| {
        let row_solid = |c0: usize| {
            g.label[c0..c0 + hi - lo]
                .iter()
                .fold(false, |s, &l| s | (l == Label::Solid))
        };
        let c0 = g.cell(lo, j, k);
        (j == 0 && wall(2))
            || (j + 1 == n[1] && wall(3))
            || (k == 0 && wall(4))
            || (k + 1 == n[2] && wall(5))
            || (j > 0 && row_solid(c0 - n[0]))
            || (j + 1 < n[1] && row_solid(c0 + n[0]))
            || (k > 0 && row_solid(c0 - n[0] * n[1]))
            || (k + 1 < n[2] && row_solid(c0 + n[0] * n[1]))
    };
    let touches_along_x = |i: usize, c: usize| {
        (if i == 0 { wall(0) } else { solid(c - 1) })
            || (if i + 1 == n[0] { wall(1) } else { solid(c + 1) })
    };
    // The cells of the Material runs with a factor below 1, plane by plane and row after
    // row in order of `i`, with where each row's cells start in their plane's list. Only
    // those change a face: the others have 1 (a wall along x makes every row of a heap
    // touch, at its two ends only).
    let fluid = &g.material;
    let ny = n[1];
    let planes: Vec<(Vec<Acting>, Vec<u32>)> = (0..n[2])
        .into_par_iter()
        .map(|k| {
            let (mut plane, mut start) = (Vec::new(), Vec::with_capacity(ny + 1));
            for j in 0..ny {
                start.push(plane.len() as u32);
                let (lo, hi) = fluid.row(None, j, k);
                if lo >= hi {
                    continue;
                }
                let all = row_touches(j, k, lo, hi);
                let c0 = g.cell(lo, j, k);
                for i in lo..hi {
                    if all || touches_along_x(i, c0 + i - lo) {
                        let (fac, us) = factor([i, j, k]);
                        if fac.iter().any(|&s| s < 1.0) {
                            plane.push(Acting { i, fac, us });
                        }
                    }
                }
            }
            start.push(plane.len() as u32);
            (plane, start)
        })
        .collect();
    // The acting cells of row `(j, k)` of cells (none beyond the grid).
    let acting = |j: usize, k: usize| -> &[Acting] {
        if j >= ny || k >= n[2] {
            return &[];
        }
        let (plane, start) = &planes[k];
        &plane[start[j] as usize..start[j + 1] as usize]
    };
    // Only faces of Material cells have a factor below 1. Faces of rigid groups had their
    // friction as bodies (`granular`). The factors were found from the velocities before
    // friction, and a face reads only its own: each changes in place.
    for a in 0..3 {
        let dims = grid.vel[a].dims;
        let mut vel = std::mem::take(&mut grid.vel[a].data);
        let g = &*grid;
        g.material
            .for_each_row(&mut vel, Some(a), dims, g.active_faces(a), |_, f, us| {
                let [i0, j, k] = f;
                // The acting cells below and above the faces, each with the face it
                // touches; on lattice 0 both are row `(j, k)`, a cell being above face `i`
                // and below face `i + 1`.
                let (below, above, shift) = match a {
                    0 => (acting(j, k), acting(j, k), 1),
                    1 => (
                        j.checked_sub(1).map_or(&[][..], |j| acting(j, k)),
                        acting(j, k),
                        0,
                    ),
                    _ => (
                        k.checked_sub(1).map_or(&[][..], |k| acting(j, k)),
                        acting(j, k),
                        0,
                    ),
                };
                if below.is_empty() && above.is_empty() {
                    return;
                }
                let row = FaceRow::new(g, a, j, k);
                let (mut b, mut t) = (below.iter().peekable(), above.iter().peekable());
                loop {
                    // The next face either list touches, in order of `i`.
                    let face = match (b.peek(), t.peek()) {
                        (Some(x), Some(y)) => (x.i + shift).min(y.i),
                        (Some(x), None) => x.i + shift,
                        (None, Some(y)) => y.i,
                        (None, None) => break,
                    };
                    // The smaller factor of the two cells the face separates (the one
                    // below on a tie), with that cell's solid.
                    let mut best = (1.0f32, 0.0f32);
                    let mut consider = |cell: &Acting| {
                        if cell.fac[a] < best.0 {
                            best = (cell.fac[a], cell.us[a]);
                        }
                    };
                    if let Some(cell) = b.next_if(|x| x.i + shift == face) {
                        consider(cell);
                    }
                    if let Some(cell) = t.next_if(|y| y.i == face) {
                        consider(cell);
                    }
                    let (s, solid) = best;
                    // Faces outside these runs are not the pass's; the group lookup only
                    // where friction acts.
                    let Some(u) = face.checked_sub(i0).and_then(|q| us.get_mut(q)) else {
                        continue;
                    };
                    if s < 1.0 && row.group(g, group, face) == NO_GROUP {
                        *u = solid + (*u - solid) * s;
                    }
                }
            });
        grid.vel[a].data = vel;
    }
}

/// Per Material cell: the factor on each tangential component, and the velocity of the
/// solid it slides on (friction acts on the velocity relative to the solid); 1 and 0 for
/// every other cell.
fn cell_factor(g: &MacGrid, ijk: [usize; 3], density: f32, dt: f32) -> ([f32; 3], Vec3) {
    let cell_mass = density * g.dx.powi(3);
    let mut fac = [1.0f32; 3];
    let mut solid_v = Vec3::ZERO;
    let c = g.cell(ijk[0], ijk[1], ijk[2]);
    if g.label[c] != Label::Fluid {
        return (fac, solid_v);
    }
    for a in 0..3 {
        for forward in [false, true] {
            if g.label_beyond(ijk, a, forward) != Label::Solid {
                continue;
            }
            let mu = solid_friction(g, ijk, a, forward);
            if mu <= 0.0 {
                continue;
            }
            // Wall face between the cell and the solid; its normal points into the solid.
            let mut f = ijk;
            if forward {
                f[a] += 1;
            }
            let fidx = g.vel[a].idx(f[0], f[1], f[2]);
            let into = if forward { 1.0 } else { -1.0 };
            let us = g.solid_velocity_beyond(ijk, a, forward);
            solid_v = us;
            let approach = ((g.vel_old[a].data[fidx] - us[a]) * into).max(0.0);
            let share = (g.mass[a].data[fidx] / cell_mass).min(1.0);
            let dun = dt * g.pressure[c].max(0.0) / (density * g.dx) + share * approach;
            let (t1, t2) = ((a + 1) % 3, (a + 2) % 3);
            let ut = Vec3::new(
                cell_centre(g, t1, ijk) - us[t1],
                cell_centre(g, t2, ijk) - us[t2],
                0.0,
            )
            .length();
            let s = if ut > 0.0 {
                (1.0 - mu * dun / ut).max(0.0)
            } else {
                0.0
            };
            fac[t1] *= s;
            fac[t2] *= s;
        }
    }
    (fac, solid_v)
}

/// A Material cell whose factor in Eq. 18 is below 1 on some component: its `i`, the
/// factor on each velocity component, and the velocity of the solid it slides on.
struct Acting {
    i: usize,
    fac: [f32; 3],
    us: Vec3,
}

/// Friction coefficient of the solid beyond cell `c` along `axis`.
fn solid_friction(g: &MacGrid, c: [usize; 3], axis: usize, forward: bool) -> f32 {
    let at_edge = if forward {
        c[axis] + 1 == g.n[axis]
    } else {
        c[axis] == 0
    };
    if at_edge {
        return g.wall_friction;
    }
    let mut d = c;
    if forward {
        d[axis] += 1
    } else {
        d[axis] -= 1
    }
    g.solid_friction[g.cell(d[0], d[1], d[2])]
}

/// Component `axis` of the velocity at the centre of cell `c`: the mean of its two faces.
#[inline]
pub fn cell_centre(g: &MacGrid, axis: usize, c: [usize; 3]) -> f32 {
    let f = &g.vel[axis];
    let mut hi = c;
    hi[axis] += 1;
    0.5 * (f.at(c[0], c[1], c[2]) + f.at(hi[0], hi[1], hi[2]))
}

/// Velocity extrapolation in [`EXTRAPOLATION_LAYERS`] layers: a face with neither a Material
/// nor a Solid side takes the mean of its valid neighbours on the same lattice, and is
/// valid for the next layer; so particles at the free surface sample solved velocities only.
pub fn extrapolate_velocity(grid: &mut MacGrid) {
    // Only faces next to the particles' cells can have a valid neighbour that moves: every
    // other face and its neighbours are at rest.
    let mut wide = RowSpans::new(grid.n);
    wide.dilate_from(&grid.near);
    for a in 0..3 {
        let g = &*grid;
        let (n, label) = (g.n, &g.label);
        let dims = g.vel[a].dims;
        let faces = g.active_faces(a);
        let cs = cell_stride(n, a);
        // A face is valid when it has a Material or a Solid side. Outside the active
        // faces nothing moves: those count as not valid. Needed on the faces of `near`
        // and their neighbours, which `wide` covers. Between two cells by slices of the
        // labels (which vectorise), the faces on the grid's sides one by one.
        let mut valid = vec![false; g.vel[a].data.len()];
        wide.for_each_row(&mut valid, Some(a), dims, faces, |_, f0, run| {
            let (q0, q1) = inner_faces(n, a, f0[a], run.len());
            if q0 < q1 {
                let (m, h) = (q1 - q0, cell_index(n, f0) + q0);
                let (ll, lh) = (&label[h - cs..][..m], &label[h..][..m]);
                for (t, v) in run[q0..q1].iter_mut().enumerate() {
                    *v = (ll[t] != Label::Air) | (lh[t] != Label::Air);
                }
            }
            let row = FaceRow::new(g, a, f0[1], f0[2]);
            for q in (0..q0).chain(q1.max(q0)..run.len()) {
                let (lo, hi) = row.sides(label, f0[0] + q);
                run[q] = lo != Label::Air || hi != Label::Air;
            }
        });
        let (slab, slabs) = (dims[0] * dims[1], faces.slabs());
        for _ in 0..EXTRAPOLATION_LAYERS {
            let changes = extrapolation_layer(grid, a, &valid);
            // The faces set in this layer are valid in the next.
            grid.vel[a].data[slabs.start * slab..slabs.end * slab]
                .par_chunks_mut(slab)
                .zip(valid[slabs.start * slab..slabs.end * slab].par_chunks_mut(slab))
                .zip(&changes)
                .enumerate()
                .for_each(|(dk, ((plane, valid), changes))| {
                    let first = (slabs.start + dk) * slab;
                    for &(idx, u) in changes {
                        (plane[idx - first], valid[idx - first]) = (u, true);
                    }
                });
        }
    }
}

/// Layers of [`extrapolate_velocity`]. A particle's stencil reaches the faces of the cells
/// beside its own, diagonal ones included: those of lattice `a` lie up to two faces from
/// a valid one, one step along each axis across `a`. With one layer, the faces off a heap's
/// edges kept the velocity the transfer and gravity gave them, unprojected: a resting
/// block's corner particles kept 0.9 mm/s at CFL 1 and up to 2 cm/s at 1.3.
const EXTRAPOLATION_LAYERS: usize = 2;

/// One layer of [`extrapolate_velocity`] on lattice `a`: the faces of `grid.near`'s rows
/// that are not `valid` and have a valid neighbour, each with the mean of those, per slab
/// of the active faces.
fn extrapolation_layer(grid: &MacGrid, a: usize, valid: &[bool]) -> Vec<Vec<(usize, f32)>> {
    let g = grid;
    let near = &g.near;
    let dims = g.vel[a].dims;
    let faces = g.active_faces(a);
    let src = &g.vel[a].data[..];
    let slab = dims[0] * dims[1];
    // A face that changes is not valid and reads only valid ones: found (slab by slab),
    // then made. Row by row, each neighbour row added to every face's sum at once
    // (which vectorises; an invalid neighbour adds +0.0, which leaves the sum as it
    // is: it starts at +0.0 and so is never -0.0), in the order x, y, z, the one below
    // first.
    faces
        .slabs()
        .into_par_iter()
        .map(|k| {
            let (mut out, mut sums, mut counts) = (Vec::new(), Vec::new(), Vec::new());
            for j in faces.lo[1]..faces.hi[1] {
                let (lo, hi) = near.row(Some(a), j, k);
                let (lo, hi) = (lo.max(faces.lo[0]), hi.min(faces.hi[0]));
                if lo >= hi {
                    continue;
                }
                // From the row's first face that is not valid to its last (inside a
                // heap, none).
                let row = &valid[g.vel[a].idx(lo, j, k)..][..hi - lo];
                let Some(q0) = row.iter().position(|&v| !v) else {
                    continue;
                };
                let q1 = row.iter().rposition(|&v| !v).map_or(q0, |q| q + 1);
                let (lo, hi) = (lo + q0, lo + q1);
                let (first, m) = (g.vel[a].idx(lo, j, k), hi - lo);
                sums.clear();
                sums.resize(m, 0.0f32);
                counts.clear();
                counts.resize(m, 0u8);
                // Adds to the faces `q` of `range` their neighbours, that of the first
                // at `at0` and the next ones after it.
                let mut add = |at0: usize, range: std::ops::Range<usize>| {
                    let at = at0..at0 + range.len();
                    let (s, c) = (&mut sums[range.clone()], &mut counts[range]);
                    let (ok, u) = (&valid[at.clone()], &src[at]);
                    for (((s, c), &ok), &u) in s.iter_mut().zip(c).zip(ok).zip(u) {
                        *s += if ok { u } else { 0.0 };
                        *c += u8::from(ok);
                    }
                };
                // Along x, none below face 0 (face 1's is at `first`) nor above the last.
                if lo > 0 {
                    add(first - 1, 0..m);
                } else {
                    add(first, 1..m);
                }
                add(first + 1, 0..m - usize::from(hi == dims[0]));
                if j > 0 {
                    add(first - dims[0], 0..m);
                }
                if j + 1 < dims[1] {
                    add(first + dims[0], 0..m);
                }
                if k > 0 {
                    add(first - slab, 0..m);
                }
                if k + 1 < dims[2] {
                    add(first + slab, 0..m);
                }
                for q in 0..m {
                    if !valid[first + q] && counts[q] > 0 {
                        out.push((first + q, sums[q] / counts[q] as f32));
                    }
                }
            }
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Region;
    use crate::params::Domain;
    use crate::sampling::Rng;

    /// A labelled grid of `n` cells of 0.1 m: the sides `open(side)` open, cells Solid at
    /// the rate `solid` (each then given to `on_solid`), the others holding particles at the
    /// rate `full`, within the active box `active` when given.
    fn random_grid(
        n: [usize; 3],
        rng: &mut Rng,
        open: impl Fn(usize) -> bool,
        (solid, full): (f32, f32),
        mut on_solid: impl FnMut(&mut MacGrid, usize, &mut Rng),
        active: Option<Region>,
    ) -> MacGrid {
        let domain = Domain {
            resolution: n,
            cell_size: 0.1,
            open: [0, 1, 2, 3, 4, 5].map(open),
        };
        let mut g = MacGrid::new(&domain, &[], 0.5);
        for c in 0..g.cell_count() {
            if rng.next_f32() < solid {
                g.solid[c] = true;
                on_solid(&mut g, c, rng);
            }
        }
        let mut cell_start = vec![0u32; g.cell_count() + 1];
        for c in 0..g.cell_count() {
            let filled = !g.solid[c] && rng.next_f32() < full;
            cell_start[c + 1] = cell_start[c] + u32::from(filled);
        }
        if let Some(active) = active {
            g.active = active;
        }
        crate::grid::label_cells(&mut g, &cell_start);
        g
    }

    /// Eq. 18 through the acting cells' lists is Eq. 18 face by face: each face of the
    /// Material runs within the active faces takes the smaller factor of the two cells it
    /// separates (the one below on a tie) unless it belongs to a rigid group. Random solids
    /// (inside runs and beside them, some moving), walls and open sides, an active box short
    /// of the grid, random groups, velocities and pressures; to the bit.
    #[test]
    fn friction_by_acting_cells_is_friction_face_by_face() {
        use crate::granular::face_group;
        let n = [11, 7, 6];
        let mut total_ties = 0;
        for seed in 0..6u64 {
            let mut rng = Rng::new(seed);
            let friction = |g: &mut MacGrid, c: usize, rng: &mut Rng| {
                g.solid_friction[c] = [0.0, 0.3, 0.6][(rng.next_u64() % 3) as usize];
                // Moving solids: a tie between two cells takes the one below's.
                g.solid_velocity[c] = Vec3::new(rng.next_f32(), rng.next_f32(), 0.5) * 0.05;
            };
            let active = (seed % 2 == 1).then_some(Region {
                lo: [1, 0, 1],
                hi: [n[0], n[1] - 1, n[2]],
            });
            let open = |s: usize| (seed + s as u64).is_multiple_of(4);
            let mut g = random_grid(n, &mut rng, open, (0.08, 0.7), friction, active);
            for a in 0..3 {
                // Slow against what the walls take: many factors are 0.
                for u in g.vel[a].data.iter_mut() {
                    *u = (rng.next_f32() * 2.0 - 1.0) * 0.1;
                }
                for u in g.vel_old[a].data.iter_mut() {
                    *u = rng.next_f32() * 2.0 - 1.0;
                }
                for m in g.mass[a].data.iter_mut() {
                    *m = rng.next_f32() * 2.0;
                }
            }
            for p in g.pressure.iter_mut() {
                *p = rng.next_f32() * 2000.0 - 200.0;
            }
            let groups: Vec<u32> = (0..g.cell_count())
                .map(|_| {
                    if rng.next_f32() < 0.2 {
                        (rng.next_u64() % 3) as u32
                    } else {
                        NO_GROUP
                    }
                })
                .collect();
            let (density, dt) = (1600.0, 0.01);
            let mut expect = g.clone();
            let (mut acted, mut ties) = (0, 0);
            for a in 0..3 {
                let dims = g.vel[a].dims;
                let r = g.active_faces(a);
                for k in r.lo[2]..r.hi[2] {
                    for j in r.lo[1]..r.hi[1] {
                        let (lo, hi) = g.material.row(Some(a), j, k);
                        for i in lo.max(r.lo[0])..hi.min(r.hi[0]) {
                            let f = [i, j, k];
                            let mut best = (1.0f32, 0.0f32);
                            let mut below = f;
                            let sides = [
                                (f[a] > 0).then(|| {
                                    below[a] -= 1;
                                    below
                                }),
                                (f[a] < n[a]).then_some(f),
                            ];
                            // Cells outside the Material runs have 1.
                            let in_runs = |c: &[usize; 3]| {
                                let (lo, hi) = g.material.row(None, c[1], c[2]);
                                (lo..hi).contains(&c[0])
                            };
                            for c in sides.into_iter().flatten().filter(in_runs) {
                                let (fac, us) = cell_factor(&g, c, density, dt);
                                if fac[a] < best.0 {
                                    best = (fac[a], us[a]);
                                } else if fac[a] == best.0 && fac[a] < 1.0 && us[a] != best.1 {
                                    ties += 1;
                                }
                            }
                            let (s, us) = best;
                            if s < 1.0 && face_group(&g, &groups, a, f) == NO_GROUP {
                                let idx = i + dims[0] * (j + dims[1] * k);
                                let u = &mut expect.vel[a].data[idx];
                                *u = us + (*u - us) * s;
                                acted += 1;
                            }
                        }
                    }
                }
            }
            assert!(
                acted > 20,
                "seed {seed}: friction acted on {acted} faces only"
            );
            total_ties += ties;
            apply_friction(&mut g, &groups, density, dt);
            for a in 0..3 {
                let (got, want) = (&g.vel[a].data, &expect.vel[a].data);
                for (q, (x, y)) in got.iter().zip(want).enumerate() {
                    assert_eq!(
                        x.to_bits(),
                        y.to_bits(),
                        "seed {seed}, lattice {a}, face {q}"
                    );
                }
            }
        }
        assert!(
            total_ties > 0,
            "no face between two equal factors and different solids"
        );
    }

    /// The extrapolation face by face, layer by layer: a face of the rows of `near` (within
    /// the active faces) that is not valid takes the mean of the faces beside it on its
    /// lattice that are (and lie within the active faces), in the order x, y, z, the one
    /// below first; valid are the faces with a Material or a Solid side, and those set by
    /// an earlier layer. Random labels, velocities with signed zeros, walls and open sides,
    /// an active box short of the grid; to the bit.
    #[test]
    fn extrapolation_by_rows_is_extrapolation_face_by_face() {
        let n = [13, 8, 7];
        let mut changed = [0; EXTRAPOLATION_LAYERS];
        for seed in 0..6u64 {
            let mut rng = Rng::new(seed);
            let active = (seed % 2 == 1).then_some(Region {
                lo: [2, 1, 0],
                hi: [n[0] - 1, n[1], n[2] - 1],
            });
            let open = |s: usize| (seed + s as u64).is_multiple_of(3);
            let mut g = random_grid(n, &mut rng, open, (0.05, 0.3), |_, _, _| {}, active);
            for a in 0..3 {
                for u in g.vel[a].data.iter_mut() {
                    let r = rng.next_f32();
                    *u = if r < 0.1 { -0.0 } else { r * 2.0 - 1.0 };
                }
            }
            let mut expect = g.clone();
            for a in 0..3 {
                let (dims, r) = (g.vel[a].dims, g.active_faces(a));
                let inside = |f: [usize; 3]| (0..3).all(|d| f[d] >= r.lo[d] && f[d] < r.hi[d]);
                let mut valid: Vec<bool> = (0..g.vel[a].data.len())
                    .map(|q| {
                        let f = crate::grid::node_coords(dims, q);
                        let (lo, hi) = g.face_sides(a, f);
                        inside(f) && (lo != Label::Air || hi != Label::Air)
                    })
                    .collect();
                let idx = |f: [usize; 3]| g.vel[a].idx(f[0], f[1], f[2]);
                for changed in changed.iter_mut() {
                    let mut set = Vec::new();
                    for k in 0..dims[2] {
                        for j in 0..dims[1] {
                            let (lo, hi) = g.near.row(Some(a), j, k);
                            for i in lo..hi {
                                let f = [i, j, k];
                                if !inside(f) || valid[idx(f)] {
                                    continue;
                                }
                                let (mut sum, mut count) = (0.0f32, 0);
                                for d in 0..3 {
                                    for up in [false, true] {
                                        let mut h = f;
                                        if up && f[d] + 1 < dims[d] {
                                            h[d] += 1;
                                        } else if !up && f[d] > 0 {
                                            h[d] -= 1;
                                        } else {
                                            continue;
                                        }
                                        if valid[idx(h)] {
                                            sum += expect.vel[a].data[idx(h)];
                                            count += 1;
                                        }
                                    }
                                }
                                if count > 0 {
                                    set.push((idx(f), sum / count as f32));
                                }
                            }
                        }
                    }
                    *changed += set.len();
                    for (q, u) in set {
                        (expect.vel[a].data[q], valid[q]) = (u, true);
                    }
                }
            }
            extrapolate_velocity(&mut g);
            for a in 0..3 {
                let (got, want) = (&g.vel[a].data, &expect.vel[a].data);
                for (q, (x, y)) in got.iter().zip(want).enumerate() {
                    assert_eq!(
                        x.to_bits(),
                        y.to_bits(),
                        "seed {seed}, lattice {a}, face {q}"
                    );
                }
            }
        }
        assert!(
            changed.iter().all(|&c| c > 100),
            "faces extrapolated by layer: {changed:?}"
        );
    }

    /// Every face a particle's stencil reads is solved or extrapolated: on sparse random
    /// labels (many edges and corners), with every face that has no Material or Solid side
    /// NaN before the extrapolation, particles anywhere in the Material cells read no NaN.
    #[test]
    fn particles_read_only_solved_or_extrapolated_faces() {
        use crate::grid::kernel::{gather8, MacKernel};
        let n = [12, 9, 8];
        let mut read = 0;
        for seed in 0..6u64 {
            let mut rng = Rng::new(seed);
            let open = |s: usize| (seed + s as u64).is_multiple_of(3);
            let full = [0.1, 0.25, 0.5][seed as usize % 3];
            let mut g = random_grid(n, &mut rng, open, (0.05, full), |_, _, _| {}, None);
            for a in 0..3 {
                let dims = g.vel[a].dims;
                for q in 0..g.vel[a].data.len() {
                    let (lo, hi) = g.face_sides(a, crate::grid::node_coords(dims, q));
                    let valid = lo != Label::Air || hi != Label::Air;
                    g.vel[a].data[q] = if valid { rng.next_f32() } else { f32::NAN };
                }
            }
            extrapolate_velocity(&mut g);
            let dims = [0, 1, 2].map(|a| g.vel[a].dims);
            let kernel = MacKernel::new(1.0 / g.dx, dims);
            for c in (0..g.cell_count()).filter(|&c| g.label[c] == Label::Fluid) {
                let [i, j, k] = g.cell_coords(c);
                for _ in 0..8 {
                    let x = (Vec3::new(i as f32, j as f32, k as f32)
                        + Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()))
                        * g.dx;
                    let st = kernel.stencil(x);
                    for a in 0..3 {
                        let nodes = gather8(&g.vel[a].data, dims[a], st.lattice(a).0);
                        assert!(
                            nodes.iter().all(|u| u.is_finite()),
                            "seed {seed}: a particle at {x} reads an unset face of lattice {a}"
                        );
                        read += 1;
                    }
                }
            }
        }
        assert!(read > 10_000, "{read} stencils read");
    }

    /// Eq. 18 acts on a Material cell whose solid lies inside its row's run of Material
    /// cells (a collider inside a heap), not only at the run's ends or in the rows beside
    /// it; cells far from any solid keep their velocity.
    #[test]
    fn friction_acts_beside_a_solid_inside_a_run() {
        let n = [9, 5, 5];
        let domain = Domain {
            resolution: n,
            cell_size: 0.1,
            // Open sides: no wall may stand in for the solid.
            open: [true; 6],
        };
        let mut g = MacGrid::new(&domain, &[], 0.5);
        let solid = g.cell(4, 2, 2);
        g.solid[solid] = true;
        g.solid_friction[solid] = 0.6;
        // One particle in every cell but the solid's: a Material run spans each row, the
        // solid's included.
        let mut cell_start = vec![0u32; g.cell_count() + 1];
        for c in 0..g.cell_count() {
            cell_start[c + 1] = cell_start[c] + u32::from(c != solid);
        }
        crate::grid::label_cells(&mut g, &cell_start);
        assert_eq!(g.material.row(None, 2, 2), (0, 9));
        // Sliding along z under pressure.
        for f in [&mut g.vel[2], &mut g.vel_old[2]] {
            f.data.iter_mut().for_each(|u| *u = 1.0);
        }
        g.pressure.iter_mut().for_each(|p| *p = 100.0);
        let groups = vec![NO_GROUP; g.cell_count()];
        apply_friction(&mut g, &groups, 1600.0, 0.01);
        // The z faces of the cells either side of the solid along x slow down.
        let beside = [3, 5].map(|i| [g.vel[2].at(i, 2, 2), g.vel[2].at(i, 2, 3)]);
        let beside = beside.as_flattened();
        assert!(beside.iter().all(|&u| u < 1.0 && u > 0.9), "{beside:?}");
        assert_eq!(g.vel[2].at(0, 0, 0), 1.0);
    }
}
