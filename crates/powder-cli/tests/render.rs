//! `powder render` and `powder run --preview` end to end: frames, the animation,
//! `--compare` side by side, smog frames, errors.

use powder_render::Image;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;

use common::{powder, BIN};

/// 16^3 cells of 1 cm, a small cylinder of grains; `{name}` and `{transfer}` filled in.
/// No smog: these tests bring their own smog frames, so they test the renderer only.
const TINY: &str = r#"
name = "{name}"
[domain]
resolution = [16, 16, 16]
cell_size = 0.01
[time]
frames = 2
[smog]
enabled = false
[solver]
transfer = "{transfer}"
[[body]]
kind = "grain"
shape = { type = "cylinder", base = [0.08, 0.0, 0.08], radius = 0.04, height = 0.05 }
"#;

fn scratch(name: &str) -> PathBuf {
    common::scratch("render", name)
}

fn ok(o: &Output) {
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Runs the tiny scene as `name` with `transfer` into `dir/name`.
fn tiny_run(dir: &Path, name: &str, transfer: &str) -> PathBuf {
    let scene = dir.join(format!("{name}.toml"));
    let text = TINY.replace("{name}", name).replace("{transfer}", transfer);
    std::fs::write(&scene, text).unwrap();
    ok(&powder(
        &["run", scene.to_str().unwrap(), "--out", name, "--quiet"],
        dir,
    ));
    dir.join(name)
}

fn read(p: &Path) -> Image {
    Image::read_png(p).unwrap_or_else(|e| panic!("{e}"))
}

/// Frames in an animated PNG.
fn apng_frames(p: &Path) -> u32 {
    let file = std::io::BufReader::new(std::fs::File::open(p).unwrap());
    let reader = png::Decoder::new(file).read_info().unwrap();
    reader
        .info()
        .animation_control()
        .map_or(0, |a| a.num_frames)
}

#[test]
fn compare_puts_two_runs_side_by_side_frame_by_frame() {
    let dir = scratch("compare");
    let a = tiny_run(&dir, "tiny-apic", "apic");
    let b = tiny_run(&dir, "tiny-pic", "pic");
    for run in ["tiny-apic", "tiny-pic"] {
        ok(&powder(
            &["render", run, "--size", "160x120", "--quiet"],
            &dir,
        ));
    }
    let o = powder(
        &[
            "render",
            "--compare",
            "tiny-apic",
            "tiny-pic",
            "--size",
            "160x120",
            "--out",
            "both",
            "--quiet",
        ],
        &dir,
    );
    ok(&o);
    for f in ["0001", "0002"] {
        let both = read(&dir.join(format!("both/{f}.png")));
        assert_eq!((both.width, both.height), (320, 120));
        // Each half is that run's own picture, label and all.
        let left = read(&a.join(format!("preview/{f}.png")));
        let right = read(&b.join(format!("preview/{f}.png")));
        assert_eq!(Image::side_by_side(&[left.clone(), right.clone()]), both);
        assert_ne!(left, right, "the two runs should differ by frame {f}");
    }
    assert_eq!(apng_frames(&dir.join("both/animation.png")), 2);
    // Without --out, the comparison goes beside the first run.
    ok(&powder(
        &[
            "render",
            "--compare",
            "tiny-apic",
            "tiny-pic",
            "--size",
            "64x48",
            "-q",
        ],
        &dir,
    ));
    assert!(dir.join("compare-tiny-apic-tiny-pic/0002.png").is_file());
}

#[test]
fn render_writes_frames_and_an_animation_and_honours_the_frame_range() {
    let dir = scratch("frames");
    let run = tiny_run(&dir, "tiny", "apic");
    let o = powder(&["render", "tiny", "--size", "96x64"], &dir);
    ok(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("wrote 2 frames"), "{err}");
    let p1 = read(&run.join("preview/0001.png"));
    assert_eq!((p1.width, p1.height), (96, 64));
    assert_eq!(apng_frames(&run.join("preview/animation.png")), 2);
    // The same frame twice: the same bytes.
    let before = std::fs::read(run.join("preview/0002.png")).unwrap();
    ok(&powder(
        &[
            "render", "tiny", "--size", "96x64", "--frames", "2..2", "--out", "again", "-q",
        ],
        &dir,
    ));
    assert_eq!(std::fs::read(dir.join("again/0002.png")).unwrap(), before);
    assert!(!dir.join("again/0001.png").exists());
    assert_eq!(apng_frames(&dir.join("again/animation.png")), 1);
}

#[test]
fn run_preview_draws_each_frame() {
    let dir = scratch("preview");
    std::fs::write(
        dir.join("tiny.toml"),
        TINY.replace("{name}", "tiny").replace("{transfer}", "apic"),
    )
    .unwrap();
    ok(&powder(
        &["run", "tiny.toml", "--out", "tiny", "--preview", "--quiet"],
        &dir,
    ));
    for f in ["0001.png", "0002.png", "animation.png"] {
        assert!(dir.join("tiny/preview").join(f).is_file(), "{f} missing");
    }
    let img = read(&dir.join("tiny/preview/0002.png"));
    assert_eq!((img.width, img.height), (960, 540));
}

#[test]
fn smog_frames_are_drawn_and_bad_ones_are_errors() {
    let dir = scratch("smog");
    let run = tiny_run(&dir, "tiny", "apic");
    std::fs::create_dir_all(run.join("smog")).unwrap();
    // A known cloud in frame 1, none in frame 2.
    let mut rho = vec![0.0f32; 16 * 16 * 16];
    for k in 4..12 {
        for j in 4..12 {
            for i in 4..12 {
                rho[i + 16 * (j + 16 * k)] = 0.5;
            }
        }
    }
    powder_io::write_npy_f32(&run.join("smog/0001.npy"), [16, 16, 16], &rho).unwrap();
    ok(&powder(&["render", "tiny", "--size", "96x64", "-q"], &dir));
    ok(&powder(
        &[
            "render",
            "tiny",
            "--size",
            "96x64",
            "--out",
            "clear",
            "--extinction",
            "0",
            "-q",
        ],
        &dir,
    ));
    let cloudy = read(&run.join("preview/0001.png"));
    let clear = read(&dir.join("clear/0001.png"));
    let differ = (0..64)
        .flat_map(|y| (0..96).map(move |x| (x, y)))
        .filter(|&(x, y)| cloudy.pixel(x, y) != clear.pixel(x, y))
        .count();
    assert!(differ > 200, "smog changed only {differ} pixels");
    // Frame 2 has no smog file: the same with or without extinction.
    assert_eq!(
        read(&run.join("preview/0002.png")),
        read(&dir.join("clear/0002.png"))
    );

    // A grid of the wrong size is an error that names the file.
    powder_io::write_npy_f32(&run.join("smog/0002.npy"), [8, 8, 8], &[0.0; 512]).unwrap();
    let o = powder(&["render", "tiny", "--size", "96x64", "-q"], &dir);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("0002.npy") && err.contains("[16, 16, 16]"),
        "{err}"
    );
}

