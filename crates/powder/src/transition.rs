//! The transitions of Sec. 5 (DESIGN §2.8-9 and §2.13): fast particles at the surface
//! become smog, fast grains inside split into dust (Eq. 16), and dense, slow or still smog
//! condenses into dust (Eq. 17). Mass and momentum are kept exactly by each rule.
//!
//! Decisions are made in parallel from a snapshot; the changes to the particle store are
//! applied afterwards in particle order, so the result does not depend on thread count.

use crate::grid::kernel::{MacKernel, MacStencil};
use crate::grid::{Label, MacGrid};
use crate::params::{Material, Transition};
use crate::particles::{Kind, Particles};
use crate::sampling::Rng;
use crate::smog::SmogField;
use glam::Vec3;
use rayon::prelude::*;

/// What a particle does this step. Two bytes: one per particle in every substep.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fate {
    Stays,
    /// Becomes smog in the Air cells around it.
    ToSmog,
    /// Breaks into this many dust particles of equal mass (Eq. 16), at most
    /// [`MAX_SPLIT`].
    Split(u8),
}

/// Most dust particles one grain splits into (`transition.split_max`).
pub const MAX_SPLIT: u32 = u8::MAX as u32;

/// Changes to the particle store, applied at the end of the step.
#[derive(Clone, Debug, Default)]
pub struct Pending {
    /// Particles to remove (same indexing as the store when they were decided).
    pub remove: Vec<bool>,
    /// New particles to append.
    pub spawn: Particles,
}

/// What the transitions did in one step (masses in kg, momenta in kg m/s).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TransitionReport {
    pub to_smog: u32,
    pub splits: u32,
    pub condensed: u32,
    pub mass_to_smog: f64,
    pub mass_from_smog: f64,
    /// Momentum carried from particles into smog, and from smog into dust.
    pub momentum_to_smog: [f64; 3],
    pub momentum_from_smog: [f64; 3],
    /// Still, thin smog dissipated (DESIGN §2.13).
    pub dissipated: f64,
}

/// Thresholds scaled for a particle of mass `m` (the paper's future work, DESIGN §3):
/// `(r / r_grain)^beta` with `r / r_grain = (m / m_grain)^(1/3)`.
#[inline]
fn size_scale(t: &Transition, m: f32, grain_mass: f32) -> f32 {
    if t.size_exponent == 0.0 {
        1.0
    } else {
        (m / grain_mass).powf(t.size_exponent / 3.0)
    }
}

/// DESIGN §2.8: a particle is at the surface when any of the 26 cells around its cell is
/// Air (beyond an open side counts as Air, beyond a wall does not).
pub fn at_surface(grid: &MacGrid, x: Vec3) -> bool {
    cell_at_surface(grid, grid.cell_of(x))
}

/// `at_surface` of every particle, through `mask` (refreshed here from the grid's labels).
pub fn at_surface_each(grid: &MacGrid, x: &[Vec3], mask: &mut SurfaceMask) -> Vec<bool> {
    mask.update(grid);
    let cells = &mask.cells;
    x.par_iter()
        .map(|&x| {
            let c = grid.cell_of(x);
            // The mask counts the cell itself, which is Air only here (a particle that moved
            // into an Air cell since the labels were made): that cell takes the exact test.
            if grid.label[c] == Label::Air {
                cell_at_surface(grid, c)
            } else {
                cells[c]
            }
        })
        .collect()
}

/// Per cell, whether an Air cell lies among the 27 of its 3 x 3 x 3 block, a cell beyond an
/// open side counting as Air: `cell_at_surface` of every cell that is not Air itself. Three
/// separable passes of a 3-wide OR over the whole grid, where the 26-neighbour test per
/// cell took 4 ms of a Sandstorm substep (49k Material cells).
#[derive(Clone, Debug, Default)]
pub struct SurfaceMask {
    cells: Vec<bool>,
    tmp: Vec<bool>,
}

