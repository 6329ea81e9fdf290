//! `powder render`: preview images and an animation of runs, one or side by side; and the
//! `--preview` of `powder run`.

use crate::{set_threads, Failure};
use powder_render::{
    parse_frames, parse_size, render_runs, Options, Preview, RenderError, RenderJob,
};
use powder_scene::Scene;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct RenderArgs {
    /// Run folders written by `powder run --out DIR`; more than one needs --compare.
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<PathBuf>,
    /// Put the runs side by side, frame by frame, each labelled with its scene name.
    #[arg(long)]
    pub compare: bool,
    /// Output folder [default: DIR/preview; with --compare, compare-A-B beside the first run].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Size of each run's picture, pixels.
    #[arg(long, value_name = "WxH", default_value = "960x540", value_parser = parse_size)]
    pub size: (usize, usize),
    /// Frames to render, both ends included: A..B, A.., ..B or N [default: all].
    #[arg(long, value_name = "A..B", value_parser = parse_frames)]
    pub frames: Option<(u32, u32)>,
    /// Smog extinction per unit density, m^2/kg (light through L metres of density rho
    /// keeps exp(-K rho L)).
    #[arg(long, value_name = "K", default_value_t = powder_render::EXTINCTION)]
    pub extinction: f32,
    /// Worker threads [default: one per core].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    pub threads: Option<u16>,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub quiet: bool,
}

fn failure(e: RenderError) -> Failure {
    match e {
        RenderError::Input(m) | RenderError::Scene(m) => Failure::Input(m),
        other => Failure::Run(other.to_string()),
    }
}

pub fn render(args: &RenderArgs) -> Result<(), Failure> {
    if args.dirs.len() > 1 && !args.compare {
        return Err(Failure::Input(format!(
            "{} run folders given: add --compare to put them side by side, or render one at a time",
            args.dirs.len()
        )));
    }
    if !(args.extinction.is_finite() && args.extinction >= 0.0) {
        return Err(Failure::Input(format!(
            "--extinction {}: must be a finite number >= 0 (m^2/kg)",
            args.extinction
        )));
    }
    set_threads(args.threads)?;
    let job = RenderJob {
        dirs: args.dirs.clone(),
        out: args.out.clone(),
        size: args.size,
        frames: args.frames,
        extinction: args.extinction,
    };
    let quiet = args.quiet;
    let done = render_runs(&job, |frame, n, total, ms| {
        if !quiet {
            eprintln!("frame {frame} ({n}/{total}): {ms:.0} ms");
        }
    })
    .map_err(failure)?;
    if !quiet {
        for w in &done.warnings {
            eprintln!("warning: {w}");
        }
        let mut ms = done.ms.clone();
        ms.sort_by(f64::total_cmp);
        let names: Vec<String> = done
            .animations
            .iter()
            .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
            .collect();
        eprintln!(
            "wrote {} frames and {} to {}; median {:.0} ms a frame",
            done.frames.len(),
            names.join(", "),
            done.out.display(),
            ms[ms.len() / 2]
        );
    }
    Ok(())
}

/// The preview of `powder run --preview`, if asked for.
pub fn preview(on: bool, scene: &Scene, root: &Path) -> Result<Option<Preview>, Failure> {
    if !on {
        return Ok(None);
    }
    Preview::new(scene, root, scene.frames, Options::default())
        .map(Some)
        .map_err(failure)
}

pub fn preview_frame(p: Option<&mut Preview>, frame: u32) -> Result<(), Failure> {
    match p {
        Some(p) => p.frame(frame).map(|_| ()).map_err(failure),
        None => Ok(()),
    }
}

pub fn finish_preview(p: Option<Preview>, quiet: bool) -> Result<(), Failure> {
    let Some(p) = p else { return Ok(()) };
    let out = p.out().to_owned();
    let (_, warnings) = p.finish().map_err(failure)?;
    if !quiet {
        for w in &warnings {
            eprintln!("warning: {w}");
        }
        eprintln!("preview frames and animation.png in {}", out.display());
    }
    Ok(())
}
