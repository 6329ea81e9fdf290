//! `powder bench`: the paper's Throwing size (64^3 cells, 240k grains), timed per stage.
//!
//! A box of grains (30000 cells at 8 per cell) starts at mid-height and is thrown
//! sideways, so within a few frames it flies, hits a wall and the floor, and spreads: every
//! stage gets work. The output is plain text for BENCHMARKS.md.

use crate::{set_threads, transfer_name, BenchArgs, Failure};
use powder::{BodyFill, Kind, Params, Shape, Simulation, StageTimes, Vec3};
use powder_scene::Scene;
use std::time::Instant;

/// The benchmark scene: `quick` is 32^3 cells and 30k grains.
pub fn scene(quick: bool, frames: u32) -> Scene {
    let mut params = Params::default();
    let dx = 0.01;
    params.domain.cell_size = dx;
    // Box sides in cells; whole cells so that the grain count is exact.
    let (n, lo, cells) = if quick {
        (32, [9.0, 11.0, 4.0], [15.0, 10.0, 25.0])
    } else {
        (64, [17.0, 20.0, 12.0], [30.0, 25.0, 40.0])
    };
    params.domain.resolution = [n, n, n];
    let min = Vec3::from_array(lo) * dx;
    let max = (Vec3::from_array(lo) + Vec3::from_array(cells)) * dx;
    Scene {
        name: if quick { "bench-quick" } else { "bench" }.into(),
        params,
        frames,
        bodies: vec![BodyFill {
            shape: Shape::Box { min, max },
            kind: Kind::Grain,
            velocity: Vec3::new(2.0, 0.5, 0.0),
            angular_velocity: Vec3::ZERO,
        }],
        colliders: Vec::new(),
        camera: None,
        written_shapes: Vec::new(),
    }
}

/// Peak resident memory of this process, MiB (Linux's VmHWM).
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// One row of the table.
struct Row {
    ms_frame: f64,
    substeps: f64,
    ms_substep: f64,
    stages: [f64; 10],
    iterations: f64,
    particles: f64,
}

fn stages(t: &StageTimes) -> [f64; 10] {
    [
        t.advect,
        t.forces,
        t.sort,
        t.p2g,
        t.label,
        t.pressure,
        t.granular,
        t.g2p,
        t.transition,
        t.smog,
    ]
}

const HEADER: &str = "frame substeps ms/frame ms/substep | advect forces   sort    p2g  label pressure granular    g2p  trans   smog | p-iter/sub particles";

fn print_row(label: &str, r: &Row) {
    let s = r.stages;
    println!(
        "{label:>5} {:>8.1} {:>8.1} {:>10.2} | {:>6.2} {:>6.2} {:>6.2} {:>6.2} {:>6.2} {:>8.2} {:>8.2} {:>6.2} {:>6.2} {:>6.2} | {:>10.1} {:>9.0}",
        r.substeps, r.ms_frame, r.ms_substep, s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8], s[9], r.iterations, r.particles
    );
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => 0.0,
        _ if n % 2 == 1 => v[n / 2],
        _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

pub fn bench(args: &BenchArgs) -> Result<(), Failure> {
    set_threads(args.threads)?;
    let frames = args.frames.unwrap_or(if args.quick { 3 } else { 10 });
    let scene = scene(args.quick, frames);
    let particles = scene.particles();
    let n = scene.params.domain.resolution;
    println!(
        "powder bench{}: {}x{}x{} cells of {} m, {} grains ({} per cell) thrown at {:?} m/s, {:?} transfer, {} threads, {} frames at {} fps",
        if args.quick { " --quick" } else { "" },
        n[0],
        n[1],
        n[2],
        scene.params.domain.cell_size,
        particles.len(),
        scene.params.material.particles_per_cell,
        scene.bodies[0].velocity.to_array(),
        transfer_name(scene.params.solver.transfer),
        rayon::current_num_threads(),
        frames,
        scene.params.time.fps
    );
    let setup = Instant::now();
    let mut sim = Simulation::new(scene.params.clone(), scene.colliders.clone(), particles)
        .map_err(|e| Failure::Run(format!("cannot set up the benchmark: {e}")))?;
    println!(
        "setup {:.1} ms; stage columns are ms per substep",
        setup.elapsed().as_secs_f64() * 1e3
    );
    println!("{HEADER}");
    let mut rows = Vec::new();
    for _ in 0..frames {
        let t = Instant::now();
        let r = sim.step_frame();
        let ms_frame = t.elapsed().as_secs_f64() * 1e3;
        let sub = r.substeps.max(1) as f64;
        let row = Row {
            ms_frame,
            substeps: r.substeps as f64,
            ms_substep: ms_frame / sub,
            stages: stages(&r.stage_ms.scaled(1.0 / sub)),
            iterations: r.pressure_iterations as f64 / sub,
            particles: sim.particles.len() as f64,
        };
        print_row(&r.frame.to_string(), &row);
        rows.push(row);
    }
    let col = |f: &dyn Fn(&Row) -> f64| median(rows.iter().map(f).collect());
    let mut med_stages = [0.0; 10];
    for (i, m) in med_stages.iter_mut().enumerate() {
        *m = col(&|r: &Row| r.stages[i]);
    }
    let med = Row {
        ms_frame: col(&|r: &Row| r.ms_frame),
        substeps: col(&|r: &Row| r.substeps),
        ms_substep: col(&|r: &Row| r.ms_substep),
        stages: med_stages,
        iterations: col(&|r: &Row| r.iterations),
        particles: col(&|r: &Row| r.particles),
    };
    print_row("med", &med);
    let total_ms: f64 = rows.iter().map(|r| r.ms_frame).sum();
    let total_sub: f64 = rows.iter().map(|r| r.substeps).sum();
    println!(
        "total {:.1} s for {} substeps: {:.2} ms per substep overall",
        total_ms / 1e3,
        total_sub,
        total_ms / total_sub.max(1.0)
    );
    match peak_rss_mib() {
        Some(m) => println!("peak RSS {m:.1} MiB"),
        None => println!("peak RSS n/a"),
    }
    Ok(())
}