#[test]
fn bad_arguments_exit_2_with_one_line() {
    let dir = scratch("bad");
    tiny_run(&dir, "tiny", "apic");
    for (args, phrase) in [
        (vec!["render", "nowhere"], "not a powder run folder"),
        (vec!["render", "tiny", "tiny"], "--compare"),
        (vec!["render", "tiny", "--size", "12"], "WIDTHxHEIGHT"),
        (vec!["render", "tiny", "--frames", "5..9"], "no frames"),
        (vec!["render", "tiny", "--frames", "3..1"], "after the last"),
    ] {
        let o = powder(&args, &dir);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(phrase), "{args:?}: {err}");
    }
}

#[test]
fn an_mp4_is_made_where_ffmpeg_is_on_the_path() {
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch("ffmpeg");
    tiny_run(&dir, "tiny", "apic");
    // A stand-in ffmpeg that records its arguments and writes its last one, the output.
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let fake = bin.join("ffmpeg");
    std::fs::write(
        &fake,
        "#!/bin/sh\necho \"$@\" > \"$(dirname \"$0\")/args\"\nfor a; do last=$a; done\necho mp4 > \"$last\"\n",
    )
    .unwrap();
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let o = Command::new(BIN)
        .args(["render", "tiny", "--size", "64x48", "-q"])
        .current_dir(&dir)
        .env("PATH", path)
        .output()
        .unwrap();
    ok(&o);
    assert!(dir.join("tiny/preview/animation.mp4").is_file());
    let args = std::fs::read_to_string(bin.join("args")).unwrap();
    assert!(
        args.contains("-framerate 30")
            && args.contains("-start_number 1")
            && args.contains("%04d.png"),
        "{args}"
    );
}