impl SurfaceMask {
    fn update(&mut self, grid: &MacGrid) {
        let (n, open) = (grid.n, grid.open);
        let (nx, plane) = (n[0], n[0] * n[1]);
        let len = grid.cell_count();
        self.cells.resize(len, false);
        self.tmp.resize(len, false);
        let label = &grid.label;
        // Along x, into `tmp`: a neighbour beyond the grid is its side's openness.
        self.tmp
            .par_chunks_mut(nx)
            .enumerate()
            .for_each(|(r, out)| {
                let air = |i: usize| label[r * nx + i] == Label::Air;
                if nx == 1 {
                    out[0] = open[0] | air(0) | open[1];
                    return;
                }
                let l = &label[r * nx..][..nx];
                let (lo, mid, hi) = (&l[..nx - 2], &l[1..nx - 1], &l[2..]);
                for (((o, &a), &b), &c) in out[1..nx - 1].iter_mut().zip(lo).zip(mid).zip(hi) {
                    *o = (a == Label::Air) | (b == Label::Air) | (c == Label::Air);
                }
                out[0] = open[0] | air(0) | air(1);
                out[nx - 1] = air(nx - 2) | air(nx - 1) | open[1];
            });
        // Along y, into `cells`; then along z, back into `tmp`. A row (plane) beyond the
        // grid is its side's openness whatever lies along the axes before: in
        // `cell_at_surface` the last axis out of range names the side.
        let side = |open: bool, len: usize| vec![open; len];
        let (south, north) = (side(open[2], nx), side(open[3], nx));
        let tmp = &self.tmp;
        self.cells
            .par_chunks_mut(plane)
            .enumerate()
            .for_each(|(k, out)| {
                let at = |j: usize| &tmp[k * plane + j * nx..][..nx];
                for (j, row) in out.chunks_mut(nx).enumerate() {
                    let lo = if j > 0 { at(j - 1) } else { &south };
                    let hi = if j + 1 < n[1] { at(j + 1) } else { &north };
                    or3(row, lo, at(j), hi);
                }
            });
        let (below, above) = (side(open[4], plane), side(open[5], plane));
        let cells = &self.cells;
        self.tmp
            .par_chunks_mut(plane)
            .enumerate()
            .for_each(|(k, out)| {
                let at = |k: usize| &cells[k * plane..][..plane];
                let lo = if k > 0 { at(k - 1) } else { &below };
                let hi = if k + 1 < n[2] { at(k + 1) } else { &above };
                or3(out, lo, at(k), hi);
            });
        std::mem::swap(&mut self.cells, &mut self.tmp);
    }
}

/// `out = a | b | c`, element by element.
fn or3(out: &mut [bool], a: &[bool], b: &[bool], c: &[bool]) {
    for (((o, &a), &b), &c) in out.iter_mut().zip(a).zip(b).zip(c) {
        *o = a | b | c;
    }
}

/// `at_surface` of the particles in cell `c`.
fn cell_at_surface(grid: &MacGrid, c: usize) -> bool {
    let [i, j, k] = grid.cell_coords(c);
    for dk in -1i32..=1 {
        for dj in -1i32..=1 {
            for di in -1i32..=1 {
                if di == 0 && dj == 0 && dk == 0 {
                    continue;
                }
                let q = [i as i32 + di, j as i32 + dj, k as i32 + dk];
                let mut outside = None;
                for a in 0..3 {
                    if q[a] < 0 {
                        outside = Some(2 * a);
                    } else if q[a] >= grid.n[a] as i32 {
                        outside = Some(2 * a + 1);
                    }
                }
                match outside {
                    Some(side) if grid.open[side] => return true,
                    Some(_) => {}
                    None => {
                        if grid.label[grid.cell(q[0] as usize, q[1] as usize, q[2] as usize)]
                            == Label::Air
                        {
                            return true;
                        }
                    }
                }
            }
        }
    }
    false
}

/// Eq. 15 and the rule table of DESIGN §2.9: each particle's fate. The neighbourhood's
/// mean velocity is the grid's velocity before projection at the particle (`vel_old`,
/// the mass-weighted average the transfer made).
///
/// Most particles are slow in still grid: a bound on `|v - mean|` from the largest
/// `vel_old` around the particle's cell (shared by the cell's particles, which are sorted
/// by cell) settles them without the interpolation; the rest take the same test as ever.
///
/// `cell_start`, when given, is the sort's (`transfer::sort_by_cell_with`) for these
/// particles where they are: each particle's cell is then read off it as the particles
/// go, not worked out from its position.
pub fn decide(
    particles: &Particles,
    grid: &MacGrid,
    cell_start: Option<&[u32]>,
    t: &Transition,
    grain_mass: f32,
) -> Vec<Fate> {
    let mut fates = Vec::new();
    decide_into(particles, grid, cell_start, t, grain_mass, &mut fates);
    fates
}

