//! A body with no contact falls as `y0 - g t^2 / 2`.
mod common;
use common::*;
use powder::{Shape, Vec3};

/// Centroid error after 0.3 s of free fall at CFL number `cfl`, m.
fn fall_error(cfl: f32) -> (f64, f32) {
    let dx = 0.02;
    let mut p = params([16, 40, 16], dx);
    p.time.cfl = cfl;
    let g = -p.gravity.y as f64;
    let parts = grains(
        &p,
        Shape::Sphere {
            center: Vec3::new(0.16, 0.66, 0.16),
            radius: 0.06,
        },
        Vec3::ZERO,
        Vec3::ZERO,
        2,
    );
    let mut s = sim(p, vec![], parts);
    let y0 = centroid(&s.particles).y as f64;
    run_for(&mut s, 0.3);
    let t = s.time;
    let y = centroid(&s.particles).y as f64;
    let expected = y0 - 0.5 * g * t * t;
    println!(
        "cfl {cfl}: t = {t:.3} s, centroid y = {y:.4} m, expected {expected:.4} m, error {:.4} m",
        y - expected
    );
    // A freely falling body does not deform: every particle has the same velocity.
    let vy: Vec<f32> = s.particles.v.iter().map(|v| v.y).collect();
    let spread =
        vy.iter().cloned().fold(f32::MIN, f32::max) - vy.iter().cloned().fold(f32::MAX, f32::min);
    (y - expected, spread)
}

#[test]
fn free_fall_follows_parabola_within_one_cell() {
    let (e1, spread) = fall_error(1.0);
    assert!(e1.abs() < 0.02, "error {e1:.4} m is more than a cell");
    assert!(spread < 1e-3, "velocity spread {spread}");
    // Advecting before the forces (Alg. 1 lines 1-2) lags by g t dt / 2: first order in dt.
    let (e2, _) = fall_error(0.5);
    let ratio = e1 / e2;
    println!("error ratio cfl 1 / cfl 0.5 = {ratio:.2}");
    assert!(
        (1.6..2.4).contains(&ratio),
        "error should halve with the step, ratio {ratio:.2}"
    );
}
