//! A run: the state, the clock, and frames made of CFL-limited substeps.

use crate::error::Error;
use crate::grid::MacGrid;
use crate::ledger::Ledger;
use crate::params::Params;
use crate::particles::Particles;
use crate::smog::SmogField;
use crate::solids::Collider;
use crate::step::{self, Scratch, SubstepReport};
use crate::timing::StageTimes;

/// What one frame did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameReport {
    /// Frame number, from 1.
    pub frame: u32,
    /// Simulated time at the end of the frame, s.
    pub time: f64,
    pub substeps: u32,
    /// Pressure iterations summed over the substeps, and the most in one substep.
    pub pressure_iterations: u32,
    pub pressure_iterations_max: u32,
    /// Largest final relative residual of the pressure solves in this frame.
    pub pressure_residual: f64,
    /// Substeps whose pressure solve hit the iteration cap.
    pub pressure_unconverged: u32,
    /// Number of rigid groups in the last substep (Eq. 11).
    pub rigid_groups: u32,
    /// Substeps that had to exceed the CFL number to stay within `max_substeps`.
    pub cfl_violations: u32,
    /// Iterations of the smog projection, summed over the substeps.
    pub smog_pressure_iterations: u32,
    /// Particles that became smog, grains that split into dust, dust made from smog.
    pub to_smog: u32,
    pub splits: u32,
    pub condensed: u32,
    /// Momentum moved from particles into smog and back, kg m/s (summed over substeps).
    pub momentum_to_smog: [f64; 3],
    pub momentum_from_smog: [f64; 3],
    pub stage_ms: StageTimes,
}

/// The whole state of a run. Every piece is public to read; change it through `step`.
pub struct Simulation {
    pub params: Params,
    pub particles: Particles,
    pub colliders: Vec<Collider>,
    pub grid: MacGrid,
    /// Dust smog (Eq. 13-14) on the grid's cells.
    pub smog: SmogField,
    pub ledger: Ledger,
    /// Simulated time, s.
    pub time: f64,
    /// Frames finished.
    pub frame: u32,
    /// Next particle id to hand out.
    pub next_id: u32,
    /// Substeps taken (seeds the transitions' jitter).
    pub steps: u64,
    /// Mass each emitter owes but has not yet emitted as whole grains, kg.
    pub emitter_credit: Vec<f64>,
    pub(crate) scratch: Scratch,
}

impl Simulation {
    pub fn new(
        params: Params,
        colliders: Vec<Collider>,
        particles: Particles,
    ) -> Result<Self, Error> {
        validate(&params)?;
        let grid = MacGrid::new(&params.domain, &colliders, params.material.wall_friction);
        let ledger = Ledger::new(&particles);
        let next_id = particles.id.iter().max().map_or(0, |m| m + 1);
        let scratch = Scratch::new(&grid);
        let smog = SmogField::new(&grid);
        Ok(Self {
            params,
            particles,
            colliders,
            grid,
            smog,
            ledger,
            time: 0.0,
            frame: 0,
            next_id,
            steps: 0,
            emitter_credit: Vec::new(),
            scratch,
        })
    }

    /// Rigid group of each cell in the last substep (Eq. 11); `granular::NO_GROUP` for none.
    pub fn cell_groups(&self) -> &[u32] {
        self.scratch.granular.groups()
    }

    /// Advances one output frame of `1 / fps` seconds; a frame is a whole number of substeps.
    pub fn step_frame(&mut self) -> FrameReport {
        let frame_dt = 1.0 / self.params.time.fps as f64;
        let end = (self.frame as f64 + 1.0) * frame_dt;
        let mut report = FrameReport {
            frame: self.frame + 1,
            ..Default::default()
        };
        while self.time < end - 1e-9 * frame_dt {
            let remaining = end - self.time;
            let max_substeps = self.params.time.max_substeps.max(1);
            let min_dt = frame_dt / max_substeps as f64;
            let cfl_dt = step::cfl_dt(self) as f64;
            let mut dt = cfl_dt.max(min_dt);
            if cfl_dt < min_dt {
                report.cfl_violations += 1;
            }
            // Split what is left evenly rather than end on a sliver of a step.
            if dt >= remaining {
                dt = remaining;
            } else if dt > remaining * 0.5 {
                dt = remaining * 0.5;
            }
            let sub: SubstepReport = step::substep(self, dt as f32);
            self.time += dt;
            report.substeps += 1;
            report.pressure_iterations += sub.pressure.iterations;
            report.pressure_iterations_max =
                report.pressure_iterations_max.max(sub.pressure.iterations);
            report.pressure_residual = report.pressure_residual.max(sub.pressure.relative_residual);
            report.pressure_unconverged += u32::from(!sub.pressure.converged);
            report.rigid_groups = sub.rigid_groups;
            report.smog_pressure_iterations += sub.smog_pressure.iterations;
            let tr = &sub.transitions;
            report.to_smog += tr.to_smog;
            report.splits += tr.splits;
            report.condensed += tr.condensed;
            for a in 0..3 {
                report.momentum_to_smog[a] += tr.momentum_to_smog[a];
                report.momentum_from_smog[a] += tr.momentum_from_smog[a];
            }
            report.stage_ms.add(&sub.times);
        }
        self.time = end;
        self.frame += 1;
        report.time = self.time;
        report
    }
}

fn validate(p: &Params) -> Result<(), Error> {
    let bad = |name, message: String| Err(Error::InvalidParams { name, message });
    if p.domain.resolution.iter().any(|&n| n < 2) {
        return bad(
            "domain.resolution",
            format!("{:?}: every entry must be at least 2", p.domain.resolution),
        );
    }
    if !(p.domain.cell_size > 0.0 && p.domain.cell_size.is_finite()) {
        return bad(
            "domain.cell_size",
            format!("{}: must be > 0", p.domain.cell_size),
        );
    }
    if p.time.fps.is_nan() || p.time.fps <= 0.0 {
        return bad("time.fps", format!("{}: must be > 0", p.time.fps));
    }
    if p.time.cfl.is_nan() || p.time.cfl <= 0.0 {
        return bad("time.cfl", format!("{}: must be > 0", p.time.cfl));
    }
    if p.material.density.is_nan() || p.material.density <= 0.0 {
        return bad(
            "material.density",
            format!("{}: must be > 0", p.material.density),
        );
    }
    if !(0.0..90.0).contains(&p.material.friction_angle) {
        return bad(
            "material.friction_angle",
            format!("{}: must be in [0, 90)", p.material.friction_angle),
        );
    }
    if p.material.particles_per_cell == 0 {
        return bad(
            "material.particles_per_cell",
            "0: must be at least 1".into(),
        );
    }
    Ok(())
}
