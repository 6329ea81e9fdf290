//! Granular plasticity (Eq. 7-12): a column of sand collapses to a heap that stops; without
//! internal friction it spreads much further.
mod common;
use common::*;
use powder::{Shape, Simulation, Vec3};

const CENTRE: Vec3 = Vec3::new(0.24, 0.0, 0.24);

fn column(friction_angle: f32) -> Simulation {
    let mut p = params([48, 24, 48], 0.01);
    p.material.friction_angle = friction_angle;
    let shape = Shape::Cylinder {
        base: CENTRE,
        radius: 0.05,
        height: 0.15,
    };
    let parts = grains(&p, shape, Vec3::ZERO, Vec3::ZERO, 11);
    sim(p, vec![], parts)
}

/// Radius that 95% of the grains lie within, m: the heap's, without the grains the fall
/// throws out along the floor (2-3% of them, which slide `v^2 / 2 mu g`, up to 25 cm).
fn runout(s: &Simulation) -> f32 {
    let mut r: Vec<f32> = s
        .particles
        .x
        .iter()
        .map(|x| Vec3::new(x.x - CENTRE.x, 0.0, x.z - CENTRE.z).length())
        .collect();
    r.sort_by(f32::total_cmp);
    r[r.len() * 95 / 100]
}

/// Speed below which `q` of the grains move, m/s.
fn speed_quantile(s: &Simulation, q: f32) -> f32 {
    let mut v: Vec<f32> = s.particles.v.iter().map(|v| v.length()).collect();
    v.sort_by(f32::total_cmp);
    v[((v.len() as f32 * q) as usize).min(v.len() - 1)]
}

fn height(s: &Simulation) -> f32 {
    let mut y: Vec<f32> = s.particles.x.iter().map(|x| x.y).collect();
    y.sort_by(f32::total_cmp);
    y[y.len() * 999 / 1000]
}

#[test]
fn column_with_friction_comes_to_rest_and_spreads_less_than_without() {
    let mut sand = column(30.0);
    run_for(&mut sand, 1.0);
    let r1 = runout(&sand);
    run_for(&mut sand, 1.5);
    let (r2, h2) = (runout(&sand), height(&sand));
    let (v50, v99) = (speed_quantile(&sand, 0.5), speed_quantile(&sand, 0.99));
    // Mean slope of the heap from its top to its toe, for the notes.
    let slope = (h2 / (r2 - 0.0)).atan().to_degrees();
    println!("phi = 30: runout {r1:.3} m at 1 s, {r2:.3} m at 1.5 s, height {h2:.3} m, mean slope {slope:.1} deg, speed p50 {v50:.2e} p99 {v99:.2e} m/s");
    assert!(r2 < 0.2, "the heap reached the walls: runout {r2}");
    // A column 1.5 times as tall as it is wide is past any angle of repose: it must fall.
    // (Rigid everywhere, it stays a 0.05 m column at 72 degrees, which the bounds above
    // allow.)
    assert!(r2 > 0.1, "the column did not collapse: runout {r2}");
    // Its foot creeps (README, "How it departs from real sand"): 6-8 mm from 1 s to 1.5 s.
    assert!(r2 - r1 < 0.01, "the heap is still spreading: {r1} -> {r2}");
    // The bulk is rigid and still; a thin toe of single grains can creep at a few cm/s
    // (free-surface cells carry almost no pressure, hence almost no friction).
    assert!(
        v50 < 1e-3,
        "the heap has not come to rest: median speed {v50}"
    );
    assert!(v99 < 0.1, "grains still fly: p99 speed {v99}");

    let mut fluid = column(0.0);
    run_for(&mut fluid, 1.0);
    let r0 = runout(&fluid);
    println!(
        "phi = 0: runout {r0:.3} m at 1 s, height {:.3} m",
        height(&fluid)
    );
    // Frictionless sand runs out to the walls (0.24 m away), which stop it.
    assert!(
        r0 > 0.22 && r0 > 1.35 * r1,
        "without friction it should spread much further: {r0} vs {r1}"
    );
}
