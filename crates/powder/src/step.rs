//! One substep, in the order of the paper's Algorithm 1 (DESIGN §2).

use crate::boundary;
use crate::forces;
use crate::granular::{self, GranularScratch};
use crate::grid::{self, MacGrid};
use crate::params::Params;
use crate::particles::{Kind, Particles};
use crate::pressure::{self, Projection};
use crate::sampling::Rng;
use crate::sim::{Simulation, SmogLag};
use crate::timing::{timed, StageTimes};
use crate::transfer::{self, P2gScratch, SortScratch};
use crate::transition::{self, Pending, TransitionReport};
use glam::Vec3;
use powder_pressure::{PoissonSolver, SolveStats};
use rayon::prelude::*;

/// Buffers kept across substeps so that a step allocates nothing large.
pub struct Scratch {
    /// Sorted-particle index per cell (`transfer::sort_by_cell`).
    pub cell_start: Vec<u32>,
    pub sort: SortScratch,
    pub p2g: P2gScratch,
    pub projection: Projection,
    pub granular: GranularScratch,
    /// Poisson solver of the smog's own projection (Eq. 13).
    pub smog_solver: PoissonSolver,
    /// The air velocity on the faces, for the smog's drag.
    pub winds: forces::FaceWinds,
    /// Each particle's fate in the transitions.
    pub fates: Vec<transition::Fate>,
    pub pending: Pending,
    /// The cells at the surface, for the wind's exposure test.
    pub surface: transition::SurfaceMask,
}

impl Scratch {
    pub fn new(grid: &MacGrid) -> Self {
        Self {
            cell_start: Vec::new(),
            sort: SortScratch::default(),
            p2g: P2gScratch::new(grid),
            projection: Projection::new(grid),
            granular: GranularScratch::default(),
            smog_solver: PoissonSolver::new(grid.n, grid.pressure_boundary()),
            winds: forces::FaceWinds::default(),
            fates: Vec::new(),
            pending: Pending::default(),
            surface: transition::SurfaceMask::default(),
        }
    }
}

/// Loosest relative residual of the smog's projection. Its density moves by exact fluxes
/// whatever divergence is left, so it needs less than the grains' volume does. Measured on
/// Throwing frames 31-36 against a 1e-6 solve: 1e-3 moves the smog by 1e-5 of its mass
/// (L1) and visible cells by under 7.5e-4 (99th percentile), below an 8-bit pixel. 1e-4
/// moved them by 1.3e-6 and 1.0e-4 but took 11.9 ms a substep to this one's 8.7.
const SMOG_TOLERANCE: f64 = 1e-3;

/// What one substep did.
#[derive(Clone, Copy, Debug, Default)]
pub struct SubstepReport {
    pub pressure: SolveStats,
    pub rigid_groups: u32,
    pub rigid_cells: u32,
    pub smog_pressure: SolveStats,
    /// Particles to smog and dust (`to_smog`, `splits`) and smog to dust (`condensed`).
    pub transitions: TransitionReport,
    pub times: StageTimes,
}

/// Largest stable step, s: the fastest particle moves at most `cfl * dx`, counting the
/// speed gravity adds within the step, so a body at rest still starts slowly: the `dt`
/// with `(|v|max + g dt) dt = cfl dx`.
///
/// The smog's speed does not count (DESIGN §2 says it should): its advection is stable at
/// any step (semi-Lagrangian velocity, density in as many flux passes as its Courant
/// number needs). In Throwing the smog's fastest faces run at about 6 m/s, twice the
/// grains, and counting them would double the substeps for no gain in stability.
pub fn cfl_dt(sim: &Simulation) -> f32 {
    let vmax = sim
        .particles
        .v
        .par_iter()
        .map(|v| v.length())
        .reduce(|| 0.0, f32::max);
    let p = &sim.params;
    stable_dt(p.time.cfl, p.domain.cell_size, p.gravity.length(), vmax)
}

/// [`cfl_dt`] for the fastest speed `vmax` (m/s), cells of `dx` (m) and gravity `g` (m/s^2):
/// the positive root of `g dt^2 + vmax dt - cfl dx = 0`, in the form that does not cancel.
/// Bridson's `dt = cfl dx / (vmax + sqrt(cfl g dx))` (Fluid Simulation for Computer
/// Graphics, §3.3) meets the same bound with room to spare: at Throwing's 2 m/s its steps
/// were 13% shorter than they need be, and its frames took 6 substeps instead of 5.
pub fn stable_dt(cfl: f32, dx: f32, g: f32, vmax: f32) -> f32 {
    let reach = cfl * dx;
    2.0 * reach / (vmax + (vmax * vmax + 4.0 * g * reach).sqrt()).max(1e-6)
}

