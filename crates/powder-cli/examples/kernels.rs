//! CPU time of single kernels on a saved state: for A/B work on one stage without the
//! noise of a whole run (the host's speed drifts by a third within minutes; CPU time at
//! one thread drifts far less).
//!
//! ```text
//! powder run scenes/throwing.toml --frames 12 --out /tmp/ck
//! RAYON_NUM_THREADS=1 cargo run --release -p powder-cli --example kernels -- \
//!     scenes/throwing.toml /tmp/ck/checkpoint.bin [KERNEL]
//! ```
//!
//! Prints the best of 10 runs (`KERNEL_RUNS`) of each kernel (or of `KERNEL` alone), in CPU ms
//! (wall-clock ms with `KERNEL_WALL` set, for thread scaling). The smog kernels start from
//! the checkpoint's state each time (`rebuild` is `project` on a solver that last solved on
//! other cells, so that it rebuilds; `smog-to-dust` condenses it as the step does); the
//! grain stages (`advect`, `sort`, `p2g`, `pressure`, `pressure-warm`, `granular`,
//! `friction`, `extrapolate`, `decide`, `g2p`) run after one substep, so that the grid
//! holds that substep's velocities (`sort` on its particles advected once more, as the
//! next substep sorts them). `pressure` starts each run
//! from a fresh solver, as a substep whose cells changed does; `pressure-warm` keeps the
//! projection's buffers between runs, as the step does (its solver rebuilds each run all the
//! same, since every run starts on other cells than the last one ended on).

use powder::smog::SmogField;
use powder::Simulation;
use powder_scene::Scene;
use std::error::Error;
use std::path::Path;

