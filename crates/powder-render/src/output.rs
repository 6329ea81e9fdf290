//! From run folders to preview files: `DIR/preview/NNNN.png` per frame and one animation
//! (`animation.png`, an animated PNG; `animation.mp4` too where `ffmpeg` is on PATH).

use crate::image::write_apng;
use crate::stage::{smog_volume, Frame, Stage};
use crate::{Image, Options, RenderError};
use powder_io::frame_name;
use powder_scene::Scene;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A run's output folder: its resolved scene and the frames it holds.
pub struct RunDir {
    pub root: PathBuf,
    pub scene: Scene,
    /// Frame numbers of `particles/NNNN.ply`, ascending.
    pub frames: Vec<u32>,
}

/// Numbers of the files `NNNN.<ext>` (at least four digits) in `dir`, ascending.
fn numbered(dir: &Path, ext: &str) -> Vec<u32> {
    let mut v: Vec<u32> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let stem = name.strip_suffix(ext)?.strip_suffix('.')?;
            (stem.len() >= 4 && stem.bytes().all(|b| b.is_ascii_digit()))
                .then(|| stem.parse().ok())
                .flatten()
        })
        .collect();
    v.sort_unstable();
    v
}

impl RunDir {
    pub fn open(root: &Path) -> Result<RunDir, RenderError> {
        let scene_path = root.join("scene.toml");
        if !scene_path.is_file() {
            return Err(RenderError::Input(format!(
                "{}: not a powder run folder (no scene.toml; `powder run --out DIR` writes one)",
                root.display()
            )));
        }
        let scene = Scene::from_file(&scene_path).map_err(|e| RenderError::Scene(e.to_string()))?;
        let frames = numbered(&root.join("particles"), "ply");
        Ok(RunDir {
            root: root.to_owned(),
            scene,
            frames,
        })
    }

    /// Particles of `frame` and its smog where `smog/NNNN.npy` exists.
    pub fn load(&self, frame: u32) -> Result<Frame, RenderError> {
        load_frame(&self.root, &self.scene, frame)
    }
}

fn load_frame(root: &Path, scene: &Scene, frame: u32) -> Result<Frame, RenderError> {
    let name = frame_name(frame);
    let ply = powder_io::read_ply(&root.join("particles").join(format!("{name}.ply")))?;
    let mut out = Frame::from_ply(&ply);
    out.time = frame as f32 / scene.params.time.fps;
    let smog = root.join("smog").join(format!("{name}.npy"));
    if smog.is_file() {
        let (dims, data) = powder_io::read_npy_f32(&smog)?;
        let d = &scene.params.domain;
        out.smog = Some(
            smog_volume(dims, data, d.resolution, d.cell_size)
                .map_err(|e| RenderError::Decode(smog.clone(), e))?,
        );
    }
    Ok(out)
}

/// `WIDTHxHEIGHT`, each in 16..=8192.
pub fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("size `{s}`: expected WIDTHxHEIGHT, e.g. 960x540"))?;
    let dim = |v: &str| {
        v.trim()
            .parse::<usize>()
            .ok()
            .filter(|n| (16..=8192).contains(n))
            .ok_or_else(|| {
                format!("size `{s}`: width and height must be whole numbers in 16..=8192")
            })
    };
    Ok((dim(w)?, dim(h)?))
}

/// Frames `A..B` (both included), `A..`, `..B` or `N`.
pub fn parse_frames(s: &str) -> Result<(u32, u32), String> {
    let bad = || {
        format!("frames `{s}`: expected A..B (both included), A.., ..B or N, frames counted from 1")
    };
    let num = |v: &str, default: u32| -> Result<u32, String> {
        if v.trim().is_empty() {
            Ok(default)
        } else {
            v.trim()
                .parse::<u32>()
                .ok()
                .filter(|&n| n >= 1)
                .ok_or_else(bad)
        }
    };
    let (a, b) = match s.split_once("..") {
        Some((a, b)) => (num(a, 1)?, num(b, u32::MAX)?),
        None => {
            let n = num(s, 0)?;
            if n == 0 {
                return Err(bad());
            }
            (n, n)
        }
    };
    if a > b {
        return Err(format!("frames `{s}`: the first frame is after the last"));
    }
    Ok((a, b))
}

/// What `powder render` was asked for.
#[derive(Clone, Debug)]
pub struct RenderJob {
    /// One run, or several to put side by side.
    pub dirs: Vec<PathBuf>,
    /// Default: `DIR/preview`, or `compare-A-B` beside the first run.
    pub out: Option<PathBuf>,
    /// Size of one run's picture.
    pub size: (usize, usize),
    /// Inclusive range of frame numbers.
    pub frames: Option<(u32, u32)>,
    pub extinction: f32,
}

