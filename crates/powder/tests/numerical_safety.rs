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

/// The check after each substep sees a NaN or an infinity in every part of the state:
/// positions, velocities and the smog's velocity by scanning them, masses and the smog's
/// density through the ledger's sums of them (so only after a substep).
#[test]
fn every_part_of_the_state_is_checked() {
    type Poison = fn(&mut powder::Simulation, f32);
    let poisons: [(&str, bool, Poison); 5] = [
        ("position", true, |s, bad| s.particles.x[7].y = bad),
        ("velocity", true, |s, bad| s.particles.v[7].z = bad),
        ("smog velocity", true, |s, bad| {
            let f = s.smog.vel[0].idx(8, 8, 8);
            s.smog.vel[0].data[f] = bad;
        }),
        ("mass", false, |s, bad| s.particles.m[7] = bad),
        // Far from the smog, where no flux reaches to wash it out this substep.
        ("smog density", false, |s, bad| {
            let c = s.smog.cell(1, 14, 1);
            s.smog.rho[c] = bad as f64;
        }),
    ];
    for (what, scanned, poison) in poisons {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let p = params([16, 16, 16], 0.01);
            let body = Shape::Sphere {
                center: Vec3::splat(0.08),
                radius: 0.03,
            };
            let parts = grains(&p, body, Vec3::ZERO, Vec3::ZERO, 1);
            let mut s = sim(p, vec![], parts);
            // Smog in the air beside the sphere, so that its velocity is simulated.
            let c = s.smog.cell(8, 8, 8);
            s.smog.rho[c] = 1.0;
            assert!(
                s.step_frame().failure.is_none(),
                "{what}: the clean run failed"
            );
            assert!(s.is_finite());
            poison(&mut s, bad);
            if scanned {
                assert!(!s.is_finite(), "{what} = {bad} was not caught");
            } else {
                let r = s.step_frame();
                assert!(r.failure.is_some(), "{what} = {bad} was not caught");
            }
        }
    }
}
