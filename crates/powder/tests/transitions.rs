#![allow(clippy::needless_range_loop)]
//! Sec. 5: each rule of the two tables of DESIGN §2.9 and §2.13, in isolation, and the
//! mass and momentum they keep.
mod common;
use common::*;
use powder::step::substep;
use powder::transition::{smog_to_dust, split_masses};
use powder::{Kind, Params, Particles, Shape, Simulation, Vec3};

fn no_gravity(n: [usize; 3]) -> Params {
    let mut p = params(n, 0.01);
    p.gravity = Vec3::ZERO;
    p
}

/// Total momentum of particles and smog, kg m/s.
fn momentum(s: &Simulation) -> Vec3 {
    let p = s.particles.momentum();
    let q = s.smog.momentum();
    Vec3::new(
        (p[0] + q[0]) as f32,
        (p[1] + q[1]) as f32,
        (p[2] + q[2]) as f32,
    )
}

#[test]
fn a_fast_grain_at_the_surface_becomes_smog_with_its_mass_and_momentum() {
    let p = no_gravity([16, 16, 16]);
    let m = p.material.grain_mass(0.01);
    let mut parts = Particles::default();
    parts.push(
        Vec3::splat(0.08),
        Vec3::new(5.0, 0.0, 0.0),
        m,
        Kind::Grain,
        0,
    );
    let mut s = sim(p, vec![], parts);
    let r = substep(&mut s, 1e-3);
    println!("{:?}", r.transitions);
    assert_eq!(r.transitions.to_smog, 1);
    assert!(s.particles.is_empty());
    assert!(
        (s.smog.mass() - m as f64).abs() < 1e-12 * m as f64,
        "smog holds {} of {m}",
        s.smog.mass()
    );
    assert!((r.transitions.momentum_to_smog[0] - 5.0 * m as f64).abs() < 1e-6 * m as f64);
    assert!(s.ledger.relative_error() < 1e-12);
}

#[test]
fn a_fast_interior_grain_splits_into_dust_with_the_same_mass_and_momentum() {
    // Smog off (the paper's Fig. 4b): fast grains anywhere break into dust.
    let mut p = no_gravity([24, 24, 24]);
    p.smog.enabled = false;
    let v = Vec3::new(4.0, 1.0, -2.0);
    let parts = grains(
        &p,
        Shape::Box {
            min: Vec3::splat(0.06),
            max: Vec3::splat(0.12),
        },
        v,
        Vec3::ZERO,
        1,
    );
    let (n0, m0, p0) = (parts.len(), parts.total_mass(), parts.momentum());
    let mut s = sim(p.clone(), vec![], parts);
    let r = substep(&mut s, 1e-3);
    let t = &p.transition;
    let expected = (v.length() / t.u_max * t.split_gain)
        .round()
        .clamp(2.0, t.split_max as f32) as usize;
    println!(
        "{} grains -> {} dust ({} per grain)",
        n0,
        s.particles.len(),
        expected
    );
    assert_eq!(r.transitions.splits as usize, n0);
    assert_eq!(s.particles.count_of(Kind::Dust), n0 * expected);
    assert!(
        (s.particles.total_mass() - m0).abs() < 1e-12 * m0,
        "mass {} vs {m0}",
        s.particles.total_mass()
    );
    let p1 = s.particles.momentum();
    for a in 0..3 {
        assert!(
            (p1[a] - p0[a]).abs() < 1e-6 * m0 * v.length() as f64,
            "momentum {a}: {} vs {}",
            p1[a],
            p0[a]
        );
    }
    // Split masses add up exactly, for any count.
    for n in 2..=8 {
        let parts = split_masses(0.123_456_79, n);
        assert_eq!(
            parts.iter().map(|&x| x as f64).sum::<f64>(),
            0.123_456_79f32 as f64
        );
    }
}

