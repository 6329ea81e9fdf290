//! `powder bench`: time scenes per stage, against the paper's Table 1 (issue 6).
//!
//! Without a scene it runs a built-in throw in this process and prints every frame. With
//! scene files (or `--table1`, `--scaling`, `--resolution`) it runs each scene in a child
//! process of this binary (`bench --one`, one JSON line out), so that the peak RSS it
//! reports is that scene's alone, and prints one row per scene.

use crate::machine::{triad_gbps, Machine, TRIAD_LEN};
use crate::{set_threads, transfer_name, BenchArgs, Failure};
use powder::{BodyFill, Kind, Params, Shape, Simulation, StageTimes, Vec3};
use powder_scene::Scene;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

/// Table 1 of the paper: ms per frame on a GTX 1070, keyed by scene name (= file stem).
pub const TABLE1: [(&str, f64); 6] = [
    ("throwing", 87.63),
    ("sandstorm", 67.36),
    ("interaction1", 163.17),
    ("interaction2", 83.46),
    ("interaction3", 131.88),
    ("explosion", 187.09),
];

// The bars of issue 6 (the ms/frame one as BENCHMARKS.md states it).
const BAR_THROWING_MS: f64 = 250.0;
const BAR_THROWING_SUBSTEP_MS: f64 = 35.0;
/// Every Table 1 scene within this factor of the paper's ms/frame.
const BAR_PAPER_RATIO: f64 = 3.0;
const BAR_BYTES_PER_PARTICLE: f64 = 100.0;
const BAR_EXPLOSION_RSS: f64 = 1024.0 * 1024.0 * 1024.0;
const BAR_LINEAR: f64 = 0.2;
const BAR_SPEEDUP: f64 = 1.8;

/// Frames a scene file runs without `--frames`: enough for the window 10-40.
const SCENE_FRAMES: u32 = 40;

/// The step's stages, then the three parts of `smog` (velocity, projection, density).
const STAGES: usize = 13;
const STAGE_NAMES: [&str; STAGES] = [
    "advect", "forces", "sort", "p2g", "label", "pressure", "granular", "g2p", "trans", "smog",
    "smog-vel", "smog-prj", "smog-den",
];

pub fn paper_ms(scene: &str) -> Option<f64> {
    TABLE1.iter().find(|(n, _)| *n == scene).map(|(_, ms)| *ms)
}

/// The built-in scene: 64^3 cells and 240k grains, or with `quick` 32^3 and 30k.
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

/// Peak resident memory of this process, bytes (Linux's VmHWM).
fn peak_rss() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// The 1-minute load average: the timings mean little when it exceeds the cores.
fn load_average() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// ms per stage in `STAGE_NAMES` order.
fn stage_array(t: &StageTimes) -> [f64; STAGES] {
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
        t.smog_velocity,
        t.smog_project,
        t.smog_density,
    ]
}

/// One frame as measured.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FrameRow {
    pub frame: u32,
    /// Wall clock of `step_frame`, ms.
    pub ms: f64,
    pub substeps: u32,
    pub pressure_iterations: u32,
    pub pressure_iterations_max: u32,
    pub pressure_unconverged: u32,
    pub smog_pressure_iterations: u32,
    pub retries: u32,
    pub cfl_violations: u32,
    /// After the frame.
    pub particles: usize,
    /// Summed over the substeps.
    pub stage_ms: StageTimes,
}

/// One scene's run: what `bench --one` prints as one JSON line.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Record {
    pub scene: String,
    pub file: String,
    pub grid: [usize; 3],
    pub cell_size: f32,
    pub particles_per_cell: u32,
    pub threads: usize,
    pub fps: f32,
    pub cfl: f32,
    pub transfer: String,
    pub smog: bool,
    /// `smog.step_every`.
    pub smog_step_every: u32,
    pub transitions: bool,
    /// Sampling the bodies and `Simulation::new`, ms.
    pub setup_ms: f64,
    pub particles_start: usize,
    /// VmHWM at the end of the run, bytes.
    pub peak_rss_bytes: Option<u64>,
    /// Why the run stopped early, if it did.
    pub failure: Option<String>,
    pub frames: Vec<FrameRow>,
}

/// Runs `scene` for `frames` frames, calling `each` after every frame.
fn measure(
    scene: &Scene,
    file: &str,
    frames: u32,
    mut each: impl FnMut(&FrameRow),
) -> Result<Record, Failure> {
    let setup = Instant::now();
    let particles = scene.particles();
    let particles_start = particles.len();
    let mut sim = Simulation::new(scene.params.clone(), scene.colliders.clone(), particles)
        .map_err(|e| Failure::Input(format!("{file}: {e}")))?;
    let setup_ms = setup.elapsed().as_secs_f64() * 1e3;
    let p = &scene.params;
    let mut rec = Record {
        scene: scene.name.clone(),
        file: file.to_owned(),
        grid: p.domain.resolution,
        cell_size: p.domain.cell_size,
        particles_per_cell: p.material.particles_per_cell,
        threads: rayon::current_num_threads(),
        fps: p.time.fps,
        cfl: p.time.cfl,
        transfer: transfer_name(p.solver.transfer).into(),
        smog: p.smog.enabled,
        smog_step_every: p.smog.step_every,
        transitions: p.transition.enabled,
        setup_ms,
        particles_start,
        peak_rss_bytes: None,
        failure: None,
        frames: Vec::new(),
    };
    let checkpoint = ScratchCheckpoint::new();
    checkpoint.write(&sim)?;
    for _ in 0..frames {
        let t = Instant::now();
        let r = sim.step_frame_rolling_back(&mut |sim: &mut Simulation| checkpoint.restore(sim));
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if let Some(why) = r.failure {
            rec.failure = Some(format!("frame {}: {why}", r.frame));
            break;
        }
        let row = FrameRow {
            frame: r.frame,
            ms,
            substeps: r.substeps,
            pressure_iterations: r.pressure_iterations,
            pressure_iterations_max: r.pressure_iterations_max,
            pressure_unconverged: r.pressure_unconverged,
            smog_pressure_iterations: r.smog_pressure_iterations,
            retries: r.retries,
            cfl_violations: r.cfl_violations,
            particles: sim.particles.len(),
            stage_ms: r.stage_ms,
        };
        each(&row);
        rec.frames.push(row);
        checkpoint.write(&sim)?;
    }
    rec.peak_rss_bytes = peak_rss();
    Ok(rec)
}

