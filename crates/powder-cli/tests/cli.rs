//! The `powder` command end to end: files written, exit codes, one-line errors.

use std::path::{Path, PathBuf};

mod common;

use common::{powder, text};

/// 16^3 cells of 1 cm, a cylinder of about 2k grains, 3 frames.
const TINY: &str = r#"
name = "tiny"
[domain]
resolution = [16, 16, 16]
cell_size = 0.01
[time]
frames = 3
[[body]]
kind = "grain"
shape = { type = "cylinder", base = [0.08, 0.0, 0.08], radius = 0.04, height = 0.05 }
"#;

fn scratch(name: &str) -> PathBuf {
    common::scratch("cli", name)
}

fn frames_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir.join("particles"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn a_tiny_scene_runs_and_writes_every_file() {
    let dir = scratch("tiny");
    std::fs::write(dir.join("tiny.toml"), TINY).unwrap();
    let o = powder(&["run", "tiny.toml", "--quiet"], &dir);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    assert!(
        o.stdout.is_empty() && o.stderr.is_empty(),
        "--quiet printed something"
    );
    let out = dir.join("out/tiny");
    assert_eq!(frames_in(&out), ["0001.ply", "0002.ply", "0003.ply"]);
    let stats = std::fs::read_to_string(out.join("stats.jsonl")).unwrap();
    let lines: Vec<&str> = stats.lines().collect();
    assert_eq!(lines.len(), 3);
    for (i, l) in lines.iter().enumerate() {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        assert_eq!(v["frame"], i as u64 + 1);
        assert!(
            v["mass"]["total"].is_f64() && v["ms"]["pressure"].is_f64(),
            "{v}"
        );
    }
    let v: serde_json::Value = serde_json::from_str(lines[0]).unwrap();
    let n = v["particles"].as_u64().unwrap() as usize;
    assert!((1000..4000).contains(&n), "{n} particles");
    let frame = powder_io::read_ply(&out.join("particles/0003.ply")).unwrap();
    assert_eq!(frame.particles.len(), n);
    // The resolved scene is a complete scene file.
    let resolved = std::fs::read_to_string(out.join("scene.toml")).unwrap();
    assert!(
        resolved.contains("pressure_max_iterations = 500"),
        "{resolved}"
    );
}

#[test]
fn the_resolved_scene_runs_again_to_the_same_scene() {
    let dir = scratch("again");
    std::fs::write(dir.join("tiny.toml"), TINY).unwrap();
    let o = powder(&["run", "tiny.toml", "-q", "--out", "first"], &dir);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let o = powder(&["run", "first/scene.toml", "-q", "--out", "second"], &dir);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let a = std::fs::read_to_string(dir.join("first/scene.toml")).unwrap();
    let b = std::fs::read_to_string(dir.join("second/scene.toml")).unwrap();
    assert_eq!(a, b);
    assert_eq!(frames_in(&dir.join("second")).len(), 3);
}

#[test]
fn frames_on_the_command_line_override_the_scene() {
    let dir = scratch("frames");
    std::fs::write(dir.join("tiny.toml"), TINY).unwrap();
    let o = powder(
        &[
            "run",
            "tiny.toml",
            "--frames",
            "2",
            "--threads",
            "1",
            "--out",
            "o",
        ],
        &dir,
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    assert_eq!(frames_in(&dir.join("o")), ["0001.ply", "0002.ply"]);
    let stats = std::fs::read_to_string(dir.join("o/stats.jsonl")).unwrap();
    assert_eq!(stats.lines().count(), 2);
    let resolved = std::fs::read_to_string(dir.join("o/scene.toml")).unwrap();
    assert!(resolved.contains("frames = 2"), "{resolved}");
    // Not quiet and not a terminal: a line per frame and a summary, on stderr only.
    assert!(o.stdout.is_empty());
    assert!(
        text(&o.stderr).contains("wrote 2 frames"),
        "{}",
        text(&o.stderr)
    );
    // A shorter run in the same folder removes the frames it did not write.
    let o = powder(
        &["run", "tiny.toml", "--frames", "1", "-q", "--out", "o"],
        &dir,
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    assert_eq!(frames_in(&dir.join("o")), ["0001.ply"]);
}

#[test]
fn a_run_held_to_max_substeps_past_the_cfl_says_so_even_when_quiet() {
    let dir = scratch("cfl");
    // Grains thrown at 3 m/s across 1 cm cells need about 10 substeps a frame at CFL 1.
    let scene =
        TINY.replace("frames = 3", "frames = 2\nmax_substeps = 2") + "velocity = [3.0, 0.0, 0.0]\n";
    std::fs::write(dir.join("fast.toml"), scene).unwrap();
    let o = powder(&["run", "fast.toml", "-q", "--out", "o"], &dir);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let err = text(&o.stderr);
    assert!(
        err.starts_with("warning: 4 substeps exceeded the CFL number")
            && err.contains("max_substeps = 2")
            && err.lines().count() == 1,
        "{err}"
    );
    let stats = std::fs::read_to_string(dir.join("o/stats.jsonl")).unwrap();
    assert!(stats.contains("\"cfl_violations\":2"), "{stats}");
    // (Within the CFL number a quiet run says nothing: see
    // `a_tiny_scene_runs_and_writes_every_file`.)
}

/// A mesh's SDF is built in parallel when the scene loads: `--threads` must still work.
#[test]
fn threads_apply_to_scenes_with_meshes() {
    let dir = scratch("mesh-threads");
    let torus = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/meshes/torus.obj");
    std::fs::copy(torus, dir.join("torus.obj")).unwrap();
    let scene = format!(
        "{TINY}[[collider]]\nshape = {{ type = \"mesh\", path = \"torus.obj\", scale = 0.04, translate = [0.08, 0.1, 0.08] }}\n"
    );
    std::fs::write(dir.join("mesh.toml"), scene).unwrap();
    for threads in ["1", "2"] {
        let o = powder(
            &[
                "run",
                "mesh.toml",
                "--frames",
                "1",
                "--threads",
                threads,
                "-q",
                "--out",
                "o",
            ],
            &dir,
        );
        assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    }
}

/// The resolved scene names meshes by absolute path, but a checkpoint is tied to their
/// content: a run folder moved with its scene and mesh resumes; an edited mesh does not.
#[test]
fn a_moved_run_with_a_mesh_resumes() {
    let dir = scratch("mesh-moved");
    let (before, after) = (dir.join("before"), dir.join("after"));
    std::fs::create_dir_all(&before).unwrap();
    let torus = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/meshes/torus.obj");
    std::fs::copy(torus, before.join("torus.obj")).unwrap();
    let scene = format!(
        "{TINY}[[collider]]\nshape = {{ type = \"mesh\", path = \"torus.obj\", scale = 0.04, translate = [0.08, 0.1, 0.08] }}\n"
    );
    std::fs::write(before.join("mesh.toml"), scene).unwrap();
    let run = |cwd: &Path, frames: &str| {
        let args = ["run", "mesh.toml", "--frames", frames, "-q", "--out", "o"];
        powder(&[&args[..], &["--resume"]].concat()[..], cwd)
    };
    let o = powder(
        &["run", "mesh.toml", "--frames", "1", "-q", "--out", "o"],
        &before,
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    std::fs::rename(&before, &after).unwrap();
    let o = run(&after, "2");
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    assert_eq!(frames_in(&after.join("o")), ["0001.ply", "0002.ply"]);
    // The same path with other bytes is another scene.
    let obj = after.join("torus.obj");
    let edited = std::fs::read_to_string(&obj).unwrap() + "\n# edited\n";
    std::fs::write(&obj, edited).unwrap();
    let o = run(&after, "3");
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("different scene"), "{err}");
}

#[test]
fn bad_scenes_exit_2_with_one_located_line() {
    let dir = scratch("bad");
    let cases = [
        (
            "unknown-key.toml",
            "[domain]\nresolution = [16, 16, 16]\ncelsize = 0.01\n",
            3,
            "domain.celsize",
        ),
        (
            "negative-cell.toml",
            "\n[domain]\ncell_size = -0.01\n",
            3,
            "domain.cell_size",
        ),
        (
            "zero-resolution.toml",
            "[domain]\nresolution = [16, 0, 16]\n",
            2,
            "domain.resolution[1]",
        ),
        (
            "missing-field.toml",
            "[[body]]\nshape = { type = \"box\", min = [0, 0, 0] }\n",
            2,
            "body[0].shape.max",
        ),
        ("syntax.toml", "[domain\nresolution = 3\n", 1, ""),
    ];
    for (file, body, line, key) in cases {
        std::fs::write(dir.join(file), body).unwrap();
        for cmd in ["run", "validate"] {
            let o = powder(
                &[cmd, file, "--out", "o"][..if cmd == "run" { 4 } else { 2 }],
                &dir,
            );
            let err = text(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{cmd} {file}: {err}");
            assert_eq!(err.lines().count(), 1, "{cmd} {file}: {err}");
            assert!(
                err.starts_with(&format!("{file}:{line}:")),
                "{cmd} {file}: {err}"
            );
            assert!(err.contains(key), "{cmd} {file}: {err}");
            assert!(!err.contains("panicked"), "{err}");
        }
    }
    assert!(
        !dir.join("o").exists(),
        "a bad scene must not create output"
    );
    let o = powder(&["run", "no-such-file.toml"], &dir);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("no-such-file.toml"));
}

#[test]
fn bad_arguments_exit_2() {
    let dir = scratch("args");
    for args in [
        &["run", "--frames", "0"][..],
        &["run", "--threads", "0"],
        &["run", "--frames", "many"],
        &["run", "--bogus"],
        &["frobnicate"],
        &["validate"],
        &[],
    ] {
        let o = powder(args, &dir);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o.stderr));
    }
    let o = powder(&["--help"], &dir);
    assert_eq!(o.status.code(), Some(0));
    assert!(text(&o.stdout).contains("run"));
}

#[test]
fn an_unwritable_output_folder_exits_1_naming_the_path() {
    let dir = scratch("unwritable");
    std::fs::write(dir.join("tiny.toml"), TINY).unwrap();
    std::fs::write(dir.join("a-file"), b"").unwrap();
    let o = powder(&["run", "tiny.toml", "-q", "--out", "a-file/out"], &dir);
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("a-file/out"), "{err}");
}