/// [`decide`] into `fates`, whose buffer the step keeps (allocating it every substep
/// faulted in its pages every substep).
pub fn decide_into(
    particles: &Particles,
    grid: &MacGrid,
    cell_start: Option<&[u32]>,
    t: &Transition,
    grain_mass: f32,
    fates: &mut Vec<Fate>,
) {
    let vel = &grid.vel_old;
    let kernel = MacKernel::new(1.0 / grid.dx, [vel[0].dims, vel[1].dims, vel[2].dims]);
    let p = particles;
    fates.clear();
    fates.resize(p.len(), Fate::Stays);
    // In plain loops over chunks: rayon's per-item closure was not inlined. Both memos are
    // pure (the last cell's surface test and speed bound), so the chunks cannot change
    // the result.
    fates
        .par_chunks_mut(DECIDE_CHUNK)
        .enumerate()
        .for_each(|(chunk, fates)| {
            let (mut memo, mut near) = ((usize::MAX, false), NearBound::default());
            let first = chunk * DECIDE_CHUNK;
            // The sort's starts and the cell of particle `first`: the last cell whose run
            // starts at or before it.
            let mut cell = cell_start.map(|s| (s, s.partition_point(|&p| p as usize <= first) - 1));
            let range = first..first + fates.len();
            let (x, v, m, kind) = (
                &p.x[range.clone()],
                &p.v[range.clone()],
                &p.m[range.clone()],
                &p.kind[range],
            );
            for (q, fate) in fates.iter_mut().enumerate() {
                let (x, v, m, kind) = (x[q], v[q], m[q], kind[q]);
                let c = match &mut cell {
                    Some((starts, c)) => {
                        while starts[*c + 1] as usize <= first + q {
                            *c += 1;
                        }
                        debug_assert_eq!(*c, grid.cell_of(x));
                        *c
                    }
                    None => grid.cell_of(x),
                };
                let scale = size_scale(t, m, grain_mass);
                let speed = v.length();
                // A fast particle moves on whatever its relative velocity.
                if speed < t.u_max * scale {
                    // No bound settles a particle as fast as `u_rel` itself.
                    if speed < t.u_rel * scale && near.settles(grid, c, speed, t.u_rel * scale) {
                        debug_assert!(near.covers(&kernel.stencil(x)), "{x}");
                        continue;
                    }
                    let mean = kernel.interpolate(vel, x);
                    if (v - mean).length() < t.u_rel * scale {
                        continue;
                    }
                }
                if memo.0 != c {
                    memo = (c, cell_at_surface(grid, c));
                }
                let surface = memo.1;
                let split = || {
                    let n = (speed / (t.u_max * scale) * t.split_gain)
                        .round()
                        .clamp(2.0, t.split_max.clamp(2, MAX_SPLIT) as f32);
                    Fate::Split(n as u8)
                };
                *fate = match (kind, surface) {
                    (_, true) if t.smog => Fate::ToSmog,
                    (Kind::Grain, _) if t.split => split(),
                    _ => Fate::Stays,
                };
            }
        });
}

/// Particles per task of `decide`.
const DECIDE_CHUNK: usize = 4096;

/// Columns of the row bound at a time, at most: a row is filled in a few goes as the
/// sorted particles walk along it, 4 columns first and twice as many each time after, so
/// that a sparse row costs little.
const SPAN: usize = 32;

/// A bound on `|mean|` for the particles of one cell `(i, j, k)`: the norm of the three
/// lattices' largest `|u|` over the faces their stencils can reach. A particle's stencil
/// has node base `(i, j, k)` (`cell_of` is its arithmetic) and cell-centred base `i - 1`
/// or `i` along x (`fl(s - 0.5)` lies in `[i - 0.5, s]`), clamped alike: lattice `d`
/// takes nodes `i..=i + 1` along `d` and centres `i - 1..=i + 1` along the others.
///
/// Per lattice, the largest `|u|` over each x column of the box of row `(j, k)` is kept
/// for `SPAN` columns from `x0`, filled a row slice at a time.
#[derive(Clone, Debug)]
struct NearBound {
    cell: usize,
    coords: [usize; 3],
    /// Cells per axis.
    n: [usize; 3],
    /// NaN when any face is NaN, so that no bound settles anything.
    norm: f32,
    /// The row `j + n[1] k` whose columns are held, from x `x0`, `len` per lattice.
    row: usize,
    x0: usize,
    len: [usize; 3],
    /// Columns of the last fill.
    span: usize,
    /// As the bits of `|u|`: ordered as the values, and NaN above infinity.
    columns: [[u32; SPAN]; 3],
}

impl Default for NearBound {
    fn default() -> Self {
        Self {
            cell: usize::MAX,
            coords: [usize::MAX; 3],
            n: [1; 3],
            norm: f32::NAN,
            row: usize::MAX,
            x0: 0,
            len: [0; 3],
            span: 0,
            columns: [[0; SPAN]; 3],
        }
    }
}

