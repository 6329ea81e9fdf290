//! `powder run`: scene in, frames out.

use crate::{set_threads, Failure, RunArgs};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use powder::{CheckpointError, Simulation};
use powder_io::{
    write_atomic, write_atomic_with, write_ply_temporary, write_temporary, FrameOutput, FrameStats,
    IoError, OutputDir, PublishFailure, Published, Publisher, StatsWriter, Temporary,
};
use powder_scene::{bytes, Scene};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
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

pub fn run(args: &RunArgs) -> Result<(), Failure> {
    // Before anything that may use rayon: loading a mesh builds its SDF in parallel, and
    // that would start the global pool with every core.
    set_threads(args.threads)?;
    let (mut scene, label) = load(args.scene.as_deref())?;
    if let Some(n) = args.frames {
        scene.frames = n;
    }
    let stop = StopSignal::install(args.quiet)?;

    let particles = scene.particles();
    let estimate = scene.estimate(particles.len());
    if let Some(total) = crate::machine::total_memory() {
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
    let hash = scene_hash(&scene);
    let checkpoint = OutputDir { root: root.clone() }.checkpoint_path();
    // The frame of the checkpoint on disk that belongs to this run, if any.
    let mut saved = None;
    if args.resume {
        let header = resume(&mut sim, &checkpoint, hash, scene.frames)?;
        saved = Some(header.frame);
    }
    // Testing hook: substeps (by their count from the run's start) that fail once each.
    if let Some(list) = std::env::var_os("POWDER_FAIL_SUBSTEPS") {
        let steps = list
            .to_string_lossy()
            .split(',')
            .map(|n| n.trim().parse::<u64>())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| {
                Failure::Input(format!(
                    "POWDER_FAIL_SUBSTEPS={list:?}: {e}; give substep counts separated by commas"
                ))
            })?;
        sim.fail_substeps(&steps);
    }
    let out = OutputDir::create(&root).map_err(io)?;
    if !args.resume && checkpoint.exists() {
        // An older run's: resuming from it after this run began would mix the two.
        std::fs::remove_file(&checkpoint).map_err(|e| {
            io(powder_io::IoError::new(
                "remove the old checkpoint",
                &checkpoint,
                e,
            ))
        })?;
    }
    out.remove_temporaries().map_err(io)?;
    write_atomic(&out.scene_path(), scene.resolved_toml().as_bytes()).map_err(io)?;
    let stats = if args.resume {
        out.remove_frames_after(sim.frame).map_err(io)?;
        StatsWriter::resume(&out.stats_path(), sim.frame).map_err(io)?
    } else {
        out.remove_frames_after(scene.frames).map_err(io)?;
        StatsWriter::create(&out.stats_path()).map_err(io)?
    };
    let mut preview = crate::render::preview(args.preview, &scene, &root)?;

    // What is complete, and how to go on.
    let left = |p: Published| {
        let complete = match p.frames {
            0 => "no frame is complete".to_string(),
            1 => "frame 1 is complete".to_string(),
            n => format!("frames 1 to {n} are complete"),
        };
        let again = match p.checkpoint {
            Some(c) => format!("; --resume continues from frame {c}"),
            None => String::new(),
        };
        format!("{complete} in {}{again}", root.display())
    };
    // One line for a fault: what failed, what is complete, and how to go on.
    let fault = |f: PublishFailure| Failure::Run(format!("{}; {}", f.error, left(f.published)));
    let every = args.checkpoint_every.unwrap_or(1);
    if every == 1 && saved.is_none() {
        // The start too, so that every frame can roll back from the checkpoint of the one
        // before: the simulation then holds no copy of its own (see below).
        write_atomic_with(&checkpoint, |w| sim.write_checkpoint(hash, w)).map_err(io)?;
        saved = Some(sim.frame);
    }
    let first = sim.frame;
    let progress = Progress::new(
        args.quiet,
        scene.frames,
        first,
        &scene.name,
        &root,
        sim.params.time.max_substeps,
    );
    let start = Instant::now();
    // The fsyncs and renames run beside the next frame: none waits behind them, so at most
    // one frame's files are not yet in place.
    let in_place = Published {
        frames: sim.frame,
        checkpoint: saved,
    };
    let mut publisher = Publisher::new(stats, in_place, 0).map_err(|e| {
        Failure::Run(format!(
            "cannot start the thread that writes the frames: {e}"
        ))
    })?;
    // The frame of the checkpoint this run wrote last (in place or on its way).
    let mut on_disk = saved;
    while sim.frame < scene.frames {
        let t = Instant::now();
        // A frame that starts where the last checkpoint ends rolls back from that file if
        // a substep fails, instead of from a copy of the state in memory: the same bits,
        // and a checkpoint's worth of memory less (69 bytes a particle, 34 a cell).
        let report = if on_disk == Some(sim.frame) {
            sim.step_frame_rolling_back(&mut |sim: &mut Simulation| {
                roll_back(sim, &mut publisher, &checkpoint, hash)
            })
        } else {
            sim.step_frame()
        };
        if let Some(why) = &report.failure {
            // Every finished frame is on disk once the queue is through; this one never is.
            let done = publisher.flush().map_err(fault)?;
            return Err(Failure::Run(format!(
                "{label}: frame {} failed: {why}; {}",
                report.frame,
                left(done)
            )));
        }
        let frame = report.frame;
        // The workers wait for the next frame while these are written: the particles, the
        // smog and the checkpoint go to their files side by side, on the pool (a tenth of
        // a Throwing frame one after the other). Streamed into the files: no copy of the
        // whole state is held.
        let signal = stop.received();
        let checkpoint_due = frame % every == 0 || frame == scene.frames || signal.is_some();
        let write_checkpoint = || write_temporary(&checkpoint, |w| sim.write_checkpoint(hash, w));
        let ((line, files), saved) = rayon::join(
            || {
                rayon::join(
                    || {
                        let mut line = FrameStats::new(&report, &sim.particles, &sim.ledger);
                        line.smog_momentum = sim.smog.momentum();
                        line
                    },
                    || frame_files(&out, frame, &sim, grain_mass, grain_radius),
                )
            },
            || checkpoint_due.then(write_checkpoint).transpose(),
        );
        // A write that fails is said with what this frame and those before it left in place.
        let failed = |publisher: &mut Publisher, error| match publisher.flush() {
            Ok(published) => fault(PublishFailure { error, published }),
            Err(f) => fault(f),
        };
        let files = match files {
            Ok(files) => files,
            Err(e) => return Err(failed(&mut publisher, e)),
        };
        // A signal that came while the files were written still gets its checkpoint.
        let late = signal.is_none().then(|| stop.received()).flatten();
        let signal = signal.or(late);
        let saved = match saved {
            Ok(None) if late.is_some() => write_checkpoint().map(Some),
            saved => saved,
        };
        let (checkpoint, error) = match saved {
            Ok(c) => (c, None),
            Err(e) => (None, Some(e)),
        };
        if checkpoint.is_some() {
            on_disk = Some(frame);
        }
        // The frame's files go in place even without the checkpoint that failed.
        let output = FrameOutput {
            frame,
            files,
            stats: line.clone(),
            checkpoint,
        };
        publisher.send(output).map_err(fault)?;
        if let Some(error) = error {
            return Err(failed(&mut publisher, error));
        }
        if preview.is_some() {
            // The preview reads the frame's files.
            publisher.flush().map_err(fault)?;
        }
        crate::render::preview_frame(preview.as_mut(), frame)?;
        progress.frame(
            &line,
            sim.ledger.relative_error(),
            t.elapsed().as_secs_f64(),
        );
        if let Some(signal) = signal {
            publisher.flush().map_err(fault)?;
            progress.abandon();
            return Err(Failure::Interrupted {
                code: 128 + signal as u8,
                message: format!(
                    "interrupted after frame {frame} of {}; the frames and a checkpoint are in {}; resume with: {}",
                    scene.frames,
                    root.display(),
                    resume_command(args, &root)
                ),
            });
        }
    }
    publisher.flush().map_err(fault)?;
    progress.finish(start.elapsed().as_secs_f64(), sim.particles.len());
    crate::render::finish_preview(preview, args.quiet)?;
    Ok(())
}

