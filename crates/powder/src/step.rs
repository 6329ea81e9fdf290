//! One substep, in the order of the paper's Algorithm 1 (DESIGN §2).

use crate::grid::MacGrid;
use crate::sim::Simulation;
use crate::timing::StageTimes;
use crate::transfer::P2gScratch;
use powder_pressure::SolveStats;
use rayon::prelude::*;

/// Buffers kept across substeps so that a step allocates nothing large.
pub struct Scratch {
    pub cell_start: Vec<u32>,
    pub p2g: P2gScratch,
}

impl Scratch {
    pub fn new(grid: &MacGrid) -> Self {
        Self {
            cell_start: Vec::new(),
            p2g: P2gScratch::new(grid),
        }
    }
}

/// What one substep did.
#[derive(Clone, Copy, Debug, Default)]
pub struct SubstepReport {
    pub pressure: SolveStats,
    pub rigid_groups: u32,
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

pub fn substep(sim: &mut Simulation, dt: f32) -> SubstepReport {
    let _ = sim.scratch_mut();
    let g = sim.params.gravity;
    sim.particles
        .x
        .par_iter_mut()
        .zip(sim.particles.v.par_iter_mut())
        .for_each(|(x, v)| {
            *x += *v * dt;
            *v += g * dt;
        });
    SubstepReport::default()
}