/// A checkpoint of the frame's start in a scratch file, written (untimed) before each
/// frame, which rolls back from it as `powder run`'s frames do from theirs: so the peak
/// RSS is that of a run, which holds no copy of the state in memory. Removed when dropped.
struct ScratchCheckpoint(PathBuf);

impl ScratchCheckpoint {
    fn new() -> Self {
        let name = format!("powder-bench-{}.checkpoint", std::process::id());
        Self(std::env::temp_dir().join(name))
    }

    fn write(&self, sim: &Simulation) -> Result<(), Failure> {
        use std::io::Write;
        let fail = |e: std::io::Error| {
            Failure::Run(format!(
                "cannot write `{}`: {e}; the benchmark rolls failed substeps back from this checkpoint, as runs do from theirs: set TMPDIR to a writable folder with room",
                self.0.display()
            ))
        };
        let file = std::fs::File::create(&self.0).map_err(fail)?;
        let mut w = std::io::BufWriter::with_capacity(1 << 20, file);
        sim.write_checkpoint(0, &mut w).map_err(fail)?;
        w.flush().map_err(fail)
    }

    fn restore(&self, sim: &mut Simulation) -> Result<(), String> {
        let at = |e: &dyn std::fmt::Display| format!("`{}`: {e}", self.0.display());
        let mut file = std::fs::File::open(&self.0).map_err(|e| at(&e))?;
        let len = file.metadata().map_err(|e| at(&e))?.len();
        sim.restore_checkpoint_from(&mut file, len, 0)
            .map(|_| ())
            .map_err(|e| at(&e))
    }
}