/// Frame `frame`'s particle and smog files, written under temporary names, side by side.
fn frame_files(
    out: &OutputDir,
    frame: u32,
    sim: &Simulation,
    grain_mass: f32,
    grain_radius: f32,
) -> Result<Vec<Temporary>, IoError> {
    let (ply, smog) = rayon::join(
        || {
            write_ply_temporary(
                &out.particles_path(frame),
                &sim.particles,
                grain_mass,
                grain_radius,
            )
        },
        || {
            sim.params
                .smog
                .enabled
                .then(|| out.smog_temporaries(frame, &sim.smog))
                .transpose()
        },
    );
    let mut files = vec![ply?];
    files.extend(smog?.into_iter().flatten());
    Ok(files)
}

/// The hash a checkpoint is tied to: the resolved scene without its frame count, so that a
/// finished run can be extended with `--frames` and `--resume`, and with its meshes by
/// content (`Scene::identity_toml`).
fn scene_hash(scene: &Scene) -> u64 {
    let mut s = scene.clone();
    s.frames = 0;
    powder::checkpoint::hash64(s.identity_toml().as_bytes())
}

/// Loads the checkpoint at `path` into `sim`.
fn resume(
    sim: &mut Simulation,
    path: &Path,
    hash: u64,
    frames: u32,
) -> Result<powder::checkpoint::Header, Failure> {
    let cannot_read = |e: std::io::Error| match e.kind() {
        std::io::ErrorKind::NotFound => Failure::Input(format!(
            "no checkpoint to resume from: `{}` does not exist (run without --resume to start)",
            path.display()
        )),
        _ => Failure::Run(format!("cannot read `{}`: {e}", path.display())),
    };
    let mut file = std::fs::File::open(path).map_err(cannot_read)?;
    let len = file.metadata().map_err(cannot_read)?.len();
    // Streamed: the file is never held whole beside the state it decodes to.
    let header = sim
        .restore_checkpoint_from(&mut file, len, hash)
        .map_err(|e| match e {
            CheckpointError::SceneChanged { .. } => Failure::Input(format!(
                "cannot resume from `{}`: {e}; run without --resume to start again",
                path.display()
            )),
            _ => Failure::Run(format!("cannot resume from `{}`: {e}", path.display())),
        })?;
    if header.frame > frames {
        return Err(Failure::Input(format!(
            "`{}` is at frame {}, past the {frames} frames of this run: ask for more with --frames",
            path.display(),
            header.frame
        )));
    }
    Ok(header)
}