/// Advances the state by `dt` seconds.
pub fn substep(sim: &mut Simulation, dt: f32) -> SubstepReport {
    let sim_time = sim.time;
    let time = sim_time as f32;
    let Simulation {
        params,
        particles,
        colliders,
        grid,
        smog,
        ledger,
        scratch,
        next_id,
        steps,
        emitter_credit,
        smog_lag,
        ends_frame,
        ..
    } = sim;
    let mut t = StageTimes::default();
    let rho = params.material.density;
    let start = std::time::Instant::now();
    let step_seed = params.seed ^ steps.wrapping_mul(0xD134_2543_DE82_EF95);
    *steps += 1;
    let mut rules = params.transition.clone();
    rules.smog &= params.smog.enabled;
    let transitions_on = rules.enabled && (rules.smog || rules.split);

    // Sources first: emitters add grains (their mass enters the ledger's `initial`).
    ledger.initial += emit(
        params,
        particles,
        emitter_credit,
        next_id,
        step_seed,
        time,
        dt,
    );
    // Alg. 1 line 1: move the solids, advect particles, keep them out of solids, let open
    // sides take them.
    let outflow = timed(&mut t.advect, || {
        if colliders.iter().any(|c| !c.motion.is_static()) {
            grid.rasterise_solids(colliders, time + dt);
        }
        boundary::advect_particles(particles, grid, colliders, time + dt, dt)
    });
    ledger.outflow += outflow;
    // Line 2: external forces: gravity, wind on the particles exposed to air, explosions.
    timed(&mut t.forces, || {
        forces::apply_gravity(particles, params.gravity, dt);
        if params.winds.iter().any(|w| w.active(time)) {
            let exposed = transition::at_surface_each(grid, &particles.x, &mut scratch.surface);
            forces::apply_wind(particles, &params.winds, &exposed, time, dt);
        }
        forces::apply_explosions(particles, &params.explosions, time, dt);
    });
    // Line 3: particles to grid (Eq. 3-4), sorted by cell for a deterministic scatter. The
    // sort leaves `C` in the order before it, where the transfer reads it; line 9 writes it
    // in the new order.
    timed(&mut t.sort, || {
        transfer::sort_by_cell_but_c(particles, grid, &mut scratch.cell_start, &mut scratch.sort)
    });
    timed(&mut t.p2g, || {
        transfer::particles_to_grid_with(
            particles,
            scratch.sort.affine(&particles.c),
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
    // Lines 7-8: relative velocity (Eq. 15), then particles to smog and dust (Eq. 16).
    let mut report = TransitionReport::default();
    scratch.pending.remove.clear();
    if transitions_on {
        report = timed(&mut t.transition, || {
            // The particles have not moved since the sort.
            let cells = Some(&scratch.cell_start[..]);
            let grain_mass = params.material.grain_mass(grid.dx);
            let fates = &mut scratch.fates;
            transition::decide_into(particles, grid, cells, &rules, grain_mass, fates);
            transition::particles_to_smog_and_dust(
                particles,
                fates,
                grid,
                smog,
                &params.material,
                step_seed,
                next_id,
                &mut scratch.pending,
            )
        });
    }
    // Line 9: frictional boundary (Eq. 18), then grid to particles (Eq. 5-6) through the
    // extrapolated faces and walls that the sand may leave.
    timed(&mut t.g2p, || {
        boundary::apply_friction(grid, scratch.granular.groups(), rho, dt);
        boundary::extrapolate_velocity(grid);
        boundary::separate_at_walls(grid);
        transfer::grid_to_particles(particles, grid, &params.solver);
    });
    let mut smog_stats = SolveStats::default();
    // The smog steps over the substeps since it last did: every `step_every`-th, and the
    // frame's last, so that each frame's smog is at the frame's time.
    if smog_lag.substeps == 0 {
        smog_lag.since = sim_time;
    }
    smog_lag.substeps += 1;
    smog_lag.dt += dt;
    let smog_due = smog_lag.substeps >= params.smog.step_every || *ends_frame;
    let (smog_time, smog_dt) = (smog_lag.since as f32, smog_lag.dt);
    if smog_due {
        *smog_lag = SmogLag::default();
    }
    // Air with no smog in it moves nothing that is simulated: skip it, and let it start
    // from rest when smog appears.
    let smog_present = params.smog.enabled && smog.rho.par_iter().any(|&r| r > 0.0);
    if params.smog.enabled && !smog_present {
        smog.vel
            .iter_mut()
            .for_each(|f| f.data.par_iter_mut().for_each(|u| *u = 0.0));
    }
    if smog_present && smog_due {
        let (time, dt) = (smog_time, smog_dt);
        let sp = &params.smog;
        let smog_start = std::time::Instant::now();
        // Lines 10-13: smog velocity (Eq. 13): advection, forces, drag, projection.
        timed(&mut t.smog_velocity, || {
            smog.update_band();
            smog.rest_outside_band();
            scratch.winds.update(&params.winds, grid.n, grid.dx, time);
            if scratch.winds.calm() {
                // The drag towards rest is applied as the advection writes each face.
                smog.advect_velocity_in_still_air(dt, sp.air_drag);
            } else {
                smog.advect_velocity(dt);
                smog.apply_air_drag(sp.air_drag, &scratch.winds, dt);
            }
            for e in params
                .explosions
                .iter()
                .filter(|e| e.time >= time && e.time < time + dt)
            {
                smog.kick(|x| e.kick(x));
            }
            transition::drag_particles(
                particles,
                smog,
                &scratch.cell_start,
                &scratch.pending.remove,
                sp.particle_drag,
                dt,
            );
        });
        smog_stats = timed(&mut t.smog_project, || {
            let s = &params.solver;
            smog.project(
                grid,
                &mut scratch.smog_solver,
                s.pressure_tolerance.max(SMOG_TOLERANCE),
                s.pressure_max_iterations,
            )
        });
        // Smog density (Eq. 14): advection with settling, diffusion, dissipation.
        timed(&mut t.smog_density, || {
            // The band is as `update_band` left it above: only the velocity has changed since.
            ledger.outflow += smog.advect_density_in_band(grid, sp.settling_speed, dt);
            smog.diffuse(grid, sp.diffusion, dt);
            ledger.dissipated += smog.dissipate(sp.dissipation, dt);
        });
        t.smog += smog_start.elapsed().as_secs_f64() * 1e3;
        // Lines 14-15: smog to dust (Eq. 17).
        if rules.enabled {
            let r = timed(&mut t.transition, || {
                transition::smog_to_dust(
                    smog,
                    grid,
                    &rules,
                    &params.material,
                    step_seed,
                    next_id,
                    &mut scratch.pending,
                )
            });
            ledger.dissipated += r.dissipated;
            report.condensed = r.condensed;
            report.mass_from_smog = r.mass_from_smog;
            report.momentum_from_smog = r.momentum_from_smog;
            report.dissipated = r.dissipated;
        }
    }
    // The store changes only now, in particle order.
    if scratch.pending.remove.par_iter().any(|&r| r) {
        let remove = &scratch.pending.remove;
        scratch.sort.remove_marked(particles, remove);
    }
    // New dust is jittered around its source: keep it out of the solids.
    boundary::push_out_of_solids(&mut scratch.pending.spawn, grid, colliders, time + dt);
    particles.append(&mut scratch.pending.spawn);
    ledger.recount(particles);
    ledger.smog = smog.mass();
    t.total = start.elapsed().as_secs_f64() * 1e3;
    SubstepReport {
        pressure: stats,
        rigid_groups: gran.groups,
        rigid_cells: gran.rigid_cells,
        smog_pressure: smog_stats,
        transitions: report,
        times: t,
    }
}

/// Emitters (`[[emitter]]`): each adds grains at its rate while it runs, at seeded random
/// points of its shape. Returns the mass added, kg.
fn emit(
    params: &Params,
    particles: &mut Particles,
    credit: &mut Vec<f64>,
    next_id: &mut u32,
    seed: u64,
    time: f32,
    dt: f32,
) -> f64 {
    if params.emitters.is_empty() {
        return 0.0;
    }
    credit.resize(params.emitters.len(), 0.0);
    let m = params.material.grain_mass(params.domain.cell_size);
    let size = params.domain.size();
    let mut added = 0.0;
    for (e, (em, credit)) in params.emitters.iter().zip(credit.iter_mut()).enumerate() {
        let open = (time + dt).min(em.end) - time.max(em.start);
        if open <= 0.0 {
            continue;
        }
        *credit += em.rate as f64 * open as f64;
        let (lo, hi) = em.shape.bounds();
        let (lo, hi) = (lo.max(Vec3::ZERO), hi.min(size));
        let mut rng = Rng::new(seed ^ (e as u64 + 1).wrapping_mul(0xA24B_AED4_963E_E407));
        // Rejection sampling in the bounds; a shape that samples nothing gives up.
        let mut misses = 0;
        while *credit >= m as f64 && misses < 10_000 {
            let x = lo + (hi - lo) * Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
            if em.shape.sdf(x) >= 0.0 {
                misses += 1;
                continue;
            }
            particles.push(x, em.velocity, m, Kind::Grain, *next_id);
            *next_id += 1;
            *credit -= m as f64;
            added += m as f64;
        }
    }
    added
}

#[cfg(test)]
mod tests {
    use super::stable_dt;

    /// A particle at `vmax` that gravity speeds up through the whole step moves `cfl`
    /// cells, no more and hardly less, at any CFL number (with `sqrt(g dx)` alone, at CFL
    /// 5 a body at rest would fall 25 cells in its first step).
    #[test]
    fn the_step_keeps_gravitys_gain_within_the_cfl_number() {
        let g = 9.81;
        for cfl in [0.25f32, 0.5, 1.0, 2.0, 5.0] {
            for dx in [0.002f32, 0.0078125, 0.015625, 0.05] {
                for vmax in [0.0f32, 0.1, 1.0, 3.0, 10.0, 50.0] {
                    let dt = stable_dt(cfl, dx, g, vmax);
                    let travel = dt * (vmax + g * dt);
                    assert!(
                        travel <= cfl * dx * (1.0 + 1e-5),
                        "cfl {cfl}, dx {dx}, vmax {vmax}: {} cells",
                        travel / dx
                    );
                    // And no needlessly short step.
                    assert!(
                        travel >= cfl * dx * (1.0 - 1e-5),
                        "cfl {cfl}, dx {dx}, vmax {vmax}: {} cells",
                        travel / dx
                    );
                }
            }
        }
    }
}
