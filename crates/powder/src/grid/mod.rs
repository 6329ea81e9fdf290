//! The MAC grid: face velocities and masses, cell labels and pressure, and the solids
//! rasterised onto it.
//!
//! Cells are cubes of side `dx`; cell `(i, j, k)` spans `[i, i+1] dx` in x and so on, and
//! arrays are x-fastest (`i + nx * (j + ny * k)`). Component `a` of velocity lives on the
//! faces normal to axis `a`: lattice `a` has `n_a + 1` nodes along `a`, at `i dx`, and `n`
//! along the others, at `(j + 1/2) dx`.

pub mod kernel;
pub mod region;

pub use region::Region;
use region::RowSpans;

use crate::params::Domain;
use crate::solids::Collider;
use glam::Vec3;
pub use powder_pressure::Cell as Label;

/// One velocity component on its face lattice.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FaceField {
    /// Nodes along x, y, z.
    pub dims: [usize; 3],
    pub data: Vec<f32>,
}

impl FaceField {
    pub fn new(dims: [usize; 3]) -> Self {
        Self {
            dims,
            data: vec![0.0; dims[0] * dims[1] * dims[2]],
        }
    }

    #[inline]
    pub fn idx(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    #[inline]
    pub fn at(&self, i: usize, j: usize, k: usize) -> f32 {
        self.data[self.idx(i, j, k)]
    }

    /// Nodes in one z-slab.
    pub fn slab(&self) -> usize {
        self.dims[0] * self.dims[1]
    }
}

/// Coordinates of entry `idx` of an x-fastest array with dimensions `dims`.
#[inline]
pub fn node_coords(dims: [usize; 3], idx: usize) -> [usize; 3] {
    [
        idx % dims[0],
        (idx / dims[0]) % dims[1],
        idx / (dims[0] * dims[1]),
    ]
}

/// Dimensions of lattice `axis` for a grid of `n` cells.
pub fn face_dims(n: [usize; 3], axis: usize) -> [usize; 3] {
    let mut d = n;
    d[axis] += 1;
    d
}

/// Index of cell `c` in an `n` grid; for a face's high-side cell it may lie past the
/// domain, so read it only where `c[a] < n[a]`.
#[inline(always)]
pub(crate) fn cell_index(n: [usize; 3], c: [usize; 3]) -> usize {
    c[0] + n[0] * (c[1] + n[1] * c[2])
}

/// Index step between neighbouring cells along `a`.
#[inline(always)]
pub(crate) fn cell_stride(n: [usize; 3], a: usize) -> usize {
    [1, n[0], n[0] * n[1]][a]
}

/// The faces `q0..q1` of a row of `len` faces of lattice `a` from `fa` along `a` that lie
/// between two cells (the others are on the domain's walls).
#[inline]
pub(crate) fn inner_faces(n: [usize; 3], a: usize, fa: usize, len: usize) -> (usize, usize) {
    if a == 0 {
        (usize::from(fa == 0), len - usize::from(fa + len > n[0]))
    } else if fa == 0 || fa == n[a] {
        (0, 0)
    } else {
        (0, len)
    }
}

/// Offset, in cells, of node `(0, 0, 0)` of lattice `axis` from the origin.
pub fn face_offset(axis: usize) -> Vec3 {
    let mut o = Vec3::splat(0.5);
    o[axis] = 0.0;
    o
}

/// The MAC grid and everything that lives on it.
#[derive(Clone, Debug)]
pub struct MacGrid {
    /// Cells along x, y, z.
    pub n: [usize; 3],
    /// Cell side, m.
    pub dx: f32,
    /// Velocity components, m/s, one lattice per axis.
    pub vel: [FaceField; 3],
    /// Mass gathered on each face by the transfer, kg (the face weights of Eq. 3).
    pub mass: [FaceField; 3],
    /// Velocity after the transfer, before forces of the grid (FLIP's old velocity).
    pub vel_old: [FaceField; 3],
    /// Cell pressure, Pa.
    pub pressure: Vec<f32>,
    pub label: Vec<Label>,
    /// Cells whose centre is inside a collider (static part of `label`).
    pub solid: Vec<bool>,
    /// Coulomb coefficient of the solid in each Solid cell (Eq. 18).
    pub solid_friction: Vec<f32>,
    /// Velocity of the solid in each Solid cell, m/s (moving colliders).
    pub solid_velocity: Vec<Vec3>,
    /// Whether any collider moves (else `solid_velocity` is zero everywhere).
    pub moving_solids: bool,
    /// Coulomb coefficient of the domain walls.
    pub wall_friction: f32,
    /// Per side (`-x, +x, -y, +y, -z, +z`): open instead of a wall.
    pub open: [bool; 6],
    /// Cells within `ACTIVE_MARGIN` of a particle, set by the transfer to the grid. Faces
    /// outside have no mass and no velocity, and the grid passes skip them.
    pub active: Region,
    /// Runs of the Material cells, set by `label_cells` (stale if `label` changes otherwise).
    pub material: RowSpans,
    /// Runs of the cells within one cell of a Material or Solid cell of `active`, set by
    /// `label_cells`: they hold every particle, and a face outside their faces has no mass.
    pub near: RowSpans,
    /// Runs of the Material and Solid cells of `active` (what `near` grows).
    filled: RowSpans,
}

/// Cells around the particles' box that the grid passes cover: a particle's stencil
/// reaches one cell beyond its own, and the extrapolation one more.
pub const ACTIVE_MARGIN: usize = 2;

impl MacGrid {
    /// A closed grid of `n` cells of 10 cm, for tests.
    #[cfg(test)]
    pub(crate) fn closed(n: [usize; 3]) -> Self {
        let domain = crate::params::Domain {
            resolution: n,
            cell_size: 0.1,
            open: [false; 6],
        };
        Self::new(&domain, &[], 0.5)
    }

