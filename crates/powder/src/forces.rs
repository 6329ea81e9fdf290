//! External forces on particles (Alg. 1 line 2).

use crate::particles::Particles;
use glam::Vec3;
use rayon::prelude::*;

/// `v += g dt` on every particle.
pub fn apply_gravity(particles: &mut Particles, gravity: Vec3, dt: f32) {
    let dv = gravity * dt;
    particles.v.par_iter_mut().for_each(|v| *v += dv);
}
