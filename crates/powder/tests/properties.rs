//! Properties of whole runs on random small scenes: 8-16 cells a side, a few boxes and
//! spheres of grains and dust thrown at random, static boxes and spheres in the way, any
//! friction angle, smog and transitions on or off, some sides open. After every frame:
//! the state is finite, the mass ledger is exact, no particle is inside a solid and, in a
//! closed domain, none is outside it.
//!
//! The seed is fixed, so every run (and CI) checks the same cases.
mod common;
use common::*;
use powder::{fill_body, BodyFill, Collider, Kind, Particles, Rng, Shape, Simulation, Vec3};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed};

#[derive(Clone, Debug)]
struct Body {
    kind: Kind,
    /// Centre and half size as fractions of the domain.
    centre: [f32; 3],
    half: [f32; 3],
    sphere: bool,
    velocity: [f32; 3],
}

#[derive(Clone, Debug)]
struct Solid {
    centre: [f32; 3],
    half: [f32; 3],
    sphere: bool,
    friction: f32,
}

#[derive(Clone, Debug)]
struct Case {
    cells: [usize; 3],
    dx: f32,
    bodies: Vec<Body>,
    solids: Vec<Solid>,
    friction_angle: f32,
    smog: bool,
    transitions: bool,
    open: [bool; 6],
    frames: u32,
    seed: u64,
}

fn unit3(lo: f32, hi: f32) -> impl Strategy<Value = [f32; 3]> {
    [lo..hi, lo..hi, lo..hi]
}

fn body() -> impl Strategy<Value = Body> {
    (
        prop_oneof![3 => Just(Kind::Grain), 1 => Just(Kind::Dust)],
        unit3(0.2, 0.8),
        unit3(0.08, 0.25),
        any::<bool>(),
        unit3(-5.0, 5.0),
    )
        .prop_map(|(kind, centre, half, sphere, velocity)| Body {
            kind,
            centre,
            half,
            sphere,
            velocity,
        })
}

fn solid() -> impl Strategy<Value = Solid> {
    (
        unit3(0.0, 1.0),
        unit3(0.05, 0.3),
        any::<bool>(),
        0.0f32..1.0,
    )
        .prop_map(|(centre, half, sphere, friction)| Solid {
            centre,
            half,
            sphere,
            friction,
        })
}

fn case() -> impl Strategy<Value = Case> {
    (
        [8usize..=16, 8usize..=16, 8usize..=16],
        0.01f32..0.04,
        prop::collection::vec(body(), 1..=3),
        prop::collection::vec(solid(), 0..=2),
        0.0f32..60.0,
        any::<bool>(),
        any::<bool>(),
        // Each side open one time in four.
        [0u8..4, 0u8..4, 0u8..4, 0u8..4, 0u8..4, 0u8..4],
        2u32..=4,
        any::<u64>(),
    )
        .prop_map(
            |(cells, dx, bodies, solids, friction_angle, smog, transitions, open, frames, seed)| {
                Case {
                    cells,
                    dx,
                    bodies,
                    solids,
                    friction_angle,
                    smog,
                    transitions,
                    open: open.map(|o| o == 0),
                    frames,
                    seed,
                }
            },
        )
}

fn shape(size: Vec3, centre: [f32; 3], half: [f32; 3], sphere: bool) -> Shape {
    let c = Vec3::from_array(centre) * size;
    let h = Vec3::from_array(half) * size;
    if sphere {
        Shape::Sphere {
            center: c,
            radius: h.min_element(),
        }
    } else {
        Shape::Box {
            min: c - h,
            max: c + h,
        }
    }
}

