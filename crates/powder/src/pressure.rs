//! Pressure projection (Alg. 1 line 4): make the grid velocity divergence-free on Material
//! cells, with `p = 0` in Air and the solid's velocity on solid faces.

use crate::grid::{cell_index, cell_stride, inner_faces, Label, MacGrid};
use powder_pressure::{PoissonSolver, SolveStats};
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Reused buffers of the projection.
pub struct Projection {
    solver: PoissonSolver,
    rhs: Vec<f64>,
    p: Vec<f64>,
    /// The labels the solve sees: Material cells that would be pulled are freed (Air).
    cells: Vec<Label>,
}

impl Projection {
    pub fn new(grid: &MacGrid) -> Self {
        let cells = grid.cell_count();
        Self {
            solver: PoissonSolver::new(grid.n, grid.pressure_boundary()),
            rhs: vec![0.0; cells],
            p: vec![0.0; cells],
            cells: vec![Label::Air; cells],
        }
    }
}

/// Divergence of the face velocities in cell `c`, 1/s.
pub fn divergence(grid: &MacGrid, c: usize) -> f32 {
    let [i, j, k] = grid.cell_coords(c);
    let (u, v, w) = (&grid.vel[0], &grid.vel[1], &grid.vel[2]);
    (u.at(i + 1, j, k) - u.at(i, j, k) + v.at(i, j + 1, k) - v.at(i, j, k) + w.at(i, j, k + 1)
        - w.at(i, j, k))
        / grid.dx
}

/// Solves `A p = -div(u*) rho dx^2 / dt` (A: the Laplacian of `powder_pressure`, which
/// is `dx^2` times the negative of the usual one) and subtracts `dt / rho grad p` from
/// every face that has a Material side and no Solid side. Warm-starts from the last
/// pressure. `density` is the continuum's density, kg/m^3.
///
/// Call it on a rayon worker, as `Simulation::step_frame` does: from outside the pool each
/// of its parallel loops is injected into it and waited for across threads.
pub fn project(
    grid: &mut MacGrid,
    proj: &mut Projection,
    density: f32,
    dt: f32,
    tolerance: f64,
    max_iterations: u32,
) -> SolveStats {
    let scale = (density * grid.dx * grid.dx / dt) as f64;
    let rest_mass = density * grid.dx.powi(3);
    {
        let g = &*grid;
        // The runs of the Material cells hold the only cells (and their faces) the
        // projection reads or changes. The solver reads `b` and the start only there.
        g.material.for_each_cell(&mut proj.rhs, |c, b| {
            if g.label[c] != Label::Fluid {
                return;
            }
            let excess = overfill(g, c, rest_mass).min(OVERFILL_MAX);
            let target = OVERFILL_RELAXATION * excess / dt;
            *b = -((divergence(g, c) - target) as f64) * scale;
        });
        g.material
            .for_each_cell(&mut proj.p, |c, p| *p = g.pressure[c] as f64);
    }
    // Sand resists compression but not separation: where the solve asks for tension
    // (p < 0), those cells are freed (p = 0, like Air) and the rest solved again, a few
    // rounds of an active set for the unilateral constraint (Narain et al. 2010 solve it
    // exactly as an LCP). Without it a blast inside a heap is projected away.
    //
    // The first round only sorts the cells, so it stops at `SORTING_TOLERANCE`; every
    // round after it, and a polish of the first when that frees nothing, meets `tolerance`.
    proj.cells.copy_from_slice(&grid.label);
    let mut stats = SolveStats::default();
    let mut solve = |proj: &mut Projection, tol: f64| {
        let s = proj
            .solver
            .solve(&proj.cells, &proj.rhs, &mut proj.p, tol, max_iterations);
        stats.iterations += s.iterations;
        stats.relative_residual = s.relative_residual;
        stats.converged = s.converged;
    };
    for round in 0..=SEPARATION_ROUNDS {
        let tol = if round == 0 {
            tolerance.max(SORTING_TOLERANCE)
        } else {
            tolerance
        };
        solve(proj, tol);
        if round == SEPARATION_ROUNDS {
            break;
        }
        // The solve leaves `p = 0` off the Material cells. By rows in parallel (cell by
        // cell on one thread these took 2.8 ms a round in the Explosion, now 1.1 on two):
        // the largest and the count are the same in any order.
        let peak = peak_on_runs(grid, &proj.p);
        let limit = -TENSION_TOLERANCE * peak;
        let freed = AtomicUsize::new(0);
        grid.material
            .for_each_cell_row2(&mut proj.cells, &mut proj.p, |_, _, cells, p| {
                let mut n = 0;
                for (cell, p) in cells.iter_mut().zip(p) {
                    if *cell == Label::Fluid && *p < limit {
                        (*cell, *p) = (Label::Air, 0.0);
                        n += 1;
                    }
                }
                freed.fetch_add(n, Ordering::Relaxed);
            });
        let freed = freed.into_inner();
        if freed == 0 {
            if tol > tolerance {
                // Same cells: the solver keeps its hierarchy and goes on from this `p`.
                solve(proj, tolerance);
            }
            break;
        }
    }
    grid.pressure
        .par_iter_mut()
        .zip(proj.p.par_iter().zip(proj.cells.par_iter()))
        .for_each(|(o, (p, c))| *o = if *c == Label::Fluid { *p as f32 } else { 0.0 });
    apply_pressure_gradient(grid, density, dt);
    stats
}

