//! Milliseconds per solve and CG iterations, Jacobi-PCG vs MGPCG.
//!
//! `cargo run --release -p powder-pressure --example poisson_bench`
//!
//! Scene: Solid walls, open top (`+y` Air), Fluid filling the lower half in `y`, Air above,
//! a random right-hand side; relative tolerance 1e-6, start from `x = 0`.

use powder_pressure::{Cell, Dims, PoissonSolver, Preconditioner};
use std::time::Instant;

fn scene(dims: Dims) -> (Vec<Cell>, Vec<f64>) {
    let [nx, ny, nz] = dims;
    let mut cells = vec![Cell::Air; nx * ny * nz];
    let mut b = vec![0.0; cells.len()];
    let mut s = 0x9e37_79b9_7f4a_7c15u64;
    for k in 0..nz {
        for j in 0..ny / 2 {
            for i in 0..nx {
                let c = i + nx * (j + ny * k);
                cells[c] = Cell::Fluid;
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                b[c] = (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            }
        }
    }
    (cells, b)
}

fn main() {
    let boundary = [
        Cell::Solid,
        Cell::Solid,
        Cell::Solid,
        Cell::Air,
        Cell::Solid,
        Cell::Solid,
    ];
    println!("rayon threads: {}", rayon::current_num_threads());
    for dims in [[64, 64, 64], [128, 128, 64]] {
        let (cells, b) = scene(dims);
        for pc in [
            Preconditioner::Jacobi,
            Preconditioner::Multigrid,
            Preconditioner::MultigridF64,
        ] {
            let mut solver = PoissonSolver::new(dims, boundary).with_preconditioner(pc);
            let mut x = vec![0.0; b.len()];
            let stats = solver.solve(&cells, &b, &mut x, 1e-6, 5000);
            let reps = if pc == Preconditioner::Jacobi { 3 } else { 20 };
            // The fastest of a few runs: the least disturbed by other work on the machine.
            let mut ms = f64::INFINITY;
            for _ in 0..reps {
                x.iter_mut().for_each(|x| *x = 0.0);
                let t = Instant::now();
                solver.solve(&cells, &b, &mut x, 1e-6, 5000);
                ms = ms.min(t.elapsed().as_secs_f64() * 1e3);
            }
            println!(
                "{:>3}x{:>3}x{:>3} {:<13} {:>4} it  {:>8.2} ms/solve  {:>6.3} ms/it  residual {:.2e}",
                dims[0],
                dims[1],
                dims[2],
                format!("{pc:?}"),
                stats.iterations,
                ms,
                ms / stats.iterations.max(1) as f64,
                stats.relative_residual
            );
        }
    }
}