fn build(case: &Case) -> Simulation {
    let mut p = params(case.cells, case.dx);
    p.seed = case.seed;
    p.material.friction_angle = case.friction_angle;
    p.smog.enabled = case.smog;
    p.transition.enabled = case.transitions;
    p.domain.open = case.open;
    let size = p.domain.size();
    let colliders: Vec<Collider> = case
        .solids
        .iter()
        .map(|s| Collider::fixed(shape(size, s.centre, s.half, s.sphere), s.friction))
        .collect();
    let mut rng = Rng::new(case.seed);
    let mut all = Particles::default();
    for b in &case.bodies {
        let fill = BodyFill {
            shape: shape(size, b.centre, b.half, b.sphere),
            kind: b.kind,
            velocity: Vec3::from_array(b.velocity),
            angular_velocity: Vec3::ZERO,
        };
        let m = p.material.grain_mass(case.dx);
        let first = all.len() as u32;
        let mut part = fill_body(
            &fill,
            case.dx,
            p.material.particles_per_cell,
            m,
            size,
            &mut rng,
            first,
        );
        all.append(&mut part);
    }
    sim(p, colliders, all)
}

/// What is wrong after a frame, if anything.
/// How deep a particle may be inside a solid, cells: a tenth of a cell, under half a grain's
/// radius. The one-shot push-out leaves up to a few hundredths of a cell near box edges,
/// where the finite-difference normal is a blend of two faces (the survey with
/// `SURVEY_TOL=0.01` shows them).
const INSIDE_TOLERANCE: f32 = 0.1;

fn check(s: &Simulation, first_new: u32, tol_cells: f32) -> Result<(), String> {
    if !s.is_finite() {
        return Err("NaN or inf in the particles or the smog".into());
    }
    let err = s.ledger.relative_error();
    // NaN fails too.
    if err.is_nan() || err >= 1e-9 {
        return Err(format!("ledger error {err:e}: {:?}", s.ledger));
    }
    let dx = s.params.domain.cell_size;
    let tol = tol_cells * dx;
    let t = s.time as f32;
    for (p, x) in s.particles.x.iter().enumerate() {
        for (i, c) in s.colliders.iter().enumerate() {
            let d = c.sdf(*x, t);
            if d < -tol {
                let id = s.particles.id[p];
                return Err(format!(
                    "particle {p} ({:?}, id {id}, {}) at {x} is {:.3} cells inside collider[{i}]",
                    s.particles.kind[p],
                    if id < first_new {
                        "from the start"
                    } else {
                        "made by a transition"
                    },
                    -d / dx
                ));
            }
        }
    }
    if !s.params.domain.open.iter().any(|&o| o) {
        let size = s.params.domain.size();
        if let Some(x) = s
            .particles
            .x
            .iter()
            .find(|x| !(x.cmpge(Vec3::ZERO).all() && x.cmple(size).all()))
        {
            return Err(format!(
                "a particle at {x} is outside the closed domain {size}"
            ));
        }
    }
    Ok(())
}

/// Runs `case` frame by frame; the first problem, with the frame it appeared in.
fn run(case: &Case, tol_cells: f32) -> Result<usize, String> {
    // Bodies may start partly inside a solid: the first substep pushes them out.
    let mut s = build(case);
    let n0 = s.particles.len();
    for f in 1..=case.frames {
        let r = s.step_frame();
        if let Some(why) = r.failure {
            return Err(format!("frame {f} failed: {why}"));
        }
        check(&s, n0 as u32, tol_cells).map_err(|e| format!("after frame {f}: {e}"))?;
    }
    Ok(n0)
}

