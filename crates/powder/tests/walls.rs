//! The domain's walls stop what moves into them and let go of what moves away.
mod common;
use common::*;
use powder::{Shape, Vec3};

/// A slab of grains thrown up into the ceiling of a closed box falls back to the floor
/// and comes to rest. A wall that held its faces at 0 for the particles kept lone grains
/// against the ceiling, creeping off at about 2 cm/s: 4 of 256 were still there at 0.3 s,
/// 1 at 0.5 s, and the fastest grain still fell at 0.76 m/s then.
#[test]
fn grains_thrown_against_the_ceiling_fall_back() {
    let mut p = params([16, 16, 16], 0.01);
    p.smog.enabled = false;
    p.transition.enabled = false;
    let slab = Shape::Box {
        min: Vec3::new(0.06, 0.10, 0.06),
        max: Vec3::new(0.10, 0.12, 0.10),
    };
    let parts = grains(&p, slab, Vec3::new(0.0, 3.0, 0.0), Vec3::ZERO, 3);
    let mut s = sim(p, vec![], parts);
    run_for(&mut s, 0.1);
    let up = s.particles.x.iter().filter(|x| x.y > 0.14).count();
    assert!(
        up > 100,
        "the slab should reach the ceiling: {up} grains there"
    );
    run_for(&mut s, 0.3);
    let up = s.particles.x.iter().filter(|x| x.y > 0.14).count();
    assert_eq!(up, 0, "grains still at the ceiling at 0.3 s");
    run_for(&mut s, 0.5);
    let v = max_speed(&s.particles);
    assert!(
        v < 0.05,
        "the grains should be at rest on the floor: max speed {v}"
    );
}