/// What was written.
#[derive(Clone, Debug)]
pub struct Rendered {
    pub out: PathBuf,
    pub frames: Vec<u32>,
    /// Render time of each frame (all panels), ms, without reading and writing files.
    pub ms: Vec<f64>,
    pub animations: Vec<PathBuf>,
    /// Things that did not stop the job (ffmpeg failing, say).
    pub warnings: Vec<String>,
}

/// The label of a run's picture.
fn label(name: &str, frame: u32, fps: f32) -> String {
    format!("{name}  frame {frame}  {:.2} s", frame as f32 / fps)
}

/// Renders every requested frame of every run; `progress` hears of each frame written
/// (its number, how many so far, how many in all, ms to render).
pub fn render_runs(
    job: &RenderJob,
    mut progress: impl FnMut(u32, usize, usize, f64),
) -> Result<Rendered, RenderError> {
    let runs = job
        .dirs
        .iter()
        .map(|d| RunDir::open(d))
        .collect::<Result<Vec<_>, _>>()?;
    let Some(first) = runs.first() else {
        return Err(RenderError::Input("no run folder given".into()));
    };
    // Frames every run has, within the range.
    let (lo, hi) = job.frames.unwrap_or((1, u32::MAX));
    let frames: Vec<u32> = first
        .frames
        .iter()
        .copied()
        .filter(|f| (lo..=hi).contains(f) && runs.iter().all(|r| r.frames.binary_search(f).is_ok()))
        .collect();
    if frames.is_empty() {
        let what = if runs.len() > 1 {
            "that all the runs have"
        } else {
            ""
        };
        return Err(RenderError::Input(format!(
            "{}: no frames {what}{} to render",
            first.root.display(),
            match job.frames {
                Some((a, b)) if b == u32::MAX => format!(" from {a} on"),
                Some((a, b)) => format!(" in {a}..{b}"),
                None => String::new(),
            }
        )));
    }
    let out = job.out.clone().unwrap_or_else(|| {
        if runs.len() == 1 {
            first.root.join("preview")
        } else {
            let names: Vec<String> = runs
                .iter()
                .map(|r| {
                    r.root.file_name().map_or_else(
                        || r.scene.name.clone(),
                        |n| n.to_string_lossy().into_owned(),
                    )
                })
                .collect();
            first
                .root
                .parent()
                .unwrap_or(Path::new("."))
                .join(format!("compare-{}", names.join("-")))
        }
    });
    std::fs::create_dir_all(&out)
        .map_err(|e| powder_io::IoError::new("create the output folder", &out, e))?;

    let opts = Options {
        width: job.size.0,
        height: job.size.1,
        extinction: job.extinction,
        ..Options::default()
    };
    let stages: Vec<Stage> = runs
        .iter()
        .map(|r| Stage::from_scene(&r.scene, opts.clone()))
        .collect();
    // Runs of one scene name (apic/flip/pic of one file) are told apart by their folders.
    let names: Vec<String> = runs
        .iter()
        .map(|r| {
            let twin = runs.iter().filter(|o| o.scene.name == r.scene.name).count() > 1;
            match r.root.file_name() {
                Some(f) if twin => format!("{} ({})", r.scene.name, f.to_string_lossy()),
                _ => r.scene.name.clone(),
            }
        })
        .collect();
    let mut ms = Vec::with_capacity(frames.len());
    for (n, &f) in frames.iter().enumerate() {
        let loaded = runs
            .iter()
            .map(|r| r.load(f))
            .collect::<Result<Vec<_>, _>>()?;
        let t = Instant::now();
        let panels: Vec<Image> = loaded
            .iter()
            .zip(&stages)
            .zip(runs.iter().zip(&names))
            .map(|((frame, stage), (run, name))| {
                let mut img = stage.render(frame);
                img.draw_label(&label(name, f, run.scene.params.time.fps));
                img
            })
            .collect();
        let image = if panels.len() == 1 {
            panels
                .into_iter()
                .next()
                .unwrap_or_else(|| Image::new(0, 0))
        } else {
            Image::side_by_side(&panels)
        };
        let elapsed = t.elapsed().as_secs_f64() * 1e3;
        ms.push(elapsed);
        image.write_png(&out.join(format!("{}.png", frame_name(f))))?;
        progress(f, n + 1, frames.len(), elapsed);
    }
    let (animations, warnings) = animate(&out, &frames, first.scene.params.time.fps)?;
    Ok(Rendered {
        out,
        frames,
        ms,
        animations,
        warnings,
    })
}

