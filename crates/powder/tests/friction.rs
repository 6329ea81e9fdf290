//! Eq. 18, the Coulomb frictional boundary: a block sliding on the floor decelerates at
//! `mu g` and stops; without friction it keeps sliding.
mod common;
use common::*;
use powder::{Shape, Simulation, Vec3};

fn sliding_block(mu: f32) -> Simulation {
    let mut p = params([48, 12, 16], 0.01);
    p.material.wall_friction = mu;
    // A cohesive block stays one rigid body, so Eq. 18 alone decides how it slows down.
    p.material.cohesion = 1e5;
    let block = Shape::Box {
        min: Vec3::new(0.04, 0.0, 0.04),
        max: Vec3::new(0.12, 0.06, 0.12),
    };
    let parts = grains(&p, block, Vec3::new(1.0, 0.0, 0.0), Vec3::ZERO, 4);
    sim(p, vec![], parts)
}

fn mean_vx(s: &Simulation) -> f64 {
    let m: f64 = s.particles.m.iter().map(|&m| m as f64).sum();
    s.particles
        .v
        .iter()
        .zip(&s.particles.m)
        .map(|(v, &m)| v.x as f64 * m as f64)
        .sum::<f64>()
        / m
}

#[test]
fn block_decelerates_at_mu_g_and_stops() {
    let mu = 0.5;
    let mut s = sliding_block(mu);
    let g = 9.81;
    // Let the block settle onto the floor, then measure the slope of v(t) while it slides.
    run_for(&mut s, 1.0 / 30.0);
    let (t0, v0) = (s.time, mean_vx(&s));
    run_for(&mut s, 5.0 / 30.0);
    let (t1, v1) = (s.time, mean_vx(&s));
    let decel = (v0 - v1) / (t1 - t0);
    println!("mu = {mu}: v {v0:.3} -> {v1:.3} m/s over {:.3} s, deceleration {decel:.3} m/s^2 (mu g = {:.3})", t1 - t0, mu as f64 * g);
    assert!(
        v1 > 0.05,
        "the block must still slide in the measured window"
    );
    assert!(
        (decel / (mu as f64 * g) - 1.0).abs() < 0.1,
        "deceleration {decel:.3} vs mu g {:.3}",
        mu as f64 * g
    );
    run_for(&mut s, 1.0);
    let v = max_speed(&s.particles);
    println!("after 1 s: max speed {v:.2e}");
    // With one layer of extrapolation its corner particles kept 0.9 mm/s (2 cm/s at CFL
    // 1.3); with two, 3e-6 to 5e-5 m/s at CFL 0.7 to 1.3.
    assert!(v < 1e-4, "the block should have stopped, max speed {v}");
}

#[test]
fn frictionless_block_keeps_sliding() {
    let mut s = sliding_block(0.0);
    run_for(&mut s, 2.0 / 30.0);
    let v0 = mean_vx(&s);
    run_for(&mut s, 0.3);
    let v1 = mean_vx(&s);
    println!("mu = 0: v {v0:.4} -> {v1:.4} m/s");
    assert!(
        v1 > 0.95 * v0,
        "a frictionless block lost speed: {v0} -> {v1}"
    );
}