impl NearBound {
    /// Whether `|v - mean| < limit` for certain, `mean` the interpolation of `vel_old` at a
    /// particle of cell `c` and `speed` the computed `|v|`: `|v - mean| <= |v| + |mean|`,
    /// each lattice's interpolation is at most its largest `|u|` (weights in [0, 1] summing
    /// to 1), and the margin covers the rounding of both sides many times over.
    #[inline(always)]
    fn settles(&mut self, grid: &MacGrid, c: usize, speed: f32, limit: f32) -> bool {
        if c != self.cell {
            self.update(grid, c);
        }
        (speed + self.norm) * (1.0 + 1e-4) + 1e-30 < limit
    }

    /// The box of `update` holds the stencil `st` (for the debug check).
    fn covers(&self, st: &MacStencil) -> bool {
        let (lo, hi) = self.centres(self.coords);
        (0..3).all(|a| {
            let base = st.lattice(a).0;
            (0..3).all(|d| {
                if d == a {
                    base[d] == self.coords[d]
                } else {
                    base[d] >= lo[d] && base[d] < hi[d]
                }
            })
        })
    }

    /// The cell centres of the box of cell `ijk` along each axis, inclusive.
    #[inline(always)]
    fn centres(&self, ijk: [usize; 3]) -> ([usize; 3], [usize; 3]) {
        let n = self.n;
        (
            ijk.map(|i| i.saturating_sub(1)),
            [0, 1, 2].map(|d| (ijk[d] + 1).min(n[d] - 1)),
        )
    }

    #[inline(never)]
    fn update(&mut self, grid: &MacGrid, c: usize) {
        // The next cell of a row mostly: no divisions for its coordinates.
        let [i, j, k] = self.coords;
        let ijk = if c > 0 && c - 1 == self.cell && i + 1 < grid.n[0] {
            [i + 1, j, k]
        } else {
            grid.cell_coords(c)
        };
        (self.cell, self.coords, self.n) = (c, ijk, grid.n);
        let (lo, hi) = self.centres(ijk);
        // Columns `ijk[0]..=ijk[0] + 1` of lattice 0, `lo[0]..=hi[0]` of the others.
        let last = [ijk[0] + 1, hi[0], hi[0]];
        let row = ijk[1] + grid.n[1] * ijk[2];
        if row != self.row || lo[0] < self.x0 || (0..3).any(|a| last[a] >= self.x0 + self.len[a]) {
            self.fill(grid, row, ijk, lo, hi);
        }
        let mut largest = [0.0f32; 3];
        for a in 0..3 {
            let first = if a == 0 { ijk[0] } else { lo[0] };
            let top = self.columns[a][first - self.x0..=last[a] - self.x0]
                .iter()
                .fold(0, |m, &c| m.max(c));
            largest[a] = f32::from_bits(top);
        }
        self.norm = Vec3::from(largest).length();
    }

    /// Columns from x `lo[0]` of row `(ijk[1], ijk[2])`, `lo` and `hi` its box's centres.
    #[cold]
    fn fill(
        &mut self,
        grid: &MacGrid,
        row: usize,
        ijk: [usize; 3],
        lo: [usize; 3],
        hi: [usize; 3],
    ) {
        self.span = if row == self.row {
            (2 * self.span).min(SPAN)
        } else {
            4
        };
        (self.row, self.x0) = (row, lo[0]);
        for (a, f) in grid.vel_old.iter().enumerate() {
            let len = self.span.min(f.dims[0] - lo[0]);
            let range = |d: usize| {
                if d == a {
                    ijk[d]..ijk[d] + 2
                } else {
                    lo[d]..hi[d] + 1
                }
            };
            let columns = &mut self.columns[a][..len];
            columns.fill(0);
            for z in range(2) {
                for y in range(1) {
                    let at = lo[0] + f.dims[0] * (y + f.dims[1] * z);
                    for (m, u) in columns.iter_mut().zip(&f.data[at..at + len]) {
                        *m = (*m).max(u.to_bits() & 0x7fff_ffff);
                    }
                }
            }
            self.len[a] = len;
        }
    }
}

