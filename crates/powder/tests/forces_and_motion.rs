//! Wind, explosions, emitters and moving colliders (DESIGN §5, issue 4 items 1, 2 and 4).
mod common;
use common::*;
use powder::forces::{Emitter, Explosion, Wind, WindField};
use powder::solids::Motion;
use powder::{Collider, Particles, Shape, Vec3};

#[test]
fn vortex_wind_has_a_rankine_profile_and_the_right_directions() {
    let w = Wind {
        field: WindField::Vortex {
            centre: Vec3::ZERO,
            axis: Vec3::Y,
            radius: 0.1,
            tangential: 2.0,
            inward: 0.5,
            upward: 1.0,
        },
        start: 0.0,
        end: 1.0,
        drag: 5.0,
    };
    // Peak tangential speed at the core radius, falling as R / r outside, r / R inside.
    let at = |r: f32| w.velocity_at(Vec3::new(r, 0.0, 0.0));
    let tangential = |r: f32| at(r).z.abs();
    assert!((tangential(0.1) - 2.0).abs() < 1e-5);
    assert!((tangential(0.2) - 1.0).abs() < 1e-5);
    assert!((tangential(0.05) - 1.0).abs() < 1e-5);
    // Counter-clockwise seen from +y: at +x the air moves towards -z; inward is -x; up is +y.
    let v = at(0.1);
    assert!(v.z < 0.0 && v.x < 0.0 && v.y > 0.0, "{v:?}");
    assert!(!w.active(1.0) && w.active(0.5));
}

#[test]
fn uniform_wind_drags_a_free_particle_to_its_speed() {
    let mut p = params([16, 16, 16], 0.01);
    p.gravity = Vec3::ZERO;
    p.transition.enabled = false;
    p.winds.push(Wind {
        field: WindField::Uniform {
            velocity: Vec3::new(0.5, 0.0, 0.0),
        },
        start: 0.0,
        end: 10.0,
        drag: 5.0,
    });
    // A small loose cloud: every grain is exposed to the air.
    let mut parts = grains(
        &p,
        Shape::Sphere {
            center: Vec3::new(0.04, 0.08, 0.08),
            radius: 0.012,
        },
        Vec3::ZERO,
        Vec3::ZERO,
        4,
    );
    parts
        .x
        .iter_mut()
        .enumerate()
        .for_each(|(i, x)| *x += Vec3::new(0.0, 0.0, 0.0) * i as f32);
    let mut s = sim(p, vec![], parts);
    run_for(&mut s, 0.2);
    // dv/dt = k (u - v): after 0.2 s at k = 5, v = u (1 - e^-1).
    let expected = 0.5 * (1.0 - (-1.0f32).exp());
    let v = s.particles.v.iter().map(|v| v.x).sum::<f32>() / s.particles.len() as f32;
    println!("after 0.2 s: v = {v:.4} m/s, expected {expected:.4}");
    assert!((v - expected).abs() < 0.02 * expected, "v = {v}");
}

#[test]
fn explosion_kicks_particles_outward_with_a_linear_falloff() {
    let e = Explosion {
        centre: Vec3::splat(0.5),
        time: 0.1,
        strength: 4.0,
        radius: 0.2,
    };
    assert_eq!(e.kick(Vec3::new(0.8, 0.5, 0.5)), Vec3::ZERO);
    let k = e.kick(Vec3::new(0.6, 0.5, 0.5));
    assert!((k - Vec3::new(2.0, 0.0, 0.0)).length() < 1e-5, "{k:?}");
    // In a run it fires once, in the substep that contains its time.
    let mut p = params([16, 16, 16], 0.01);
    p.gravity = Vec3::ZERO;
    p.transition.enabled = false;
    p.explosions.push(Explosion {
        centre: Vec3::new(0.08, 0.08, 0.08),
        time: 0.15,
        strength: 2.0,
        radius: 0.06,
    });
    let ball = Shape::Sphere {
        center: Vec3::new(0.08, 0.08, 0.08),
        radius: 0.03,
    };
    let parts = grains(&p, ball, Vec3::ZERO, Vec3::ZERO, 1);
    let mut s = sim(p, vec![], parts);
    run_for(&mut s, 0.09);
    println!(
        "before the blast: max speed {:.2e}",
        max_speed(&s.particles)
    );
    assert!(max_speed(&s.particles) < 1e-3);
    run_for(&mut s, 0.17);
    let outward = s
        .particles
        .x
        .iter()
        .zip(&s.particles.v)
        .filter(|(x, v)| (**x - Vec3::splat(0.08)).dot(**v) > 0.0)
        .count();
    println!(
        "after the blast: {outward} of {} particles move outward, max speed {:.3}",
        s.particles.len(),
        max_speed(&s.particles)
    );
    assert!(outward > s.particles.len() * 9 / 10);
}

