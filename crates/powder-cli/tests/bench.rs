//! `powder bench`: the columns and JSON keys it promises, and its one-line errors.
//! Timings are not checked: the machine may be loaded.

use std::path::{Path, PathBuf};

mod common;

use common::{powder, text};

/// 16^3 cells of 1 cm, a cylinder of about 2k grains.
const TINY: &str = r#"
name = "tiny"
[domain]
resolution = [16, 16, 16]
cell_size = 0.01
[[body]]
kind = "grain"
shape = { type = "cylinder", base = [0.08, 0.0, 0.08], radius = 0.04, height = 0.05 }
"#;

/// A folder holding tiny.toml.
fn scratch(name: &str) -> PathBuf {
    let dir = common::scratch("bench", name);
    std::fs::write(dir.join("tiny.toml"), TINY).unwrap();
    dir
}

/// The JSON document in `path`.
fn json_file(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn has_all(s: &str, words: &[&str]) {
    for w in words {
        assert!(s.contains(w), "`{w}` missing:\n{s}");
    }
}

#[test]
fn quick_prints_per_frame_rows_and_the_median() {
    let dir = scratch("quick");
    let o = powder(&["bench", "--quick", "--frames", "1", "--markdown"], &dir);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    has_all(
        &s,
        &[
            "30000 grains",
            "ms/frame",
            "ms/substep",
            "pressure",
            "smog",
            "p-iter/sub",
            "med",
            "peak RSS",
            "| scene | grid | particles | substeps/frame | ms/frame | paper ms/frame |",
        ],
    );
}

#[test]
fn one_prints_a_single_json_record() {
    let dir = scratch("one");
    let o = powder(&["bench", "--one", "tiny.toml", "--frames", "1"], &dir);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    assert_eq!(s.lines().count(), 1, "{s}");
    let v: serde_json::Value = serde_json::from_str(&s).unwrap();
    for key in [
        "scene",
        "grid",
        "particles_per_cell",
        "threads",
        "setup_ms",
        "particles_start",
        "peak_rss_bytes",
        "failure",
        "frames",
    ] {
        assert!(v.get(key).is_some(), "`{key}` missing: {s}");
    }
    assert_eq!(v["scene"], "tiny");
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 1);
    for key in [
        "frame",
        "ms",
        "substeps",
        "pressure_iterations",
        "pressure_iterations_max",
        "smog_pressure_iterations",
        "particles",
    ] {
        assert!(frames[0].get(key).is_some(), "frame `{key}` missing: {s}");
    }
    for stage in [
        "advect",
        "p2g",
        "pressure",
        "granular",
        "g2p",
        "transition",
        "smog",
    ] {
        assert!(
            frames[0]["stage_ms"][stage].is_number(),
            "stage `{stage}`: {s}"
        );
    }
}