/// Sec. 5.1: carries out the fates. Smog gets its mass and momentum at once; particles
/// to remove and dust to add go into `pending`. `step_seed` makes the dust jitter
/// reproducible.
#[allow(clippy::too_many_arguments)]
pub fn particles_to_smog_and_dust(
    particles: &Particles,
    fates: &[Fate],
    grid: &MacGrid,
    smog: &mut SmogField,
    material: &Material,
    step_seed: u64,
    next_id: &mut u32,
    pending: &mut Pending,
) -> TransitionReport {
    let mut report = TransitionReport::default();
    pending.remove.clear();
    pending.remove.resize(particles.len(), false);
    let dx = grid.dx;
    let grain_mass = material.grain_mass(dx);
    let grain_radius = material.grain_radius(dx);
    // In order, but only the particles that do anything: most stay (the Explosion holds
    // 1.45M particles, of which some 25k change in a substep of its blast).
    let active: Vec<usize> = fates
        .par_iter()
        .enumerate()
        .filter(|(_, f)| **f != Fate::Stays)
        .map(|(p, _)| p)
        .collect();
    for p in active {
        let (x, v, m) = (particles.x[p], particles.v[p], particles.m[p]);
        let mut fate = fates[p];
        if fate == Fate::ToSmog {
            if smog.deposit(grid, x, m, v) {
                pending.remove[p] = true;
                report.to_smog += 1;
                report.mass_to_smog += m as f64;
                for a in 0..3 {
                    report.momentum_to_smog[a] += m as f64 * v[a] as f64;
                }
                continue;
            }
            // No Air cell among its 8 after all: a grain splits instead, dust stays.
            fate = if particles.kind[p] == Kind::Grain {
                Fate::Split(2)
            } else {
                Fate::Stays
            };
        }
        if let Fate::Split(n) = fate {
            pending.remove[p] = true;
            report.splits += 1;
            let radius = grain_radius * (m / grain_mass).cbrt();
            let mut rng =
                Rng::new(step_seed ^ (particles.id[p] as u64).wrapping_mul(0x2545_F491_4F6C_DD1D));
            for child in split_masses(m, n.into()) {
                let offset = loop {
                    let o = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - 1.0;
                    if o.length_squared() <= 1.0 {
                        break o * radius;
                    }
                };
                let y = clamp_into(grid, x + offset);
                pending.spawn.push(y, v, child, Kind::Dust, *next_id);
                *next_id += 1;
            }
        }
    }
    report
}

/// `n` masses that add up to `m` exactly: `m / n` each, the last taking the remainder
/// (exact in f32: both are multiples of the ulp of `m / n`).
pub fn split_masses(m: f32, n: u32) -> Vec<f32> {
    let n = n.max(1);
    let each = m / n as f32;
    let last = (m as f64 - (n - 1) as f64 * each as f64) as f32;
    let mut out = vec![each; n as usize];
    out[n as usize - 1] = last;
    out
}

/// Keeps a jittered position inside the domain.
fn clamp_into(grid: &MacGrid, x: Vec3) -> Vec3 {
    let margin = 1e-3 * grid.dx;
    x.clamp(Vec3::splat(margin), grid.size() - margin)
}

