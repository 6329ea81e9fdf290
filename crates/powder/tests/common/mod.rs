//! Helpers shared by the physics tests: small scenes built in code.
#![allow(dead_code)]

use powder::{
    fill_body, BodyFill, Collider, Kind, Params, Particles, Rng, Shape, Simulation, Vec3,
};

/// Params for an `n`-cell box of `dx` cells, dry sand, everything else default.
pub fn params(n: [usize; 3], dx: f32) -> Params {
    let mut p = Params::default();
    p.domain.resolution = n;
    p.domain.cell_size = dx;
    p
}

/// Fills `shape` with grains moving at `velocity`.
pub fn grains(
    p: &Params,
    shape: Shape,
    velocity: Vec3,
    angular_velocity: Vec3,
    seed: u64,
) -> Particles {
    let body = BodyFill {
        shape,
        kind: Kind::Grain,
        velocity,
        angular_velocity,
    };
    let dx = p.domain.cell_size;
    let m = p.material.grain_mass(dx);
    fill_body(
        &body,
        dx,
        p.material.particles_per_cell,
        m,
        p.domain.size(),
        &mut Rng::new(seed),
        0,
    )
}

pub fn sim(p: Params, colliders: Vec<Collider>, particles: Particles) -> Simulation {
    Simulation::new(p, colliders, particles).expect("valid test scene")
}

/// Runs whole frames until `seconds` of simulated time have passed.
pub fn run_for(sim: &mut Simulation, seconds: f64) {
    while sim.time < seconds - 1e-9 {
        sim.step_frame();
    }
}

pub fn max_speed(p: &Particles) -> f32 {
    p.v.iter().map(|v| v.length()).fold(0.0, f32::max)
}

pub fn centroid(p: &Particles) -> Vec3 {
    let mut s = glam::DVec3::ZERO;
    let mut m = 0.0;
    for (x, &mp) in p.x.iter().zip(&p.m) {
        s += x.as_dvec3() * mp as f64;
        m += mp as f64;
    }
    (s / m).as_vec3()
}