/// Largest `|p|` on the cells of the Material runs.
fn peak_on_runs(grid: &MacGrid, p: &[f64]) -> f64 {
    grid.material
        .par_runs()
        .map(|(c, m)| p[c..c + m].iter().fold(0.0f64, |top, p| top.max(p.abs())))
        .reduce(|| 0.0, f64::max)
}

/// Rounds of freeing cells under tension (see `project`).
const SEPARATION_ROUNDS: usize = 3;
/// Tension below this share of the largest pressure is rounding, not separation.
const TENSION_TOLERANCE: f64 = 1e-4;
/// Relative residual of the first round, which only finds the cells under tension: it
/// needs the sign of `p`, not its digits. Against a `1e-6` solve from the same start, the
/// cells it frees differ by 0-1 of ~80 in Throwing and by 0.1-0.3% of ~25k in the
/// Explosion, and the round takes 4-7 iterations instead of 12-16 (7-10 at `1e-4`).
const SORTING_TOLERANCE: f64 = 3e-3;

/// Share of an over-full cell's excess removed per step by the volume correction.
const OVERFILL_RELAXATION: f32 = 0.5;
/// Most excess the correction acts on at once. The expansion it asks for is a velocity of
/// order `excess dx / dt`, which the particles keep. Uncapped it ran away in the Explosion
/// while its frictional stress still packed grains at up to 54 times rest (see
/// `granular::FRICTION_SUBSTEPS`): those cells expanded at 10-40 m/s, the CFL step shrank
/// (20 to 60 substeps a frame), which made the expansion faster still, and the sinks it
/// drove into freed cells merged particles onto one point (12,884 sharing a position by
/// frame 30). Capped, a step moves the faces of a block at ten times rest by 0.36 cells
/// (5.6 uncapped), under the CFL's one, whatever packs it.
const OVERFILL_MAX: f32 = 0.5;
/// Fill above rest that is left alone: the jitter of sampling alone varies cell masses by
/// about 13%, and correcting that would keep a resting pile moving.
const OVERFILL_SLACK: f32 = 0.2;

/// How far a cell is packed beyond its rest mass, as a fraction (0 when not beyond rest
/// plus slack). Its mass is the mean of its six face masses (the transfer's smooth estimate).
///
/// A divergence-free grid velocity does not keep particles evenly spread: they drift and
/// crowd into the bottom of a heap, which then loses volume and flattens. Asking such cells
/// to expand, `div u = excess / dt` in part, pushes the particles apart again (a volume
/// correction beyond the paper).
fn overfill(g: &MacGrid, c: usize, rest_mass: f32) -> f32 {
    let [i, j, k] = g.cell_coords(c);
    let m = &g.mass;
    let mass = (m[0].at(i, j, k)
        + m[0].at(i + 1, j, k)
        + m[1].at(i, j, k)
        + m[1].at(i, j + 1, k)
        + m[2].at(i, j, k)
        + m[2].at(i, j, k + 1))
        / 6.0;
    (mass / rest_mass - 1.0 - OVERFILL_SLACK).max(0.0)
}