/// Puts back the state of the checkpoint at `path` (the frame before the one that failed)
/// once the publisher has put it in place.
fn roll_back(
    sim: &mut Simulation,
    publisher: &mut Publisher,
    path: &Path,
    hash: u64,
) -> Result<(), String> {
    publisher.flush().map_err(|f| f.error.to_string())?;
    let mut file = std::fs::File::open(path).map_err(|e| format!("`{}`: {e}", path.display()))?;
    let len = file
        .metadata()
        .map_err(|e| format!("`{}`: {e}", path.display()))?
        .len();
    sim.restore_checkpoint_from(&mut file, len, hash)
        .map(|_| ())
        .map_err(|e| format!("`{}`: {e}", path.display()))
}

/// The command that continues this run, to print when it stops.
fn resume_command(args: &RunArgs, root: &Path) -> String {
    let quote = |p: &Path| {
        let s = p.display().to_string();
        if s.is_empty() || s.contains(|c: char| c.is_whitespace() || "'\"$`\\".contains(c)) {
            format!("'{}'", s.replace('\'', "'\\''"))
        } else {
            s
        }
    };
    let mut cmd = "powder run".to_string();
    if let Some(scene) = &args.scene {
        cmd += &format!(" {}", quote(scene));
    }
    cmd += &format!(" --out {}", quote(root));
    if let Some(n) = args.frames {
        cmd += &format!(" --frames {n}");
    }
    if let Some(n) = args.checkpoint_every {
        cmd += &format!(" --checkpoint-every {n}");
    }
    cmd + " --resume"
}