fn config() -> Config {
    Config {
        cases: 64,
        failure_persistence: None,
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(0x005e_ed0f_9a1d),
        // A failing case is shrunk a little, within a minute: whole runs are slow.
        max_shrink_iters: 64,
        max_shrink_time: 60_000,
        ..Config::default()
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn random_small_scenes_stay_finite_exact_and_out_of_solids(case in case()) {
        // Bodies clipped away by the domain leave nothing to check.
        prop_assume!(!build(&case).particles.is_empty());
        let out = run(&case, INSIDE_TOLERANCE);
        prop_assert!(out.is_ok(), "{}\n{case:?}", out.unwrap_err());
    }
}

/// Not a test: runs many cases and counts the problems by kind, for the notes.
#[test]
#[ignore = "survey: minutes"]
fn survey() {
    use proptest::test_runner::TestRunner;
    use std::cell::RefCell;
    let n: u32 = std::env::var("SURVEY_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    let mut runner = TestRunner::new(Config {
        cases: n,
        ..config()
    });
    let tol: f32 = std::env::var("SURVEY_TOL")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(INSIDE_TOLERANCE);
    let found = RefCell::new(Vec::<String>::new());
    let ok = RefCell::new(0);
    let _ = runner.run(&case(), |c| {
        if build(&c).particles.is_empty() {
            return Ok(());
        }
        match run(&c, tol) {
            Ok(_) => *ok.borrow_mut() += 1,
            Err(e) => {
                let id: Option<u32> = e
                    .split("id ")
                    .nth(1)
                    .and_then(|t| t.split(',').next())
                    .and_then(|t| t.parse().ok());
                let trace = id.map(|id| trace(&c, id)).unwrap_or_default();
                found.borrow_mut().push(format!("{e}\n    {c:?}\n{trace}"))
            }
        }
        Ok(())
    });
    for f in found.borrow().iter() {
        println!("{f}");
    }
    println!("{} passed, {} failed", ok.borrow(), found.borrow().len());
}

/// Where particle `id` was, substep by substep (the frame's step logic, roughly).
fn trace(case: &Case, id: u32) -> String {
    let mut s = build(case);
    let mut out = String::new();
    let size = s.params.domain.size();
    let depth = |s: &Simulation, x: Vec3| {
        s.colliders
            .iter()
            .map(|c| c.sdf(x, s.time as f32))
            .fold(f32::INFINITY, f32::min)
            / s.params.domain.cell_size
    };
    for step in 0..200 {
        if let Some(p) = s.particles.id.iter().position(|&i| i == id) {
            let x = s.particles.x[p];
            out += &format!(
                "    step {step} t {:.4}: x {x} (domain {size}) sdf {:.3} cells v {}\n",
                s.time,
                depth(&s, x),
                s.particles.v[p]
            );
        }
        if s.time > case.frames as f64 / 30.0 {
            break;
        }
        let dt = powder::step::cfl_dt(&s).clamp(1.0 / 30.0 / 64.0, 1.0 / 60.0);
        powder::step::substep(&mut s, dt);
        s.time += dt as f64;
    }
    out
}

// Failures the survey found, kept as cases (DESIGN: regression tests named after what
// broke). They fail today; the fixes are in boundary.rs and transition.rs.

/// One particle at `x` in a 16^3 box of 1 cm cells with `colliders`, at rest, no gravity:
/// its signed distance to the nearest collider after each of `steps` substeps.
fn lone_particle(x: Vec3, colliders: Vec<Collider>, steps: usize) -> Vec<f32> {
    let mut p = params([16, 16, 16], 0.01);
    p.gravity = Vec3::ZERO;
    p.transition.enabled = false;
    let mut parts = Particles::default();
    parts.push(x, Vec3::ZERO, p.material.grain_mass(0.01), Kind::Grain, 0);
    let mut s = sim(p, colliders, parts);
    (0..steps)
        .map(|_| {
            powder::step::substep(&mut s, 1e-3);
            let x = s.particles.x[0];
            s.colliders
                .iter()
                .map(|c| c.sdf(x, 0.0))
                .fold(f32::INFINITY, f32::min)
        })
        .collect()
}

/// A floor box from y = -2 cm to 6 cm (it crosses the closed -y wall) and a particle
/// inside it at y = 0.5 cm, nearer its bottom face than its top. `advect_particles`
/// pushes it down out of the box (the nearest face, outside the domain), then the wall
/// clamps it back to y = 1e-3 dx: inside again, every substep, at rest for ever. The
/// survey (300 random scenes) found two such particles, stuck 0.19 and 0.49 cells deep.
#[test]
fn a_particle_inside_a_collider_that_crosses_a_wall_gets_out() {
    let floor = Shape::Box {
        min: Vec3::new(-0.1, -0.02, -0.1),
        max: Vec3::new(0.3, 0.06, 0.3),
    };
    let d = lone_particle(
        Vec3::new(0.08, 0.005, 0.08),
        vec![Collider::fixed(floor, 0.5)],
        20,
    );
    assert!(
        *d.last().unwrap() >= 0.0,
        "still inside after 20 substeps: {d:?}"
    );
}