#[test]
fn fast_interior_dust_does_not_split() {
    let mut p = no_gravity([24, 24, 24]);
    p.smog.enabled = false;
    let mut parts = grains(
        &p,
        Shape::Box {
            min: Vec3::splat(0.06),
            max: Vec3::splat(0.12),
        },
        Vec3::new(5.0, 0.0, 0.0),
        Vec3::ZERO,
        1,
    );
    parts.kind.iter_mut().for_each(|k| *k = Kind::Dust);
    let n0 = parts.len();
    let mut s = sim(p, vec![], parts);
    let r = substep(&mut s, 1e-3);
    assert_eq!(r.transitions.splits, 0);
    assert_eq!(s.particles.len(), n0);
}

/// A simulation with no particles and smog of density `rho` moving at `v` in one cell.
fn one_cell_of_smog(rho: f64, v: Vec3, alpha: f32) -> (Simulation, usize) {
    let mut p = no_gravity([8, 8, 8]);
    p.transition.alpha = alpha;
    let mut s = sim(p, vec![], Particles::default());
    let c = s.smog.cell(4, 4, 4);
    s.smog.rho[c] = rho;
    // Every face of the cell at `v`, so the cell's velocity is `v`.
    for a in 0..3 {
        for d in 0..2 {
            let mut f = [4, 4, 4];
            f[a] += d;
            let idx = s.smog.vel[a].idx(f[0], f[1], f[2]);
            s.smog.vel[a].data[idx] = v[a];
        }
    }
    (s, c)
}

fn condense(s: &mut Simulation) -> powder::transition::TransitionReport {
    let mut pending = powder::transition::Pending::default();
    let mut next = 0;
    let r = smog_to_dust(
        &mut s.smog,
        &s.grid,
        &s.params.transition,
        &s.params.material,
        7,
        &mut next,
        &mut pending,
    );
    s.particles.append(&mut pending.spawn);
    r
}

fn dust_mass(p: &Params) -> f64 {
    (p.material.grain_mass(p.domain.cell_size) * p.transition.dust_mass) as f64
}

#[test]
fn dense_slow_smog_condenses_into_whole_dust_particles_keeping_momentum() {
    let (mut s, c) = one_cell_of_smog(0.0, Vec3::new(0.3, -0.2, 0.1), 1.0);
    let md = dust_mass(&s.params);
    let vol = (s.smog.dx as f64).powi(3);
    s.smog.rho[c] = 3.5 * md / vol; // three and a half dust particles' worth
    let (m0, p0) = (s.smog.mass(), momentum(&s));
    let r = condense(&mut s);
    assert_eq!(r.condensed, 3);
    assert_eq!(s.particles.count_of(Kind::Dust), 3);
    let left = s.smog.mass();
    assert!(
        (left - 0.5 * md).abs() < 1e-9 * md,
        "remainder {left} vs {}",
        0.5 * md
    );
    assert!((left + s.particles.total_mass() - m0).abs() < 1e-12 * m0);
    let p1 = momentum(&s);
    assert!(
        (p1 - p0).length() < 1e-6 * p0.length(),
        "momentum {p0} -> {p1}"
    );
    assert!(s
        .particles
        .v
        .iter()
        .all(|v| (*v - Vec3::new(0.3, -0.2, 0.1)).length() < 1e-6));
}

#[test]
fn smog_faster_than_u_min_stays_smog_even_when_dense() {
    let (mut s, c) = one_cell_of_smog(0.0, Vec3::new(12.0, 0.0, 0.0), 1.0);
    s.smog.rho[c] = 10.0 * dust_mass(&s.params) / 1e-6;
    let r = condense(&mut s);
    assert_eq!(r.condensed, 0);
    assert!(s.particles.is_empty());
}

#[test]
fn still_smog_above_rho_dis_settles_into_dust() {
    // alpha = 2: one and a half dust masses is not dense, but it is still, so it settles.
    let (mut s, c) = one_cell_of_smog(0.0, Vec3::ZERO, 2.0);
    s.smog.rho[c] = 1.5 * dust_mass(&s.params) / 1e-6;
    let r = condense(&mut s);
    assert_eq!(r.condensed, 1);
    // Moving a little faster than u_stop, the same smog stays smog.
    let (mut s, c) = one_cell_of_smog(0.0, Vec3::new(0.05, 0.0, 0.0), 2.0);
    s.smog.rho[c] = 1.5 * dust_mass(&s.params) / 1e-6;
    assert_eq!(condense(&mut s).condensed, 0);
}

