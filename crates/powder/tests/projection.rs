//! Pressure projection: divergence-free on Material cells to the solver's tolerance.
mod common;
use common::*;
use powder::grid::{label_cells, Label, MacGrid};
use powder::pressure::{divergence, project, Projection};
use powder::transfer::{particles_to_grid, sort_by_cell, P2gScratch};
use powder::{boundary, Collider, Params, Particles, Shape, TransferKind, Vec3};

/// The grid of `p` with `parts` transferred (APIC) and its cells labelled.
fn on_grid(p: &Params, colliders: &[Collider], parts: &mut Particles) -> MacGrid {
    let mut grid = MacGrid::new(&p.domain, colliders, 0.6);
    let mut scratch = P2gScratch::new(&grid);
    let mut cell_start = Vec::new();
    sort_by_cell(parts, &grid, &mut cell_start);
    particles_to_grid(
        parts,
        &mut grid,
        &cell_start,
        TransferKind::Apic,
        &mut scratch,
    );
    label_cells(&mut grid, &cell_start);
    grid
}

#[test]
fn projection_leaves_divergence_below_tolerance() {
    let mut p = params([24, 24, 24], 0.01);
    p.solver.pressure_tolerance = 1e-6;
    let collider = Collider {
        shape: Shape::Sphere {
            center: Vec3::new(0.12, 0.05, 0.12),
            radius: 0.04,
        },
        friction: 0.5,
        motion: Default::default(),
    };
    // A spinning ball thrown down onto a sphere: compressive, shearing, touching a solid.
    let mut parts = grains(
        &p,
        Shape::Sphere {
            center: Vec3::new(0.12, 0.14, 0.12),
            radius: 0.06,
        },
        Vec3::new(0.5, -2.0, 0.0),
        Vec3::new(0.0, 0.0, 10.0),
        9,
    );
    let mut grid = on_grid(&p, std::slice::from_ref(&collider), &mut parts);
    let mut proj = Projection::new(&grid);
    boundary::enforce_solid_faces(&mut grid);
    let fluid: Vec<usize> = (0..grid.cell_count())
        .filter(|&c| grid.label[c] == Label::Fluid)
        .collect();
    let norm = |g: &MacGrid| {
        fluid
            .iter()
            .map(|&c| (divergence(g, c) as f64).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let before = norm(&grid);
    let stats = project(
        &mut grid,
        &mut proj,
        p.material.density,
        0.005,
        p.solver.pressure_tolerance,
        500,
    );
    let after = norm(&grid);
    println!(
        "divergence {before:.3e} -> {after:.3e} 1/s ({} iterations, residual {:.2e})",
        stats.iterations, stats.relative_residual
    );
    assert!(stats.converged);
    // f32 face velocities limit how far the discrete divergence can fall; allow rounding.
    assert!(
        after <= 2.0 * p.solver.pressure_tolerance * before,
        "relative divergence {:.2e}",
        after / before
    );
    assert!(before > 1.0, "the test scene must start divergent");
}

/// The largest face speed after projecting a block of sand at rest whose cells hold ten
/// times their rest mass, in cells moved per step.
fn overfull_expansion(dt: f32) -> f32 {
    let p = params([16, 16, 16], 0.01);
    let block = Shape::Box {
        min: Vec3::splat(0.05),
        max: Vec3::splat(0.11),
    };
    let mut parts = grains(&p, block, Vec3::ZERO, Vec3::ZERO, 3);
    parts.m.iter_mut().for_each(|m| *m *= 10.0);
    let mut grid = on_grid(&p, &[], &mut parts);
    let mut proj = Projection::new(&grid);
    project(&mut grid, &mut proj, p.material.density, dt, 1e-6, 500);
    let umax = grid
        .vel
        .iter()
        .flat_map(|f| f.data.iter())
        .fold(0.0f32, |m, u| m.max(u.abs()));
    umax * dt / grid.dx
}

#[test]
fn an_overfull_cell_expands_by_less_than_a_cell_per_step_at_any_dt() {
    // The volume correction asks over-full cells to expand, in a move per step that does
    // not depend on `dt`, and the particles keep its velocity. A move past the CFL's one
    // cell shrinks the next step, whose expansion is then faster still: a runaway
    // (uncapped, this block's faces moved 5.6 cells a step).
    let moves: Vec<f32> = [1e-3, 1e-4, 1e-5].map(overfull_expansion).to_vec();
    println!("largest face move per step at dt = 1e-3, 1e-4, 1e-5 s: {moves:?} cells");
    for m in &moves {
        assert!(*m > 0.05, "the block should expand: {m}");
        assert!(
            *m < 0.5,
            "an over-full cell moved its faces by {m} cells in one step"
        );
    }
}