/// SIGINT (Ctrl-C) and SIGTERM: the first asks the run to stop once the frame it is on is
/// written; a second ends the process at once (the last checkpoint is whole either way:
/// every file is written atomically).
struct StopSignal {
    received: Arc<AtomicUsize>,
}

impl StopSignal {
    fn install(quiet: bool) -> Result<Self, Failure> {
        use signal_hook::consts::{SIGINT, SIGTERM};
        let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])
            .map_err(|e| Failure::Run(format!("cannot handle Ctrl-C: {e}")))?;
        let received = Arc::new(AtomicUsize::new(0));
        let seen = received.clone();
        std::thread::spawn(move || {
            for signal in signals.forever() {
                if seen.swap(signal as usize, Ordering::SeqCst) != 0 {
                    std::process::exit(128 + signal);
                }
                if !quiet {
                    eprintln!("\nstopping once this frame is written (Ctrl-C again stops at once)");
                }
            }
        });
        Ok(Self { received })
    }

    /// The signal received, if any.
    fn received(&self) -> Option<i32> {
        match self.received.load(Ordering::SeqCst) {
            0 => None,
            s => Some(s as i32),
        }
    }
}

/// The progress bar on a terminal, one line per frame in a log, nothing when quiet.
struct Progress {
    bar: Option<ProgressBar>,
    log: bool,
    frames: u32,
    /// Frames done before this process started (a resumed run).
    first: u32,
    root: PathBuf,
    /// Substeps so far that exceeded the CFL number to stay within `max_substeps`.
    over_cfl: std::cell::Cell<u32>,
    /// The scene's `max_substeps`, for the warning.
    max_substeps: u32,
}

impl Progress {
    fn new(
        quiet: bool,
        frames: u32,
        first: u32,
        name: &str,
        root: &Path,
        max_substeps: u32,
    ) -> Self {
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
            bar.set_position(first as u64);
            bar
        });
        Self {
            bar,
            log: !quiet && !tty,
            frames,
            first,
            root: root.to_owned(),
            over_cfl: std::cell::Cell::new(0),
            max_substeps,
        }
    }

    fn frame(&self, s: &FrameStats, ledger_error: f64, seconds: f64) {
        let mut msg = format!(
            "{} substeps | {} particles | grains {:.4} dust {:.4} smog {:.4} kg | ledger error {:.1e}",
            s.substeps, s.particles, s.mass.grains, s.mass.dust, s.mass.smog, ledger_error
        );
        if s.cfl_violations > 0 {
            msg += &format!(" | {} over the CFL", s.cfl_violations);
            self.over_cfl.set(self.over_cfl.get() + s.cfl_violations);
        }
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
        if (self.bar.is_some() || self.log) && self.first == self.frames {
            eprintln!(
                "nothing to do: all {} frames are in {}",
                self.frames,
                self.root.display()
            );
        } else if self.bar.is_some() || self.log {
            let resumed = match self.first {
                0 => String::new(),
                f => format!(" (resumed after frame {f})"),
            };
            eprintln!(
                "wrote {} frames of {particles} particles to {} in {seconds:.1} s{resumed}",
                self.frames - self.first,
                self.root.display()
            );
        }
        // Said even when quiet: frames past the CFL number may be wrong, and the count in
        // stats.jsonl (`cfl_violations`) is easy to miss.
        if self.over_cfl.get() > 0 {
            eprintln!(
                "warning: {} substeps exceeded the CFL number to stay within max_substeps = {}; those frames may be inaccurate: raise [time] max_substeps",
                self.over_cfl.get(),
                self.max_substeps
            );
        }
    }

    /// Leaves the bar where it is, for the line that says why the run stopped.
    fn abandon(&self) {
        if let Some(bar) = &self.bar {
            bar.abandon();
        }
    }
}
