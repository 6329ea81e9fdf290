//! Good scenes: defaults, the resolved form, the built-in scene and its file.

use powder::{Kind, Params, Shape, TransferKind, Vec3};
use powder_scene::{Scene, DEFAULT_SCENE};

const FULL: &str = r#"
name = "full"
seed = 9
[domain]
resolution = [20, 12, 16]
cell_size = 0.02
open = ["+y", "-x"]
[time]
fps = 24
frames = 5
cfl = 0.5
max_substeps = 16
[physics]
gravity = [0, -3.7, 0.5]
[solver]
transfer = "flip"
flip_ratio = 0.9
pressure_tolerance = 1e-5
pressure_max_iterations = 200
[material]
density = 1450.5
friction_angle = 35
cohesion = 12.5
wall_friction = 0.3
particles_per_cell = 27
[[body]]
kind = "grain"
shape = { type = "box", min = [0.02, 0.02, 0.02], max = [0.12, 0.1, 0.1] }
velocity = [1, 0, -0.25]
angular_velocity = [0, 2, 0]
[[body]]
kind = "dust"
shape = { type = "union", parts = [
    { type = "sphere", center = [0.3, 0.1, 0.15], radius = 0.05 },
    { type = "capsule", a = [0.2, 0.15, 0.1], b = [0.3, 0.15, 0.1], radius = 0.03 },
    { type = "cylinder", base = [0.3, 0.0, 0.2], radius = 0.04, height = 0.08 },
] }
[[collider]]
shape = { type = "box", min = [0.15, 0.0, 0.0], max = [0.2, 0.05, 0.32] }
friction = 0.8
[[collider]]
shape = { type = "sphere", center = [0.35, 0.2, 0.25], radius = 0.03 }
"#;

#[test]
fn an_empty_scene_is_all_defaults() {
    let s = Scene::from_str("", "empty.toml").unwrap();
    assert_eq!(s.name, "empty");
    assert_eq!(s.params, Params::default());
    assert_eq!(s.frames, 60);
    assert!(s.bodies.is_empty() && s.colliders.is_empty());
    assert!(s.particles().is_empty());
}

#[test]
fn every_key_is_read() {
    let s = Scene::from_str(FULL, "ignored.toml").unwrap();
    let p = &s.params;
    assert_eq!(s.name, "full");
    assert_eq!(p.seed, 9);
    assert_eq!(p.domain.resolution, [20, 12, 16]);
    assert_eq!(p.domain.cell_size, 0.02);
    assert_eq!(p.domain.open, [true, false, false, true, false, false]);
    assert_eq!(
        (p.time.fps, p.time.cfl, p.time.max_substeps),
        (24.0, 0.5, 16)
    );
    assert_eq!(s.frames, 5);
    assert_eq!(p.gravity, Vec3::new(0.0, -3.7, 0.5));
    assert_eq!(p.solver.transfer, TransferKind::Flip);
    assert_eq!(p.solver.flip_ratio, 0.9);
    assert_eq!(p.solver.pressure_tolerance, 1e-5);
    assert_eq!(p.solver.pressure_max_iterations, 200);
    assert_eq!(p.material.density, 1450.5);
    assert_eq!(p.material.friction_angle, 35.0);
    assert_eq!(p.material.cohesion, 12.5);
    assert_eq!(p.material.wall_friction, 0.3);
    assert_eq!(p.material.particles_per_cell, 27);
    assert_eq!(s.bodies.len(), 2);
    assert_eq!(s.bodies[0].velocity, Vec3::new(1.0, 0.0, -0.25));
    assert_eq!(s.bodies[0].angular_velocity, Vec3::new(0.0, 2.0, 0.0));
    assert_eq!(s.bodies[1].kind, Kind::Dust);
    match &s.bodies[1].shape {
        Shape::Union(parts) => assert_eq!(parts.len(), 3),
        other => panic!("{other:?}"),
    }
    assert_eq!(s.colliders[0].friction, 0.8);
    // A collider without friction takes the walls'.
    assert_eq!(s.colliders[1].friction, 0.3);
}