#[test]
fn still_smog_below_rho_dis_dissipates_into_the_ledger() {
    let (mut s, c) = one_cell_of_smog(5e-4, Vec3::ZERO, 1.0);
    let m = s.smog.mass();
    let r = condense(&mut s);
    assert_eq!(s.smog.rho[c], 0.0);
    assert!((r.dissipated - m).abs() < 1e-15);
    // In a full step the ledger takes it.
    let (mut s, _) = one_cell_of_smog(5e-4, Vec3::ZERO, 1.0);
    s.ledger.smog = s.smog.mass();
    s.ledger.initial = s.ledger.smog;
    substep(&mut s, 1e-3);
    assert_eq!(s.smog.mass(), 0.0);
    assert!((s.ledger.dissipated - m).abs() < 1e-12 * m);
    assert!(s.ledger.relative_error() < 1e-12);
}

#[test]
fn momentum_is_kept_through_particle_to_smog_and_back() {
    use powder::transition::{decide, particles_to_smog_and_dust, Pending};
    // A fast cloud of dust in free space, far from the walls.
    let mut p = no_gravity([24, 24, 24]);
    p.transition.enabled = false;
    let mut parts = grains(
        &p,
        Shape::Sphere {
            center: Vec3::splat(0.12),
            radius: 0.03,
        },
        Vec3::new(4.0, 1.0, 0.0),
        Vec3::ZERO,
        2,
    );
    parts.kind.iter_mut().for_each(|k| *k = Kind::Dust);
    let mut s = sim(p, vec![], parts);
    // One step without transitions lays the grid (labels, transfer velocities) down.
    substep(&mut s, 1e-4);
    let total = |s: &Simulation, removed: &[bool]| {
        let mut m = [0.0f64; 3];
        for q in 0..s.particles.len() {
            if !removed.get(q).copied().unwrap_or(false) {
                for a in 0..3 {
                    m[a] += s.particles.m[q] as f64 * s.particles.v[q][a] as f64;
                }
            }
        }
        let sm = s.smog.momentum();
        [m[0] + sm[0], m[1] + sm[1], m[2] + sm[2]]
    };
    let before = total(&s, &[]);
    let rules = s.params.transition.clone();
    let fates = decide(
        &s.particles,
        &s.grid,
        None,
        &rules,
        s.params.material.grain_mass(0.01),
    );
    let mut pending = Pending::default();
    let mut next = s.next_id;
    let r = particles_to_smog_and_dust(
        &s.particles,
        &fates,
        &s.grid,
        &mut s.smog,
        &s.params.material,
        3,
        &mut next,
        &mut pending,
    );
    let after = total(&s, &pending.remove);
    println!(
        "{} dust -> smog: momentum {before:?} -> {after:?}",
        r.to_smog
    );
    assert!(r.to_smog > 0);
    let scale = (before[0] * before[0] + before[1] * before[1]).sqrt();
    for a in 0..3 {
        assert!(
            (after[a] - before[a]).abs() <= 1e-6 * scale,
            "axis {a}: {} -> {}",
            before[a],
            after[a]
        );
    }
    // And back: condense all of that smog as if it had stopped, keeping momentum too.
    let before = total(&s, &pending.remove);
    let mut spawn = Pending::default();
    let mut loose = s.params.transition.clone();
    loose.u_min = 100.0;
    let back = smog_to_dust(
        &mut s.smog,
        &s.grid,
        &loose,
        &s.params.material,
        5,
        &mut next,
        &mut spawn,
    );
    let mut after = total(&s, &pending.remove);
    for q in 0..spawn.spawn.len() {
        for a in 0..3 {
            after[a] += spawn.spawn.m[q] as f64 * spawn.spawn.v[q][a] as f64;
        }
    }
    println!(
        "{} dust condensed: momentum {before:?} -> {after:?}",
        back.condensed
    );
    for a in 0..3 {
        assert!(
            (after[a] - before[a]).abs() <= 1e-6 * scale,
            "axis {a}: {} -> {}",
            before[a],
            after[a]
        );
    }
}