    pub fn new(domain: &Domain, colliders: &[Collider], wall_friction: f32) -> Self {
        let n = domain.resolution;
        let cells = n[0] * n[1] * n[2];
        let lattice = |a| FaceField::new(face_dims(n, a));
        let mut g = Self {
            n,
            dx: domain.cell_size,
            vel: [lattice(0), lattice(1), lattice(2)],
            mass: [lattice(0), lattice(1), lattice(2)],
            vel_old: [lattice(0), lattice(1), lattice(2)],
            pressure: vec![0.0; cells],
            label: vec![Label::Air; cells],
            solid: vec![false; cells],
            solid_friction: vec![0.0; cells],
            solid_velocity: vec![Vec3::ZERO; cells],
            moving_solids: false,
            wall_friction,
            open: domain.open,
            active: Region::all(n),
            material: RowSpans::new(n),
            near: RowSpans::new(n),
            filled: RowSpans::new(n),
        };
        g.rasterise_solids(colliders, 0.0);
        g
    }

    /// Marks the cells whose centre lies inside a collider at time `t`, with that
    /// collider's friction and velocity there.
    pub fn rasterise_solids(&mut self, colliders: &[Collider], t: f32) {
        use rayon::prelude::*;
        let n = self.n;
        let dx = self.dx;
        let placed: Vec<_> = colliders.iter().map(|c| c.at(t)).collect();
        self.moving_solids = colliders.iter().any(|c| !c.motion.is_static());
        // By rows, so that a cell's coordinates take no divisions.
        let row = n[0];
        self.solid
            .par_chunks_mut(row)
            .zip(self.solid_friction.par_chunks_mut(row))
            .zip(self.solid_velocity.par_chunks_mut(row))
            .enumerate()
            .for_each(|(r, ((solid, mu), v))| {
                let (j, k) = (r % n[1], r / n[1]);
                for (i, ((solid, mu), v)) in solid.iter_mut().zip(mu).zip(v).enumerate() {
                    let p = (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * dx;
                    let mut best = (false, 0.0f32, Vec3::ZERO);
                    let mut depth = 0.0f32;
                    for col in &placed {
                        // Only insides count, and a moving collider is rasterised every
                        // substep.
                        if !col.may_contain(p) {
                            continue;
                        }
                        let d = col.sdf(p);
                        if d < depth {
                            depth = d;
                            best = (true, col.collider.friction, col.velocity_at(p));
                        }
                    }
                    (*solid, *mu, *v) = best;
                }
            });
    }

    #[inline]
    pub fn cell(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.n[0] * (j + self.n[1] * k)
    }

    #[inline]
    pub fn cell_coords(&self, c: usize) -> [usize; 3] {
        [
            c % self.n[0],
            (c / self.n[0]) % self.n[1],
            c / (self.n[0] * self.n[1]),
        ]
    }

    pub fn cell_count(&self) -> usize {
        self.n[0] * self.n[1] * self.n[2]
    }

    /// The cell holding `x` (clamped into the grid).
    #[inline]
    pub fn cell_of(&self, x: Vec3) -> usize {
        // The same arithmetic as `kernel::Stencil` (`x * (1 / dx)`): `x / dx` can round the
        // other way on a cell boundary and put a particle in a block its stencil leaves.
        let s = x * (1.0 / self.dx);
        // Through i32 (saturating, like usize above 2^31): one instruction, not a dozen.
        let i = (s.x.max(0.0) as i32 as usize).min(self.n[0] - 1);
        let j = (s.y.max(0.0) as i32 as usize).min(self.n[1] - 1);
        let k = (s.z.max(0.0) as i32 as usize).min(self.n[2] - 1);
        self.cell(i, j, k)
    }

    /// Faces of lattice `a` in the active region.
    #[inline]
    pub fn active_faces(&self, a: usize) -> Region {
        self.active.faces(a)
    }

    /// Sets `active` to the cells within `ACTIVE_MARGIN` of the particles at `x`. Clears
    /// nothing: the transfer to the grid does (`clear_outside_active` on its first call).
    pub fn set_active(&mut self, x: &[Vec3]) {
        use rayon::prelude::*;
        // `cell_of` is monotone in each coordinate, so the box of the particles' cells is
        // that of the extreme coordinates (`max(0.0)` sends NaN to 0, as `cell_of` does).
        let inv = 1.0 / self.dx;
        let (lo, hi) = x
            .par_iter()
            .fold(
                || (Vec3::splat(f32::INFINITY), Vec3::splat(0.0)),
                |(lo, hi), &x| {
                    let s = (x * inv).max(Vec3::ZERO);
                    (lo.min(s), hi.max(s))
                },
            )
            .reduce(
                || (Vec3::splat(f32::INFINITY), Vec3::splat(0.0)),
                |a, b| (a.0.min(b.0), a.1.max(b.1)),
            );
        let bounds = if x.is_empty() {
            Region::default()
        } else {
            let cell = |s: Vec3| [0, 1, 2].map(|a| (s[a] as i32 as usize).min(self.n[a] - 1));
            Region {
                lo: cell(lo),
                hi: cell(hi).map(|q| q + 1),
            }
        };
        self.active = bounds.grown(ACTIVE_MARGIN, self.n);
    }

    /// Clears the velocities and masses of the faces of `old` outside `active`.
    pub fn clear_outside_active(&mut self, old: Region) {
        for a in 0..3 {
            let dims = self.vel[a].dims;
            let (faces, keep) = (old.faces(a), self.active.faces(a));
            for f in [&mut self.vel[a], &mut self.mass[a], &mut self.vel_old[a]] {
                region::for_each_in(&mut f.data, dims, faces, |_, n, u| {
                    if !(0..3).all(|d| n[d] >= keep.lo[d] && n[d] < keep.hi[d]) {
                        *u = 0.0;
                    }
                });
            }
        }
    }

    /// Domain size, m.
    pub fn size(&self) -> Vec3 {
        Vec3::new(self.n[0] as f32, self.n[1] as f32, self.n[2] as f32) * self.dx
    }

    /// Label of the cell at `(i, j, k) + step` along `axis`, where beyond the grid is a
    /// wall (Solid) or, on an open side, Air.
    #[inline]
    pub fn label_beyond(&self, c: [usize; 3], axis: usize, forward: bool) -> Label {
        let at_edge = if forward {
            c[axis] + 1 == self.n[axis]
        } else {
            c[axis] == 0
        };
        if at_edge {
            let side = 2 * axis + usize::from(forward);
            return if self.open[side] {
                Label::Air
            } else {
                Label::Solid
            };
        }
        let mut d = c;
        if forward {
            d[axis] += 1
        } else {
            d[axis] -= 1
        }
        self.label[self.cell(d[0], d[1], d[2])]
    }

    /// The two cells a face of lattice `axis` at node `f = (i, j, k)` separates, as labels;
    /// beyond the grid is Solid for a wall and Air for an open side.
    #[inline]
    pub fn face_sides(&self, axis: usize, f: [usize; 3]) -> (Label, Label) {
        let n = self.n[axis];
        let lo = if f[axis] == 0 {
            if self.open[2 * axis] {
                Label::Air
            } else {
                Label::Solid
            }
        } else {
            let mut c = f;
            c[axis] -= 1;
            self.label[self.cell(c[0], c[1], c[2])]
        };
        let hi = if f[axis] == n {
            if self.open[2 * axis + 1] {
                Label::Air
            } else {
                Label::Solid
            }
        } else {
            self.label[self.cell(f[0], f[1], f[2])]
        };
        (lo, hi)
    }

    /// Velocity of the solid on the `forward` (or backward) side of cell `c` along `axis`:
    /// a collider's, or zero for a wall.
    #[inline]
    pub fn solid_velocity_beyond(&self, c: [usize; 3], axis: usize, forward: bool) -> Vec3 {
        let at_edge = if forward {
            c[axis] + 1 == self.n[axis]
        } else {
            c[axis] == 0
        };
        if at_edge {
            return Vec3::ZERO;
        }
        let mut d = c;
        if forward {
            d[axis] += 1
        } else {
            d[axis] -= 1
        }
        self.solid_velocity[self.cell(d[0], d[1], d[2])]
    }

    /// Velocity component `axis` a solid face of lattice `axis` at node `f` takes: the
    /// mean of the solids on its two sides (walls count as still).
    #[inline]
    pub fn solid_face_velocity(&self, axis: usize, f: [usize; 3]) -> f32 {
        let (lo, hi) = self.face_sides(axis, f);
        let mut sum = 0.0;
        let mut count = 0.0;
        if lo == Label::Solid {
            if f[axis] > 0 {
                let mut c = f;
                c[axis] -= 1;
                sum += self.solid_velocity[self.cell(c[0], c[1], c[2])][axis];
            }
            count += 1.0;
        }
        if hi == Label::Solid {
            if f[axis] < self.n[axis] {
                sum += self.solid_velocity[self.cell(f[0], f[1], f[2])][axis];
            }
            count += 1.0;
        }
        if count > 0.0 {
            sum / count
        } else {
            0.0
        }
    }

    /// Boundary of the Poisson problem: walls are Solid, open sides Air.
    pub fn pressure_boundary(&self) -> [Label; 6] {
        let mut b = [Label::Solid; 6];
        for (s, b) in b.iter_mut().enumerate() {
            if self.open[s] {
                *b = Label::Air;
            }
        }
        b
    }
}

/// Labels every cell: Solid inside a collider, Material where a particle is, Air elsewhere.
/// `cell_start` is the sorted-particle index of `transfer::sort_by_cell`. Also sets the
/// runs `material` and `near`, which the grid passes of the step share.
pub fn label_cells(grid: &mut MacGrid, cell_start: &[u32]) {
    use rayon::prelude::*;
    let (n, r) = (grid.n, grid.active);
    let (nx, ny) = (n[0], n[1]);
    let solid = &grid.solid;
    // Per row, in the same pass: the exact runs within `active` of the Material cells and
    // of the non-Air ones (`RowSpans::exact_where`'s, without a scan of its own).
    grid.label
        .par_chunks_mut(nx * ny)
        .zip(grid.material.rows_mut().par_chunks_mut(ny))
        .zip(grid.filled.rows_mut().par_chunks_mut(ny))
        .enumerate()
        .for_each(|(k, ((plane, material), filled))| {
            for (j, row) in plane.chunks_mut(nx).enumerate() {
                let base = nx * (j + ny * k);
                for (i, l) in row.iter_mut().enumerate() {
                    let c = base + i;
                    *l = if solid[c] {
                        Label::Solid
                    } else if cell_start[c + 1] > cell_start[c] {
                        Label::Fluid
                    } else {
                        Label::Air
                    };
                }
                let inside = !r.is_empty()
                    && (r.lo[1]..r.hi[1]).contains(&j)
                    && (r.lo[2]..r.hi[2]).contains(&k);
                (material[j], filled[j]) = if inside {
                    let (lo, hi) = (r.lo[0], r.hi[0]);
                    // No particle in the row: no Material cell either.
                    let material = if cell_start[base + hi] > cell_start[base + lo] {
                        exact_run(row, lo, hi, |l| l == Label::Fluid)
                    } else {
                        [0, 0]
                    };
                    (material, exact_run(row, lo, hi, |l| l != Label::Air))
                } else {
                    ([0, 0], [0, 0])
                };
            }
        });
    grid.near.dilate_from(&grid.filled);
}

/// The run of `row[lo..hi]` from the first cell where `is` to the last (`[0, 0]` for none).
#[inline]
fn exact_run(row: &[Label], lo: usize, hi: usize, is: impl Fn(Label) -> bool) -> [u32; 2] {
    // Most rows of the box have no such cell: test them 16 cells at a time (an `or` the
    // compiler vectorises, where `position` goes cell by cell).
    const W: usize = 16;
    let row = &row[lo..hi];
    let Some(chunk) = row
        .chunks(W)
        .position(|c| c.iter().fold(false, |any, &l| any | is(l)))
    else {
        return [0, 0];
    };
    let a = chunk * W + row[chunk * W..].iter().position(|&l| is(l)).unwrap();
    let b = row.iter().rposition(|&l| is(l)).unwrap() + 1;
    [(lo + a) as u32, (lo + b) as u32]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The runs `label_cells` finds in its pass are those `exact_where` and `dilate_from`
    /// find from the labels (rows longer than the 16-cell test and not a multiple of it),
    /// and `exact_occupied`'s those of `exact_where` on `cell_start`.
    #[test]
    fn label_and_occupied_runs_match_exact_where() {
        let domain = Domain {
            resolution: [37, 9, 7],
            cell_size: 0.1,
            open: [false; 6],
        };
        let mut g = MacGrid::new(&domain, &[], 0.0);
        let cells = g.cell_count();
        let mut state = 12345u32;
        let mut next = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            state >> 16
        };
        let mut cell_start = vec![0u32; cells + 1];
        for c in 0..cells {
            g.solid[c] = next() % 23 == 0;
            cell_start[c + 1] = cell_start[c] + u32::from(next() % 11 == 0);
        }
        for active in [
            Region::all(g.n),
            Region {
                lo: [3, 1, 2],
                hi: [30, 8, 6],
            },
            Region::default(),
        ] {
            g.active = active;
            label_cells(&mut g, &cell_start);
            let mut material = RowSpans::new(g.n);
            material.exact_where(active, |c| g.label[c] == Label::Fluid);
            let mut filled = RowSpans::new(g.n);
            filled.exact_where(active, |c| g.label[c] != Label::Air);
            let mut near = RowSpans::new(g.n);
            near.dilate_from(&filled);
            let mut occupied = RowSpans::new(g.n);
            occupied.exact_where(active, |c| cell_start[c + 1] > cell_start[c]);
            let mut fast = RowSpans::new(g.n);
            fast.exact_occupied(active, &cell_start);
            for k in 0..g.n[2] {
                for j in 0..g.n[1] {
                    assert_eq!(g.material.row(None, j, k), material.row(None, j, k));
                    assert_eq!(g.near.row(None, j, k), near.row(None, j, k));
                    assert_eq!(fast.row(None, j, k), occupied.row(None, j, k));
                }
            }
        }
    }
}
