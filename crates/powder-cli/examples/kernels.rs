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
//! Prints the best of 10 runs of each kernel (or of `KERNEL` alone), in CPU ms. The smog
//! kernels start from the checkpoint's state each time; `decide` and `g2p` run after one
//! substep, so that the grid holds that substep's velocities.

use powder::smog::SmogField;
use powder::Simulation;
use powder_scene::Scene;
use std::error::Error;
use std::path::Path;

const RUNS: usize = 10;

/// CPU time of the whole process, ms (all threads).
fn cpu_ms() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid timespec for the call to write.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 * 1e3 + t.tv_nsec as f64 * 1e-6
}

/// Best CPU time of `RUNS` calls of `f`, each on a fresh `setup()`.
fn best<S>(setup: impl Fn() -> S, mut f: impl FnMut(&mut S)) -> f64 {
    (0..RUNS)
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
    // The hash `powder run` gives a checkpoint: the resolved scene without its length.
    let mut resolved = scene.clone();
    resolved.frames = 0;
    let hash = powder::checkpoint::hash64(resolved.resolved_toml().as_bytes());
    sim.restore_checkpoint(&std::fs::read(checkpoint)?, hash)?;
    let dt = powder::step::cfl_dt(&sim);
    let sp = sim.params.smog.clone();
    let grid = sim.grid.clone();
    let mut base = sim.smog.clone();
    base.update_band();
    base.rest_outside_band();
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
    type Kernel<'a> = Box<dyn FnMut() -> f64 + 'a>;
    let mut kernels: Vec<(&str, Kernel)> = vec![
        ("band", Box::new(|| best(smog, SmogField::update_band))),
        (
            "advect-velocity",
            Box::new(|| best(smog, |s| s.advect_velocity(dt))),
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
    ];
    for (name, kernel) in &mut kernels {
        if only.is_none_or(|o| o == *name) {
            println!("{name:>16}: {:8.2} ms", kernel());
        }
    }
    drop(kernels);
    if only.is_none_or(|o| o == "decide" || o == "g2p") {
        powder::step::substep(&mut sim, dt);
        let rules = sim.params.transition.clone();
        let grain_mass = sim.params.material.grain_mass(sim.grid.dx);
        let (particles, grid, solver) = (&sim.particles, &sim.grid, &sim.params.solver);
        if only.is_none_or(|o| o == "decide") {
            let t = best(
                || (),
                |_| {
                    std::hint::black_box(powder::transition::decide(
                        particles, grid, &rules, grain_mass,
                    ));
                },
            );
            println!("{:>16}: {t:8.2} ms", "decide");
        }
        if only.is_none_or(|o| o == "g2p") {
            let t = best(
                || particles.clone(),
                |p| powder::transfer::grid_to_particles(p, grid, solver),
            );
            println!("{:>16}: {t:8.2} ms", "g2p");
        }
    }
    Ok(())
}