/// `animation.png` from the frames' PNGs in `dir`, and `animation.mp4` where ffmpeg runs.
pub fn animate(
    dir: &Path,
    frames: &[u32],
    fps: f32,
) -> Result<(Vec<PathBuf>, Vec<String>), RenderError> {
    let apng = dir.join("animation.png");
    write_apng(&apng, frames.len(), fps, |i| {
        Image::read_png(&dir.join(format!("{}.png", frame_name(frames[i]))))
    })?;
    let mut written = vec![apng];
    let mut warnings = Vec::new();
    // image2 input reads a numbered sequence without gaps.
    let contiguous = frames.windows(2).all(|w| w[1] == w[0] + 1);
    if contiguous && !frames.is_empty() {
        let mp4 = dir.join("animation.mp4");
        let result = std::process::Command::new("ffmpeg")
            .args(["-y", "-loglevel", "error", "-framerate"])
            .arg(format!("{fps}"))
            .arg("-start_number")
            .arg(frames[0].to_string())
            .arg("-i")
            .arg(dir.join("%04d.png"))
            .args(["-frames:v"])
            .arg(frames.len().to_string())
            .args([
                "-vf",
                "pad=ceil(iw/2)*2:ceil(ih/2)*2",
                "-pix_fmt",
                "yuv420p",
            ])
            .arg(&mp4)
            .stdin(std::process::Stdio::null())
            .output();
        match result {
            Ok(o) if o.status.success() => written.push(mp4),
            Ok(o) => warnings.push(format!(
                "ffmpeg could not write {}: {}",
                mp4.display(),
                String::from_utf8_lossy(&o.stderr).trim()
            )),
            // No ffmpeg on PATH: the MP4 is optional.
            Err(_) => {}
        }
    }
    Ok((written, warnings))
}

/// `powder run --preview`: each frame drawn as soon as the run has written it.
pub struct Preview {
    stage: Stage,
    scene: Scene,
    root: PathBuf,
    out: PathBuf,
    frames: Vec<u32>,
}

impl Preview {
    /// Writes into `root/preview`, removing frames numbered above `frames` that an
    /// earlier, longer run left there.
    pub fn new(
        scene: &Scene,
        root: &Path,
        frames: u32,
        opts: Options,
    ) -> Result<Preview, RenderError> {
        let out = root.join("preview");
        std::fs::create_dir_all(&out)
            .map_err(|e| powder_io::IoError::new("create the output folder", &out, e))?;
        for f in numbered(&out, "png").into_iter().filter(|&f| f > frames) {
            let path = out.join(format!("{}.png", frame_name(f)));
            std::fs::remove_file(&path)
                .map_err(|e| powder_io::IoError::new("remove the old frame", &path, e))?;
        }
        Ok(Preview {
            stage: Stage::from_scene(scene, opts),
            scene: scene.clone(),
            root: root.to_owned(),
            out,
            frames: Vec::new(),
        })
    }

    /// Draws `frame` from the run's files; returns the ms it took to render.
    pub fn frame(&mut self, frame: u32) -> Result<f64, RenderError> {
        let data = load_frame(&self.root, &self.scene, frame)?;
        let t = Instant::now();
        let mut img = self.stage.render(&data);
        img.draw_label(&label(&self.scene.name, frame, self.scene.params.time.fps));
        let ms = t.elapsed().as_secs_f64() * 1e3;
        img.write_png(&self.out.join(format!("{}.png", frame_name(frame))))?;
        self.frames.push(frame);
        Ok(ms)
    }

    /// Writes the animation of the frames drawn.
    pub fn finish(self) -> Result<(Vec<PathBuf>, Vec<String>), RenderError> {
        animate(&self.out, &self.frames, self.scene.params.time.fps)
    }

    pub fn out(&self) -> &Path {
        &self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_and_frame_ranges_parse() {
        assert_eq!(parse_size("960x540"), Ok((960, 540)));
        assert!(parse_size("960").is_err() && parse_size("8x8").is_err());
        assert_eq!(parse_frames("3..7"), Ok((3, 7)));
        assert_eq!(parse_frames("5"), Ok((5, 5)));
        assert_eq!(parse_frames("..4"), Ok((1, 4)));
        assert_eq!(parse_frames("2.."), Ok((2, u32::MAX)));
        assert!(parse_frames("7..3").is_err());
        assert!(parse_frames("0").is_err() && parse_frames("a..b").is_err());
    }
}
