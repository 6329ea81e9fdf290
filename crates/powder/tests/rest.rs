//! A settled layer of grains stays at rest (the rigid groups of Eq. 11 make this possible).
mod common;
use common::*;
use powder::{Shape, Vec3};

#[test]
fn settled_layer_stays_at_rest_for_one_second() {
    let p = params([24, 12, 24], 0.01);
    let layer = Shape::Box {
        min: Vec3::ZERO,
        max: Vec3::new(0.24, 0.05, 0.24),
    };
    let parts = grains(&p, layer, Vec3::ZERO, Vec3::ZERO, 5);
    let mut s = sim(p, vec![], parts);
    let x0 = s.particles.x.clone();
    let ids0 = s.particles.id.clone();
    run_for(&mut s, 1.0);
    let vmax = max_speed(&s.particles);
    println!("after 1 s: max speed {vmax:.3e} m/s");
    assert!(vmax < 1e-3, "a particle moves at {vmax} m/s");
    // And nothing crept: every particle is within a tenth of a cell of where it started.
    let mut start = vec![glam::Vec3::ZERO; x0.len()];
    for (x, id) in x0.iter().zip(&ids0) {
        start[*id as usize] = *x;
    }
    let drift = s
        .particles
        .x
        .iter()
        .zip(&s.particles.id)
        .map(|(x, id)| (*x - start[*id as usize]).length())
        .fold(0.0, f32::max);
    assert!(drift < 1e-3, "a particle drifted {drift} m");
}