/// Two overlapping boxes, a particle in the strip they share. Each collider pushes it
/// out along its own normal, into the other; after both it is where it was. The survey
/// found one, stuck 0.47 cells deep.
#[test]
fn a_particle_where_two_colliders_overlap_gets_out() {
    let a = Shape::Box {
        min: Vec3::new(0.02, 0.02, 0.02),
        max: Vec3::new(0.14, 0.14, 0.085),
    };
    let b = Shape::Box {
        min: Vec3::new(0.02, 0.02, 0.075),
        max: Vec3::new(0.14, 0.14, 0.14),
    };
    let cs = vec![Collider::fixed(a, 0.5), Collider::fixed(b, 0.5)];
    let d = lone_particle(Vec3::new(0.08, 0.08, 0.08), cs, 20);
    assert!(
        *d.last().unwrap() >= 0.0,
        "still inside after 20 substeps: {d:?}"
    );
}

/// A case of the survey: dust made by a transition (a split's jitter, or smog
/// condensing in a cell a collider covers in part) is placed inside a collider, 0.2
/// cells deep, and stays there to the end of the substep and so of the frame: new
/// particles are appended after `advect_particles` has pushed the others out.
#[test]
fn dust_made_by_transitions_is_not_placed_inside_solids() {
    let case = Case {
        cells: [12, 11, 9],
        dx: 0.03907862,
        bodies: vec![
            Body {
                kind: Kind::Dust,
                centre: [0.7617665, 0.6369305, 0.28425837],
                half: [0.18051305, 0.23600787, 0.22585143],
                sphere: true,
                velocity: [-2.985934, -1.7423325, 1.7601789],
            },
            Body {
                kind: Kind::Grain,
                centre: [0.32872206, 0.22675972, 0.70236725],
                half: [0.17480205, 0.1620075, 0.10733756],
                sphere: false,
                velocity: [-0.26243564, -1.2807068, -3.3355544],
            },
        ],
        solids: vec![
            Solid {
                centre: [0.7898091, 0.80494547, 0.5250139],
                half: [0.1866848, 0.26722863, 0.26372945],
                sphere: false,
                friction: 0.09224249,
            },
            Solid {
                centre: [0.27367386, 0.14353643, 0.3273352],
                half: [0.27298653, 0.17159064, 0.2629501],
                sphere: false,
                friction: 0.16422321,
            },
        ],
        friction_angle: 35.476673,
        smog: true,
        transitions: true,
        open: [false, true, false, false, false, false],
        frames: 3,
        seed: 3605148599063887943,
    };
    // Substep by substep: which particles inside a solid were made in that substep.
    let mut s = build(&case);
    let dx = case.dx;
    let mut fresh_inside = Vec::new();
    for _ in 0..300 {
        let before = s.next_id;
        let dt = powder::step::cfl_dt(&s).clamp(1.0 / 30.0 / 64.0, 1.0 / 60.0);
        powder::step::substep(&mut s, dt);
        s.time += dt as f64;
        for (p, x) in s.particles.x.iter().enumerate() {
            let d = s
                .colliders
                .iter()
                .map(|c| c.sdf(*x, 0.0))
                .fold(f32::INFINITY, f32::min);
            if d < -0.1 * dx && s.particles.id[p] >= before {
                fresh_inside.push((s.time, s.particles.id[p], -d / dx));
            }
        }
        if s.time > 0.1 {
            break;
        }
    }
    assert!(
        fresh_inside.is_empty(),
        "new dust inside solids (time, id, cells deep): {fresh_inside:?}"
    );
}