#[test]
fn validate_prints_the_cost_of_a_run() {
    let dir = scratch("validate");
    std::fs::write(dir.join("tiny.toml"), TINY).unwrap();
    let o = powder(&["validate", "tiny.toml"], &dir);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    for word in ["particles", "4096 cells", "frames", "memory", "per frame"] {
        assert!(s.contains(word), "`{word}` missing:\n{s}");
    }
    assert!(!dir.join("out").exists(), "validate must not write output");
}

#[test]
fn without_a_scene_the_built_in_default_runs() {
    let dir = scratch("default");
    let o = powder(&["run", "--frames", "1", "-q"], &dir);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    assert_eq!(frames_in(&dir.join("out/default")), ["0001.ply"]);
    let resolved = std::fs::read_to_string(dir.join("out/default/scene.toml")).unwrap();
    assert!(resolved.contains("name = \"default\""), "{resolved}");
}

#[test]
fn the_quick_bench_prints_a_table() {
    let dir = scratch("bench");
    let o = powder(&["bench", "--quick", "--frames", "1"], &dir);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    for word in ["30000 grains", "ms/substep", "pressure", "med", "peak RSS"] {
        assert!(s.contains(word), "`{word}` missing:\n{s}");
    }
}

/// A reader that stops early (`powder validate x.toml | head -3`) ends the command quietly,
/// not with an internal error about a failed print.
#[test]
fn output_into_a_closed_pipe_is_no_internal_error() {
    let dir = scratch("closed-pipe");
    std::fs::write(dir.join("tiny.toml"), TINY).unwrap();
    let mut child = std::process::Command::new(common::BIN)
        .args(["validate", "tiny.toml"])
        .current_dir(&dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Closed before the child writes: its first line meets a pipe with no reader.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = text(&out.stderr);
    assert!(!err.contains("internal error"), "{err}");
    assert!(err.is_empty(), "{err}");
}
