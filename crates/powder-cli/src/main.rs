//! `powder`: run, check and benchmark scenes.
//!
//! Exit codes: 0 success; 2 a bad scene or bad arguments (one line on stderr); 1 a run
//! that failed (one line naming the path or the cause); 130 (143) a run stopped by
//! Ctrl-C (SIGTERM) after writing its frame and a checkpoint (one line: how to resume).

mod bench;
mod machine;
mod render;
mod run;
mod validate;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "powder",
    version,
    about = "Simulate powdered materials: grains, dust and smog (Gao et al. 2019)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scene and write its frames (the built-in small Throwing scene without SCENE).
    Run(RunArgs),
    /// Check a scene and print what a run of it will cost.
    Validate {
        /// Scene file (TOML).
        scene: PathBuf,
    },
    /// Time scenes per stage against the paper's Table 1 (the built-in throw without SCENE).
    Bench(BenchArgs),
    /// Draw a run's frames as PNG images and an animation (several runs with --compare).
    Render(render::RenderArgs),
}

#[derive(clap::Args)]
pub struct RunArgs {
    /// Scene file (TOML); without one the built-in default scene runs.
    pub scene: Option<PathBuf>,
    /// Output folder [default: out/<scene name>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Frames to run, instead of the scene's `time.frames`.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub frames: Option<u32>,
    /// Worker threads [default: one per core].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    pub threads: Option<u16>,
    /// No progress bar or summary; only errors are printed.
    #[arg(long, short)]
    pub quiet: bool,
    /// Draw each frame into DIR/preview as soon as it is written (as `powder render`).
    #[arg(long)]
    pub preview: bool,
    /// Continue from DIR/checkpoint.bin: the frames after it are made again, bit for bit
    /// as an uninterrupted run would have made them.
    #[arg(long)]
    pub resume: bool,
    /// Save DIR/checkpoint.bin every N frames (and after the last one) [default: 1, and
    /// at the start]. Above 1, frames after no checkpoint keep a copy of the state in
    /// memory to roll a failed substep back to.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub checkpoint_every: Option<u32>,
}

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Scene files to time, each in its own process [default: the built-in 64^3 throw].
    pub scenes: Vec<PathBuf>,
    /// The six Table 1 scenes (throwing, sandstorm, interaction1-3, explosion).
    #[arg(long)]
    pub table1: bool,
    /// Folder of the Table 1 scene files [default: scenes/].
    #[arg(long = "scenes", value_name = "DIR")]
    pub scenes_dir: Option<PathBuf>,
    /// Throwing (or SCENE) at 1, 8 and 27 particles per cell, then at 1 and 2 threads, twice.
    #[arg(long)]
    pub scaling: bool,
    /// Particles per cell for --scaling (cubes) [default: 1,8,27].
    #[arg(long, value_name = "LIST", value_delimiter = ',', value_parser = clap::value_parser!(u32).range(1..))]
    pub scale_ppc: Vec<u32>,
    /// Thread counts for --scaling [default: 1,2].
    #[arg(long, value_name = "LIST", value_delimiter = ',', value_parser = clap::value_parser!(u16).range(1..))]
    pub scale_threads: Vec<u16>,
    /// Throwing (or SCENE) at 1 particle per cell on its grid and on one of half-size cells,
    /// for the bar on pressure iterations against resolution (frames 4-12: the impact).
    #[arg(long)]
    pub resolution: bool,
    /// Replace the scenes' `material.particles_per_cell`.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub ppc: Option<u32>,
    /// Cells N times smaller: N times the scenes' resolution per axis, cell_size over N.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=8))]
    pub refine: Option<u32>,
    /// Replace the scenes' `smog.step_every`: the smog steps once every N substeps.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=64))]
    pub smog_every: Option<u32>,
    /// A small built-in scene (32^3 cells, 30k grains, 3 frames) for a quick check.
    #[arg(long)]
    pub quick: bool,
    /// Worker threads [default: one per core].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    pub threads: Option<u16>,
    /// Frames to run [default: 40 for scene files, 10 built-in, 3 with --quick].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub frames: Option<u32>,
    /// First frame of the median window [default: 10; built-in: 1].
    #[arg(long, value_name = "A", value_parser = clap::value_parser!(u32).range(1..))]
    pub from: Option<u32>,
    /// Last frame of the median window, clipped to the frames run [default: 40].
    #[arg(long, value_name = "B", value_parser = clap::value_parser!(u32).range(1..))]
    pub to: Option<u32>,
    /// Also print the rows as a Markdown table for BENCHMARKS.md.
    #[arg(long)]
    pub markdown: bool,
    /// Write every run's per-frame numbers to FILE as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Run one scene and print its record as one JSON line (the child of the others).
    #[arg(long, value_name = "SCENE", hide = true)]
    pub one: Option<PathBuf>,
}

/// Why a command failed, and so its exit code.
pub enum Failure {
    /// Bad scene or arguments: exit 2. The message is printed as it is (a scene error
    /// starts with `file:line:column:` so that editors can jump to it).
    Input(String),
    /// The run itself failed: exit 1.
    Run(String),
    /// A signal stopped the run cleanly: exit `code` (128 + the signal).
    Interrupted { code: u8, message: String },
}

impl Failure {
    fn report(self) -> ExitCode {
        match self {
            Failure::Input(m) => {
                eprintln!("{m}");
                ExitCode::from(2)
            }
            Failure::Run(m) => {
                eprintln!("error: {m}");
                ExitCode::from(1)
            }
            Failure::Interrupted { code, message } => {
                eprintln!("{message}");
                ExitCode::from(code)
            }
        }
    }
}

/// The scene-file spelling of a transfer scheme.
pub fn transfer_name(t: powder::TransferKind) -> &'static str {
    match t {
        powder::TransferKind::Apic => "apic",
        powder::TransferKind::Flip => "flip",
        powder::TransferKind::Pic => "pic",
    }
}

/// Builds the global thread pool once, before any parallel work.
pub fn set_threads(threads: Option<u16>) -> Result<(), Failure> {
    if let Some(n) = threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n as usize)
            .build_global()
            .map_err(|e| Failure::Run(format!("cannot start {n} threads: {e}")))?;
    }
    Ok(())
}

fn main() -> ExitCode {
    // Output piped into a reader that stops early (`powder validate x.toml | head -3`) ends
    // the process quietly, as it does other tools, not in a failed print. Rust ignores
    // SIGPIPE unless told; only pipes raise it, never the files a run writes.
    #[cfg(unix)]
    // SAFETY: before any thread is started; SIG_DFL is a valid disposition.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // A bug must still end in one line rather than a backtrace dump.
    std::panic::set_hook(Box::new(|info| {
        let at = info
            .location()
            .map(|l| format!(" at {}:{}", l.file(), l.line()))
            .unwrap_or_default();
        let msg = info
            .payload()
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| info.payload().downcast_ref::<String>().cloned())
            .unwrap_or_default();
        eprintln!("error: internal error{at}: {msg} (this is a bug in powder)");
    }));
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => run::run(&args),
        Command::Validate { scene } => validate::validate(&scene),
        Command::Bench(args) => bench::bench(&args),
        Command::Render(args) => render::render(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => f.report(),
    }
}
