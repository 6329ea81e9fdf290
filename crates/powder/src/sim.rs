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
use glam::Vec3;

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
    /// The substeps since the smog last stepped (`[smog] step_every`): none at a frame's end.
    pub(crate) smog_lag: SmogLag,
    /// The next substep ends its frame, which the smog always steps to (`step_frame` says;
    /// a substep called on its own is the last of its frame).
    pub(crate) ends_frame: bool,
    pub(crate) scratch: Scratch,
    /// The retry's copy of the state (see `step_frame`).
    snapshot: Snapshot,
    /// Values of `steps` after which a substep fails once (the retry's tests).
    fail_at: Vec<u64>,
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
            smog_lag: SmogLag::default(),
            ends_frame: true,
            scratch,
            snapshot: Snapshot::default(),
            fail_at: Vec::new(),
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
        rayon::scope(|_| self.step_frame_on_worker(None))
    }

    /// [`step_frame`](Self::step_frame) without a copy of the frame's start in memory: a
    /// substep that fails calls `roll_back`, which must put back the state the last frame
    /// ended with (a checkpoint written after it, with `restore_checkpoint_from`). Until a
    /// substep fails this holds no second copy of the particles and the smog (the size of
    /// a checkpoint: 69 bytes a particle and 34 a cell); after one, the copy is taken for
    /// the rest of the frame. An error from `roll_back` fails the frame with its message,
    /// and the state is then the failed substep's.
    pub fn step_frame_rolling_back(&mut self, roll_back: RollBack<'_>) -> FrameReport {
        rayon::scope(|_| self.step_frame_on_worker(Some(roll_back)))
    }

    fn step_frame_on_worker(&mut self, mut roll_back: Option<RollBack<'_>>) -> FrameReport {
        let frame_dt = 1.0 / self.params.time.fps as f64;
        let end = (self.frame as f64 + 1.0) * frame_dt;
        let mut report = FrameReport {
            frame: self.frame + 1,
            ..Default::default()
        };
        // The copy a failed substep is rolled back to, taken once a frame: the good
        // substeps since are then replayed with the same steps, which gives their state to
        // the bit (a substep is deterministic). Copying the ~25 MB every substep cost as
        // much as a stage. With `roll_back`, none until a substep fails (and its buffers
        // are freed).
        let mut saved = std::mem::take(&mut self.snapshot);
        let mut have_copy = roll_back.is_none();
        if have_copy {
            saved.take(self);
        } else {
            saved = Snapshot::default();
        }
        let start = (self.frame, self.steps, self.time);
        let mut saved_time = self.time;
        let mut since: Vec<f64> = Vec::new();
        while self.time < end - 1e-9 * frame_dt {
            let (mut dt, violation) = self.next_dt(end, frame_dt);
            report.cfl_violations += u32::from(violation);
            // Numerical safety: a substep that leaves NaN or infinity behind is rolled back
            // and retried at half the step, a few times; then the frame stops where it
            // was last good and says why.
            let mut retry = 0;
            let sub: SubstepReport = loop {
                self.ends_frame = self.time + dt >= end - 1e-9 * frame_dt;
                let sub = step::substep(self, dt as f32);
                if self.substep_is_good() {
                    break sub;
                }
                // Back to the start of this substep; kept there for the next try.
                let failed_at = self.time;
                if have_copy {
                    saved.restore(self);
                    self.time = saved_time;
                } else if let Err(why) = roll_back
                    .as_mut()
                    .map(|r| r(self))
                    .expect("no copy without a roll back")
                    .and_then(|()| self.is_at(start))
                {
                    report.failure = Some(format!(
                        "the state became NaN or infinite at t = {failed_at:.6} s and the frame's start could not be restored: {why}"
                    ));
                    self.frame_failed = true;
                    return report;
                }
                if !since.is_empty() || !have_copy {
                    for &d in &since {
                        self.ends_frame = false;
                        step::substep(self, d as f32);
                        self.time += d;
                    }
                    since.clear();
                    saved.take(self);
                    saved_time = self.time;
                    have_copy = true;
                }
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
            since.push(dt);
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
        if roll_back.is_none() {
            self.snapshot = saved;
        }
        self.time = end;
        self.frame += 1;
        report.time = self.time;
        report
    }
}

/// Where the smog's clock stands when it steps less often than the grains.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct SmogLag {
    /// Substeps since the smog last stepped, and their time, s.
    pub substeps: u32,
    pub dt: f32,
    /// When the first of them began, s.
    pub since: f64,
}