impl Drop for ScratchCheckpoint {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// A record reduced over its frame window.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Frames the figures cover, inclusive.
    pub from: u32,
    pub to: u32,
    /// The asked-for window was not (wholly) run, so it was clipped.
    pub clipped: bool,
    pub ms_frame_median: f64,
    pub substeps_mean: f64,
    pub ms_substep: f64,
    /// Mean ms per substep and per frame, `STAGE_NAMES` order.
    pub stage_ms_substep: [f64; STAGES],
    pub stage_ms_frame: [f64; STAGES],
    pub pressure_it_mean: f64,
    pub pressure_it_max: u32,
    pub smog_it_mean: f64,
    pub particles_start: usize,
    pub particles_end: usize,
    pub particles_max: usize,
    pub peak_rss_bytes: Option<u64>,
    pub bytes_per_particle: Option<f64>,
    /// ms of frames 1 and 2, as far as they ran: the start-up cost.
    pub first_ms: Vec<f64>,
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

/// Frames `from..=to` of `rec`, or all of them where none of that window ran.
fn window(rec: &Record, from: u32, to: u32) -> (&[FrameRow], bool) {
    let ran = rec.frames.len() as u32;
    let (a, b) = (from, to.min(ran));
    if a <= b {
        (&rec.frames[a as usize - 1..b as usize], b < to)
    } else {
        (&rec.frames[..], true)
    }
}

pub fn summarise(rec: &Record, from: u32, to: u32) -> Option<Summary> {
    let (w, clipped) = window(rec, from, to);
    let (first, last) = (w.first()?, w.last()?);
    let n = w.len() as f64;
    let sub: f64 = w.iter().map(|f| f.substeps as f64).sum::<f64>().max(1.0);
    let mut stages = [0.0; STAGES];
    for f in w {
        for (s, v) in stages.iter_mut().zip(stage_array(&f.stage_ms)) {
            *s += v;
        }
    }
    let particles_max = rec
        .frames
        .iter()
        .map(|f| f.particles)
        .chain([rec.particles_start])
        .max()
        .unwrap_or(0);
    let sum = |g: &dyn Fn(&FrameRow) -> f64| w.iter().map(g).sum::<f64>();
    Some(Summary {
        from: first.frame,
        to: last.frame,
        clipped,
        ms_frame_median: median(w.iter().map(|f| f.ms).collect()),
        substeps_mean: sub / n,
        ms_substep: sum(&|f| f.ms) / sub,
        stage_ms_substep: stages.map(|s| s / sub),
        stage_ms_frame: stages.map(|s| s / n),
        pressure_it_mean: sum(&|f| f.pressure_iterations as f64) / sub,
        pressure_it_max: w.iter().map(|f| f.pressure_iterations_max).max()?,
        smog_it_mean: sum(&|f| f.smog_pressure_iterations as f64) / sub,
        particles_start: rec.particles_start,
        particles_end: rec
            .frames
            .last()
            .map_or(rec.particles_start, |f| f.particles),
        particles_max,
        peak_rss_bytes: rec.peak_rss_bytes,
        bytes_per_particle: rec
            .peak_rss_bytes
            .filter(|_| particles_max > 0)
            .map(|b| b as f64 / particles_max as f64),
        first_ms: rec.frames.iter().take(2).map(|f| f.ms).collect(),
    })
}

/// The frames the medians cover, inclusive, from 1.
#[derive(Clone, Copy)]
struct Window {
    from: u32,
    to: u32,
}

impl Window {
    /// `--from`/`--to`, else frames 10-40 (issue 6), or for the built-in scene all frames.
    fn of(args: &BenchArgs, builtin_frames: Option<u32>) -> Window {
        let (a, b) = builtin_frames.map_or((10, 40), |n| (1, n));
        let from = args.from.unwrap_or(a);
        Window {
            from,
            to: args.to.unwrap_or(b.max(from)),
        }
    }
}

pub fn bench(args: &BenchArgs) -> Result<(), Failure> {
    if let Some(path) = &args.one {
        return one(args, path);
    }
    check_args(args)?;
    if args.scaling {
        scaling(args)
    } else if args.resolution {
        resolution(args)
    } else if args.table1 || !args.scenes.is_empty() {
        files(args)
    } else {
        builtin(args)
    }
}

fn input(m: impl Into<String>) -> Failure {
    Failure::Input(format!("powder bench: {}", m.into()))
}

/// What clap does not check: one line each, exit 2.
fn check_args(a: &BenchArgs) -> Result<(), Failure> {
    let mut w = Window::of(a, None);
    if a.resolution {
        w.from = a.from.unwrap_or(1);
    }
    if w.from > w.to {
        return Err(input(format!(
            "--from {} is after --to {}: the window is frames A to B, A <= B",
            w.from, w.to
        )));
    }
    let files = a.table1 || !a.scenes.is_empty();
    if a.quick && (files || a.scaling) {
        return Err(input(
            "--quick is the small built-in scene; it takes no SCENE, --table1 or --scaling",
        ));
    }
    if a.scaling && (a.table1 || a.scenes.len() > 1) {
        return Err(input(
            "--scaling runs one scene (SCENE, or throwing.toml from --scenes)",
        ));
    }
    if a.table1 && !a.scenes.is_empty() {
        return Err(input("give SCENE files or --table1, not both"));
    }
    let scaling_only = !a.scale_ppc.is_empty() || !a.scale_threads.is_empty();
    if scaling_only && !a.scaling {
        return Err(input("--scale-ppc and --scale-threads go with --scaling"));
    }
    if a.ppc.is_some() && a.scaling {
        return Err(input(
            "--scaling sets the particles per cell itself (see --scale-ppc)",
        ));
    }
    if a.resolution && (a.table1 || a.scaling || a.quick || a.scenes.len() > 1) {
        return Err(input(
            "--resolution runs one scene (SCENE, or throwing.toml from --scenes) on its own",
        ));
    }
    if a.resolution && a.refine.is_some() {
        return Err(input(
            "--resolution sets the refinement itself (the scene's cells, then half their size)",
        ));
    }
    let any_file = files || a.scaling || a.resolution;
    if a.refine.is_some() && !any_file {
        return Err(input("--refine goes with scene files"));
    }
    if a.smog_every.is_some() && !any_file {
        return Err(input("--smog-every goes with scene files"));
    }
    Ok(())
}

/// What the bench changes in the scene files it runs (`--ppc`, `--refine`, `--smog-every`).
#[derive(Clone, Copy, Debug, Default)]
struct Variant {
    ppc: Option<u32>,
    refine: Option<u32>,
    smog_every: Option<u32>,
}

impl Variant {
    fn of(args: &BenchArgs) -> Self {
        Self {
            ppc: args.ppc,
            refine: args.refine,
            smog_every: args.smog_every,
        }
    }
}

/// The scene file, checked here so that a bad one stops the bench before any child runs,
/// with `v`'s particles per cell, cells `v.refine` times smaller and smog stepping, if given.
fn load(path: &Path, v: Variant) -> Result<Scene, Failure> {
    let mut scene = Scene::from_file(path).map_err(|e| Failure::Input(e.to_string()))?;
    // A scene changed here is not the paper's any more: it is named apart, so that no
    // Table 1 figure or bar applies to it.
    if let Some(n) = v
        .ppc
        .filter(|&n| n != scene.params.material.particles_per_cell)
    {
        scene.params.material.particles_per_cell = n;
        scene.name = format!("{}@ppc{n}", scene.name);
    }
    if let Some(n) = v.smog_every.filter(|&n| n != scene.params.smog.step_every) {
        scene.params.smog.step_every = n;
        scene.name = format!("{}@smog{n}", scene.name);
    }
    if let Some(n) = v.refine.filter(|&n| n > 1) {
        scene.name = format!("{}@{n}x", scene.name);
        // Everything else in the scene is in metres, and grain masses follow the cell.
        let d = &mut scene.params.domain;
        d.resolution = d.resolution.map(|r| r * n as usize);
        d.cell_size /= n as f32;
        // The file's own check was on its grid; this one is on the refined grid alone.
        let need = scene.estimate(0).memory_bytes;
        if let Some(total) = crate::machine::total_memory().filter(|&t| need > t) {
            return Err(input(format!(
                "{}: --refine {n} makes {:?} cells, which need about {} GiB; this machine has {} GiB",
                path.display(),
                scene.params.domain.resolution,
                need >> 30,
                total >> 30
            )));
        }
    }
    Ok(scene)
}

/// `bench --one SCENE`: progress on stderr, one JSON record on stdout.
fn one(args: &BenchArgs, path: &Path) -> Result<(), Failure> {
    set_threads(args.threads)?;
    let scene = load(path, Variant::of(args))?;
    let frames = args.frames.unwrap_or(SCENE_FRAMES);
    let file = path.display().to_string();
    let rec = measure(&scene, &file, frames, |f| {
        eprintln!(
            "  {} frame {}/{frames}: {:.0} ms, {} substeps, {:.1} p-it/substep, {} particles",
            scene.name,
            f.frame,
            f.ms,
            f.substeps,
            f.pressure_iterations as f64 / f.substeps.max(1) as f64,
            f.particles
        );
    })?;
    let line = serde_json::to_string(&rec)
        .map_err(|e| Failure::Run(format!("cannot write the record: {e}")))?;
    println!("{line}");
    Ok(())
}

/// One child run to make.
struct Job {
    path: PathBuf,
    variant: Variant,
    threads: Option<u16>,
}

/// Runs `job` in a child process; `Err` says why it gave no record.
fn spawn(job: &Job, frames: u32) -> Result<Record, String> {
    let exe = std::env::current_exe().map_err(|e| format!("cannot find this program: {e}"))?;
    let mut cmd = Command::new(exe);
    cmd.arg("bench")
        .arg("--one")
        .arg(&job.path)
        .args(["--frames", &frames.to_string()]);
    let v = job.variant;
    for (flag, n) in [
        ("--ppc", v.ppc),
        ("--refine", v.refine),
        ("--smog-every", v.smog_every),
    ] {
        if let Some(n) = n {
            cmd.args([flag, &n.to_string()]);
        }
    }
    if let Some(n) = job.threads {
        cmd.args(["--threads", &n.to_string()]);
    }
    let out = cmd
        .stdin(Stdio::null())
        .stderr(Stdio::inherit())
        .output()
        .map_err(|e| format!("cannot start the child: {e}"))?;
    if !out.status.success() {
        return Err(match out.status.code() {
            Some(c) => format!("the child exited with {c}"),
            None => "the child was killed (out of memory?)".into(),
        });
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().last().unwrap_or("");
    serde_json::from_str(line).map_err(|e| format!("the child's record does not parse: {e}"))
}

/// A run's label, its record (or why there is none) and its summary.
struct Outcome {
    label: String,
    record: Result<Record, String>,
    summary: Option<Summary>,
}

impl Outcome {
    /// The record and summary of a run that gave both.
    fn done(&self) -> Option<(&Record, &Summary)> {
        Some((self.record.as_ref().ok()?, self.summary.as_ref()?))
    }

    fn failed(&self) -> Option<String> {
        match &self.record {
            Err(e) => Some(e.clone()),
            Ok(r) => r.failure.clone(),
        }
    }
}

fn run_jobs(w: Window, jobs: Vec<(String, Job)>, frames: u32) -> Vec<Outcome> {
    let n = jobs.len();
    jobs.into_iter()
        .enumerate()
        .map(|(i, (label, job))| {
            eprintln!("powder bench: {label} ({}/{n}), {frames} frames", i + 1);
            let record = spawn(&job, frames);
            let summary = record
                .as_ref()
                .ok()
                .and_then(|r| summarise(r, w.from, w.to));
            Outcome {
                label,
                record,
                summary,
            }
        })
        .collect()
}

/// Where the Table 1 scene files are: `--scenes`, else `scenes/` here or in this source tree.
fn scenes_dir(args: &BenchArgs) -> Result<PathBuf, Failure> {
    if let Some(d) = &args.scenes_dir {
        return Ok(d.clone());
    }
    let here = PathBuf::from("scenes");
    let tree = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes");
    [here, tree]
        .into_iter()
        .find(|d| d.is_dir())
        .ok_or_else(|| input("no scenes/ folder here; give --scenes DIR"))
}

fn header(args: &BenchArgs, w: Window, what: &str, frames: u32) -> String {
    let threads = args.threads.map_or_else(
        || format!("{} threads", rayon::current_num_threads()),
        |n| format!("{n} threads"),
    );
    let load = load_average().map_or_else(String::new, |l| format!(", load average {l:.1}"));
    format!(
        "powder bench: {what}, {frames} frames each, median ms/frame over frames {}-{} (clipped to what ran), {threads}{load}\nmachine: {}",
        w.from,
        w.to,
        Machine::describe().line()
    )
}

/// SCENE files or `--table1`: one child per scene, one row per scene.
fn files(args: &BenchArgs) -> Result<(), Failure> {
    let paths: Vec<PathBuf> = if args.table1 {
        let dir = scenes_dir(args)?;
        TABLE1
            .iter()
            .map(|(n, _)| dir.join(format!("{n}.toml")))
            .collect()
    } else {
        args.scenes.clone()
    };
    let mut jobs = Vec::new();
    for p in paths {
        let variant = Variant::of(args);
        let scene = load(&p, variant)?;
        let job = Job {
            path: p,
            variant,
            threads: args.threads,
        };
        jobs.push((scene.name, job));
    }
    let frames = args.frames.unwrap_or(SCENE_FRAMES);
    let what = if args.table1 {
        "the six Table 1 scenes".to_string()
    } else {
        format!("{} scene(s)", jobs.len())
    };
    let w = Window::of(args, None);
    let head = header(args, w, &what, frames);
    let outcomes = run_jobs(w, jobs, frames);
    let mut out = String::new();
    writeln!(out, "{head}").unwrap();
    out += &scene_tables(&outcomes);
    out += &checks(&outcomes);
    if args.markdown {
        out += &markdown(&outcomes);
    }
    print!("{out}");
    finish(args, w, &outcomes, None)
}

/// Writes `--json` and turns failed runs into the exit code.
fn finish(
    args: &BenchArgs,
    w: Window,
    outcomes: &[Outcome],
    extra: Option<(&str, serde_json::Value)>,
) -> Result<(), Failure> {
    if let Some(path) = &args.json {
        let runs: Vec<_> = outcomes
            .iter()
            .map(|o| {
                serde_json::json!({
                    "label": o.label,
                    "record": o.record.as_ref().ok(),
                    "error": o.record.as_ref().err(),
                    "summary": o.summary,
                })
            })
            .collect();
        let mut doc = serde_json::json!({
            "powder": env!("CARGO_PKG_VERSION"),
            "from": w.from,
            "to": w.to,
            "load_average": load_average(),
            "machine": Machine::describe(),
            "runs": runs,
        });
        if let Some((key, value)) = extra {
            doc[key] = value;
        }
        let text = serde_json::to_string_pretty(&doc).unwrap_or_default();
        std::fs::write(path, text + "\n")
            .map_err(|e| Failure::Run(format!("cannot write {}: {e}", path.display())))?;
    }
    let failed: Vec<String> = outcomes
        .iter()
        .filter_map(|o| o.failed().map(|e| format!("{}: {e}", o.label)))
        .collect();
    match failed.len() {
        0 => Ok(()),
        n => Err(Failure::Run(format!(
            "{n} of {} runs failed: {}",
            outcomes.len(),
            failed.join("; ")
        ))),
    }
}

fn mib(b: Option<u64>) -> String {
    b.map_or_else(
        || "n/a".into(),
        |b| format!("{:.0} MiB", b as f64 / 1048576.0),
    )
}

fn grid(r: &Record) -> String {
    format!("{}x{}x{}", r.grid[0], r.grid[1], r.grid[2])
}

fn paper_cols(r: &Record, s: &Summary) -> (String, String) {
    match paper_ms(&r.scene) {
        Some(p) => (format!("{p:.2}"), format!("{:.1}x", s.ms_frame_median / p)),
        None => ("-".into(), "-".into()),
    }
}

/// The per-scene tables: the main row, the stages per substep and per frame, frames 1-2.
fn scene_tables(outcomes: &[Outcome]) -> String {
    let mut o = String::new();
    let ok: Vec<(&Outcome, &Record, &Summary)> = outcomes
        .iter()
        .filter_map(|x| x.done().map(|(r, s)| (x, r, s)))
        .collect();
    writeln!(
        o,
        "\n{:<14} {:<11} {:>17} {:>8} {:>9} {:>7} {:>7} {:>10} {:>10} {:>9} {:>9} {:>8} {:>8}",
        "scene",
        "grid",
        "particles",
        "sub/fr",
        "ms/frame",
        "paper",
        "ratio",
        "ms/substep",
        "p-it (max)",
        "smog-it",
        "peak RSS",
        "B/part",
        "frames"
    )
    .unwrap();
    for (x, r, s) in &ok {
        let (paper, ratio) = paper_cols(r, s);
        writeln!(
            o,
            "{:<14} {:<11} {:>17} {:>8.1} {:>9.1} {:>7} {:>7} {:>10.2} {:>10} {:>9.1} {:>9} {:>8} {:>8}",
            x.label,
            grid(r),
            format!("{} -> {}", s.particles_start, s.particles_end),
            s.substeps_mean,
            s.ms_frame_median,
            paper,
            ratio,
            s.ms_substep,
            format!("{:.1} ({})", s.pressure_it_mean, s.pressure_it_max),
            s.smog_it_mean,
            mib(s.peak_rss_bytes),
            s.bytes_per_particle.map_or_else(|| "n/a".into(), |b| format!("{b:.0}")),
            format!("{}-{}{}", s.from, s.to, if s.clipped { "*" } else { "" }),
        )
        .unwrap();
    }
    for x in outcomes {
        if let Some(e) = x.failed() {
            writeln!(o, "{:<14} FAILED: {e}", x.label).unwrap();
        }
    }
    writeln!(
        o,
        "p-it, smog-it: pressure and smog-projection iterations per substep (mean; max in one substep); B/part: peak RSS over the most particles; * window clipped to the frames run"
    )
    .unwrap();
    for (title, per_substep) in [
        ("ms per stage per substep", true),
        ("ms per stage per frame", false),
    ] {
        write!(o, "\n{title:<26}").unwrap();
        for n in STAGE_NAMES {
            write!(o, " {n:>8}").unwrap();
        }
        writeln!(o).unwrap();
        for (x, _, s) in &ok {
            write!(o, "{:<26}", x.label).unwrap();
            let v = if per_substep {
                s.stage_ms_substep
            } else {
                s.stage_ms_frame
            };
            for t in v {
                write!(o, " {t:>8.2}").unwrap();
            }
            writeln!(o).unwrap();
        }
    }
    writeln!(
        o,
        "\n{:<14} {:>9} {:>10} {:>10}",
        "start-up", "setup ms", "frame 1", "frame 2"
    )
    .unwrap();
    for (x, r, s) in &ok {
        let f = |i: usize| {
            s.first_ms
                .get(i)
                .map_or_else(|| "-".into(), |m| format!("{m:.1}"))
        };
        writeln!(
            o,
            "{:<14} {:>9.1} {:>10} {:>10}",
            x.label,
            r.setup_ms,
            f(0),
            f(1)
        )
        .unwrap();
    }
    o
}

/// The issue-6 bars that these runs speak to, met or not.
fn checks(outcomes: &[Outcome]) -> String {
    let mut o = String::new();
    let mut line = |what: String, met: bool, clipped: bool| {
        let note = if clipped {
            " (run cut short of the bar's frames 10-40)"
        } else {
            ""
        };
        let verdict = if met { "met" } else { "NOT met" };
        writeln!(o, "  {what}: {verdict}{note}").unwrap();
    };
    for x in outcomes {
        let Some((r, s)) = x.done() else {
            continue;
        };
        if r.scene == "throwing" {
            line(
                format!(
                    "Throwing {:.1} ms/frame, bar {BAR_THROWING_MS} ms",
                    s.ms_frame_median
                ),
                s.ms_frame_median <= BAR_THROWING_MS,
                s.clipped,
            );
            line(
                format!(
                    "Throwing {:.1} ms/substep, bar {BAR_THROWING_SUBSTEP_MS} ms",
                    s.ms_substep
                ),
                s.ms_substep <= BAR_THROWING_SUBSTEP_MS,
                s.clipped,
            );
        }
        if let Some(paper) = paper_ms(&r.scene) {
            let ratio = s.ms_frame_median / paper;
            line(
                format!(
                    "{} {ratio:.1}x the paper's ms/frame, bar {BAR_PAPER_RATIO}x",
                    x.label
                ),
                ratio <= BAR_PAPER_RATIO,
                s.clipped,
            );
        }
        if let Some(b) = s.bytes_per_particle {
            line(
                format!(
                    "{} {b:.0} bytes per particle, bar {BAR_BYTES_PER_PARTICLE}",
                    x.label
                ),
                b <= BAR_BYTES_PER_PARTICLE,
                s.clipped,
            );
        }
        if let (true, Some(b)) = (r.scene == "explosion", s.peak_rss_bytes) {
            line(
                format!("Explosion peak RSS {}, bar 1024 MiB", mib(Some(b))),
                (b as f64) < BAR_EXPLOSION_RSS,
                false,
            );
        }
    }
    if o.is_empty() {
        o
    } else {
        format!("\nissue 6:\n{o}")
    }
}

/// `--markdown`: rows for BENCHMARKS.md.
fn markdown(outcomes: &[Outcome]) -> String {
    let mut o = String::from(
        "\n| scene | grid | particles | substeps/frame | ms/frame | paper ms/frame | ratio | ms/substep | pressure it | peak RSS | B/particle |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for x in outcomes {
        let Some((r, s)) = x.done() else {
            writeln!(
                o,
                "| {} | failed: {} |",
                x.label,
                x.failed().unwrap_or_default()
            )
            .unwrap();
            continue;
        };
        let (paper, ratio) = paper_cols(r, s);
        writeln!(
            o,
            "| {} | {} | {} | {:.1} | {:.1} | {} | {} | {:.2} | {:.1} | {} | {} |",
            x.label,
            grid(r),
            s.particles_max,
            s.substeps_mean,
            s.ms_frame_median,
            paper,
            ratio,
            s.ms_substep,
            s.pressure_it_mean,
            mib(s.peak_rss_bytes),
            s.bytes_per_particle
                .map_or_else(|| "n/a".into(), |b| format!("{b:.0}")),
        )
        .unwrap();
    }
    o
}

/// `--scaling`: one scene at several particle counts on the same grid, then at several
/// thread counts.
fn scaling(args: &BenchArgs) -> Result<(), Failure> {
    let path = match args.scenes.first() {
        Some(p) => p.clone(),
        None => scenes_dir(args)?.join("throwing.toml"),
    };
    let scene = load(
        &path,
        Variant {
            ppc: None,
            ..Variant::of(args)
        },
    )?;
    let base_ppc = scene.params.material.particles_per_cell;
    // Bodies sample a cube of sub-cells, so per-cell counts are cubes: 1, 8, 27 is the
    // nearest to the 1/4, 1, 4 (60k / 240k / 960k).
    let ppcs = if args.scale_ppc.is_empty() {
        vec![1, 8, 27]
    } else {
        args.scale_ppc.clone()
    };
    for &p in &ppcs {
        let s = (p as f64).cbrt().round().max(1.0) as u32;
        if s * s * s != p {
            return Err(input(format!(
                "--scale-ppc {p}: bodies sample a cube of sub-cells per cell, so use a cube (1, 8, 27, 64)"
            )));
        }
    }
    let threads = if args.scale_threads.is_empty() {
        vec![1, 2]
    } else {
        args.scale_threads.clone()
    };
    let frames = args.frames.unwrap_or(SCENE_FRAMES);
    let mut jobs: Vec<(String, Job)> = ppcs
        .iter()
        .map(|&p| {
            let job = Job {
                path: path.clone(),
                variant: Variant {
                    ppc: Some(p),
                    ..Variant::of(args)
                },
                threads: args.threads,
            };
            (format!("ppc={p}"), job)
        })
        .collect();
    // The thread counts in turn, twice (1, 2, 1, 2): the host's speed drifts within
    // minutes, and runs one after the other put that drift into the ratio.
    for round in 0..THREAD_ROUNDS {
        for &t in &threads {
            let job = Job {
                path: path.clone(),
                variant: Variant {
                    ppc: None,
                    ..Variant::of(args)
                },
                threads: Some(t),
            };
            jobs.push((thread_label(t, round), job));
        }
    }
    let w = Window::of(args, None);
    let head = header(args, w, &format!("scaling of {}", scene.name), frames);
    let outcomes = run_jobs(w, jobs, frames);
    let by_label = |l: &str| outcomes.iter().find(|o| o.label == l);

    let mut out = format!("{head}\n");
    out += &scene_tables(&outcomes);
    writeln!(
        out,
        "\nparticles on the same {} grid (ratio to linear: cost over particles, against ppc={base_ppc}; bar within {:.0}%)",
        grid_of(&scene),
        BAR_LINEAR * 100.0
    )
    .unwrap();
    writeln!(
        out,
        "{:>5} {:>10} {:>9} {:>10} {:>16} {:>18} {:>12}",
        "ppc",
        "particles",
        "ms/frame",
        "ms/substep",
        "linear (frame)",
        "linear (substep)",
        "B/particle+"
    )
    .unwrap();
    // Peak RSS and the most particles of a run.
    let memory = |r: &Record| {
        let most = r.frames.iter().map(|f| f.particles).max().unwrap_or(0);
        r.peak_rss_bytes.map(|b| (b as f64, most as f64))
    };
    let reference = by_label(&format!("ppc={base_ppc}")).and_then(Outcome::done);
    let mut linear = Vec::new();
    for &p in &ppcs {
        let Some((r, s)) = by_label(&format!("ppc={p}")).and_then(Outcome::done) else {
            writeln!(out, "{p:>5} failed").unwrap();
            continue;
        };
        let ratio = |f: fn(&Summary) -> f64| {
            reference.map(|(rr, rs)| {
                (f(s) / f(rs)) / (r.particles_start as f64 / rr.particles_start.max(1) as f64)
            })
        };
        let (rf, rsub) = (ratio(|s| s.ms_frame_median), ratio(|s| s.ms_substep));
        // What a particle adds to the peak RSS over the reference's: the grid's share left
        // out (the bar's 100 B all in cannot hold a grid of about one cell a particle).
        let added = reference
            .and_then(|(rr, _)| Some((memory(r)?, memory(rr)?)))
            .filter(|((_, n), (_, nr))| n != nr)
            .map(|((b, n), (br, nr))| (b - br) / (n - nr));
        let show = |v: Option<f64>| v.map_or_else(|| "-".into(), |v| format!("{v:.2}"));
        let bytes = added.map_or_else(|| "-".into(), |v| format!("{v:.1}"));
        writeln!(
            out,
            "{p:>5} {:>10} {:>9.1} {:>10.2} {:>16} {:>18} {bytes:>12}",
            r.particles_start,
            s.ms_frame_median,
            s.ms_substep,
            show(rf),
            show(rsub)
        )
        .unwrap();
        linear.push(serde_json::json!({"ppc": p, "particles": r.particles_start,
            "ms_frame": s.ms_frame_median, "ms_substep": s.ms_substep,
            "linear_frame": rf, "linear_substep": rsub, "bytes_per_particle_added": added}));
    }
    // Per thread count, the means over its rounds of the median ms/frame and the mean
    // ms/substep; none if a round failed.
    let thread_run = |t: u16| {
        let runs: Option<Vec<&Summary>> = (0..THREAD_ROUNDS)
            .map(|r| {
                by_label(&thread_label(t, r))
                    .and_then(Outcome::done)
                    .map(|d| d.1)
            })
            .collect();
        let runs = runs?;
        let mean =
            |f: fn(&Summary) -> f64| runs.iter().map(|s| f(s)).sum::<f64>() / runs.len() as f64;
        Some((mean(|s| s.ms_frame_median), mean(|s| s.ms_substep)))
    };
    writeln!(out, "\nthreads at ppc={base_ppc}, the mean of {THREAD_ROUNDS} alternated rounds (speed-up against {} thread(s); bar {BAR_SPEEDUP}x for 2 against 1)", threads[0]).unwrap();
    writeln!(
        out,
        "{:>7} {:>9} {:>10} {:>8}",
        "threads", "ms/frame", "ms/substep", "speed-up"
    )
    .unwrap();
    let base = thread_run(threads[0]);
    let mut speed = Vec::new();
    for &t in &threads {
        let Some((frame, substep)) = thread_run(t) else {
            writeln!(out, "{t:>7} failed").unwrap();
            continue;
        };
        let up = base.map(|(b, _)| b / frame);
        writeln!(
            out,
            "{t:>7} {frame:>9.1} {substep:>10.2} {:>8}",
            up.map_or_else(|| "-".into(), |u| format!("{u:.2}x"))
        )
        .unwrap();
        speed.push(serde_json::json!({"threads": t, "ms_frame": frame, "speedup": up}));
    }
    let clipped = outcomes
        .iter()
        .any(|o| o.summary.as_ref().is_some_and(|s| s.clipped));
    let note = if clipped {
        " (run cut short of the bar's frames 10-40)"
    } else {
        ""
    };
    writeln!(out, "\nissue 6:").unwrap();
    let within: Vec<bool> = linear
        .iter()
        .filter_map(|l| l["linear_frame"].as_f64())
        .map(|v| (v - 1.0).abs() <= BAR_LINEAR)
        .collect();
    // One particle count is compared with itself only: no verdict.
    let lin_met = within.iter().all(|&w| w);
    let verdict = match within.len() {
        0 | 1 => "not measured (one particle count)",
        _ if lin_met => "met",
        _ => "NOT met",
    };
    writeln!(
        out,
        "  cost linear in particles within {:.0}%: {verdict}{note}",
        BAR_LINEAR * 100.0,
    )
    .unwrap();
    if let (Some(one), Some(two)) = (thread_run(1), thread_run(2)) {
        // The lower of the two speed-ups: a median of a few frames can land on the one
        // frame that was slow at one thread (it gave 1.84x where frames 2-8 gave 1.3-1.5x).
        let up = (one.0 / two.0).min(one.1 / two.1);
        let verdict = if up >= BAR_SPEEDUP { "met" } else { "NOT met" };
        writeln!(
            out,
            "  2 threads {up:.2}x faster than 1 (the lower of median ms/frame and mean \
             ms/substep), bar {BAR_SPEEDUP}x: {verdict}{note}"
        )
        .unwrap();
    }
    // What the host's memory allows: stages that stream their arrays through memory cannot
    // speed up more than its bandwidth does.
    let triad: Vec<(u16, f64)> = threads
        .iter()
        .filter_map(|&t| Some((t, triad_gbps(t as usize, TRIAD_LEN, 5)?)))
        .collect();
    if let Some(&(t0, g0)) = triad.first() {
        writeln!(
            out,
            "  memory bandwidth (STREAM triad, 3 x 64 MiB): {}",
            triad
                .iter()
                .map(|&(t, g)| format!("{g:.1} GB/s at {t} thread(s) ({:.2}x)", g / g0))
                .collect::<Vec<_>>()
                .join(", ")
        )
        .unwrap();
        writeln!(
            out,
            "    (against {t0} thread(s): the most that threads can gain in a stage bound by memory)"
        )
        .unwrap();
    }
    if args.markdown {
        out += &markdown(&outcomes);
    }
    print!("{out}");
    let bandwidth: Vec<_> = triad
        .iter()
        .map(|&(t, g)| serde_json::json!({"threads": t, "triad_gbps": g}))
        .collect();
    let extra =
        serde_json::json!({"particles": linear, "threads": speed, "memory_bandwidth": bandwidth});
    finish(args, w, &outcomes, Some(("scaling", extra)))
}

/// Rounds of the thread runs of `--scaling`.
const THREAD_ROUNDS: usize = 2;

/// `threads=T` for the first round, `threads=T #2` for the second.
fn thread_label(t: u16, round: usize) -> String {
    match round {
        0 => format!("threads={t}"),
        r => format!("threads={t} #{}", r + 1),
    }
}

/// Most iterations of the grains' pressure solve to 1e-6 that issue 6 allows at any
/// resolution.
const BAR_PRESSURE_ITERATIONS: u32 = 20;

/// `--resolution`: one scene at 1 particle per cell (or `--ppc`) on its own grid and on one
/// of cells half the size, over the frames of the impact (4-12 by default): the pressure
/// iterations should not grow with resolution.
fn resolution(args: &BenchArgs) -> Result<(), Failure> {
    let path = match args.scenes.first() {
        Some(p) => p.clone(),
        None => scenes_dir(args)?.join("throwing.toml"),
    };
    let at = |refine: u32| Variant {
        ppc: Some(args.ppc.unwrap_or(1)),
        refine: Some(refine),
        ..Variant::of(args)
    };
    let scenes = [load(&path, at(1))?, load(&path, at(2))?];
    let frames = args.frames.unwrap_or(12);
    let from = args.from.unwrap_or(4.min(frames));
    let w = Window {
        from,
        to: args.to.unwrap_or(frames.max(from)),
    };
    let jobs = scenes
        .iter()
        .zip([1, 2])
        .map(|(s, refine)| {
            let job = Job {
                path: path.clone(),
                variant: at(refine),
                threads: args.threads,
            };
            (grid_of(s), job)
        })
        .collect();
    let head = header(args, w, &format!("{} on two grids", scenes[0].name), frames);
    let outcomes = run_jobs(w, jobs, frames);
    let mut out = format!("{head}\n");
    out += &scene_tables(&outcomes);
    writeln!(out, "\nissue 6:").unwrap();
    let done: Vec<_> = outcomes.iter().filter_map(Outcome::done).collect();
    let rows: Vec<_> = done
        .iter()
        .map(|(r, s)| {
            serde_json::json!({"grid": r.grid, "cell_size": r.cell_size,
                "particles": r.particles_start, "pressure_it_mean": s.pressure_it_mean,
                "pressure_it_max": s.pressure_it_max})
        })
        .collect();
    if let [(r0, s0), (r1, s1)] = done[..] {
        // A substep's rounds together: the first sorts the cells under tension to 3e-3, the
        // rest solve to 1e-6, so this counts more than the bar's one solve.
        let most = s0.pressure_it_max.max(s1.pressure_it_max);
        let verdict = if most <= BAR_PRESSURE_ITERATIONS {
            "met"
        } else {
            "NOT shown (the rounds of a substep together exceed it)"
        };
        writeln!(
            out,
            "  pressure iterations a substep, all its rounds together: {} mean {:.1} (most {}), {} mean {:.1} (most {}); {:.2}x from the coarse grid",
            grid_of(&scenes[0]),
            s0.pressure_it_mean,
            s0.pressure_it_max,
            grid_of(&scenes[1]),
            s1.pressure_it_mean,
            s1.pressure_it_max,
            s1.pressure_it_mean / s0.pressure_it_mean.max(1e-9)
        )
        .unwrap();
        writeln!(
            out,
            "  at most {BAR_PRESSURE_ITERATIONS} iterations to 1e-6 at both resolutions: {verdict} ({} and {} particles)",
            r0.particles_start, r1.particles_start
        )
        .unwrap();
    } else {
        writeln!(
            out,
            "  pressure iterations against resolution: not measured (a run failed)"
        )
        .unwrap();
    }
    if args.markdown {
        out += &markdown(&outcomes);
    }
    print!("{out}");
    finish(args, w, &outcomes, Some(("resolution", rows.into())))
}

fn grid_of(s: &Scene) -> String {
    let n = s.params.domain.resolution;
    format!("{}x{}x{}", n[0], n[1], n[2])
}

const HEADER: &str = "frame substeps ms/frame ms/substep | advect forces   sort    p2g  label pressure granular    g2p  trans   smog (vel  proj  dens) | p-iter/sub particles";

fn print_row(
    label: &str,
    substeps: f64,
    ms_frame: f64,
    ms_substep: f64,
    stages: [f64; STAGES],
    it: f64,
    particles: f64,
) {
    let s = stages;
    println!(
        "{label:>5} {substeps:>8.1} {ms_frame:>8.1} {ms_substep:>10.2} | {:>6.2} {:>6.2} {:>6.2} {:>6.2} {:>6.2} {:>8.2} {:>8.2} {:>6.2} {:>6.2} {:>6.2} ({:>5.1} {:>5.1} {:>5.1}) | {it:>10.1} {particles:>9.0}",
        s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12]
    );
}

/// No scene: the built-in throw in this process, every frame printed as it ends.
fn builtin(args: &BenchArgs) -> Result<(), Failure> {
    if args.ppc.is_some() {
        return Err(input("--ppc goes with scene files"));
    }
    set_threads(args.threads)?;
    let frames = args.frames.unwrap_or(if args.quick { 3 } else { 10 });
    let scene = scene(args.quick, frames);
    let n = scene.params.domain.resolution;
    let count: usize = scene.body_counts().iter().sum();
    println!(
        "powder bench{}: {}x{}x{} cells of {} m, {} grains ({} per cell) thrown at {:?} m/s, {} transfer, {} threads, {} frames at {} fps",
        if args.quick { " --quick" } else { "" },
        n[0],
        n[1],
        n[2],
        scene.params.domain.cell_size,
        count,
        scene.params.material.particles_per_cell,
        scene.bodies[0].velocity.to_array(),
        transfer_name(scene.params.solver.transfer),
        rayon::current_num_threads(),
        frames,
        scene.params.time.fps
    );
    println!("stage columns are ms per substep");
    println!("{HEADER}");
    let rec = measure(&scene, "<built-in>", frames, |f| {
        let sub = f.substeps.max(1) as f64;
        print_row(
            &f.frame.to_string(),
            f.substeps as f64,
            f.ms,
            f.ms / sub,
            stage_array(&f.stage_ms).map(|t| t / sub),
            f.pressure_iterations as f64 / sub,
            f.particles as f64,
        );
    })?;
    println!("setup {:.1} ms", rec.setup_ms);
    let w = Window::of(args, Some(frames));
    let summary = summarise(&rec, w.from, w.to);
    if let Some(s) = &summary {
        print_row(
            "med",
            s.substeps_mean,
            s.ms_frame_median,
            s.ms_substep,
            s.stage_ms_substep,
            s.pressure_it_mean,
            s.particles_end as f64,
        );
        println!(
            "med: median ms/frame over frames {}-{}{}; the other columns are means over them",
            s.from,
            s.to,
            if s.clipped {
                " (clipped to the frames run)"
            } else {
                ""
            }
        );
    }
    println!("peak RSS {}", mib(rec.peak_rss_bytes));
    let outcomes = [Outcome {
        label: rec.scene.clone(),
        record: Ok(rec),
        summary,
    }];
    if args.markdown {
        print!("{}", markdown(&outcomes));
    }
    finish(args, w, &outcomes, None)
}
