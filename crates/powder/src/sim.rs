//! A run: the state, the clock, and frames made of CFL-limited substeps.

use crate::error::Error;
use crate::grid::{Label, MacGrid, Region};
use crate::ledger::Ledger;
use crate::params::Params;
use crate::particles::{copy_into, Particles};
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
    /// Substeps rolled back and retried at half the step (numerical safety).
    pub retries: u32,
    /// Set when the frame could not be finished: the state is the last good one.
    pub failure: Option<String>,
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
    /// A frame failed (see `FrameReport::failure`); the run should stop.
    pub frame_failed: bool,
    pub(crate) scratch: Scratch,
    /// The retry's copy of the state (see `step_frame`).
    snapshot: Snapshot,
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
            frame_failed: false,
            scratch,
            snapshot: Snapshot::default(),
        })
    }

    /// Rigid group of each cell in the last substep (Eq. 11); `granular::NO_GROUP` for none.
    pub fn cell_groups(&self) -> &[u32] {
        self.scratch.granular.groups()
    }

    /// Advances one output frame of `1 / fps` seconds; a frame is a whole number of substeps.
    ///
    /// Runs on a rayon worker: called from outside the pool, each of the step's hundreds of
    /// parallel loops would be injected into it and waited for across threads.
    pub fn step_frame(&mut self) -> FrameReport {
        rayon::scope(|_| self.step_frame_on_worker())
    }

    fn step_frame_on_worker(&mut self) -> FrameReport {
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
            // Numerical safety: a substep that leaves NaN or infinity behind is rolled back
            // and retried at half the step, a few times; then the frame stops where it
            // was last good and says why.
            let mut retry = 0;
            // The start of the substep, restored after every failed try (the last too, so
            // that a failed frame leaves the last good state).
            let mut saved = std::mem::take(&mut self.snapshot);
            saved.take(self);
            let sub: SubstepReport = loop {
                let sub = step::substep(self, dt as f32);
                if self.is_finite() {
                    break sub;
                }
                saved.restore(self);
                if retry == MAX_RETRIES {
                    self.snapshot = saved;
                    report.failure = Some(format!(
                        "the state became NaN or infinite at t = {:.6} s even with the step halved {MAX_RETRIES} times (dt = {dt:.3e} s)",
                        self.time
                    ));
                    self.frame_failed = true;
                    return report;
                }
                retry += 1;
                report.retries += 1;
                dt *= 0.5;
            };
            self.snapshot = saved;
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

/// Retries of a substep at half the step before a frame gives up.
const MAX_RETRIES: u32 = 4;

/// What a substep changes, kept to roll it back. Its buffers live as long as the run:
/// taking a fresh copy each substep page-faulted some 25 MB at Throwing's size.
#[derive(Default)]
pub(crate) struct Snapshot {
    particles: Particles,
    rho: Vec<f64>,
    smog_vel: [Vec<f32>; 3],
    /// The smog projection's warm start and where the smog moves.
    smog_p: Vec<f64>,
    smog_band: (Vec<bool>, Region, Region),
    pressure: Vec<f32>,
    /// Labels of the last substep (the wind's exposure test reads them).
    label: Vec<Label>,
    ledger: Ledger,
    next_id: u32,
    steps: u64,
    emitter_credit: Vec<f64>,
}

impl Snapshot {
    fn take(&mut self, s: &Simulation) {
        self.particles.copy_from(&s.particles);
        copy_into(&mut self.rho, &s.smog.rho);
        for a in 0..3 {
            copy_into(&mut self.smog_vel[a], &s.smog.vel[a].data);
        }
        copy_into(&mut self.smog_p, &s.smog.p);
        copy_into(&mut self.smog_band.0, &s.smog.band);
        (self.smog_band.1, self.smog_band.2) = (s.smog.region, s.smog.rested);
        copy_into(&mut self.pressure, &s.grid.pressure);
        copy_into(&mut self.label, &s.grid.label);
        self.ledger = s.ledger;
        self.next_id = s.next_id;
        self.steps = s.steps;
        self.emitter_credit.clone_from(&s.emitter_credit);
    }

    fn restore(&self, s: &mut Simulation) {
        s.particles.copy_from(&self.particles);
        copy_into(&mut s.smog.rho, &self.rho);
        for a in 0..3 {
            copy_into(&mut s.smog.vel[a].data, &self.smog_vel[a]);
        }
        copy_into(&mut s.smog.p, &self.smog_p);
        copy_into(&mut s.smog.band, &self.smog_band.0);
        (s.smog.region, s.smog.rested) = (self.smog_band.1, self.smog_band.2);
        s.smog.refresh_spans();
        copy_into(&mut s.grid.pressure, &self.pressure);
        copy_into(&mut s.grid.label, &self.label);
        s.ledger = self.ledger;
        s.next_id = self.next_id;
        s.steps = self.steps;
        s.emitter_credit.clone_from(&self.emitter_credit);
    }
}

impl Simulation {
    /// Whether every particle and the smog are finite.
    pub fn is_finite(&self) -> bool {
        use rayon::prelude::*;
        let p = &self.particles;
        p.x.par_iter()
            .zip(p.v.par_iter())
            .all(|(x, v)| x.is_finite() && v.is_finite())
            && self.smog.rho.par_iter().all(|r| r.is_finite())
            && self
                .smog
                .vel
                .iter()
                .all(|f| f.data.par_iter().all(|u| u.is_finite()))
            && self.ledger.total().is_finite()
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
