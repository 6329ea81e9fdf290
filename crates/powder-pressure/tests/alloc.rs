//! `solve` allocates nothing once the solver has been used once on similar labels.

use powder_pressure::{Cell, PoissonSolver, Preconditioner};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn solve_does_not_allocate_after_the_first_call() {
    let d = [40, 36, 32];
    let n = d[0] * d[1] * d[2];
    // Fluid in the lower half, a sealed pocket, and open sides.
    let mut cells = vec![Cell::Air; n];
    for k in 0..d[2] {
        for j in 0..d[1] / 2 {
            for i in 0..d[0] {
                let c = i + d[0] * (j + d[1] * k);
                let shell = (2..10).contains(&i) && (2..10).contains(&j) && (2..10).contains(&k);
                let inner = (3..9).contains(&i) && (3..9).contains(&j) && (3..9).contains(&k);
                cells[c] = if shell && !inner {
                    Cell::Solid
                } else {
                    Cell::Fluid
                };
            }
        }
    }
    let b: Vec<f64> = (0..n)
        .map(|c| ((c * 7919) % 1000) as f64 / 1000.0 - 0.5)
        .collect();
    let boundary = [
        Cell::Air,
        Cell::Solid,
        Cell::Solid,
        Cell::Air,
        Cell::Solid,
        Cell::Solid,
    ];
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    for pc in [
        Preconditioner::Jacobi,
        Preconditioner::Multigrid,
        Preconditioner::MultigridF64,
    ] {
        pool.install(|| {
            let mut s = PoissonSolver::new(d, boundary).with_preconditioner(pc);
            let mut x = vec![0.0; n];
            assert!(s.solve(&cells, &b, &mut x, 1e-8, 500).converged);
            x.iter_mut().for_each(|x| *x = 0.0);
            let before = ALLOCATIONS.load(Ordering::Relaxed);
            let st = s.solve(&cells, &b, &mut x, 1e-8, 500);
            let after = ALLOCATIONS.load(Ordering::Relaxed);
            assert!(st.converged);
            assert_eq!(after - before, 0, "{pc:?}: solve allocated");
        });
    }
}
