//! Every bad scene gives one line naming the file, the line, the key and the problem.

use powder_scene::Scene;

/// (what, scene text, line, key, a phrase the message must hold)
const CASES: &[(&str, &str, usize, &str, &str)] = &[
    (
        "unknown smog key, with a suggestion",
        "[smog]\ndifusion = 1e-5\n",
        2,
        "smog.difusion",
        "did you mean `diffusion`?",
    ),
    (
        "negative settling speed",
        "[smog]\nsettling_speed = -0.04\n",
        2,
        "smog.settling_speed",
        "must be >= 0",
    ),
    (
        "the smog stepped never",
        "[smog]\nstep_every = 0\n",
        2,
        "smog.step_every",
        "must be in 1..=64",
    ),
    (
        "alpha too small for Eq. 17",
        "[transition]\nalpha = 0.1\n",
        2,
        "transition.alpha",
        "1/N",
    ),
    (
        "u_stop above u_min",
        "[transition]\nu_min = 1.0\nu_stop = 2.0\n",
        3,
        "transition.u_stop",
        "must not exceed transition.u_min",
    ),
    (
        "split_max below two",
        "[transition]\nsplit_max = 1\n",
        2,
        "transition.split_max",
        "must be",
    ),
    (
        "unknown key, with a suggestion",
        "[domain]\nresolutoin = [16, 16, 16]\n",
        2,
        "domain.resolutoin",
        "did you mean `resolution`?",
    ),
    (
        "unknown table",
        "seed = 3\n[domian]\ncell_size = 0.01\n",
        2,
        "domian",
        "did you mean `domain`?",
    ),
    (
        "unknown key, transposed letters",
        "[time]\nfsp = 30\n",
        2,
        "time.fsp",
        "did you mean `fps`?",
    ),
    (
        "negative cell size",
        "[domain]\nresolution = [16, 16, 16]\ncell_size = -0.01\n",
        3,
        "domain.cell_size",
        "must be > 0",
    ),
    (
        "zero resolution",
        "[domain]\nresolution = [0, 16, 16]\n",
        2,
        "domain.resolution[0]",
        "must be >= 2",
    ),
    (
        "resolution of two entries",
        "[domain]\nresolution = [16, 16]\n",
        2,
        "domain.resolution",
        "3 entries",
    ),
    (
        "resolution of a string",
        "[domain]\n\nresolution = [16, \"a\", 16]\n",
        3,
        "domain.resolution[1]",
        "expected a whole number",
    ),
    (
        "resolution beyond memory",
        "[domain]\nresolution = [4096, 4096, 4096]\n",
        2,
        "domain.resolution",
        "GiB",
    ),
    (
        "cell size not a number",
        "[domain]\ncell_size = nan\n",
        2,
        "domain.cell_size",
        "finite",
    ),
    (
        "missing shape",
        "seed = 1\n[[body]]\nkind = \"grain\"\n",
        2,
        "body[0].shape",
        "missing key",
    ),
    (
        "missing shape field",
        "[[body]]\nshape = { type = \"sphere\", center = [0.3, 0.3, 0.3] }\n",
        2,
        "body[0].shape.radius",
        "a sphere needs",
    ),
    (
        "missing shape type",
        "[[body]]\nshape = { center = [0.3, 0.3, 0.3], radius = 0.1 }\n",
        2,
        "body[0].shape.type",
        "box, sphere, cylinder",
    ),
    (
        "unknown shape key",
        "[[body]]\nshape = { type = \"sphere\", centre = [0.3, 0.3, 0.3], radius = 0.1 }\n",
        2,
        "body[0].shape.centre",
        "did you mean `center`?",
    ),
    (
        "unknown shape type",
        "[[body]]\nshape = { type = \"cone\", center = [0.3, 0.3, 0.3], radius = 0.1 }\n",
        2,
        "body[0].shape.type",
        "\"box\", \"sphere\", \"cylinder\", \"capsule\", \"union\"",
    ),
    (
        "key of another shape type",
        "[[body]]\nshape = { type = \"box\", min = [0, 0, 0], max = [0.1, 0.1, 0.1], radius = 1 }\n",
        2,
        "body[0].shape.radius",
        "a box takes `min`, `max`",
    ),
    (
        "box with min above max",
        "[[body]]\nshape = { type = \"box\", min = [0.2, 0, 0], max = [0.1, 0.1, 0.1] }\n",
        2,
        "body[0].shape.max",
        "greater than `min`",
    ),
    (
        "negative radius in a union part",
        "[[body]]\nshape = { type = \"sphere\", center = [0.3, 0.3, 0.3], radius = 0.1 }\n[[body]]\nshape = { type = \"union\", parts = [\n  { type = \"box\", min = [0, 0, 0], max = [0.1, 0.1, 0.1] },\n  { type = \"sphere\", center = [0.3, 0.3, 0.3], radius = -1 },\n] }\n",
        6,
        "body[1].shape.parts[1].radius",
        "must be > 0",
    ),
    (
        "empty union",
        "[[body]]\nshape = { type = \"union\", parts = [] }\n",
        2,
        "body[0].shape.parts",
        "at least one part",
    ),
    (
        "zero cylinder height",
        "[[body]]\nshape = { type = \"cylinder\", base = [0.3, 0, 0.3], radius = 0.1, height = 0 }\n",
        2,
        "body[0].shape.height",
        "must be > 0",
    ),
    (
        "body outside the domain",
        "[domain]\nresolution = [16, 16, 16]\n[[body]]\nshape = { type = \"sphere\", center = [3, 3, 3], radius = 0.1 }\n",
        4,
        "body[0].shape",
        "outside the domain [0, 0.16] x [0, 0.16] x [0, 0.16]",
    ),
    (
        "body too thin to sample",
        "[[body]]\nshape = { type = \"sphere\", center = [0.3, 0.3, 0.3], radius = 0.001 }\n",
        2,
        "body[0].shape",
        "samples no particles",
    ),
    (
        "shape given as a string",
        "[[body]]\nshape = \"sphere\"\n",
        2,
        "body[0].shape",
        "expected a table, found a string",
    ),
    (
        "unknown transfer",
        "[solver]\ntransfer = \"flp\"\n",
        2,
        "solver.transfer",
        "did you mean \"flip\"?",
    ),
    (
        "unknown kind",
        "[[body]]\nkind = \"sand\"\nshape = { type = \"sphere\", center = [0.3, 0.3, 0.3], radius = 0.1 }\n",
        2,
        "body[0].kind",
        "\"grain\", \"dust\"",
    ),
    (
        "unknown open side",
        "[domain]\nopen = [\"+y\", \"top\"]\n",
        2,
        "domain.open[1]",
        "\"-x\", \"+x\", \"-y\", \"+y\", \"-z\", \"+z\"",
    ),
    (
        "negative frames",
        "[time]\nframes = -1\n",
        2,
        "time.frames",
        "whole number",
    ),
    (
        "zero frames",
        "[time]\nframes = 0\n",
        2,
        "time.frames",
        "must be >= 1",
    ),
    (
        "zero fps",
        "[time]\nfps = 0\n",
        2,
        "time.fps",
        "must be > 0",
    ),
    (
        "cfl too large",
        "[time]\ncfl = 11\n",
        2,
        "time.cfl",
        "(0, 10]",
    ),
    (
        "no substeps",
        "[time]\nmax_substeps = 0\n",
        2,
        "time.max_substeps",
        "must be >= 1",
    ),
    (
        "flip ratio above one",
        "[solver]\nflip_ratio = 1.5\n",
        2,
        "solver.flip_ratio",
        "[0, 1]",
    ),
    (
        "zero pressure tolerance",
        "[solver]\npressure_tolerance = 0.0\n",
        2,
        "solver.pressure_tolerance",
        "(0, 1)",
    ),
    (
        "friction angle of 90 degrees, dotted key",
        "material.friction_angle = 90\n",
        1,
        "material.friction_angle",
        "[0, 90)",
    ),
    (
        "zero density",
        "[material]\ndensity = 0\n",
        2,
        "material.density",
        "must be > 0",
    ),
    (
        "negative cohesion",
        "[material]\ncohesion = -5\n",
        2,
        "material.cohesion",
        "must be >= 0",
    ),
    (
        "too many particles per cell",
        "[material]\nparticles_per_cell = 125\n",
        2,
        "material.particles_per_cell",
        "1..=64",
    ),
    (
        "particles per cell not a cube",
        "[material]\nparticles_per_cell = 10\n",
        2,
        "material.particles_per_cell",
        "1, 8, 27 or 64",
    ),
    (
        "negative collider friction",
        "[[collider]]\nshape = { type = \"box\", min = [0, 0, 0], max = [1, 0.05, 1] }\nfriction = -0.1\n",
        3,
        "collider[0].friction",
        "must be >= 0",
    ),
    (
        "velocity of two entries",
        "[[body]]\nshape = { type = \"sphere\", center = [0.3, 0.3, 0.3], radius = 0.1 }\nvelocity = [1, 0]\n",
        3,
        "body[0].velocity",
        "3 entries",
    ),
    (
        "velocity beyond f32",
        "[[body]]\nshape = { type = \"sphere\", center = [0.3, 0.3, 0.3], radius = 0.1 }\nvelocity = [0, 1e39, 0]\n",
        3,
        "body[0].velocity[1]",
        "too large",
    ),
    (
        "infinite gravity",
        "[physics]\ngravity = [0, -inf, 0]\n",
        2,
        "physics.gravity[1]",
        "finite",
    ),
    (
        "negative seed",
        "seed = -3\n",
        1,
        "seed",
        "whole number >= 0",
    ),
    (
        "name that is a path",
        "name = \"../elsewhere\"\n",
        1,
        "name",
        "plain folder name",
    ),
    (
        "typo in the second body",
        "[[body]]\nshape = { type = \"sphere\", center = [0.3, 0.3, 0.3], radius = 0.1 }\n\n[[body]]\nshape = { type = \"sphere\", center = [0.3, 0.3, 0.3], radius = 0.1 }\nvelocty = [1, 0, 0]\n",
        6,
        "body[1].velocty",
        "did you mean `velocity`?",
    ),
    (
        "missing key in a shape written as its own table",
        "[[body]]\nkind = \"grain\"\n[body.shape]\ntype = \"box\"\nmin = [0, 0, 0]\n",
        3,
        "body[0].shape.max",
        "a box needs `min`, `max`",
    ),
    (
        "unknown camera key",
        "[camera]\nposition = [1, 1, 1]\ntarget = [0, 0, 0]\nfvo = 30\n",
        4,
        "camera.fvo",
        "did you mean `fov`?",
    ),
    (
        "camera without a target",
        "seed = 1\n[camera]\nposition = [1, 1, 1]\n",
        2,
        "camera.target",
        "missing key",
    ),
    (
        "camera field of view out of range",
        "[camera]\nposition = [1, 1, 1]\ntarget = [0, 0, 0]\nfov = 180\n",
        4,
        "camera.fov",
        "must be in (0, 180)",
    ),
    (
        "camera looking at itself",
        "[camera]\nposition = [1, 1, 1]\ntarget = [1, 1, 1]\n",
        3,
        "camera.target",
        "must differ from `position`",
    ),
    (
        "unknown wind type, with a suggestion",
        "[[wind]]\ntype = \"vortx\"\ncentre = [0.32, 0, 0.32]\nradius = 0.1\n",
        2,
        "wind[0].type",
        "unknown wind type; did you mean \"vortex\"? (types: \"uniform\", \"vortex\")",
    ),
    (
        "wind without a type",
        "[[wind]]\nvelocity = [1, 0, 0]\n",
        1,
        "wind[0].type",
        "every wind needs a type (uniform, vortex)",
    ),
    (
        "negative vortex radius",
        "[[wind]]\ntype = \"vortex\"\ncentre = [0.32, 0, 0.32]\nradius = -0.1\n",
        4,
        "wind[0].radius",
        "must be > 0",
    ),
    (
        "vortex without a centre",
        "[[wind]]\ntype = \"vortex\"\nradius = 0.1\n",
        1,
        "wind[0].centre",
        "missing key (a vortex wind needs `centre` and `radius`)",
    ),
    (
        "vortex about a zero axis",
        "[[wind]]\ntype = \"vortex\"\ncenter = [0.32, 0, 0.32]\naxis = [0, 0, 0]\nradius = 0.1\n",
        4,
        "wind[0].axis",
        "must not be zero",
    ),
    (
        "key of the other wind type",
        "[[wind]]\ntype = \"uniform\"\nvelocity = [1, 0, 0]\nradius = 0.1\n",
        4,
        "wind[0].radius",
        "a uniform wind has no key `radius` (a uniform wind takes `velocity`, `start`, `end`, `drag`)",
    ),
    (
        "wind that ends before it starts",
        "[[wind]]\ntype = \"uniform\"\nvelocity = [1, 0, 0]\nstart = 2\nend = 1\n",
        5,
        "wind[0].end",
        "must be later than `start` = 2 s",
    ),
    (
        "wind that ends when it starts",
        "[[wind]]\ntype = \"uniform\"\nvelocity = [1, 0, 0]\nend = 0\n",
        4,
        "wind[0].end",
        "must be later than `start` = 0 s",
    ),
    (
        "negative wind drag",
        "[[wind]]\ntype = \"uniform\"\nvelocity = [1, 0, 0]\ndrag = -1\n",
        4,
        "wind[0].drag",
        "must be >= 0",
    ),
    (
        "explosion of radius zero",
        "[[explosion]]\ncentre = [0.3, 0.3, 0.3]\nstrength = 5\nradius = 0\n",
        4,
        "explosion[0].radius",
        "must be > 0",
    ),
    (
        "explosion before the start",
        "[[explosion]]\ncentre = [0.3, 0.3, 0.3]\ntime = -1\nstrength = 5\nradius = 0.2\n",
        3,
        "explosion[0].time",
        "must be >= 0",
    ),
    (
        "explosion key misspelt",
        "[[explosion]]\ncentre = [0.3, 0.3, 0.3]\nstrenght = 5\nradius = 0.2\n",
        3,
        "explosion[0].strenght",
        "did you mean `strength`?",
    ),
    (
        "emitter of rate zero",
        "[[emitter]]\nshape = { type = \"sphere\", center = [0.3, 0.5, 0.3], radius = 0.05 }\nrate = 0\n",
        3,
        "emitter[0].rate",
        "must be > 0",
    ),
    (
        "emitter outside the domain",
        "[domain]\nresolution = [16, 16, 16]\n[[emitter]]\nshape = { type = \"sphere\", center = [3, 3, 3], radius = 0.1 }\nrate = 1\n",
        4,
        "emitter[0].shape",
        "emitter shape is outside the domain [0, 0.16] x [0, 0.16] x [0, 0.16]",
    ),
    (
        "emitter that ends before it starts",
        "[[emitter]]\nshape = { type = \"sphere\", center = [0.3, 0.5, 0.3], radius = 0.05 }\nrate = 1\nstart = 1\nend = 0.5\n",
        5,
        "emitter[0].end",
        "must be later than `start`",
    ),
    (
        "keyframe times not increasing",
        "[[collider]]\nshape = { type = \"box\", min = [0, 0, 0], max = [0.1, 0.1, 0.1] }\nmotion = { type = \"keyframed\", times = [0, 1, 1], positions = [[0, 0, 0], [0.1, 0, 0], [0, 0, 0]] }\n",
        3,
        "collider[0].motion.times[2]",
        "keyframe times must increase strictly (the one before is 1)",
    ),
    (
        "keyframe positions and times of different counts",
        "[[collider]]\nshape = { type = \"box\", min = [0, 0, 0], max = [0.1, 0.1, 0.1] }\nmotion = { type = \"keyframed\", times = [0, 1, 2], positions = [[0, 0, 0], [0.1, 0, 0]] }\n",
        3,
        "collider[0].motion.positions",
        "has 2 entries but `times` has 3",
    ),
    (
        "keyframe rotations of a different count",
        "[[collider]]\nshape = { type = \"box\", min = [0, 0, 0], max = [0.1, 0.1, 0.1] }\n[collider.motion]\ntype = \"keyframed\"\ntimes = [0, 1]\npositions = [[0, 0, 0], [0.1, 0, 0]]\nrotations = [[0, 0, 0]]\n",
        7,
        "collider[0].motion.rotations",
        "has 1 entry but `times` has 2",
    ),
    (
        "keyframes without times",
        "[[collider]]\nshape = { type = \"box\", min = [0, 0, 0], max = [0.1, 0.1, 0.1] }\nmotion = { type = \"keyframed\", times = [], positions = [] }\n",
        3,
        "collider[0].motion.times",
        "at least one keyframe",
    ),
    (
        "unknown motion type, with a suggestion",
        "[[collider]]\nshape = { type = \"box\", min = [0, 0, 0], max = [0.1, 0.1, 0.1] }\nmotion = { type = \"oscilating\", axis = [1, 0, 0], amplitude = 0.1, period = 1 }\n",
        3,
        "collider[0].motion.type",
        "did you mean \"oscillating\"?",
    ),
    (
        "oscillation of period zero",
        "[[collider]]\nshape = { type = \"box\", min = [0, 0, 0], max = [0.1, 0.1, 0.1] }\nmotion = { type = \"oscillating\", axis = [1, 0, 0], amplitude = 0.1, period = 0 }\n",
        3,
        "collider[0].motion.period",
        "must be > 0",
    ),
    (
        "motion without a type",
        "[[collider]]\nshape = { type = \"box\", min = [0, 0, 0], max = [0.1, 0.1, 0.1] }\nmotion = { axis = [1, 0, 0] }\n",
        3,
        "collider[0].motion.type",
        "every motion needs a type (static, oscillating, keyframed)",
    ),
    (
        "static motion with a key",
        "[[collider]]\nshape = { type = \"box\", min = [0, 0, 0], max = [0.1, 0.1, 0.1] }\nmotion = { type = \"static\", period = 1 }\n",
        3,
        "collider[0].motion.period",
        "a static motion takes no other keys",
    ),
    (
        "missing mesh file",
        "[[collider]]\nshape = { type = \"mesh\", path = \"no-such.obj\" }\n",
        2,
        "collider[0].shape.path",
        "\"no-such.obj\": cannot read mesh file scenes/no-such.obj:",
    ),
    (
        "bad OBJ line",
        concat!(
            "[[collider]]\nshape = { type = \"mesh\", path = \"",
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/bad.obj\" }\n"
        ),
        2,
        "collider[0].shape.path",
        "/tests/data/bad.obj:4: face has 2 vertices, needs at least 3",
    ),
    (
        "mesh of scale zero",
        "[[collider]]\nshape = { type = \"mesh\", path = \"no-such.obj\", scale = 0 }\n",
        2,
        "collider[0].shape.scale",
        "must be > 0",
    ),
    (
        "mesh without a path",
        "[[collider]]\nshape = { type = \"mesh\", scale = 0.1 }\n",
        2,
        "collider[0].shape.path",
        "missing key (a mesh needs `path`)",
    ),
    (
        "hand curled too far",
        "[[collider]]\nshape = { type = \"hand\", wrist = [0.3, 0.1, 0.3], curl = 2.0 }\n",
        2,
        "collider[0].shape.curl",
        "must be in [0, 1]",
    ),
    (
        "hand with a mesh key",
        "[[body]]\nshape = { type = \"hand\", wrist = [0.3, 0.1, 0.3], translate = [0, 0, 0] }\n",
        2,
        "body[0].shape.translate",
        "a hand takes `wrist`, `scale`, `curl`",
    ),
    (
        "bodies beyond memory",
        "[domain]\nresolution = [256, 256, 256]\n[[body]]\nshape = { type = \"box\", min = [0, 0, 0], max = [2.56, 2.56, 2.56] }\n",
        4,
        "body[0].shape",
        "GiB",
    ),
];