#[test]
fn particles_fill_bodies_in_order_with_consecutive_ids() {
    let s = Scene::from_str(FULL, "full.toml").unwrap();
    let p = s.particles();
    let counts = s.body_counts();
    assert_eq!(counts.iter().sum::<usize>(), p.len());
    assert!(counts.iter().all(|&n| n > 0));
    assert_eq!(p.id, (0..p.len() as u32).collect::<Vec<_>>());
    let mass = s.params.material.grain_mass(0.02);
    assert!(p.m.iter().all(|&m| m == mass));
    assert_eq!(p.count_of(Kind::Grain), counts[0]);
    assert_eq!(p.count_of(Kind::Dust), counts[1]);
    // Same seed, same particles.
    assert_eq!(p, s.particles());
}

#[test]
fn the_resolved_scene_parses_back_to_the_same_scene() {
    for (text, file) in [
        (FULL, "full.toml"),
        (DEFAULT_SCENE, "column.toml"),
        ("", "e.toml"),
    ] {
        let s = Scene::from_str(text, file).unwrap();
        let resolved = s.resolved_toml();
        let back =
            Scene::from_str(&resolved, "scene.toml").unwrap_or_else(|e| panic!("{e}\n{resolved}"));
        assert_eq!(back, s, "{resolved}");
        // And is a fixed point.
        assert_eq!(back.resolved_toml(), resolved);
    }
}

#[test]
fn the_resolved_scene_has_every_key_and_reads_like_a_scene_file() {
    let r = Scene::from_str("", "e.toml").unwrap().resolved_toml();
    for key in [
        "name = \"e\"",
        "seed = 1",
        "[domain]",
        "resolution = [64, 64, 64]",
        "cell_size = 0.01",
        "open = []",
        "[time]",
        "fps = 30.0",
        "frames = 60",
        "cfl = 1.0",
        "max_substeps = 64",
        "[physics]",
        "gravity = [0.0, -9.81, 0.0]",
        "[solver]",
        "transfer = \"apic\"",
        "flip_ratio = 0.97",
        "pressure_max_iterations = 500",
        "[material]",
        "density = 1600.0",
        "friction_angle = 30.0",
        "cohesion = 0.0",
        "wall_friction = 0.6",
        "particles_per_cell = 8",
    ] {
        assert!(r.contains(key), "`{key}` missing from\n{r}");
    }
    let r = Scene::from_str(FULL, "full.toml").unwrap().resolved_toml();
    assert!(r.contains("[[body]]") && r.contains("[[collider]]"), "{r}");
    assert!(r.contains("shape = { type = \"box\""), "{r}");
    assert!(r.contains("open = [\"-x\", \"+y\"]"), "{r}");
}

#[test]
fn the_column_file_is_the_built_in_scene() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenes/column.toml");
    let file = Scene::from_file(std::path::Path::new(path)).unwrap();
    let built_in = Scene::from_str(DEFAULT_SCENE, "column.toml").unwrap();
    assert_eq!(file, built_in);
    assert_eq!(Scene::default_scene(), built_in);
    // Small enough to run in well under a minute on two cores.
    let n = built_in.particles().len();
    assert!((10_000..=30_000).contains(&n), "{n} particles");
}

#[test]
fn the_estimate_counts_cells_particles_and_bytes() {
    let s = Scene::from_str(DEFAULT_SCENE, "column.toml").unwrap();
    let n = s.particles().len();
    let e = s.estimate(n);
    assert_eq!(e.cells, 64 * 32 * 64);
    assert_eq!(e.particles, n as u64);
    assert!(e.memory_bytes > e.cells * 100);
    assert!(e.frame_bytes > 37 * n as u64);
}

#[test]
fn the_readme_scene_example_is_a_valid_scene() {
    let readme = include_str!("../../../README.md");
    let start = readme.find("```toml\n").expect("a toml block in README.md") + 8;
    let len = readme[start..].find("```").unwrap();
    let s =
        Scene::from_str(&readme[start..start + len], "README.md").unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.bodies.len(), 1);
    assert_eq!(s.colliders.len(), 1);
    // Its values are the defaults, as it says.
    assert_eq!(s.params, Params::default());
}