#[test]
fn a_scene_file_gets_one_row_markdown_and_raw_json() {
    let dir = scratch("file");
    let o = powder(
        &[
            "bench",
            "tiny.toml",
            "--frames",
            "2",
            "--ppc",
            "1",
            "--smog-every",
            "2",
            "--markdown",
            "--json",
            "r.json",
        ],
        &dir,
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    has_all(
        &s,
        &[
            "ms/frame",
            "paper",
            "ratio",
            "ms/substep",
            "p-it (max)",
            "smog-it",
            "peak RSS",
            "B/part",
            "ms per stage per substep",
            "ms per stage per frame",
            "frame 1",
            // Another particle count and smog stepping than the file's: named apart from
            // the paper's scene.
            "| tiny@ppc1@smog2 | 16x16x16 |",
        ],
    );
    let v = json_file(&dir.join("r.json"));
    // The machine it ran on, in the header and the JSON.
    has_all(&s, &["machine:", "logical CPUs"]);
    assert!(v["machine"]["cpu"].is_string(), "{v}");
    assert!(v["machine"]["logical_cpus"].as_u64() >= Some(1), "{v}");
    let run = &v["runs"][0];
    assert_eq!(run["record"]["particles_per_cell"], 1);
    assert_eq!(run["record"]["smog_step_every"], 2);
    assert_eq!(run["record"]["frames"].as_array().unwrap().len(), 2);
    for key in [
        "ms_frame_median",
        "substeps_mean",
        "bytes_per_particle",
        "first_ms",
    ] {
        assert!(run["summary"].get(key).is_some(), "summary `{key}`: {v}");
    }
}

#[test]
fn scaling_reports_the_ratio_to_linear_and_the_speed_up() {
    let dir = scratch("scaling");
    let o = powder(
        &[
            "bench",
            "--scaling",
            "tiny.toml",
            "--frames",
            "1",
            "--scale-ppc",
            "1,8",
            "--scale-threads",
            "1,2",
            "--threads",
            "2",
        ],
        &dir,
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    has_all(
        &s,
        &[
            "ppc=1",
            "ppc=8",
            "threads=1",
            "linear (frame)",
            "B/particle+",
            "speed-up",
        ],
    );
    // The thread counts in turn, twice, each round its own run.
    let at = |l: &str| s.find(l).unwrap_or_else(|| panic!("no {l} in {s}"));
    assert!(at("threads=1 ") < at("threads=2 "), "{s}");
    assert!(at("threads=2 ") < at("threads=1 #2"), "{s}");
    assert!(at("threads=1 #2") < at("threads=2 #2"), "{s}");
    has_all(&s, &["mean of 2 alternated rounds"]);
    has_all(&s, &["lower of median ms/frame and mean ms/substep"]);
    // The memory bandwidth at each thread count, the ceiling of stages bound by memory.
    has_all(
        &s,
        &[
            "memory bandwidth (STREAM triad",
            "GB/s at 1 thread(s) (1.00x)",
            "GB/s at 2 thread(s)",
        ],
    );
}

/// One particle count is no measure of linearity: no verdict is given on it.
#[test]
fn scaling_with_one_particle_count_gives_no_linearity_verdict() {
    let dir = scratch("scaling-one");
    let o = powder(
        &[
            "bench",
            "--scaling",
            "tiny.toml",
            "--frames",
            "1",
            "--scale-ppc",
            "1",
            "--scale-threads",
            "1",
        ],
        &dir,
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    has_all(&s, &["linear in particles within 20%: not measured"]);
}

/// The same scene on its grid and on one of half-size cells, and the iterations' verdict.
#[test]
fn resolution_runs_the_scene_on_a_grid_twice_as_fine() {
    let dir = scratch("resolution");
    let o = powder(
        &[
            "bench",
            "--resolution",
            "tiny.toml",
            "--frames",
            "2",
            "--json",
            "r.json",
        ],
        &dir,
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    has_all(
        &s,
        &[
            "16x16x16",
            "32x32x32",
            "all its rounds together",
            "at most 20 iterations to 1e-6 at both resolutions: met",
        ],
    );
    let doc = json_file(&dir.join("r.json"));
    let rows = doc["resolution"].as_array().expect("a resolution array");
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["grid"][0], 16);
    assert_eq!(rows[1]["grid"][0], 32);
    let dx = |r: &serde_json::Value| r["cell_size"].as_f64().unwrap();
    assert!((dx(&rows[0]) / dx(&rows[1]) - 2.0).abs() < 1e-6);
    // One particle per cell: the fine grid's body holds eight times the particles, about.
    let n = |r: &serde_json::Value| r["particles"].as_f64().unwrap();
    let ratio = n(&rows[1]) / n(&rows[0]);
    assert!((6.0..10.0).contains(&ratio), "{ratio}");
}

/// `--refine` runs a scene file on cells N times smaller, the body in metres as before.
#[test]
fn refine_divides_the_cells() {
    let dir = scratch("refine");
    let o = powder(
        &[
            "bench",
            "--one",
            "tiny.toml",
            "--frames",
            "1",
            "--refine",
            "2",
        ],
        &dir,
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let rec: serde_json::Value = serde_json::from_str(text(&o.stdout).trim()).unwrap();
    assert_eq!(rec["grid"], serde_json::json!([32, 32, 32]));
    // Named apart, so that no Table 1 figure or bar is held against it.
    assert_eq!(rec["scene"], "tiny@2x");
    assert!((rec["cell_size"].as_f64().unwrap() - 0.005).abs() < 1e-9);
    // Eight particles per cell (the default) of cells 8 times smaller: 8 times the count.
    let base = powder(&["bench", "--one", "tiny.toml", "--frames", "1"], &dir);
    let base: serde_json::Value = serde_json::from_str(text(&base.stdout).trim()).unwrap();
    let ratio =
        rec["particles_start"].as_f64().unwrap() / base["particles_start"].as_f64().unwrap();
    assert!((6.0..10.0).contains(&ratio), "{ratio}");
}

#[test]
fn the_table1_figures_are_keyed_by_scene_name() {
    let dir = scratch("paper");
    std::fs::write(
        dir.join("explosion.toml"),
        TINY.replace("\"tiny\"", "\"explosion\""),
    )
    .unwrap();
    let o = powder(&["bench", "explosion.toml", "--frames", "1"], &dir);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    has_all(&s, &["187.09", "Explosion peak RSS"]);
}

#[test]
fn bad_arguments_and_missing_files_get_one_line_and_exit_2() {
    let dir = scratch("errors");
    std::fs::create_dir_all(dir.join("empty")).unwrap();
    for (args, says) in [
        (&["bench", "no-such.toml"][..], "no-such.toml"),
        (&["bench", "--one", "no-such.toml"], "no-such.toml"),
        (&["bench", "--table1", "--scenes", "empty"], "throwing.toml"),
        (&["bench", "--from", "20", "--to", "10"], "--from"),
        (&["bench", "--quick", "tiny.toml"], "--quick"),
        (
            &["bench", "--scaling", "--scale-ppc", "4", "tiny.toml"],
            "cube",
        ),
        (&["bench", "--scale-threads", "1"], "--scaling"),
        (&["bench", "--table1", "tiny.toml"], "--table1"),
        (&["bench", "--resolution", "--scaling"], "--resolution"),
        (&["bench", "--resolution", "--refine", "2"], "refinement"),
        (&["bench", "--refine", "2"], "--refine"),
        (&["bench", "--smog-every", "2"], "--smog-every"),
    ] {
        let o = powder(args, &dir);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
        assert!(
            !err.contains("panicked") && !err.contains("internal error"),
            "{err}"
        );
        assert!(o.stdout.is_empty(), "{args:?}");
    }
    // Out of clap's ranges.
    for args in [
        &["bench", "--frames", "0"][..],
        &["bench", "tiny.toml", "--refine", "9"],
        &["bench", "tiny.toml", "--smog-every", "0"],
    ] {
        let o = powder(args, &dir);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
    }
}
