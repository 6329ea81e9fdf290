//! A substep that leaves NaN behind is rolled back and retried; if that cannot help, the
//! frame stops with a message and the state is the last good one.
mod common;
use common::*;
use powder::{Shape, Vec3};

#[test]
fn nan_is_caught_retried_and_reported() {
    let p = params([16, 16, 16], 0.01);
    let parts = grains(
        &p,
        Shape::Sphere {
            center: Vec3::splat(0.08),
            radius: 0.03,
        },
        Vec3::ZERO,
        Vec3::ZERO,
        1,
    );
    let mut s = sim(p, vec![], parts);
    let good = s.step_frame();
    assert!(good.failure.is_none() && good.retries == 0);
    // Poison one particle: no step size can make that finite.
    s.particles.v[0] = Vec3::NAN;
    let time = s.time;
    let r = s.step_frame();
    println!("{:?} after {} retries", r.failure, r.retries);
    assert!(r.failure.as_deref().is_some_and(|m| m.contains("NaN")));
    assert_eq!(r.retries, 4);
    assert!(s.frame_failed);
    // The clock did not move past the last good state.
    assert_eq!(s.time, time);
}
