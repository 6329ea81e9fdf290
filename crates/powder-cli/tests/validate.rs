//! `powder validate`: the first time step and substeps a run will take, and warnings for
//! thin colliders and bodies that start inside solids.

use powder::Simulation;
use powder_scene::Scene;
use std::path::PathBuf;
use std::process::Command;

mod common;

use common::BIN;

fn scratch(name: &str) -> PathBuf {
    common::scratch("validate", name)
}

/// Writes `text` as `name.toml` in a fresh folder and validates it: (stdout, the scene).
fn validate(name: &str, text: &str, files: &[(&str, &str)]) -> (String, Scene) {
    let dir = scratch(name);
    for (f, t) in files {
        std::fs::write(dir.join(f), t).unwrap();
    }
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    let o = Command::new(BIN)
        .arg("validate")
        .arg(&path)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert_eq!(
        o.status.code(),
        Some(0),
        "{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    (out, Scene::from_file(&path).unwrap())
}

fn warnings(out: &str) -> Vec<&str> {
    out.lines().filter(|l| l.starts_with("warning: ")).collect()
}

/// `first 1.234e-3 s` -> 1.234e-3, and the substeps after it.
fn time_step(out: &str) -> (f64, u32) {
    let line = out
        .lines()
        .find(|l| l.trim_start().starts_with("time step"))
        .unwrap_or_else(|| panic!("no time step line:\n{out}"));
    let dt = line
        .split("first ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap();
    let n = line.split("), ").nth(1).unwrap().split(' ').next().unwrap();
    (dt.parse().unwrap(), n.parse().unwrap())
}

const THROWN: &str = "[domain]\nresolution = [16, 16, 16]\ncell_size = 0.01\n[[body]]\nshape = { type = \"sphere\", center = [0.08, 0.08, 0.08], radius = 0.04 }\nvelocity = [3, 0, 0]\nangular_velocity = [0, 20, 0]\n";

/// The smog's own stepping is named where it is not every substep.
#[test]
fn the_smog_stepped_less_often_is_named() {
    let (out, _) = validate(
        "smog-every",
        &format!("{THROWN}[smog]\nstep_every = 3\n"),
        &[],
    );
    assert!(
        out.contains("smog       steps once every 3 substeps"),
        "{out}"
    );
    let (out, _) = validate("smog-default", THROWN, &[]);
    assert!(!out.contains("smog       steps"), "{out}");
}

#[test]
fn the_first_step_is_the_simulations_cfl_step() {
    let (out, scene) = validate("thrown", THROWN, &[]);
    let (dt, substeps) = time_step(&out);
    let sim = Simulation::new(
        scene.params.clone(),
        scene.colliders.clone(),
        scene.particles(),
    )
    .unwrap();
    let want = powder::step::cfl_dt(&sim) as f64;
    assert!(
        (dt / want - 1.0).abs() < 1e-3,
        "printed {dt}, cfl_dt {want}\n{out}"
    );
    let frame = 1.0 / scene.params.time.fps as f64;
    assert_eq!(substeps, (frame / want).ceil() as u32, "{out}");
    assert!(warnings(&out).is_empty(), "{out}");
}

#[test]
fn a_frame_capped_by_max_substeps_says_so() {
    let text = format!("{THROWN}[time]\nmax_substeps = 2\n");
    let (out, _) = validate("capped", &text, &[]);
    assert_eq!(time_step(&out).1, 2, "{out}");
    assert!(out.contains("capped by max_substeps = 2"), "{out}");
}

#[test]
fn thin_colliders_are_warned_about_with_their_thickness() {
    let text = "[domain]\nresolution = [16, 16, 16]\ncell_size = 0.01\n[[collider]]\nshape = { type = \"box\", min = [0.02, 0.05, 0.02], max = [0.14, 0.062, 0.14] }\n[[collider]]\nshape = { type = \"sphere\", center = [0.08, 0.12, 0.08], radius = 0.03 }\n[[collider]]\nshape = { type = \"capsule\", a = [0.02, 0.1, 0.02], b = [0.14, 0.1, 0.02], radius = 0.004 }\n[[collider]]\nshape = { type = \"union\", parts = [{ type = \"sphere\", center = [0.1, 0.1, 0.1], radius = 0.03 }, { type = \"cylinder\", base = [0.05, 0, 0.05], radius = 0.005, height = 0.05 }] }\n";
    let (out, _) = validate("thin", text, &[]);
    assert_eq!(
        warnings(&out),
        [
            "warning: collider[0] (box) is 1.2 cells thick at its thinnest; thin colliders leak at speed",
            "warning: collider[2] (capsule) is 0.8 cells thick at its thinnest; thin colliders leak at speed",
            "warning: collider[3] (union) is 1.0 cells thick at its thinnest; thin colliders leak at speed",
        ],
        "{out}"
    );
}

/// A 1 cm plate as an OBJ mesh is found thin from its distance field; a 10 cm cube is not.
#[test]
fn thin_meshes_are_found_from_their_distance_field() {
    let cuboid = |x: f32, y: f32, z: f32| {
        let mut s = String::new();
        for i in 0..8 {
            let v = [i & 1, (i >> 1) & 1, (i >> 2) & 1];
            s += &format!(
                "v {} {} {}\n",
                v[0] as f32 * x,
                v[1] as f32 * y,
                v[2] as f32 * z
            );
        }
        // Outward faces of the unit cube's corner numbering (x fastest).
        for f in [
            [1, 3, 4, 2],
            [5, 6, 8, 7],
            [1, 2, 6, 5],
            [3, 7, 8, 4],
            [1, 5, 7, 3],
            [2, 4, 8, 6],
        ] {
            s += &format!("f {} {} {} {}\n", f[0], f[1], f[2], f[3]);
        }
        s
    };
    let plate = cuboid(0.12, 0.01, 0.12);
    let block = cuboid(0.1, 0.1, 0.1);
    let text = "[domain]\nresolution = [16, 16, 16]\ncell_size = 0.01\n[[collider]]\nshape = { type = \"mesh\", path = \"plate.obj\", translate = [0.02, 0.05, 0.02] }\n[[collider]]\nshape = { type = \"mesh\", path = \"block.obj\", translate = [0.03, 0.03, 0.03] }\n";
    let (out, _) = validate(
        "mesh",
        text,
        &[("plate.obj", &plate), ("block.obj", &block)],
    );
    let w = warnings(&out);
    assert_eq!(w.len(), 1, "{out}");
    let cells: f32 = w[0]
        .strip_prefix("warning: collider[0] (mesh) is ")
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{out}"));
    // Samples every half cell: the plate's depth is seen to within one spacing.
    assert!((0.5..=1.0).contains(&cells), "{cells}\n{out}");
}

#[test]
fn bodies_starting_inside_colliders_are_warned_about() {
    let text = format!(
        "{THROWN}[[collider]]\nshape = {{ type = \"box\", min = [0, 0, 0], max = [0.16, 0.06, 0.16] }}\n"
    );
    let (out, scene) = validate("overlap", &text, &[]);
    let inside = scene
        .particles()
        .x
        .iter()
        .filter(|x| scene.colliders[0].sdf(**x, 0.0) < 0.0)
        .count();
    assert!(inside > 0);
    let n = scene.particles().len();
    assert_eq!(
        warnings(&out),
        [format!("warning: body[0]: {inside} of its {n} particles start inside collider[0]; they are pushed out in the first substep")],
        "{out}"
    );
}
