//! Regression: `cell_of` computed `x / dx` while the transfer's stencil computed
//! `x * (1 / dx)`; on a cell boundary they could round apart, a particle was sorted into a
//! block its stencil left, and P2G indexed past the block's buffer (3 cm cells crashed).
mod common;
use common::*;
use powder::grid::MacGrid;
use powder::transfer::{particles_to_grid, sort_by_cell, P2gScratch};
use powder::{Kind, Particles, TransferKind, Vec3};

#[test]
fn particles_exactly_on_cell_boundaries_transfer_without_panicking() {
    for dx in [0.03f32, 0.015, 0.07, 0.011] {
        let p = params([8, 8, 40], dx);
        let mut parts = Particles::default();
        let mut id = 0;
        // Every f32 within a few ulps of each cell boundary: with 3 cm cells, 0.11999999
        // has x / dx = 3.9999998 but x * (1 / dx) = 4.0, at a block boundary.
        for k in 1..40 {
            let mut z = k as f32 * dx;
            for _ in 0..3 {
                z = f32::from_bits(z.to_bits() - 1);
            }
            for _ in 0..7 {
                parts.push(
                    Vec3::new(2.0 * dx, 3.0 * dx, z),
                    Vec3::ZERO,
                    1e-3,
                    Kind::Grain,
                    id,
                );
                id += 1;
                z = f32::from_bits(z.to_bits() + 1);
            }
        }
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
        let mass: f64 = grid.mass[2].data.iter().map(|&m| m as f64).sum();
        assert!(
            (mass - parts.total_mass()).abs() < 1e-6 * parts.total_mass(),
            "dx {dx}: mass {mass}"
        );
    }
}