/// Sec. 5.2, Eq. 17 (DESIGN §2.13): per cell, dense slow smog condenses into dust and
/// still smog settles into dust, whole dust masses at a time (the remainder stays); still
/// smog too thin to matter dissipates. New dust takes the cell's smog velocity.
pub fn smog_to_dust(
    smog: &mut SmogField,
    grid: &MacGrid,
    t: &Transition,
    material: &Material,
    step_seed: u64,
    next_id: &mut u32,
    pending: &mut Pending,
) -> TransitionReport {
    let mut report = TransitionReport::default();
    let dx = grid.dx;
    let vol = (dx as f64).powi(3);
    let m_dust = material.grain_mass(dx) * t.dust_mass;
    // Eq. 17 with N = 8 trilinear cells and rho_bar = m_dust / (8 dx^3).
    let rho_thres = t.alpha as f64 * m_dust as f64 / vol;
    enum Action {
        Condense(u32),
        Dissipate,
    }
    // Only the cells that act, in cell order.
    let act = |c: usize, speed: f32| {
        let rho = smog.rho[c];
        // A blown-up cell is left for the substep's check to roll back: condensed, an
        // infinite density would ask for u32::MAX particles.
        if !rho.is_finite() {
            return None;
        }
        if (rho > rho_thres && speed < t.u_min) || (speed < t.u_stop && rho > t.rho_dis as f64) {
            // Only here: `floor` is a call into libm on the baseline x86-64.
            let whole = (rho * vol / m_dust as f64).floor() as u32;
            (whole > 0).then_some(Action::Condense(whole))
        } else if speed < t.u_stop {
            Some(Action::Dissipate)
        } else {
            None
        }
    };
    // Row by row (smog's `cell_velocity` by offsets); quiet smog anywhere takes part.
    let (n, [u, v, w]) = (smog.n, [0, 1, 2].map(|a| &smog.vel[a]));
    let (sv, sw) = (v.dims[0], w.dims[0] * w.dims[1]);
    let actions: Vec<(usize, Action)> = (0..n[2])
        .into_par_iter()
        .flat_map_iter(|k| {
            let (mut acts, mut speed) = (Vec::new(), vec![0.0f32; n[0]]);
            for j in 0..n[1] {
                let c0 = n[0] * (j + n[1] * k);
                // Most rows hold no smog: one test that vectorises.
                let rho = &smog.rho[c0..c0 + n[0]];
                if rho.iter().fold(true, |empty, &r| empty & (r <= 0.0)) {
                    continue;
                }
                // The cells' speeds first, the row at once so that it vectorises (the
                // arithmetic of `Vec3::length` of the face means).
                let (iu, iv, iw) = (u.idx(0, j, k), v.idx(0, j, k), w.idx(0, j, k));
                let (u0, u1) = (&u.data[iu..][..n[0]], &u.data[iu + 1..][..n[0]]);
                let (v0, v1) = (&v.data[iv..][..n[0]], &v.data[iv + sv..][..n[0]]);
                let (w0, w1) = (&w.data[iw..][..n[0]], &w.data[iw + sw..][..n[0]]);
                for i in 0..n[0] {
                    let (x, y, z) = (
                        0.5 * (u0[i] + u1[i]),
                        0.5 * (v0[i] + v1[i]),
                        0.5 * (w0[i] + w1[i]),
                    );
                    speed[i] = (x * x + y * y + z * z).sqrt();
                }
                let label = &grid.label[c0..c0 + n[0]];
                for i in 0..n[0] {
                    if rho[i] <= 0.0 || label[i] == Label::Solid {
                        continue;
                    }
                    if let Some(a) = act(c0 + i, speed[i]) {
                        acts.push((c0 + i, a));
                    }
                }
            }
            acts
        })
        .collect();
    for (c, action) in actions {
        match action {
            Action::Dissipate => {
                report.dissipated += smog.rho[c] * vol;
                smog.rho[c] = 0.0;
            }
            Action::Condense(count) => {
                let [i, j, k] = grid.cell_coords(c);
                let corner = Vec3::new(i as f32, j as f32, k as f32) * dx;
                let mut rng = Rng::new(step_seed ^ (c as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
                for _ in 0..count {
                    let v = smog.take_from_cell(c, m_dust as f64);
                    let jitter = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
                    let x = clamp_into(grid, corner + (Vec3::splat(0.1) + jitter * 0.8) * dx);
                    pending.spawn.push(x, v, m_dust, Kind::Dust, *next_id);
                    *next_id += 1;
                    report.condensed += 1;
                    report.mass_from_smog += m_dust as f64;
                    for a in 0..3 {
                        report.momentum_from_smog[a] += m_dust as f64 * v[a] as f64;
                    }
                }
            }
        }
    }
    report
}

/// Two-way drag between particles and smog (DESIGN §2.11), equal and opposite: the
/// relative velocity `w` of a particle and the smog of its cell decays by `exp(-k dt)`,
/// exchanging the impulse `mu (w - w')` with `mu` the reduced mass of the particle and
/// its share of the cell's smog. Particles `removed` this step take no part.
pub fn drag_particles(
    particles: &mut Particles,
    smog: &mut SmogField,
    cell_start: &[u32],
    removed: &[bool],
    k: f32,
    dt: f32,
) {
    if k <= 0.0 {
        return;
    }
    let decay = 1.0 - (-k * dt).exp();
    let vol = (smog.dx as f64).powi(3);
    // Particles are sorted by cell and have not moved since: cell `c` holds the particles
    // `cell_start[c]..cell_start[c + 1]`, and those are all of them.
    debug_assert_eq!(
        cell_start.last().map(|&l| l as usize),
        Some(particles.len())
    );
    let takes_drag = |c: usize| smog.band[c] && smog.rho[c] > 0.0;
    // `share`: each particle's share of its cell's smog.
    let impulse = |p: usize, share: f64, v: Vec3, m: f32, v_smog: Vec3| -> Vec3 {
        if removed.get(p).copied().unwrap_or(false) {
            return Vec3::ZERO;
        }
        // The pair's reduced mass.
        let mu = (m as f64 * share / (m as f64 + share)) as f32;
        (v - v_smog) * decay * mu
    };
    // One z slab's cells hold one run of the sorted particles: the slabs go in parallel.
    let (n, plane) = (smog.n, smog.n[0] * smog.n[1]);
    let mut slabs = Vec::with_capacity(n[2]);
    let mut rest = &mut particles.v[..cell_start[n[2] * plane] as usize];
    for k in 0..n[2] {
        let len = (cell_start[(k + 1) * plane] - cell_start[k * plane]) as usize;
        let (slab, tail) = rest.split_at_mut(len);
        slabs.push((k, slab));
        rest = tail;
    }
    let m = &particles.m;
    // Each particle gives its impulse to its cell's smog, whose share is summed in particle
    // order; only cells with smog in the band (quiet smog beyond it does not move, and so
    // takes no impulse).
    let given: Vec<(usize, Vec3)> = slabs
        .into_par_iter()
        .flat_map_iter(|(k, v)| {
            let first = cell_start[k * plane] as usize;
            let mut given = Vec::new();
            for c in k * plane..(k + 1) * plane {
                let (lo, hi) = (cell_start[c] as usize, cell_start[c + 1] as usize);
                if lo == hi || !takes_drag(c) {
                    continue;
                }
                let v_smog = smog.cell_velocity(c);
                let share = smog.rho[c] * vol / (hi - lo) as f64;
                let mut sum = Vec3::ZERO;
                for p in lo..hi {
                    let j = impulse(p, share, v[p - first], m[p], v_smog);
                    sum += j;
                    v[p - first] -= j / m[p];
                }
                if sum != Vec3::ZERO {
                    given.push((c, sum));
                }
            }
            given
        })
        .collect();
    smog.add_momenta(&given);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::{Domain, Params};

    /// `decide` as it was before the speed bound: the interpolation for every slow particle.
    fn decide_reference(
        particles: &Particles,
        grid: &MacGrid,
        t: &Transition,
        grain_mass: f32,
    ) -> Vec<Fate> {
        let vel = &grid.vel_old;
        let kernel = MacKernel::new(1.0 / grid.dx, [vel[0].dims, vel[1].dims, vel[2].dims]);
        (0..particles.len())
            .map(|p| {
                let (x, v, m) = (particles.x[p], particles.v[p], particles.m[p]);
                let scale = size_scale(t, m, grain_mass);
                let speed = v.length();
                if speed < t.u_max * scale {
                    let mean = kernel.interpolate(vel, x);
                    if (v - mean).length() < t.u_rel * scale {
                        return Fate::Stays;
                    }
                }
                let surface = cell_at_surface(grid, grid.cell_of(x));
                match (particles.kind[p], surface) {
                    (_, true) if t.smog => Fate::ToSmog,
                    (Kind::Grain, _) if t.split => {
                        let n = (speed / (t.u_max * scale) * t.split_gain)
                            .round()
                            .clamp(2.0, t.split_max.max(2) as f32);
                        Fate::Split(n as u8)
                    }
                    _ => Fate::Stays,
                }
            })
            .collect()
    }

    /// The bounded `decide` gives the reference's fates: on a grid of small velocities with
    /// sparse spikes (a face the bound missed would let a particle by a spike stay) and
    /// NaNs, a uniform patch where `|v - mean|` sits just either side of `u_rel`, particles
    /// in cell order and scattered, on walls and outside the domain, of two masses with
    /// size-dependent thresholds and without.
    #[test]
    fn bounded_decide_is_the_reference() {
        let domain = Domain {
            resolution: [14, 11, 9],
            cell_size: 0.1,
            open: [true, false, false, true, false, false],
        };
        let mut grid = MacGrid::new(&domain, &[], 0.5);
        let mut s = 11u64;
        let mut unit = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        for c in 0..grid.cell_count() {
            if unit() < 0.7 {
                grid.label[c] = Label::Fluid;
            }
        }
        let patch = |x: Vec3| x.cmplt(Vec3::splat(0.6)).all() && x.cmpgt(Vec3::splat(0.2)).all();
        for a in 0..3 {
            let dims = grid.vel_old[a].dims;
            for k in 0..dims[2] {
                for j in 0..dims[1] {
                    for i in 0..dims[0] {
                        let at = (Vec3::new(i as f32, j as f32, k as f32)
                            + crate::grid::face_offset(a))
                            * 0.1;
                        let r = unit();
                        let u = if patch(at) {
                            [0.3, 0.0, 0.0][a]
                        } else if r < 0.02 {
                            (unit() - 0.5) * 6.0
                        } else if r < 0.021 {
                            f32::NAN
                        } else {
                            (unit() - 0.5) * 0.1
                        };
                        grid.vel_old[a].data[i + dims[0] * (j + dims[1] * k)] = u;
                    }
                }
            }
        }
        let size = grid.size();
        let mut p = Particles::default();
        let cells = grid.cell_count();
        for q in 0..40_000u32 {
            let x = match q % 8 {
                // In cell order, a few per cell.
                0..=4 => {
                    let [i, j, k] = grid.cell_coords(q as usize * cells / 25_000 % cells);
                    (Vec3::new(i as f32, j as f32, k as f32) + Vec3::new(unit(), unit(), unit()))
                        * 0.1
                }
                5 => (Vec3::new(unit(), unit(), unit()) * 1.2 - 0.1) * size,
                6 => Vec3::new(0.0, -0.0, unit() * size.z),
                _ => Vec3::new(0.3, 0.3, 0.3) + Vec3::new(unit(), unit(), unit()) * 0.2,
            };
            let dir = Vec3::new(unit() - 0.5, unit() - 0.5, unit() - 0.5).normalize_or_zero();
            let v = match q % 5 {
                0 => dir * unit() * 0.5,
                1 => dir * unit() * 5.0,
                2 => dir * 1e-6,
                // Against the patch's 0.3: |v - mean| about 0.3 + 0.2 (1 +- 1e-3).
                3 => Vec3::new(-0.2 * (1.0 + (unit() - 0.5) * 2e-3), 0.0, 0.0),
                _ => Vec3::new(-0.2 * (1.0 + (unit() - 0.5) * 2e-6), 0.0, 0.0),
            };
            let m = if q % 3 == 0 { 0.25 } else { 1.0 };
            let kind = if q % 2 == 0 { Kind::Grain } else { Kind::Dust };
            p.push(x, v, m, kind, q);
        }
        // Every particle's stencil lies in its cell's box (what `debug_assert` checks).
        let kernel = MacKernel::new(1.0 / grid.dx, [0, 1, 2].map(|a| grid.vel_old[a].dims));
        let mut near = NearBound::default();
        for &x in &p.x {
            near.settles(&grid, grid.cell_of(x), 0.0, 1.0);
            let st = kernel.stencil(x);
            assert!(near.covers(&st), "{x} in {:?}", near.coords);
        }
        let mut rules = Params::default().transition;
        for beta in [0.0, 0.5] {
            rules.size_exponent = beta;
            let want = decide_reference(&p, &grid, &rules, 1.0);
            let got = decide(&p, &grid, None, &rules, 1.0);
            let stays = want.iter().filter(|f| **f == Fate::Stays).count();
            assert!(stays > 10_000 && stays < 39_000, "{stays} stay");
            let wrong = (0..p.len()).find(|&q| got[q] != want[q]);
            assert_eq!(
                wrong, None,
                "beta {beta}: the first particle decided otherwise"
            );
            // Sorted, with the cells read off the sort's `cell_start`, as the step has it.
            let (mut sorted, mut cells) = (p.clone(), Vec::new());
            let mut scratch = crate::transfer::SortScratch::default();
            crate::transfer::sort_by_cell_with(&mut sorted, &grid, &mut cells, &mut scratch);
            let want = decide_reference(&sorted, &grid, &rules, 1.0);
            let got = decide(&sorted, &grid, Some(&cells), &rules, 1.0);
            let wrong = (0..p.len()).find(|&q| got[q] != want[q]);
            assert_eq!(
                wrong, None,
                "beta {beta}, sorted: a particle decided otherwise"
            );
        }
    }

    /// The surface mask is `cell_at_surface` on every cell that is not Air, and
    /// `at_surface_each` is `at_surface` for every particle: random labels (Air, Material,
    /// Solid), every combination of open sides, and grids one cell thin along each axis.
    #[test]
    fn the_surface_mask_is_the_26_cell_test() {
        let mut rng = Rng::new(5);
        let mut unit = || rng.next_f32();
        let mut mask = SurfaceMask::default();
        for resolution in [[9, 7, 6], [1, 6, 5], [6, 1, 5], [6, 5, 1], [2, 2, 2]] {
            for sides in 0..64u32 {
                let domain = Domain {
                    resolution,
                    cell_size: 0.1,
                    open: [0, 1, 2, 3, 4, 5].map(|b| sides >> b & 1 == 1),
                };
                let mut grid = MacGrid::new(&domain, &[], 0.5);
                // Mostly Material, so that the Air cells are sparse and the test has to
                // look around.
                for l in grid.label.iter_mut() {
                    *l = match unit() {
                        u if u < 0.1 => Label::Air,
                        u if u < 0.2 => Label::Solid,
                        _ => Label::Fluid,
                    };
                }
                let n = grid.n;
                let x: Vec<Vec3> = (0..200)
                    .map(|_| {
                        Vec3::new(unit(), unit(), unit())
                            * Vec3::new(n[0] as f32, n[1] as f32, n[2] as f32)
                            * 0.1
                    })
                    .collect();
                let each = at_surface_each(&grid, &x, &mut mask);
                for c in 0..grid.cell_count() {
                    if grid.label[c] != Label::Air {
                        assert_eq!(
                            mask.cells[c],
                            cell_at_surface(&grid, c),
                            "{resolution:?}, open sides {sides:06b}, cell {c}"
                        );
                    }
                }
                for (x, e) in x.iter().zip(&each) {
                    assert_eq!(
                        *e,
                        at_surface(&grid, *x),
                        "{resolution:?}, {sides:06b}, {x}"
                    );
                }
            }
        }
    }
}