/// Runs per kernel; `KERNEL_RUNS` sets more, for a profiler to see the kernel above the
/// setup.
fn runs() -> usize {
    std::env::var("KERNEL_RUNS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(10)
}

/// CPU time of the whole process, ms (all threads); with `KERNEL_WALL` set, wall-clock ms
/// instead (CPU time adds up the threads, so it cannot show a speed-up from them).
fn cpu_ms() -> f64 {
    if std::env::var_os("KERNEL_WALL").is_some() {
        use std::sync::OnceLock;
        static T0: OnceLock<std::time::Instant> = OnceLock::new();
        return T0
            .get_or_init(std::time::Instant::now)
            .elapsed()
            .as_secs_f64()
            * 1e3;
    }
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid timespec for the call to write.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 * 1e3 + t.tv_nsec as f64 * 1e-6
}

/// Best CPU time of `runs()` calls of `f`, each on a fresh `setup()`.
fn best<S>(setup: impl Fn() -> S, mut f: impl FnMut(&mut S)) -> f64 {
    (0..runs())
        .map(|_| {
            let mut s = setup();
            let t0 = cpu_ms();
            f(&mut s);
            let t = cpu_ms() - t0;
            std::hint::black_box(s);
            t
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() -> Result<(), Box<dyn Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(scene_path), Some(checkpoint)) = (args.get(1), args.get(2)) else {
        return Err("usage: kernels SCENE CHECKPOINT [KERNEL]".into());
    };
    let only = args.get(3).map(String::as_str);
    let scene = Scene::from_file(Path::new(scene_path))?;
    let mut sim = Simulation::new(
        scene.params.clone(),
        scene.colliders.clone(),
        scene.particles(),
    )?;
    // The hash `powder run` gives a checkpoint (its `scene_hash`).
    let mut resolved = scene.clone();
    resolved.frames = 0;
    let hash = powder::checkpoint::hash64(resolved.identity_toml().as_bytes());
    sim.restore_checkpoint(&std::fs::read(checkpoint)?, hash)?;
    let dt = powder::step::cfl_dt(&sim);
    let sp = sim.params.smog.clone();
    let grid = sim.grid.clone();
    let mut base = sim.smog.clone();
    base.update_band();
    base.rest_outside_band();
    // The step keeps its scratch for the run: size it once, so that no run times the first
    // touch of its buffers (page faults, up to 8 of 19 ms of Interaction 2's velocity
    // advection while the allocator still maps fresh pages). The two kernels change only
    // the fields put back.
    let (vel, rho) = (base.vel.clone(), base.rho.clone());
    base.advect_velocity(dt);
    base.diffuse(&grid, sp.diffusion, dt);
    (base.vel, base.rho) = (vel, rho);
    let smog = || base.clone();
    let count = |f: &dyn Fn(usize) -> bool| (0..base.rho.len()).filter(|&c| f(c)).count();
    println!(
        "{} particles; smog: {} cells in the band, {} above the quiet density, region {:?}",
        sim.particles.len(),
        count(&|c| base.band[c]),
        count(&|c| base.rho[c] > powder::smog::QUIET_DENSITY),
        base.region
    );
    let mut solver = powder_pressure::PoissonSolver::new(grid.n, grid.pressure_boundary());
    // `rebuild`: `project` with a solver that last solved on the next substep's band, so
    // that every run includes the hierarchy's rebuild, as in a real substep.
    let mut next = smog();
    next.advect_density(&grid, sp.settling_speed, dt);
    next.update_band();
    next.rest_outside_band();
    let other = std::cell::RefCell::new(powder_pressure::PoissonSolver::new(
        grid.n,
        grid.pressure_boundary(),
    ));
    type Kernel<'a> = Box<dyn FnMut() -> f64 + 'a>;
    let mut kernels: Vec<(&str, Kernel)> = vec![
        ("band", Box::new(|| best(smog, SmogField::update_band))),
        (
            "advect-velocity",
            Box::new(|| best(smog, |s| s.advect_velocity(dt))),
        ),
        (
            "advect-drag",
            Box::new(|| best(smog, |s| s.advect_velocity_in_still_air(dt, sp.air_drag))),
        ),
        (
            "project",
            Box::new(|| {
                best(smog, |s| {
                    s.project(&grid, &mut solver, 1e-4, 200);
                })
            }),
        ),
        (
            "rebuild",
            Box::new(|| {
                best(
                    || {
                        next.clone()
                            .project(&grid, &mut other.borrow_mut(), 1e-4, 200);
                        smog()
                    },
                    |s| {
                        s.project(&grid, &mut other.borrow_mut(), 1e-4, 200);
                    },
                )
            }),
        ),
        (
            "advect-density",
            Box::new(|| {
                best(smog, |s| {
                    s.advect_density(&grid, sp.settling_speed, dt);
                })
            }),
        ),
        (
            "diffuse",
            Box::new(|| best(smog, |s| s.diffuse(&grid, sp.diffusion, dt))),
        ),
        (
            "smog-to-dust",
            Box::new(|| {
                let (rules, material) = (&sim.params.transition, &sim.params.material);
                best(smog, |s| {
                    let (mut id, mut pending) = (0, powder::transition::Pending::default());
                    let r = powder::transition::smog_to_dust(
                        s,
                        &grid,
                        rules,
                        material,
                        1,
                        &mut id,
                        &mut pending,
                    );
                    std::hint::black_box((r, pending));
                })
            }),
        ),
    ];
    for (name, kernel) in &mut kernels {
        if only.is_none_or(|o| o == *name) {
            println!("{name:>16}: {:8.2} ms", kernel());
        }
    }
    drop(kernels);
    let grain_kernels = [
        "advect",
        "decide",
        "g2p",
        "sort",
        "p2g",
        "p2g-moved",
        "pressure",
        "pressure-warm",
        "granular",
        "friction",
        "extrapolate",
    ];
    if only.is_none_or(|o| grain_kernels.contains(&o)) {
        powder::step::substep(&mut sim, dt);
        grain_stages(&sim, dt, only);
    }
    Ok(())
}

/// The grain stages of one substep, each from the state the stage before it left.
fn grain_stages(sim: &Simulation, dt: f32, only: Option<&str>) {
    use powder::transfer::{self, P2gScratch, SortScratch};
    let want = |k: &str| only.is_none_or(|o| o == k);
    let report = |k: &str, t: f64| println!("{k:>16}: {t:8.2} ms");
    // The grain stages' grid passes cover one run per row, from its first Material cell to
    // its last: scattered dust makes the runs longer than the cells (BENCHMARKS, session 19).
    let g = &sim.grid;
    println!(
        "grains: {} Material cells, {} in their runs",
        g.label
            .iter()
            .filter(|&&l| l == powder::grid::Label::Fluid)
            .count(),
        g.material.cells().count()
    );
    if want("advect") {
        // Alg. 1 line 1 of the next substep, on this one's particles and solids.
        let time = sim.time as f32;
        let t = best(
            || sim.particles.clone(),
            |p| {
                std::hint::black_box(powder::boundary::advect_particles(
                    p,
                    &sim.grid,
                    &sim.colliders,
                    time + dt,
                    dt,
                ));
            },
        );
        report("advect", t);
    }
    let mut particles = sim.particles.clone();
    let mut grid = sim.grid.clone();
    let (mut cell_start, mut sort) = (Vec::new(), SortScratch::default());
    if want("sort") {
        // As the next substep meets them: advected from this one's sorted order (a sorted
        // store would skip the permutation).
        let time = sim.time as f32;
        let t = best(
            || {
                let mut p = sim.particles.clone();
                powder::boundary::advect_particles(
                    &mut p,
                    &sim.grid,
                    &sim.colliders,
                    time + dt,
                    dt,
                );
                p
            },
            // The step's: `C` stays for the transfer to read through the order.
            |p| transfer::sort_by_cell_but_c(p, &grid, &mut cell_start, &mut sort),
        );
        report("sort", t);
    }
    transfer::sort_by_cell_but_c(&mut particles, &grid, &mut cell_start, &mut sort);
    let kind = sim.params.solver.transfer;
    let mut p2g = P2gScratch::new(&grid);
    let c = sort.affine(&particles.c);
    transfer::particles_to_grid_with(&particles, &c, &mut grid, &cell_start, kind, &mut p2g);
    if want("p2g") {
        let t = best(
            || (),
            |_| {
                let g = &mut grid;
                transfer::particles_to_grid_with(&particles, &c, g, &cell_start, kind, &mut p2g)
            },
        );
        report("p2g", t);
    }
    if want("p2g-moved") {
        // After a sort that moved the particles (as advected from this substep's order),
        // `C` read through its order, as the step does.
        let time = sim.time as f32;
        let mut moved = sim.particles.clone();
        powder::boundary::advect_particles(&mut moved, &sim.grid, &sim.colliders, time + dt, dt);
        let (mut start, mut sort) = (Vec::new(), SortScratch::default());
        transfer::sort_by_cell_but_c(&mut moved, &grid, &mut start, &mut sort);
        let c = sort.affine(&moved.c);
        let mut g = grid.clone();
        let t = best(
            || (),
            |_| transfer::particles_to_grid_with(&moved, &c, &mut g, &start, kind, &mut p2g),
        );
        report("p2g-moved", t);
        // The same with `C` moved by the sort, read in order.
        let mut sorted = moved.clone();
        sorted.c = (0..moved.len()).map(&c).collect();
        let t = best(
            || (),
            |_| transfer::particles_to_grid(&sorted, &mut g, &start, kind, &mut p2g),
        );
        report("p2g-in-order", t);
    }
    powder::grid::label_cells(&mut grid, &cell_start);
    powder::boundary::enforce_solid_faces(&mut grid);
    let (rho, s) = (sim.params.material.density, &sim.params.solver);
    let project = |g: &mut powder::grid::MacGrid| {
        let mut proj = powder::pressure::Projection::new(g);
        let tol = (s.pressure_tolerance, s.pressure_max_iterations);
        // On a worker, as the step runs it.
        rayon::scope(|_| powder::pressure::project(g, &mut proj, rho, dt, tol.0, tol.1))
    };
    if want("pressure") {
        let t = best(
            || grid.clone(),
            |g| {
                std::hint::black_box(project(g));
            },
        );
        report("pressure", t);
    }
    if want("pressure-warm") {
        // As a substep runs it: the projection's buffers kept from the last substep.
        let mut proj = powder::pressure::Projection::new(&grid);
        let tol = (s.pressure_tolerance, s.pressure_max_iterations);
        let t = best(
            || grid.clone(),
            |g| {
                std::hint::black_box(rayon::scope(|_| {
                    powder::pressure::project(g, &mut proj, rho, dt, tol.0, tol.1)
                }));
            },
        );
        report("pressure-warm", t);
    }
    project(&mut grid);
    let material = &sim.params.material;
    // The scratch as a substep finds it: sized, and set by the last substep (here this
    // one's cells) for `apply` to clear.
    let mut granular = powder::granular::GranularScratch::default();
    powder::granular::apply(&mut grid.clone(), &mut granular, material, dt);
    if want("granular") {
        let t = best(
            || (grid.clone(), granular.clone()),
            |(g, scratch)| {
                std::hint::black_box(powder::granular::apply(g, scratch, material, dt));
            },
        );
        report("granular", t);
    }
    powder::granular::apply(&mut grid, &mut granular, material, dt);
    if want("friction") {
        let t = best(
            || grid.clone(),
            |g| powder::boundary::apply_friction(g, granular.groups(), rho, dt),
        );
        report("friction", t);
    }
    powder::boundary::apply_friction(&mut grid, granular.groups(), rho, dt);
    if want("extrapolate") {
        let t = best(|| grid.clone(), powder::boundary::extrapolate_velocity);
        report("extrapolate", t);
    }
    let rules = sim.params.transition.clone();
    let grain_mass = sim.params.material.grain_mass(sim.grid.dx);
    let (particles, grid, solver) = (&sim.particles, &sim.grid, &sim.params.solver);
    if want("decide") {
        // Sorted, with the sort's cells, as the step decides on them.
        let (mut sorted, mut cells) = (particles.clone(), Vec::new());
        transfer::sort_by_cell_with(&mut sorted, grid, &mut cells, &mut SortScratch::default());
        // Into the step's kept buffer.
        let mut fates = Vec::new();
        let t = best(
            || (),
            |_| {
                powder::transition::decide_into(
                    &sorted,
                    grid,
                    Some(&cells),
                    &rules,
                    grain_mass,
                    &mut fates,
                );
                std::hint::black_box(&fates);
            },
        );
        report("decide", t);
    }
    if want("g2p") {
        let t = best(
            || particles.clone(),
            |p| powder::transfer::grid_to_particles(p, grid, solver),
        );
        report("g2p", t);
    }
}
