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
[smog]
step_every = 3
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
[camera]
position = [1.0, 0.5, 1.25]
target = [0.2, 0.1, 0.16]
fov = 35
"#;

/// Every key of the forces and moving and mesh solids; parsed as if it lay in `tests/`,
/// so that `data/cube.obj` is `tests/data/cube.obj`.
const MOTION_AND_FORCES: &str = r#"
[domain]
resolution = [32, 32, 32]
cell_size = 0.02
[[body]]
shape = { type = "hand", wrist = [0.3, 0.05, 0.3] }
[[body]]
kind = "dust"
shape = { type = "union", parts = [
    { type = "hand", wrist = [0.2, 0.05, 0.2], scale = 0.15, curl = 0.8 },
    { type = "sphere", center = [0.5, 0.5, 0.5], radius = 0.05 },
] }
[[collider]]
shape = { type = "mesh", path = "data/cube.obj", scale = 0.1, translate = [0.2, 0.0, 0.2] }
motion = { type = "oscillating", axis = [1, 0, 0], amplitude = 0.1, period = 0.5, start = 0.25 }
[[collider]]
shape = { type = "union", parts = [
    { type = "mesh", path = "./data/../data/cube10cm.obj", translate = [0.4, 0.4, 0.4] },
    { type = "capsule", a = [0.1, 0.3, 0.1], b = [0.5, 0.3, 0.1], radius = 0.03 },
] }
motion = { type = "keyframed", times = [0, 0.5, 1.5], positions = [[0, 0, 0], [0.2, 0, 0], [0, 0.1, 0]], rotations = [[0, 0, 0], [0, 90, 0], [10, 0, 0]] }
friction = 0.2
[[collider]]
shape = { type = "box", min = [0, 0, 0], max = [0.64, 0.02, 0.64] }
motion = { type = "keyframed", times = [1], positions = [[0, 0.01, 0]] }
[[collider]]
shape = { type = "sphere", center = [0.3, 0.3, 0.3], radius = 0.05 }
motion = { type = "static" }
[[emitter]]
shape = { type = "cylinder", base = [0.32, 0.5, 0.32], radius = 0.04, height = 0.04 }
velocity = [0, -1, 0]
rate = 2.5
start = 0.1
end = 1.1
[[emitter]]
shape = { type = "hand", wrist = [0.5, 0.3, 0.5], scale = 0.1 }
rate = 0.5
[[wind]]
type = "uniform"
velocity = [1.5, 0, -0.5]
start = 0.5
end = 2
drag = 3
[[wind]]
type = "vortex"
center = [0.32, 0, 0.32]
radius = 0.1
tangential = 4
inward = 1
upward = 2.5
[[wind]]
type = "vortex"
centre = [0.32, 0.32, 0]
axis = [0, 0, 2]
radius = 0.2
end = inf
[[explosion]]
centre = [0.32, 0.1, 0.32]
time = 0.5
strength = 6
radius = 0.3
[[explosion]]
center = [0.1, 0.1, 0.1]
strength = 1
radius = 0.1
"#;

fn motion_and_forces_file() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/tests/motion_and_forces.toml").to_owned()
}

