//! Pressure Poisson solver on a labelled regular grid.
//!
//! Solves `A x = b` on the `Fluid` cells of an `nx * ny * nz` grid (x fastest:
//! `idx = i + nx * (j + ny * k)`), where `A` is the 7-point Laplacian scaled by `dx^2`:
//! `(A x)_c = sum over the 6 neighbours n that are not Solid of (x_c - x_n)`, with `x_n = 0`
//! for `Air` neighbours (free surface, Dirichlet) and no term for `Solid` ones (Neumann).
//! Cells beyond the grid are whatever `boundary` says for that side.

use rayon::prelude::*;

/// What a cell is to the Poisson problem.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Cell {
    /// Unknown pressure.
    Fluid = 0,
    /// `p = 0` (free surface).
    #[default]
    Air = 1,
    /// No flux through faces shared with it (the face velocity is prescribed).
    Solid = 2,
}

/// Sides of the grid in the order `-x, +x, -y, +y, -z, +z`.
pub type Boundary = [Cell; 6];

/// What one solve did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SolveStats {
    pub iterations: u32,
    /// `|b - A x|_2 / |b|_2` at exit (0 when `b = 0`).
    pub relative_residual: f64,
    pub converged: bool,
}

/// Grid sizes `[nx, ny, nz]`.
pub type Dims = [usize; 3];

/// Reusable solver: buffers are allocated once per grid size.
pub struct PoissonSolver {
    dims: Dims,
    boundary: Boundary,
    r: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
}

impl PoissonSolver {
    pub fn new(dims: Dims, boundary: Boundary) -> Self {
        let n = dims[0] * dims[1] * dims[2];
        Self {
            dims,
            boundary,
            r: vec![0.0; n],
            z: vec![0.0; n],
            p: vec![0.0; n],
            q: vec![0.0; n],
        }
    }

    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// Solves `A x = b` to `|r| <= tolerance |b|`, starting from `x`. Entries of `x` outside
    /// Fluid cells are set to 0.
    pub fn solve(
        &mut self,
        cells: &[Cell],
        b: &[f64],
        x: &mut [f64],
        tolerance: f64,
        max_iterations: u32,
    ) -> SolveStats {
        // Placeholder: Jacobi-preconditioned CG (to be replaced by multigrid-preconditioned CG).
        let dims = self.dims;
        let boundary = self.boundary;
        x.par_iter_mut().zip(cells.par_iter()).for_each(|(x, c)| {
            if *c != Cell::Fluid {
                *x = 0.0
            }
        });
        let bnorm = norm(b, cells);
        if bnorm == 0.0 {
            x.iter_mut().for_each(|x| *x = 0.0);
            return SolveStats {
                iterations: 0,
                relative_residual: 0.0,
                converged: true,
            };
        }
        apply_laplacian(dims, boundary, cells, x, &mut self.q);
        self.r.par_iter_mut().enumerate().for_each(|(i, r)| {
            *r = if cells[i] == Cell::Fluid {
                b[i] - self.q[i]
            } else {
                0.0
            }
        });
        let diag: Vec<f64> = (0..cells.len())
            .into_par_iter()
            .map(|i| diagonal(dims, boundary, cells, i))
            .collect();
        let precond = |r: &[f64], z: &mut [f64]| {
            z.par_iter_mut()
                .enumerate()
                .for_each(|(i, z)| *z = if diag[i] > 0.0 { r[i] / diag[i] } else { 0.0 });
        };
        precond(&self.r, &mut self.z);
        self.p.copy_from_slice(&self.z);
        let mut rz = dot(&self.r, &self.z);
        let mut it = 0;
        let mut res = norm(&self.r, cells) / bnorm;
        while res > tolerance && it < max_iterations {
            apply_laplacian(dims, boundary, cells, &self.p, &mut self.q);
            let alpha = rz / dot(&self.p, &self.q);
            x.par_iter_mut()
                .zip(self.p.par_iter())
                .for_each(|(x, p)| *x += alpha * p);
            self.r
                .par_iter_mut()
                .zip(self.q.par_iter())
                .for_each(|(r, q)| *r -= alpha * q);
            res = norm(&self.r, cells) / bnorm;
            it += 1;
            if res <= tolerance {
                break;
            }
            precond(&self.r, &mut self.z);
            let rz_new = dot(&self.r, &self.z);
            let beta = rz_new / rz;
            rz = rz_new;
            self.p
                .par_iter_mut()
                .zip(self.z.par_iter())
                .for_each(|(p, z)| *p = z + beta * *p);
        }
        SolveStats {
            iterations: it,
            relative_residual: res,
            converged: res <= tolerance,
        }
    }
}

fn neighbour(
    dims: Dims,
    boundary: Boundary,
    cells: &[Cell],
    i: usize,
    j: usize,
    k: usize,
    side: usize,
) -> (Cell, usize) {
    let [nx, ny, nz] = dims;
    let (ii, jj, kk) = match side {
        0 if i == 0 => return (boundary[0], usize::MAX),
        1 if i + 1 == nx => return (boundary[1], usize::MAX),
        2 if j == 0 => return (boundary[2], usize::MAX),
        3 if j + 1 == ny => return (boundary[3], usize::MAX),
        4 if k == 0 => return (boundary[4], usize::MAX),
        5 if k + 1 == nz => return (boundary[5], usize::MAX),
        0 => (i - 1, j, k),
        1 => (i + 1, j, k),
        2 => (i, j - 1, k),
        3 => (i, j + 1, k),
        4 => (i, j, k - 1),
        _ => (i, j, k + 1),
    };
    let idx = ii + nx * (jj + ny * kk);
    (cells[idx], idx)
}

fn diagonal(dims: Dims, boundary: Boundary, cells: &[Cell], idx: usize) -> f64 {
    if cells[idx] != Cell::Fluid {
        return 0.0;
    }
    let [nx, ny, _] = dims;
    let (i, j, k) = (idx % nx, (idx / nx) % ny, idx / (nx * ny));
    (0..6)
        .filter(|&s| neighbour(dims, boundary, cells, i, j, k, s).0 != Cell::Solid)
        .count() as f64
}

/// `out = A x` (0 outside Fluid cells).
pub fn apply_laplacian(dims: Dims, boundary: Boundary, cells: &[Cell], x: &[f64], out: &mut [f64]) {
    let [nx, ny, _] = dims;
    out.par_iter_mut().enumerate().for_each(|(idx, o)| {
        if cells[idx] != Cell::Fluid {
            *o = 0.0;
            return;
        }
        let (i, j, k) = (idx % nx, (idx / nx) % ny, idx / (nx * ny));
        let mut acc = 0.0;
        for s in 0..6 {
            let (c, n) = neighbour(dims, boundary, cells, i, j, k, s);
            match c {
                Cell::Solid => {}
                Cell::Air => acc += x[idx],
                Cell::Fluid => acc += x[idx] - x[n],
            }
        }
        *o = acc;
    });
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.par_chunks(4096)
        .zip(b.par_chunks(4096))
        .map(|(a, b)| a.iter().zip(b).map(|(a, b)| a * b).sum::<f64>())
        .collect::<Vec<_>>()
        .iter()
        .sum()
}

fn norm(a: &[f64], cells: &[Cell]) -> f64 {
    a.par_chunks(4096)
        .zip(cells.par_chunks(4096))
        .map(|(a, c)| {
            a.iter()
                .zip(c)
                .filter(|(_, c)| **c == Cell::Fluid)
                .map(|(a, _)| a * a)
                .sum::<f64>()
        })
        .collect::<Vec<_>>()
        .iter()
        .sum::<f64>()
        .sqrt()
}