#[test]
fn every_bad_scene_names_file_line_and_key() {
    assert!(CASES.len() >= 20);
    for (what, text, line, key, phrase) in CASES {
        let err = match Scene::from_str(text, "scenes/bad.toml") {
            Ok(_) => panic!("{what}: accepted\n{text}"),
            Err(e) => e,
        };
        let msg = err.to_string();
        assert!(!msg.contains('\n'), "{what}: more than one line: {msg}");
        assert!(
            msg.starts_with(&format!("scenes/bad.toml:{line}:")),
            "{what}: wrong line: {msg}"
        );
        assert_eq!(err.line(), Some(*line), "{what}: {msg}");
        assert_eq!(err.key(), Some(*key), "{what}: {msg}");
        assert!(
            msg.contains(&format!(": {key}")),
            "{what}: key missing: {msg}"
        );
        assert!(msg.contains(phrase), "{what}: `{phrase}` missing: {msg}");
    }
}

#[test]
fn the_example_message_of_the_docs_is_exact() {
    let text = "seed = 1\n[domain]\ncell_size = -0.01\n";
    let err = Scene::from_str(text, "scenes/x.toml").unwrap_err();
    assert_eq!(
        err.to_string(),
        "scenes/x.toml:3:13: domain.cell_size = -0.01: must be > 0 (a cell side in metres)"
    );
}