/// Puts back the state a `Simulation`'s last frame ended with, or says why it cannot
/// (see [`Simulation::step_frame_rolling_back`]).
pub type RollBack<'a> = &'a mut (dyn FnMut(&mut Simulation) -> Result<(), String> + Send);

/// Retries of a substep at half the step before a frame gives up.
const MAX_RETRIES: u32 = 4;

/// What a substep changes, kept to roll it back. Its buffers live as long as the run:
/// taking a fresh copy each frame page-faulted some 25 MB at Throwing's size.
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
    smog_lag: SmogLag,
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
        self.smog_lag = s.smog_lag;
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
        s.smog_lag = self.smog_lag;
    }
}

impl Simulation {
    /// The next substep's length, s, in a frame that ends at `end`, and whether it had to
    /// exceed the CFL number to keep within `max_substeps`.
    fn next_dt(&self, end: f64, frame_dt: f64) -> (f64, bool) {
        let remaining = end - self.time;
        let max_substeps = self.params.time.max_substeps.max(1);
        let min_dt = frame_dt / max_substeps as f64;
        let cfl_dt = step::cfl_dt(self) as f64;
        let mut dt = cfl_dt.max(min_dt);
        // Split what is left evenly rather than end on a sliver of a step.
        if dt >= remaining {
            dt = remaining;
        } else if dt > remaining * 0.5 {
            dt = remaining * 0.5;
        }
        (dt, cfl_dt < min_dt)
    }

    /// Testing hook: the substeps that end with `steps` at one of these values fail once
    /// each, as if they had left a NaN behind, so that the retry can be tested end to end
    /// (`powder run` reads them from `POWDER_FAIL_SUBSTEPS`).
    #[doc(hidden)]
    pub fn fail_substeps(&mut self, steps: &[u64]) {
        self.fail_at.extend_from_slice(steps);
    }

    /// Whether frame, substep count and clock are `at`'s: a roll back reached the frame's
    /// start, not another frame's.
    fn is_at(&self, at: (u32, u64, f64)) -> Result<(), String> {
        let here = (self.frame, self.steps, self.time);
        if here == at {
            Ok(())
        } else {
            Err(format!(
                "it gave frame {} after {} substeps at t = {} s, not frame {} after {} at t = {} s",
                here.0, here.1, here.2, at.0, at.1, at.2
            ))
        }
    }

    /// Whether the substep just taken may stand.
    fn substep_is_good(&mut self) -> bool {
        if let Some(i) = self.fail_at.iter().position(|&s| s == self.steps) {
            self.fail_at.remove(i);
            return false;
        }
        self.is_finite()
    }