#[test]
fn emitter_pours_at_its_rate_and_the_ledger_counts_it() {
    let mut p = params([16, 24, 16], 0.01);
    p.transition.enabled = false;
    let rate = 0.2; // kg/s
    p.emitters.push(Emitter {
        shape: Shape::Box {
            min: Vec3::new(0.06, 0.18, 0.06),
            max: Vec3::new(0.1, 0.2, 0.1),
        },
        velocity: Vec3::new(0.0, -0.5, 0.0),
        rate,
        start: 0.0,
        end: 0.5,
    });
    let mut s = sim(p, vec![], Particles::default());
    run_for(&mut s, 0.3);
    let m = s.particles.total_mass();
    println!(
        "after 0.3 s: {} grains, {m:.5} kg (rate x t = {:.5})",
        s.particles.len(),
        rate * 0.3
    );
    assert!((m - rate as f64 * 0.3).abs() <= s.params.material.grain_mass(0.01) as f64 * 1.01);
    run_for(&mut s, 0.8);
    println!(
        "after 0.8 s: initial {:.6} kg, ledger error {:.1e}, outflow {:.2e}",
        s.ledger.initial,
        s.ledger.relative_error(),
        s.ledger.outflow
    );
    // Whole grains only: what is owed at the end stays below one grain.
    assert!(
        (s.ledger.initial - rate as f64 * 0.5).abs()
            <= s.params.material.grain_mass(0.01) as f64 * 1.01
    );
    assert!(
        s.ledger.relative_error() < 1e-9,
        "ledger {}",
        s.ledger.relative_error()
    );
}

#[test]
fn oscillating_collider_moves_and_pushes_sand() {
    let c = Collider {
        shape: Shape::Box {
            min: Vec3::new(0.02, 0.0, 0.02),
            max: Vec3::new(0.06, 0.08, 0.14),
        },
        friction: 0.5,
        motion: Motion::Oscillating {
            axis: Vec3::X,
            amplitude: 0.05,
            period: 1.0,
            start: 0.0,
        },
    };
    // Velocity of the solid: d/dt (0.05 sin(2 pi t)) = 0.1 pi at t = 0.
    let v = c.velocity_at(Vec3::new(0.04, 0.04, 0.08), 0.0);
    assert!((v.x - 0.1 * std::f32::consts::PI).abs() < 1e-3, "{v:?}");
    assert!(
        c.sdf(Vec3::new(0.085, 0.04, 0.08), 0.25) < 0.0,
        "at a quarter period the box is 5 cm further on"
    );
    // A paddle sweeping into a resting layer pushes it forward.
    let mut p = params([32, 12, 16], 0.01);
    p.transition.enabled = false;
    let layer = Shape::Box {
        min: Vec3::new(0.08, 0.0, 0.0),
        max: Vec3::new(0.2, 0.04, 0.16),
    };
    let parts = grains(&p, layer, Vec3::ZERO, Vec3::ZERO, 3);
    let x0 = centroid(&parts).x;
    let mut s = sim(p, vec![c], parts);
    // Mid-stroke, the projection sees the paddle's faces move (DESIGN §2 step 4): the sand
    // just in front of it moves with it, not only the grains it pushes out of itself.
    run_for(&mut s, 0.1);
    let paddle = s.colliders[0].velocity_at(Vec3::new(0.04, 0.04, 0.08), s.time as f32);
    let ahead: Vec<f32> = (0..s.particles.len())
        .filter(|&p| {
            let d = s.colliders[0].sdf(s.particles.x[p], s.time as f32);
            d > 0.0 && d < 0.01
        })
        .map(|p| s.particles.v[p].x)
        .collect();
    let mean = ahead.iter().sum::<f32>() / ahead.len().max(1) as f32;
    println!(
        "{} grains within a cell of the paddle move at {mean:.3} m/s, the paddle at {:.3}",
        ahead.len(),
        paddle.x
    );
    // With the paddle's faces at rest the projection held these grains back (0.05 m/s).
    assert!(
        paddle.x > 0.2 && mean > 0.5 * paddle.x,
        "grains in front of the paddle at {mean} m/s, the paddle at {}",
        paddle.x
    );
    run_for(&mut s, 0.25);
    let x1 = centroid(&s.particles).x;
    println!("layer centroid {x0:.4} -> {x1:.4} m as the paddle advances");
    assert!(
        x1 > x0 + 0.005,
        "the paddle should push the sand: {x0} -> {x1}"
    );
    // And no grain is left inside it.
    assert!(s
        .particles
        .x
        .iter()
        .all(|&x| s.colliders[0].sdf(x, s.time as f32) > -0.5 * 0.01));
}
