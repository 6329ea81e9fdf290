//! `powder run`: scene in, frames out.

use crate::{set_threads, Failure, RunArgs};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use powder::Simulation;
use powder_io::{write_atomic, write_ply, FrameStats, OutputDir, StatsWriter};
use powder_scene::{bytes, Scene};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The scene from `path`, or the built-in one; with the label used in messages.
pub fn load(path: Option<&Path>) -> Result<(Scene, String), Failure> {
    match path {
        Some(p) => Scene::from_file(p)
            .map(|s| (s, p.display().to_string()))
            .map_err(|e| Failure::Input(e.to_string())),
        None => Scene::from_str(powder_scene::DEFAULT_SCENE, "<built-in default.toml>")
            .map(|s| (s, "the built-in scene".to_string()))
            .map_err(|e| Failure::Input(e.to_string())),
    }
}

/// Total memory of this machine from /proc/meminfo, bytes (None where unknown).
fn machine_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

pub fn run(args: &RunArgs) -> Result<(), Failure> {
    let (mut scene, label) = load(args.scene.as_deref())?;
    if let Some(n) = args.frames {
        scene.frames = n;
    }
    set_threads(args.threads)?;

    let particles = scene.particles();
    let estimate = scene.estimate(particles.len());
    if let Some(total) = machine_memory() {
        if estimate.memory_bytes > total {
            return Err(Failure::Input(format!(
                "{label}: the run needs about {} of memory ({} cells, {} particles) but this machine has {}",
                bytes(estimate.memory_bytes as f64),
                estimate.cells,
                estimate.particles,
                bytes(total as f64)
            )));
        }
    }
    let grain_mass = scene
        .params
        .material
        .grain_mass(scene.params.domain.cell_size);
    let grain_radius = scene
        .params
        .material
        .grain_radius(scene.params.domain.cell_size);
    let mut sim = Simulation::new(scene.params.clone(), scene.colliders.clone(), particles)
        .map_err(|e| Failure::Input(format!("{label}: {e}")))?;

    let root = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&scene.name));
    let io = |e: powder_io::IoError| Failure::Run(e.to_string());
    let out = OutputDir::create(&root).map_err(io)?;
    write_atomic(&out.scene_path(), scene.resolved_toml().as_bytes()).map_err(io)?;
    out.remove_frames_after(scene.frames).map_err(io)?;
    let mut stats = StatsWriter::create(&out.stats_path()).map_err(io)?;
    let mut preview = crate::render::preview(args.preview, &scene, &root)?;

    let progress = Progress::new(args.quiet, scene.frames, &scene.name, &root);
    let start = Instant::now();
    for _ in 0..scene.frames {
        let t = Instant::now();
        let report = sim.step_frame();
        if let Some(why) = &report.failure {
            // Every finished frame is on disk already; this one never is.
            return Err(Failure::Run(format!(
                "{label}: frame {} failed: {why}; frames 1 to {} are in {}",
                report.frame,
                report.frame - 1,
                root.display()
            )));
        }
        write_ply(
            &out.particles_path(report.frame),
            &sim.particles,
            grain_mass,
            grain_radius,
        )
        .map_err(io)?;
        if sim.params.smog.enabled {
            out.write_smog(report.frame, &sim.smog).map_err(io)?;
        }
        let mut line = FrameStats::new(&report, &sim.particles, &sim.ledger);
        line.smog_momentum = sim.smog.momentum();
        stats.append(&line).map_err(io)?;
        crate::render::preview_frame(preview.as_mut(), report.frame)?;
        progress.frame(
            &line,
            sim.ledger.relative_error(),
            t.elapsed().as_secs_f64(),
        );
    }
    progress.finish(start.elapsed().as_secs_f64(), sim.particles.len());
    crate::render::finish_preview(preview, args.quiet)?;
    Ok(())
}

/// The progress bar on a terminal, one line per frame in a log, nothing when quiet.
struct Progress {
    bar: Option<ProgressBar>,
    log: bool,
    frames: u32,
    root: PathBuf,
}

impl Progress {
    fn new(quiet: bool, frames: u32, name: &str, root: &Path) -> Self {
        let tty = std::io::stderr().is_terminal();
        let bar = (!quiet && tty).then(|| {
            let bar =
                ProgressBar::with_draw_target(Some(frames as u64), ProgressDrawTarget::stderr());
            let style = ProgressStyle::with_template(
                "{prefix} [{bar:24}] frame {pos}/{len} | {msg} | {elapsed} < {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
            bar.set_style(style);
            bar.set_prefix(name.to_owned());
            bar
        });
        Self {
            bar,
            log: !quiet && !tty,
            frames,
            root: root.to_owned(),
        }
    }

    fn frame(&self, s: &FrameStats, ledger_error: f64, seconds: f64) {
        let msg = format!(
            "{} substeps | {} particles | grains {:.4} dust {:.4} smog {:.4} kg | ledger error {:.1e}",
            s.substeps, s.particles, s.mass.grains, s.mass.dust, s.mass.smog, ledger_error
        );
        if let Some(bar) = &self.bar {
            bar.set_message(msg);
            bar.inc(1);
        } else if self.log {
            eprintln!(
                "frame {}/{}: {msg} | {:.0} ms",
                s.frame,
                self.frames,
                seconds * 1e3
            );
        }
    }

    fn finish(&self, seconds: f64, particles: usize) {
        if let Some(bar) = &self.bar {
            bar.finish();
        }
        if self.bar.is_some() || self.log {
            eprintln!(
                "wrote {} frames of {particles} particles to {} in {seconds:.1} s",
                self.frames,
                self.root.display()
            );
        }
    }
}