    /// Whether every particle and the smog are finite. The particles' masses and the
    /// smog's density are summed into the ledger every substep, where a NaN or an infinity
    /// shows, so only the positions and velocities are scanned, and the smog's velocity.
    pub fn is_finite(&self) -> bool {
        use rayon::prelude::*;
        // By chunks with no early exit inside one, so that the tests vectorise: this ran
        // at 0.45 ms a Throwing substep item by item.
        const CHUNK: usize = 1 << 13;
        let finite = |v: &Vec3| v.x.is_finite() & v.y.is_finite() & v.z.is_finite();
        let vectors = |xs: &[Vec3]| {
            xs.par_chunks(CHUNK)
                .all(|c| c.iter().fold(true, |ok, v| ok & finite(v)))
        };
        let faces = |us: &[f32]| {
            us.par_chunks(CHUNK)
                .all(|c| c.iter().fold(true, |ok, u| ok & u.is_finite()))
        };
        let p = &self.particles;
        self.ledger.total().is_finite()
            && vectors(&p.x)
            && vectors(&p.v)
            && self.smog.vel.iter().all(|f| faces(&f.data))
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
    if p.transition.split_max > crate::transition::MAX_SPLIT {
        return bad(
            "transition.split_max",
            format!(
                "{}: must be at most {}",
                p.transition.split_max,
                crate::transition::MAX_SPLIT
            ),
        );
    }
    if p.smog.step_every == 0 {
        return bad("smog.step_every", "0: must be at least 1".into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{fill_body, BodyFill, Rng};
    use crate::{Kind, Shape};
    use glam::Vec3;

    /// A ball of sand thrown at the wall, with smog around it from the start.
    fn thrown() -> Simulation {
        let mut p = Params::default();
        p.domain.resolution = [16, 16, 16];
        p.domain.cell_size = 0.01;
        let body = BodyFill {
            shape: Shape::Sphere {
                center: Vec3::new(0.05, 0.08, 0.08),
                radius: 0.03,
            },
            kind: Kind::Grain,
            velocity: Vec3::new(3.0, 0.5, 0.0),
            angular_velocity: Vec3::ZERO,
        };
        let m = p.material.grain_mass(0.01);
        let size = p.domain.size();
        let particles = fill_body(&body, 0.01, 8, m, size, &mut Rng::new(3), 0);
        let mut s = Simulation::new(p, vec![], particles).unwrap();
        for c in (0..s.smog.rho.len()).step_by(7) {
            s.smog.add_to_cell(c, 1e-6, Vec3::new(0.5, 0.2, -0.3));
        }
        s
    }

    fn bits(s: &Simulation) -> Vec<u64> {
        let p = &s.particles;
        let f32s = p.x.iter().chain(&p.v).flat_map(|v| v.to_array());
        let c = p.c.iter().flat_map(|c| c.to_cols_array());
        let smog = s.smog.vel.iter().flat_map(|f| f.data.iter().copied());
        let mut out: Vec<u64> = f32s
            .chain(c)
            .chain(smog)
            .map(|v| v.to_bits() as u64)
            .collect();
        out.extend(s.smog.rho.iter().map(|r| r.to_bits()));
        out.extend(s.grid.pressure.iter().map(|p| p.to_bits() as u64));
        out.extend([s.time.to_bits(), s.steps, s.next_id as u64, p.len() as u64]);
        out
    }

    /// Substeps that fail in the middle of a frame, one of them twice, are retried from
    /// the state they started with: the run ends where a run taking the same steps
    /// without failing ends, to the bit.
    #[test]
    fn a_failed_substep_is_retried_from_its_own_start() {
        let (mut a, mut b) = (thrown(), thrown());
        a.step_frame();
        b.step_frame();
        let s0 = a.steps;
        let failures = [s0 + 3, s0 + 3, s0 + 5];
        a.fail_at = failures.to_vec();
        let r = a.step_frame();
        assert_eq!((r.retries, r.failure.as_deref()), (3, None));
        assert!(r.substeps > 6, "{} substeps", r.substeps);
        let frame_dt = 1.0 / b.params.time.fps as f64;
        let end = 2.0 * frame_dt;
        while b.time < end - 1e-9 * frame_dt {
            let (dt, _) = b.next_dt(end, frame_dt);
            let halved = failures.iter().filter(|&&f| f == b.steps + 1).count();
            let dt = dt * 0.5f64.powi(halved as i32);
            step::substep(&mut b, dt as f32);
            b.time += dt;
        }
        b.time = end;
        b.frame += 1;
        assert!(a.smog.mass() > 0.0);
        assert!(bits(&a) == bits(&b), "the retried run differs");
    }

    /// The same failures rolled back from a checkpoint of the frame's start give the bits
    /// of the copy in memory, with the smog stepped every substep or every other one (a
    /// substep that fails mid-lag); the first substep failing too. Without a failure no
    /// copy is held.
    #[test]
    fn a_failed_substep_rolls_back_from_a_checkpoint() {
        for (step_every, offsets) in [(1, &[3, 3, 5][..]), (2, &[1, 4]), (2, &[3])] {
            let (mut a, mut b) = (thrown(), thrown());
            for s in [&mut a, &mut b] {
                s.params.smog.step_every = step_every;
                s.step_frame();
            }
            let failures: Vec<u64> = offsets.iter().map(|&d| a.steps + d).collect();
            let bytes = a.checkpoint(7);
            a.fail_at = failures.clone();
            b.fail_at = failures;
            let mut calls = 0;
            let ra = a.step_frame_rolling_back(&mut |s: &mut Simulation| {
                calls += 1;
                s.restore_checkpoint(&bytes, 7)
                    .map(|_| ())
                    .map_err(|e| e.to_string())
            });
            let rb = b.step_frame();
            let case = format!("step_every {step_every}, failures {offsets:?}");
            assert_eq!(
                (ra.retries, ra.failure.as_deref()),
                (rb.retries, None),
                "{case}"
            );
            assert_eq!(ra.retries as usize, offsets.len(), "{case}");
            assert_eq!(calls, 1, "{case}: the copy serves the later failures");
            assert!(bits(&a) == bits(&b), "{case}: the rolled back run differs");
            assert_eq!(
                a.snapshot.particles.x.capacity(),
                0,
                "{case}: the copy is kept"
            );
            // A frame without failures takes no copy at all.
            a.step_frame_rolling_back(&mut |_: &mut Simulation| Err("not called".into()));
            b.step_frame();
            assert!(bits(&a) == bits(&b), "{case}: the next frame differs");
            assert_eq!(a.snapshot.particles.x.capacity(), 0, "{case}");
        }
    }

    /// Parameters the step cannot honour are refused by name: a fate holds at most 255
    /// dust particles.
    #[test]
    fn params_out_of_range_are_refused() {
        let mut p = Params::default();
        p.transition.split_max = 255;
        assert!(Simulation::new(p.clone(), vec![], Particles::default()).is_ok());
        p.transition.split_max = 256;
        let e = Simulation::new(p.clone(), vec![], Particles::default()).err();
        let e = e.expect("refused").to_string();
        assert!(
            e.contains("transition.split_max") && e.contains("at most 255"),
            "{e}"
        );
        p.transition.split_max = 8;
        p.smog.step_every = 0;
        let e = Simulation::new(p, vec![], Particles::default()).err();
        assert!(e.expect("refused").to_string().contains("smog.step_every"));
    }

    /// A roll back that fails, or that gives another frame's state, fails the frame with
    /// its reason.
    #[test]
    fn a_roll_back_that_fails_fails_the_frame() {
        let mut s = thrown();
        let frame0 = s.checkpoint(7);
        s.step_frame();
        s.fail_at = vec![s.steps + 2];
        let r = s.step_frame_rolling_back(&mut |_: &mut Simulation| Err("the disk is gone".into()));
        let why = r.failure.expect("the frame fails");
        assert!(
            why.contains("could not be restored: the disk is gone"),
            "{why}"
        );
        assert!(s.frame_failed);

        let mut s = thrown();
        s.step_frame();
        s.fail_at = vec![s.steps + 2];
        let r = s.step_frame_rolling_back(&mut |s: &mut Simulation| {
            s.restore_checkpoint(&frame0, 7)
                .map(|_| ())
                .map_err(|e| e.to_string())
        });
        let why = r.failure.expect("the frame fails");
        assert!(
            why.contains("gave frame 0") && why.contains("not frame 1"),
            "{why}"
        );
    }
}