#[test]
fn forces_motions_meshes_and_hands_are_read() {
    use powder::forces::WindField;
    use powder::solids::Motion;
    let s = Scene::from_str(MOTION_AND_FORCES, &motion_and_forces_file())
        .unwrap_or_else(|e| panic!("{e}"));
    let p = &s.params;
    assert_eq!(p.winds.len(), 3);
    let w = &p.winds[0];
    assert_eq!(
        w.field,
        WindField::Uniform {
            velocity: Vec3::new(1.5, 0.0, -0.5)
        }
    );
    assert_eq!((w.start, w.end, w.drag), (0.5, 2.0, 3.0));
    let w = &p.winds[1];
    assert_eq!(
        w.field,
        WindField::Vortex {
            centre: Vec3::new(0.32, 0.0, 0.32),
            axis: Vec3::Y,
            radius: 0.1,
            tangential: 4.0,
            inward: 1.0,
            upward: 2.5
        }
    );
    // Defaults: from the start, for ever, drag 5/s.
    assert_eq!((w.start, w.end, w.drag), (0.0, f32::INFINITY, 5.0));
    match p.winds[2].field {
        WindField::Vortex {
            axis,
            tangential,
            inward,
            upward,
            ..
        } => {
            assert_eq!(axis, Vec3::new(0.0, 0.0, 2.0));
            assert_eq!((tangential, inward, upward), (0.0, 0.0, 0.0));
        }
        ref other => panic!("{other:?}"),
    }
    assert_eq!(p.explosions.len(), 2);
    assert_eq!(p.explosions[0].centre, Vec3::new(0.32, 0.1, 0.32));
    assert_eq!(
        (
            p.explosions[0].time,
            p.explosions[0].strength,
            p.explosions[0].radius
        ),
        (0.5, 6.0, 0.3)
    );
    assert_eq!(p.explosions[1].time, 0.0);
    assert_eq!(p.emitters.len(), 2);
    let e = &p.emitters[0];
    assert_eq!(e.velocity, Vec3::new(0.0, -1.0, 0.0));
    assert_eq!((e.rate, e.start, e.end), (2.5, 0.1, 1.1));
    assert_eq!(
        (p.emitters[1].start, p.emitters[1].end),
        (0.0, f32::INFINITY)
    );
    assert!(matches!(p.emitters[1].shape, Shape::Union(_)));

    // The hand is the library's.
    assert_eq!(
        s.bodies[0].shape,
        Shape::hand(Vec3::new(0.3, 0.05, 0.3), 0.2, 0.3)
    );
    // The mesh: the unit cube scaled to 10 cm and moved.
    let c = &s.colliders[0];
    let Shape::Mesh(m) = &c.shape else {
        panic!("{:?}", c.shape)
    };
    let (lo, hi) = m.bounds();
    assert!(lo.cmple(Vec3::new(0.2, 0.0, 0.2)).all() && hi.cmpge(Vec3::new(0.3, 0.1, 0.3)).all());
    assert!(c.shape.sdf(Vec3::new(0.25, 0.05, 0.25)) < -0.04);
    assert!(c.shape.sdf(Vec3::new(0.4, 0.05, 0.25)) > 0.09);
    assert_eq!(m.spacing(), 0.01, "half the cell size");
    assert_eq!(
        c.motion,
        Motion::Oscillating {
            axis: Vec3::X,
            amplitude: 0.1,
            period: 0.5,
            start: 0.25
        }
    );
    assert_eq!(s.colliders[1].friction, 0.2);
    assert_eq!(
        s.colliders[1].motion,
        Motion::Keyframed {
            times: vec![0.0, 0.5, 1.5],
            positions: vec![
                Vec3::ZERO,
                Vec3::new(0.2, 0.0, 0.0),
                Vec3::new(0.0, 0.1, 0.0)
            ],
            rotations: vec![
                Vec3::ZERO,
                Vec3::new(0.0, 90.0, 0.0),
                Vec3::new(10.0, 0.0, 0.0)
            ],
        }
    );
    // Rotations default to none.
    assert_eq!(
        s.colliders[2].motion,
        Motion::Keyframed {
            times: vec![1.0],
            positions: vec![Vec3::new(0.0, 0.01, 0.0)],
            rotations: vec![Vec3::ZERO],
        }
    );
    assert_eq!(s.colliders[3].motion, Motion::Static);
    assert!(
        s.body_counts().iter().all(|&n| n > 100),
        "{:?}",
        s.body_counts()
    );
}

#[test]
fn forces_motions_meshes_and_hands_round_trip() {
    let s = Scene::from_str(MOTION_AND_FORCES, &motion_and_forces_file()).unwrap();
    let resolved = s.resolved_toml();
    // Read back from elsewhere: mesh paths are written absolute.
    let back = Scene::from_str(&resolved, "/nowhere/scene.toml")
        .unwrap_or_else(|e| panic!("{e}\n{resolved}"));
    assert_eq!(back, s, "{resolved}");
    assert_eq!(back.resolved_toml(), resolved);
    let dir = env!("CARGO_MANIFEST_DIR");
    let cube = format!("{dir}/tests/data/cube.obj");
    for key in [
        "[[wind]]",
        "type = \"uniform\"",
        "end = inf",
        "drag = 5.0",
        "axis = [0.0, 1.0, 0.0]",
        "[[explosion]]",
        "[[emitter]]",
        "rate = 2.5",
        "motion = { type = \"static\" }",
        "motion = { type = \"oscillating\", axis = [1.0, 0.0, 0.0], amplitude = 0.1, period = 0.5, start = 0.25 }",
        "rotations = [[0.0, 0.0, 0.0]]",
        "shape = { type = \"hand\", wrist = [0.3, 0.05, 0.3], scale = 0.2, curl = 0.3 }",
        "{ type = \"hand\", wrist = [0.2, 0.05, 0.2], scale = 0.15, curl = 0.8 }",
        &format!("type = \"mesh\", path = \"{cube}\", scale = 0.1, translate = [0.2, 0.0, 0.2] }}"),
        &format!("{{ type = \"mesh\", path = \"{dir}/tests/data/../data/cube10cm.obj\", scale = 1.0, translate = [0.4, 0.4, 0.4] }}"),
    ] {
        assert!(resolved.contains(key), "`{key}` missing from\n{resolved}");
    }
    // No samples of the SDF, no capsules of the hand.
    assert!(resolved.len() < 5000, "{resolved}");
}

