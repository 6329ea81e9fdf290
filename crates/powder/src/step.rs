//! One substep, in the order of the paper's Algorithm 1 (DESIGN §2).

use crate::boundary;
use crate::forces;
use crate::granular::{self, GranularScratch};
use crate::grid::{self, MacGrid};
use crate::pressure::{self, Projection};
use crate::sim::Simulation;
use crate::timing::{timed, StageTimes};
use crate::transfer::{self, P2gScratch};
use powder_pressure::SolveStats;
use rayon::prelude::*;

/// Buffers kept across substeps so that a step allocates nothing large.
pub struct Scratch {
    /// Sorted-particle index per cell (`transfer::sort_by_cell`).
    pub cell_start: Vec<u32>,
    pub p2g: P2gScratch,
    pub projection: Projection,
    pub granular: GranularScratch,
}

impl Scratch {
    pub fn new(grid: &MacGrid) -> Self {
        Self {
            cell_start: Vec::new(),
            p2g: P2gScratch::new(grid),
            projection: Projection::new(grid),
            granular: GranularScratch::default(),
        }
    }
}

/// What one substep did.
#[derive(Clone, Copy, Debug, Default)]
pub struct SubstepReport {
    pub pressure: SolveStats,
    pub rigid_groups: u32,
    pub rigid_cells: u32,
    pub times: StageTimes,
}

/// Largest stable step, s: the fastest particle moves at most `cfl * dx`, counting the
/// speed gravity adds over one cell (`sqrt(g dx)`), so a body at rest still starts slowly.
pub fn cfl_dt(sim: &Simulation) -> f32 {
    let vmax = sim
        .particles
        .v
        .par_iter()
        .map(|v| v.length())
        .reduce(|| 0.0, f32::max);
    let dx = sim.params.domain.cell_size;
    let g = sim.params.gravity.length();
    sim.params.time.cfl * dx / (vmax + (g * dx).sqrt()).max(1e-6)
}

/// Advances the state by `dt` seconds.
pub fn substep(sim: &mut Simulation, dt: f32) -> SubstepReport {
    let Simulation {
        params,
        particles,
        colliders,
        grid,
        ledger,
        scratch,
        ..
    } = sim;
    let mut t = StageTimes::default();
    let rho = params.material.density;
    let start = std::time::Instant::now();

    // Alg. 1 line 1: advect particles, keep them out of solids, let open sides take them.
    let outflow = timed(&mut t.advect, || {
        boundary::advect_particles(particles, grid, colliders, dt)
    });
    ledger.outflow += outflow;
    // Line 2: external forces.
    timed(&mut t.forces, || {
        forces::apply_gravity(particles, params.gravity, dt)
    });
    // Line 3: particles to grid (Eq. 3-4), sorted by cell for a deterministic scatter.
    timed(&mut t.sort, || {
        transfer::sort_by_cell(particles, grid, &mut scratch.cell_start)
    });
    timed(&mut t.p2g, || {
        transfer::particles_to_grid(
            particles,
            grid,
            &scratch.cell_start,
            params.solver.transfer,
            &mut scratch.p2g,
        )
    });
    timed(&mut t.label, || {
        grid::label_cells(grid, &scratch.cell_start)
    });
    // Line 4: pressure projection with the solids' velocities on their faces.
    let stats = timed(&mut t.pressure, || {
        boundary::enforce_solid_faces(grid);
        let s = &params.solver;
        pressure::project(
            grid,
            &mut scratch.projection,
            rho,
            dt,
            s.pressure_tolerance,
            s.pressure_max_iterations,
        )
    });
    // Lines 5-6: yield condition (Eq. 7-10), rigid groups (Eq. 11), frictional stress (Eq. 12).
    let gran = timed(&mut t.granular, || {
        granular::apply(grid, &mut scratch.granular, &params.material, dt)
    });
    // Line 9: frictional boundary (Eq. 18), then grid to particles (Eq. 5-6).
    timed(&mut t.g2p, || {
        boundary::apply_friction(grid, scratch.granular.groups(), rho, dt);
        boundary::extrapolate_velocity(grid);
        transfer::grid_to_particles(particles, grid, &params.solver);
    });
    ledger.recount(particles);
    t.total = start.elapsed().as_secs_f64() * 1e3;
    SubstepReport {
        pressure: stats,
        rigid_groups: gran.groups,
        rigid_cells: gran.rigid_cells,
        times: t,
    }
}
