//! Eq. 3-6: APIC keeps angular momentum across transfers; PIC loses it.
#![allow(clippy::needless_range_loop)]
mod common;
use common::*;
use powder::grid::MacGrid;
use powder::transfer::{
    grid_angular_momentum, grid_to_particles, particles_to_grid, sort_by_cell, P2gScratch,
};
use powder::{Mat3, Shape, TransferKind, Vec3};

fn norm(l: [f64; 3]) -> f64 {
    (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt()
}

/// A ball spinning rigidly, round-tripped particle -> grid -> particle 20 times with no grid
/// update; returns the grid's angular momentum about the centre after the first and last
/// transfer.
fn round_trips(transfer: TransferKind) -> (f64, f64) {
    let mut p = params([24, 24, 24], 0.01);
    p.solver.transfer = transfer;
    let centre = Vec3::splat(0.12);
    let omega = Vec3::new(1.0, 2.0, -3.0);
    let mut parts = grains(
        &p,
        Shape::Sphere {
            center: centre,
            radius: 0.06,
        },
        Vec3::ZERO,
        Vec3::ZERO,
        7,
    );
    // The affine part of a rigid rotation is its velocity gradient: C r = omega x r.
    let w = Mat3::from_cols(
        Vec3::new(0.0, omega.z, -omega.y),
        Vec3::new(-omega.z, 0.0, omega.x),
        Vec3::new(omega.y, -omega.x, 0.0),
    );
    for (x, (v, c)) in parts
        .x
        .iter()
        .zip(parts.v.iter_mut().zip(parts.c.iter_mut()))
    {
        *v = omega.cross(*x - centre);
        *c = if transfer == TransferKind::Apic {
            w
        } else {
            Mat3::ZERO
        };
    }
    let mut grid = MacGrid::new(&p.domain, &[], 0.0);
    let mut scratch = P2gScratch::new(&grid);
    let mut cell_start = Vec::new();
    sort_by_cell(&mut parts, &grid, &mut cell_start);
    let mut first = 0.0;
    let mut last = 0.0;
    for it in 0..20 {
        particles_to_grid(&parts, &mut grid, &cell_start, transfer, &mut scratch);
        let l = norm(grid_angular_momentum(&grid, centre));
        if it == 0 {
            first = l;
        }
        last = l;
        grid_to_particles(&mut parts, &grid, &p.solver);
    }
    (first, last)
}

#[test]
fn apic_keeps_angular_momentum_over_twenty_round_trips() {
    let (first, last) = round_trips(TransferKind::Apic);
    let drift = (last - first).abs() / first;
    println!("APIC: |L| {first:.6e} -> {last:.6e}, relative change {drift:.2e}");
    assert!(
        drift < 1e-5,
        "APIC lost {drift:.2e} of its angular momentum"
    );
}

#[test]
fn pic_loses_angular_momentum_measurably() {
    let (first, last) = round_trips(TransferKind::Pic);
    let loss = (first - last) / first;
    println!("PIC: |L| {first:.6e} -> {last:.6e}, lost {loss:.2e}");
    assert!(
        loss > 1e-2,
        "PIC should dissipate rotation, lost only {loss:.2e}"
    );
}

#[test]
fn transfers_keep_mass_and_linear_momentum() {
    let p = params([16, 16, 16], 0.01);
    let mut parts = grains(
        &p,
        Shape::Sphere {
            center: Vec3::splat(0.08),
            radius: 0.05,
        },
        Vec3::new(0.3, -0.2, 0.1),
        Vec3::new(0.0, 4.0, 0.0),
        3,
    );
    let mut grid = MacGrid::new(&p.domain, &[], 0.0);
    let mut scratch = P2gScratch::new(&grid);
    let mut cell_start = Vec::new();
    sort_by_cell(&mut parts, &grid, &mut cell_start);
    particles_to_grid(
        &parts,
        &mut grid,
        &cell_start,
        TransferKind::Apic,
        &mut scratch,
    );
    let pm = parts.momentum();
    for a in 0..3 {
        let mass: f64 = grid.mass[a].data.iter().map(|&m| m as f64).sum();
        let mom: f64 = grid.mass[a]
            .data
            .iter()
            .zip(&grid.vel[a].data)
            .map(|(&m, &u)| m as f64 * u as f64)
            .sum();
        assert!(
            (mass - parts.total_mass()).abs() < 1e-5 * parts.total_mass(),
            "lattice {a} mass {mass}"
        );
        assert!(
            (mom - pm[a]).abs() < 1e-5 * parts.total_mass(),
            "lattice {a} momentum {mom} vs {}",
            pm[a]
        );
    }
}

/// The step sorts the particles but leaves `C` where it was until the transfer to the
/// grid has read it through the sort's order (`sort_by_cell_but_c`): a store in reverse
/// order, at rest but spinning at a rate of its own on each particle, gives after a frame
/// what the same store sorted by cell beforehand gives, to the bit.
#[test]
fn the_step_keeps_each_particles_c_through_its_sort() {
    let mut p = params([16, 16, 16], 0.01);
    p.gravity = Vec3::ZERO;
    let ball = Shape::Sphere {
        center: Vec3::splat(0.08),
        radius: 0.05,
    };
    let mut parts = grains(&p, ball, Vec3::ZERO, Vec3::ZERO, 4);
    // A spin (the velocity gradient of a rigid rotation) of a rate of its own on each.
    let w = Mat3::from_cols(
        Vec3::new(0.0, -3.0, -2.0),
        Vec3::new(3.0, 0.0, 1.0),
        Vec3::new(2.0, -1.0, 0.0),
    );
    let mut rng = powder::Rng::new(2);
    for c in parts.c.iter_mut() {
        *c = w * (0.5 + rng.next_f32());
    }
    parts.x.reverse();
    parts.v.reverse();
    parts.c.reverse();
    parts.m.reverse();
    parts.kind.reverse();
    parts.id.reverse();
    let grid = MacGrid::new(&p.domain, &[], 0.0);
    let mut sorted = parts.clone();
    sort_by_cell(&mut sorted, &grid, &mut Vec::new());
    let (mut a, mut b) = (sim(p.clone(), vec![], parts), sim(p, vec![], sorted));
    assert!(a.particles.id != b.particles.id, "the orders should differ");
    a.step_frame();
    b.step_frame();
    assert!(
        max_speed(&a.particles) > 0.01,
        "C should set the ball moving"
    );
    assert!(
        a.particles == b.particles,
        "the frame depends on the store's order"
    );
}