#[test]
fn syntax_errors_are_located() {
    for (text, line) in [
        ("[domain\n", 1),
        ("seed = 1\nseed = 2\n", 2),
        ("[time]\nfps = \n", 2),
        ("[[body]]\nshape = { type = \"box\"\n", 2),
    ] {
        let msg = Scene::from_str(text, "s.toml").unwrap_err().to_string();
        assert!(msg.starts_with(&format!("s.toml:{line}:")), "{msg}");
        assert!(msg.contains("invalid TOML"), "{msg}");
        assert!(!msg.contains('\n'), "{msg}");
    }
}

#[test]
fn columns_count_characters() {
    // A two-byte character before the value must not shift the column.
    let text = "[material] # sablé\ndensity = -1\n";
    let err = Scene::from_str(text, "s.toml").unwrap_err();
    let inv = err.invalid().unwrap();
    assert_eq!((inv.line, inv.column), (2, 11), "{err}");
    // Syntax errors too: toml_edit's spans are bytes.
    let text = "name = \"sablé\" [\n";
    let err = Scene::from_str(text, "s.toml").unwrap_err();
    let inv = err.invalid().unwrap();
    assert_eq!((inv.line, inv.column), (1, 16), "{err}");
}

#[test]
fn unreadable_and_non_utf8_files_are_errors() {
    let dir = std::env::temp_dir().join(format!("powder-scene-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let missing = dir.join("missing.toml");
    let err = Scene::from_file(&missing).unwrap_err();
    assert!(err.to_string().contains("missing.toml"), "{err}");
    let bin = dir.join("bin.toml");
    std::fs::write(&bin, b"seed = 1\n\xff\xfe\n").unwrap();
    let err = Scene::from_file(&bin).unwrap_err();
    assert_eq!(err.line(), Some(2), "{err}");
    assert!(err.to_string().contains("UTF-8"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Cheap fuzzing: thousands of mutations of a valid scene never panic, and every error
/// is one located line.
#[test]
fn mutated_scenes_never_panic() {
    let base = "name = \"m\"\nseed = 7\n[domain]\nresolution = [8, 8, 8]\ncell_size = 0.02\nopen = [\"+y\"]\n[time]\nfps = 24\nframes = 3\n[[body]]\nkind = \"grain\"\nshape = { type = \"union\", parts = [{ type = \"box\", min = [0.02, 0.02, 0.02], max = [0.1, 0.1, 0.1] }, { type = \"capsule\", a = [0.05, 0.05, 0.05], b = [0.1, 0.1, 0.1], radius = 0.02 }] }\nvelocity = [1, 0, 0]\n[[collider]]\nshape = { type = \"sphere\", center = [0.1, 0.0, 0.1], radius = 0.03 }\nfriction = 0.3\n";
    assert!(Scene::from_str(base, "m.toml").is_ok());
    let alphabet: Vec<char> = "[]{}=,.\"'#\n -+0123456789eaxyz_".chars().collect();
    let mut rng = powder::Rng::new(42);
    for _ in 0..3000 {
        let mut s: Vec<char> = base.chars().collect();
        for _ in 0..1 + rng.next_u64() % 3 {
            let at = (rng.next_u64() % s.len() as u64) as usize;
            match rng.next_u64() % 3 {
                0 => {
                    s.remove(at);
                }
                1 => s.insert(
                    at,
                    alphabet[(rng.next_u64() % alphabet.len() as u64) as usize],
                ),
                _ => s[at] = alphabet[(rng.next_u64() % alphabet.len() as u64) as usize],
            }
        }
        let text: String = s.into_iter().collect();
        if let Err(e) = Scene::from_str(&text, "m.toml") {
            let msg = e.to_string();
            assert!(msg.starts_with("m.toml:"), "{msg}");
            assert!(!msg.contains('\n'), "{msg}");
        }
    }
}

/// Under a lower memory limit (the fuzzer reads scenes under 256 MiB), every part of the
/// estimate refuses before it is allocated: the grid, a mesh's distance field, bodies,
/// emitters.
#[test]
fn a_lower_memory_limit_refuses_each_part_of_the_estimate() {
    let cube = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/cube.obj");
    let mesh = format!(
        "[domain]\nresolution = [64, 64, 64]\n[transition]\nenabled = false\n[[collider]]\nshape = {{ type = \"mesh\", path = \"{cube}\", scale = 0.6, translate = [0.02, 0.02, 0.02] }}\n"
    );
    // Each limit lies between the parts before the refused one and those with it.
    let cases = [
        (
            "[domain]\nresolution = [64, 64, 64]\n",
            "body",
            76,
            2,
            "for the grid alone",
        ),
        (
            &mesh[..],
            "mesh",
            58,
            6,
            "the mesh's distance field at dx/2 needs",
        ),
        (
            "[domain]\nresolution = [32, 32, 32]\n[[body]]\nshape = { type = \"box\", min = [0, 0, 0], max = [0.32, 0.32, 0.32] }\n",
            "bodies",
            45,
            4,
            "the bodies up to here may sample",
        ),
        (
            "[domain]\nresolution = [32, 32, 32]\n[[emitter]]\nshape = { type = \"sphere\", center = [0.16, 0.16, 0.16], radius = 0.05 }\nrate = 100\n",
            "emitter",
            45,
            5,
            "the emitters up to here add about",
        ),
    ];
    for (text, what, mib, line, phrase) in cases {
        let limit = mib << 20;
        assert!(
            Scene::from_str(text, "s.toml").is_ok(),
            "{what}: refused at 16 GiB"
        );
        let err = Scene::from_str_within(text, "s.toml", limit).unwrap_err();
        let msg = err.to_string();
        assert_eq!(err.line(), Some(line), "{what}: {msg}");
        assert!(
            msg.contains(phrase) && msg.contains(&format!("{mib}.0 MiB")),
            "{what}: {msg}"
        );
    }
}