#[test]
fn a_mesh_path_is_relative_to_the_scene_file() {
    let dir = std::env::temp_dir().join(format!("powder-scene-mesh-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("meshes")).unwrap();
    let cube = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/cube.obj");
    std::fs::copy(cube, dir.join("meshes/cube.obj")).unwrap();
    let scene = dir.join("s.toml");
    std::fs::write(
        &scene,
        "[[collider]]\nshape = { type = \"mesh\", path = \"meshes/cube.obj\", scale = 0.2 }\n",
    )
    .unwrap();
    let s = Scene::from_file(&scene).unwrap_or_else(|e| panic!("{e}"));
    assert!(s.colliders[0].shape.sdf(Vec3::splat(0.1)) < 0.0);
    // Not relative to the working directory.
    let err = Scene::from_str(
        &std::fs::read_to_string(&scene).unwrap(),
        "elsewhere/s.toml",
    )
    .unwrap_err();
    assert!(
        err.to_string()
            .contains("cannot read mesh file elsewhere/meshes/cube.obj"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_empty_scene_is_all_defaults() {
    let s = Scene::from_str("", "empty.toml").unwrap();
    assert_eq!(s.name, "empty");
    assert_eq!(s.params, Params::default());
    assert_eq!(s.frames, 60);
    assert!(s.bodies.is_empty() && s.colliders.is_empty());
    assert!(s.camera.is_none());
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
    assert_eq!(p.smog.step_every, 3);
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
    let c = s.camera.expect("the camera table");
    assert_eq!(c.position, Vec3::new(1.0, 0.5, 1.25));
    assert_eq!(c.target, Vec3::new(0.2, 0.1, 0.16));
    assert_eq!(c.fov, 35.0);
}

#[test]
fn a_camera_without_fov_takes_the_default() {
    let s = Scene::from_str(
        "[camera]\nposition = [1, 1, 1]\ntarget = [0, 0, 0]\n",
        "c.toml",
    )
    .unwrap();
    assert_eq!(s.camera.unwrap().fov, 40.0);
    assert!(s.resolved_toml().contains("fov = 40.0"));
    assert_eq!(Scene::from_str("", "e.toml").unwrap().camera, None);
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
        (DEFAULT_SCENE, "default.toml"),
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
        "[smog]",
        "step_every = 1",
    ] {
        assert!(r.contains(key), "`{key}` missing from\n{r}");
    }
    let r = Scene::from_str(FULL, "full.toml").unwrap().resolved_toml();
    assert!(r.contains("[[body]]") && r.contains("[[collider]]"), "{r}");
    assert!(r.contains("shape = { type = \"box\""), "{r}");
    assert!(r.contains("open = [\"-x\", \"+y\"]"), "{r}");
}

/// A checkpoint is tied to the scene's identity: `smog.step_every` came later, and its
/// default stays out of it, so that the checkpoints of scenes written before it resume.
#[test]
fn the_identity_leaves_out_the_default_step_every() {
    let plain = Scene::from_str("", "e.toml").unwrap();
    assert!(!plain.identity_toml().contains("step_every"));
    assert!(plain.resolved_toml().contains("step_every = 1"));
    let set = Scene::from_str("[smog]\nstep_every = 2\n", "e.toml").unwrap();
    assert!(set.identity_toml().contains("step_every = 2"));
    let one = Scene::from_str("[smog]\nstep_every = 1\n", "e.toml").unwrap();
    assert_eq!(one.identity_toml(), plain.identity_toml());
}

#[test]
fn the_default_file_is_the_built_in_scene() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenes/default.toml");
    let file = Scene::from_file(std::path::Path::new(path)).unwrap();
    let built_in = Scene::from_str(DEFAULT_SCENE, "default.toml").unwrap();
    assert_eq!(file, built_in);
    assert_eq!(Scene::default_scene(), built_in);
    assert_eq!(built_in.name, "default");
    // The throwing scene, an eighth of its cells: small enough to run in about a minute
    // on two cores.
    assert_eq!(built_in.params.domain.resolution, [32, 32, 32]);
    let n = built_in.particles().len();
    assert!((25_000..=60_000).contains(&n), "{n} particles");
}

/// A row of the paper's Table 1.
struct Row {
    name: &'static str,
    resolution: [usize; 3],
    particles: usize,
    /// u_max, u_rel (m/s); `None` where the table gives none (the defaults apply).
    thresholds: Option<(f32, f32)>,
}

const fn row(
    name: &'static str,
    resolution: [usize; 3],
    particles: usize,
    thresholds: Option<(f32, f32)>,
) -> Row {
    Row {
        name,
        resolution,
        particles,
        thresholds,
    }
}

const TABLE_1: &[Row] = &[
    row("throwing", [64, 64, 64], 240_000, None),
    row("sandstorm", [64, 64, 64], 400_000, Some((3.5, 0.5))),
    row("interaction1", [128, 64, 64], 450_000, Some((1.0, 0.3))),
    row("interaction2", [128, 128, 64], 80_000, Some((2.0, 0.2))),
    row("interaction3", [128, 128, 64], 150_000, Some((2.0, 0.2))),
    row("explosion", [128, 128, 64], 960_000, Some((4.3, 0.8))),
];

/// Table 2's thresholds for the Fig. 6 variants: u_max, u_rel (m/s).
const TABLE_2: &[(&str, f32, f32)] = &[
    ("throwing-b", 100.0, 100.0),
    ("throwing-c", 4.3, 0.8),
    ("throwing-d", 1.0, 0.2),
];

/// Particles a run of `s` has made by its last frame, before any transition: the bodies
/// and what the emitters add.
fn particles_made(s: &Scene) -> usize {
    let p = &s.params;
    let run = s.frames as f64 / p.time.fps as f64;
    let grain = p.material.grain_mass(p.domain.cell_size) as f64;
    let emitted: f64 = p
        .emitters
        .iter()
        .map(|e| e.rate as f64 * ((e.end as f64).min(run) - e.start as f64).max(0.0) / grain)
        .sum();
    s.body_counts().iter().sum::<usize>() + emitted.round() as usize
}

#[test]
fn every_scene_file_is_valid_and_the_paper_scenes_have_its_sizes() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenes");
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    let mut names = Vec::new();
    for path in &files {
        let what = path.display();
        let text = std::fs::read_to_string(path).unwrap();
        assert!(
            text.starts_with("# ") && text.contains("# What it shows"),
            "{what}: no comment block saying what it shows"
        );
        let s = Scene::from_file(path).unwrap_or_else(|e| panic!("{e}"));
        // What `powder validate` checks and prints.
        let n = particles_made(&s);
        assert!(n > 0, "{what}: no particles");
        let e = s.estimate(n);
        assert!(
            e.memory_bytes < powder_scene::MAX_MEMORY_BYTES / 4,
            "{what}: {} bytes",
            e.memory_bytes
        );
        // The resolved form reads back, from another folder too.
        let resolved = s.resolved_toml();
        let back = Scene::from_str(&resolved, "/elsewhere/scene.toml")
            .unwrap_or_else(|e| panic!("{what}: {e}\n{resolved}"));
        assert_eq!(back, s, "{what}");

        let base = TABLE_1
            .iter()
            .find(|t| s.name == t.name || s.name.starts_with(&format!("{}-", t.name)));
        if let Some(&Row {
            name: paper,
            resolution,
            particles: count,
            thresholds,
        }) = base
        {
            assert_eq!(s.params.domain.resolution, resolution, "{what}");
            let off = (n as f64 / count as f64 - 1.0).abs();
            assert!(off <= 0.1, "{what}: {n} particles, the paper has {count}");
            let t = &s.params.transition;
            let want = TABLE_2
                .iter()
                .find(|v| v.0 == s.name)
                .map(|v| (v.1, v.2))
                .or(thresholds);
            match want {
                Some(w) => assert_eq!((t.u_max, t.u_rel), w, "{what}"),
                None => assert_eq!(t, &Params::default().transition, "{what}"),
            }
            if paper != "throwing" && paper != "interaction1" {
                assert_eq!(s.name, paper, "{what}: a variant the paper does not have");
            }
        }
        names.push(s.name.clone());
    }
    for want in [
        "throwing",
        "throwing-b",
        "throwing-c",
        "throwing-d",
        "sandstorm",
        "interaction1",
        "interaction1-flip",
        "interaction1-pic",
        "interaction2",
        "interaction3",
        "explosion",
        "fig4a",
        "fig4b",
        "fig4c",
        "default",
        "column",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "scenes/{want}.toml missing"
        );
    }
}

#[test]
fn the_variants_differ_from_their_scene_only_where_they_say() {
    let read = |name: &str| {
        let path = format!("{}/../../scenes/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        Scene::from_file(std::path::Path::new(&path)).unwrap_or_else(|e| panic!("{e}"))
    };
    let apic = read("interaction1");
    assert_eq!(apic.params.solver.transfer, TransferKind::Apic);
    for (name, transfer) in [
        ("interaction1-flip", TransferKind::Flip),
        ("interaction1-pic", TransferKind::Pic),
    ] {
        let mut s = read(name);
        assert_eq!(s.params.solver.transfer, transfer);
        s.params.solver.transfer = TransferKind::Apic;
        s.name = apic.name.clone();
        assert_eq!(s, apic, "{name}");
    }
    let throwing = read("throwing");
    for name in ["throwing-b", "throwing-c", "throwing-d"] {
        let mut s = read(name);
        s.params.transition = throwing.params.transition.clone();
        s.name = throwing.name.clone();
        assert_eq!(s, throwing, "{name}");
    }
    let full = read("fig4a");
    assert!(full.params.smog.enabled && full.params.transition.enabled);
    let mut b = read("fig4b");
    assert!(!b.params.smog.enabled && b.params.transition.enabled);
    b.params.smog.enabled = true;
    b.name = full.name.clone();
    assert_eq!(b, full);
    let mut c = read("fig4c");
    assert!(c.params.smog.enabled && !c.params.transition.enabled);
    c.params.transition.enabled = true;
    c.name = full.name.clone();
    assert_eq!(c, full);
    // The sandstorm's wind stops part-way through the run.
    let storm = read("sandstorm");
    let end = storm.params.winds[0].end;
    assert!(end > 0.0 && end < storm.frames as f32 / storm.params.time.fps);
}

#[test]
fn the_estimate_counts_cells_particles_and_bytes() {
    let s = Scene::from_str(DEFAULT_SCENE, "default.toml").unwrap();
    let n = s.particles().len();
    let e = s.estimate(n);
    assert_eq!(e.cells, 32 * 32 * 32);
    assert_eq!(e.particles, n as u64);
    assert!(e.memory_bytes > e.cells * 100);
    assert!(e.frame_bytes > 37 * n as u64);
}

/// Peak RSS measured on two threads (`powder bench --table1`, session 18): Throwing 150
/// MiB at its most particles, the Explosion 696 MiB; an empty 128^3 grid, transitions
/// off, 310 MiB (`powder run`).
#[test]
fn the_estimate_is_within_fifteen_percent_of_measured_memory() {
    let mib = |b: u64| b as f64 / (1 << 20) as f64;
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenes");
    for (name, particles, measured) in [
        ("throwing", 245_647, 150.0),
        ("explosion", 1_537_126, 696.0),
    ] {
        let s = Scene::from_file(&std::path::Path::new(dir).join(format!("{name}.toml"))).unwrap();
        let e = s.estimate(particles);
        let ratio = mib(e.memory_bytes) / measured;
        assert!((ratio - 1.0).abs() < 0.15, "{name}: {ratio}");
    }
    let text = "[domain]\nresolution = [128, 128, 128]\n[transition]\nenabled = false\n";
    let s = Scene::from_str(text, "e.toml").unwrap();
    let e = s.estimate(0);
    assert!(
        (mib(e.memory_bytes) / 310.0 - 1.0).abs() < 0.15,
        "{}",
        mib(e.memory_bytes)
    );
}

#[test]
fn emitters_count_in_the_estimate() {
    let text = "[time]\nfps = 10\nframes = 20\n[[emitter]]\nshape = { type = \"sphere\", center = [0.3, 0.5, 0.3], radius = 0.05 }\nrate = 0.2\nstart = 1\n";
    let s = Scene::from_str(text, "em.toml").unwrap();
    let e = s.estimate(0);
    // 0.2 kg/s from 1 s to 2 s, grains of 2e-4 kg.
    assert!((e.emitted as f64 - 1000.0).abs() <= 1.0, "{}", e.emitted);
    let mut none = s.clone();
    none.params.emitters.clear();
    let added = e.memory_bytes - none.estimate(0).memory_bytes;
    assert_eq!(added, e.emitted * powder_scene::BYTES_PER_PARTICLE);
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
