//! A body with no contact falls as `y0 - g t^2 / 2`.
mod common;
use common::*;
use powder::{Shape, Vec3};

#[test]
fn free_fall_follows_parabola_within_one_cell() {
    let dx = 0.02;
    let p = params([16, 40, 16], dx);
    let g = -p.gravity.y as f64;
    let parts = grains(&p, Shape::Sphere { center: Vec3::new(0.16, 0.66, 0.16), radius: 0.06 }, Vec3::ZERO, Vec3::ZERO, 2);
    let mut s = sim(p, vec![], parts);
    let y0 = centroid(&s.particles).y as f64;
    // 0.3 s at 30 fps is 9 frames.
    for _ in 0..9 {
        s.step_frame();
    }
    let t = s.time;
    let y = centroid(&s.particles).y as f64;
    let expected = y0 - 0.5 * g * t * t;
    println!("t = {t:.3} s: centroid y = {y:.4} m, expected {expected:.4} m, error {:.4} m", y - expected);
    assert!((y - expected).abs() < dx as f64, "fell to {y:.4}, expected {expected:.4}");
    // A freely falling body does not deform: every particle has the same velocity.
    let vy: Vec<f32> = s.particles.v.iter().map(|v| v.y).collect();
    let spread = vy.iter().cloned().fold(f32::MIN, f32::max) - vy.iter().cloned().fold(f32::MAX, f32::min);
    assert!(spread < 1e-3, "velocity spread {spread}");
}