/// `u -= dt / (rho dx) (p_hi - p_lo)` on faces with a Material side and no Solid side.
/// Only the faces of the Material cells' runs can have a Material side. `p` is zero off
/// the Fluid cells, so the faces between two cells read it from both sides as it is; the
/// walls' faces take `p = 0` beyond an open side.
fn apply_pressure_gradient(grid: &mut MacGrid, density: f32, dt: f32) {
    let k = dt / (density * grid.dx);
    let n = grid.n;
    for a in 0..3 {
        let mut vel = std::mem::take(&mut grid.vel[a].data);
        let g = &*grid;
        let (dims, faces) = (g.vel[a].dims, g.active_faces(a));
        let (label, p, cs) = (&g.label, &g.pressure, cell_stride(n, a));
        let moves = |lo: Label, hi: Label| {
            lo != Label::Solid && hi != Label::Solid && (lo == Label::Fluid || hi == Label::Fluid)
        };
        g.material
            .for_each_row(&mut vel, Some(a), dims, faces, |_, f0, row| {
                let h0 = cell_index(n, f0);
                let (q0, q1) = inner_faces(n, a, f0[a], row.len());
                if q0 < q1 {
                    // By slices, which vectorise.
                    let (m, l, h) = (q1 - q0, h0 + q0 - cs, h0 + q0);
                    let (ll, lh) = (&label[l..][..m], &label[h..][..m]);
                    let (pl, ph) = (&p[l..][..m], &p[h..][..m]);
                    for (t, u) in row[q0..q1].iter_mut().enumerate() {
                        let du = k * (ph[t] - pl[t]);
                        *u = if moves(ll[t], lh[t]) { *u - du } else { *u };
                    }
                }
                for q in (0..q0).chain(q1.max(q0)..row.len()) {
                    let f = [f0[0] + q, f0[1], f0[2]];
                    let (lo, hi) = g.face_sides(a, f);
                    if moves(lo, hi) {
                        let side = |l: Label, c: usize| if l == Label::Fluid { p[c] } else { 0.0 };
                        let p_lo = if f[a] > 0 { side(lo, h0 + q - cs) } else { 0.0 };
                        let p_hi = if f[a] < n[a] { side(hi, h0 + q) } else { 0.0 };
                        row[q] -= k * (p_hi - p_lo);
                    }
                }
            });
        grid.vel[a].data = vel;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::region::Region;
    use crate::Rng;

    /// `peak_on_runs` is the largest `|p|` over the cells of the Material runs, as the
    /// cells one by one give it, and sees nothing beyond them.
    #[test]
    fn the_peak_is_over_the_material_runs_only() {
        let n = [9, 4, 3];
        let mut g = MacGrid::closed(n);
        let cells = g.cell_count();
        let mut rng = Rng::new(3);
        let material: Vec<bool> = (0..cells).map(|_| rng.next_f32() < 0.2).collect();
        g.material.exact_where(Region::all(n), |c| material[c]);
        // Mostly below zero, as where a solve pulls: the largest `|p|` is a negative `p`.
        let mut p: Vec<f64> = (0..cells)
            .map(|_| rng.next_f32() as f64 * 1e3 - 800.0)
            .collect();
        let covered: Vec<usize> = g.material.cells().collect();
        let one_by_one = |p: &[f64]| covered.iter().map(|&c| p[c].abs()).fold(0.0, f64::max);
        assert_eq!(peak_on_runs(&g, &p), one_by_one(&p));
        let outside = (0..cells)
            .find(|c| !covered.contains(c))
            .expect("a cell off the runs");
        p[outside] = -1e9;
        assert!(peak_on_runs(&g, &p) < 1e3);
        assert_eq!(peak_on_runs(&g, &p), one_by_one(&p));
    }
}
