//! Solver tests: residuals checked independently with `apply_laplacian`, known solutions,
//! resolution independence of MGPCG, sealed (pure Neumann) regions, thread-count
//! determinism, irregular geometry and the symmetry of the preconditioner.

use powder_pressure::{
    apply_laplacian, Boundary, Cell, Dims, PoissonSolver, Preconditioner, SolveStats,
};

const ALL: [Preconditioner; 3] = [
    Preconditioner::Jacobi,
    Preconditioner::Multigrid,
    Preconditioner::MultigridF64,
];
const WALLS_OPEN_TOP: Boundary = [
    Cell::Solid,
    Cell::Solid,
    Cell::Solid,
    Cell::Air,
    Cell::Solid,
    Cell::Solid,
];
const SEALED: Boundary = [Cell::Solid; 6];

struct Rng(u64);
impl Rng {
    fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1)
    }
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    /// Uniform in `[-0.5, 0.5)`.
    fn f(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }
}

fn idx(d: Dims, i: usize, j: usize, k: usize) -> usize {
    i + d[0] * (j + d[1] * k)
}

fn len(d: Dims) -> usize {
    d[0] * d[1] * d[2]
}

/// Fluid below `fill * ny` (y is up), Air above.
fn tank(d: Dims, fill: f64) -> Vec<Cell> {
    let mut cells = vec![Cell::Air; len(d)];
    let h = (fill * d[1] as f64).round() as usize;
    for k in 0..d[2] {
        for j in 0..h {
            for i in 0..d[0] {
                cells[idx(d, i, j, k)] = Cell::Fluid;
            }
        }
    }
    cells
}

/// A heap as the particles leave it: a mound whose top is rough by a cell or two, on a
/// floor that a sheet of one cell covers.
fn rough_heap(d: Dims, seed: u64) -> Vec<Cell> {
    let mut rng = Rng::new(seed);
    let mut cells = vec![Cell::Air; len(d)];
    let (cx, cz) = (d[0] as f64 / 2.0, d[2] as f64 / 2.0);
    for k in 0..d[2] {
        for i in 0..d[0] {
            let r = ((i as f64 - cx).powi(2) + (k as f64 - cz).powi(2)).sqrt();
            let top = (0.6 * d[1] as f64 - 0.8 * r).max(1.0) + 3.0 * rng.f();
            for j in 0..d[1] {
                if (j as f64) < top.max(1.0) {
                    cells[idx(d, i, j, k)] = Cell::Fluid;
                }
            }
        }
    }
    cells
}

/// The coarse levels keep a heap's rough top and its thin sheet (one Air child in eight
/// does not make a coarse cell Air): MGPCG reaches 1e-6 there in 7-8 iterations, where
/// coarse labels that turn Air at the first Air child took 9-10.
#[test]
fn a_rough_heap_converges_in_few_iterations() {
    for (d, seed) in [([48, 24, 48], 5), ([64, 32, 64], 6), ([40, 40, 24], 7)] {
        let cells = rough_heap(d, seed);
        let b = random_rhs(&cells, seed);
        let (x, st) = solve(
            d,
            WALLS_OPEN_TOP,
            Preconditioner::Multigrid,
            &cells,
            &b,
            1e-6,
        );
        eprintln!("rough heap {d:?}: {} iterations", st.iterations);
        assert!(st.converged, "{d:?} {st:?}");
        assert!(check_residual(d, WALLS_OPEN_TOP, &cells, &b, &x) <= 1e-6 * 1.0001);
        assert!(st.iterations <= 8, "{d:?}: {} iterations", st.iterations);
    }
}

/// A tank with a solid sphere and a solid slab inside, an air bubble in the fluid, a fluid
/// blob hanging in the air and a sealed fluid pocket inside a solid box.
fn irregular(d: Dims) -> Vec<Cell> {
    let mut cells = tank(d, 0.6);
    let f = |i: usize, n: usize| (i as f64 + 0.5) / n as f64;
    for k in 0..d[2] {
        for j in 0..d[1] {
            for i in 0..d[0] {
                let (x, y, z) = (f(i, d[0]), f(j, d[1]), f(k, d[2]));
                let c = &mut cells[idx(d, i, j, k)];
                let r2 = |cx: f64, cy: f64, cz: f64| {
                    (x - cx).powi(2) + (y - cy).powi(2) + (z - cz).powi(2)
                };
                if r2(0.3, 0.25, 0.5) < 0.15f64.powi(2) {
                    *c = Cell::Solid;
                }
                if (0.55..0.6).contains(&x) && y < 0.45 && z > 0.2 {
                    *c = Cell::Solid;
                }
                if r2(0.75, 0.3, 0.4) < 0.1f64.powi(2) {
                    *c = Cell::Air;
                }
                if r2(0.5, 0.85, 0.5) < 0.08f64.powi(2) {
                    *c = Cell::Fluid;
                }
                // Sealed pocket: a solid shell with fluid inside.
                let shell = (0.72..0.95).contains(&x)
                    && (0.05..0.2).contains(&y)
                    && (0.7..0.95).contains(&z);
                let inner = (0.76..0.91).contains(&x)
                    && (0.08..0.17).contains(&y)
                    && (0.74..0.91).contains(&z);
                if shell {
                    *c = if inner { Cell::Fluid } else { Cell::Solid };
                }
            }
        }
    }
    cells
}

fn random_rhs(cells: &[Cell], seed: u64) -> Vec<f64> {
    let mut rng = Rng::new(seed);
    cells
        .iter()
        .map(|c| if *c == Cell::Fluid { rng.f() } else { 0.0 })
        .collect()
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|v| v * v).sum::<f64>().sqrt()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(a, b)| a * b).sum()
}

/// `|b - A x| / |b|` with the reference operator.
fn check_residual(d: Dims, boundary: Boundary, cells: &[Cell], b: &[f64], x: &[f64]) -> f64 {
    let mut ax = vec![0.0; len(d)];
    apply_laplacian(d, boundary, cells, x, &mut ax);
    let r: Vec<f64> = b.iter().zip(&ax).map(|(b, a)| b - a).collect();
    for (c, x) in cells.iter().zip(x) {
        assert!(*c == Cell::Fluid || *x == 0.0, "x must be 0 outside Fluid");
        assert!(x.is_finite());
    }
    norm(&r) / norm(b)
}

fn solve(
    d: Dims,
    boundary: Boundary,
    pc: Preconditioner,
    cells: &[Cell],
    b: &[f64],
    tol: f64,
) -> (Vec<f64>, SolveStats) {
    let mut s = PoissonSolver::new(d, boundary).with_preconditioner(pc);
    let mut x = vec![0.0; len(d)];
    let st = s.solve(cells, b, &mut x, tol, 2000);
    (x, st)
}

/// Removes the mean of `v` over the 6-connected Fluid components with no Air neighbour (a
/// plain flood fill, independent of the solver's run-based labelling).
fn project_sealed(d: Dims, boundary: Boundary, cells: &[Cell], v: &mut [f64]) {
    let mut comp = vec![usize::MAX; len(d)];
    for start in 0..len(d) {
        if cells[start] != Cell::Fluid || comp[start] != usize::MAX {
            continue;
        }
        let mut stack = vec![start];
        let mut members = vec![];
        let mut open = false;
        comp[start] = start;
        while let Some(c) = stack.pop() {
            members.push(c);
            let (i, j, k) = (c % d[0], (c / d[0]) % d[1], c / (d[0] * d[1]));
            let nb = [
                (i > 0).then(|| c - 1),
                (i + 1 < d[0]).then(|| c + 1),
                (j > 0).then(|| c - d[0]),
                (j + 1 < d[1]).then(|| c + d[0]),
                (k > 0).then(|| c - d[0] * d[1]),
                (k + 1 < d[2]).then(|| c + d[0] * d[1]),
            ];
            for (side, n) in nb.into_iter().enumerate() {
                match n {
                    None => open |= boundary[side] != Cell::Solid,
                    Some(n) => match cells[n] {
                        Cell::Air => open = true,
                        Cell::Solid => {}
                        Cell::Fluid => {
                            if comp[n] == usize::MAX {
                                comp[n] = start;
                                stack.push(n);
                            }
                        }
                    },
                }
            }
        }
        if !open {
            let m = members.iter().map(|&c| v[c]).sum::<f64>() / members.len() as f64;
            members.iter().for_each(|&c| v[c] -= m);
        }
    }
}

#[test]
fn residual_is_below_tolerance_for_every_preconditioner() {
    let d = [24, 20, 16];
    let cells = tank(d, 0.5);
    let b = random_rhs(&cells, 1);
    for pc in ALL {
        for tol in [1e-4, 1e-8] {
            let (x, st) = solve(d, WALLS_OPEN_TOP, pc, &cells, &b, tol);
            assert!(st.converged, "{pc:?} {st:?}");
            let r = check_residual(d, WALLS_OPEN_TOP, &cells, &b, &x);
            assert!(
                r <= tol * 1.0001,
                "{pc:?}: independent residual {r} vs tol {tol}"
            );
            assert!(
                (r - st.relative_residual).abs() <= 1e-12,
                "{pc:?}: reported {st:?}, actual {r}"
            );
        }
    }
}

#[test]
fn recovers_a_known_solution() {
    for (d, boundary) in [
        ([32, 32, 32], WALLS_OPEN_TOP),
        ([8, 12, 6], [Cell::Air; 6]),
        ([17, 9, 13], WALLS_OPEN_TOP),
    ] {
        let cells = irregular(d);
        let mut rng = Rng::new(7);
        let mut x_true: Vec<f64> = cells
            .iter()
            .map(|c| if *c == Cell::Fluid { rng.f() } else { 0.0 })
            .collect();
        // The sealed pocket only determines x up to a constant: compare zero-mean parts.
        project_sealed(d, boundary, &cells, &mut x_true);
        let mut b = vec![0.0; len(d)];
        apply_laplacian(d, boundary, &cells, &x_true, &mut b);
        for pc in ALL {
            let (x, st) = solve(d, boundary, pc, &cells, &b, 1e-12);
            assert!(st.converged, "{d:?} {pc:?} {st:?}");
            let err: Vec<f64> = x.iter().zip(&x_true).map(|(a, b)| a - b).collect();
            let rel = norm(&err) / norm(&x_true);
            assert!(rel < 1e-7, "{d:?} {pc:?}: relative error {rel}");
        }
    }
}

fn tank_iterations(n: usize, pc: Preconditioner) -> u32 {
    let d = [n, n, n];
    let cells = tank(d, 0.5);
    let b = random_rhs(&cells, 3);
    let (x, st) = solve(d, WALLS_OPEN_TOP, pc, &cells, &b, 1e-6);
    assert!(st.converged, "{n} {pc:?} {st:?}");
    assert!(check_residual(d, WALLS_OPEN_TOP, &cells, &b, &x) <= 1e-6 * 1.0001);
    st.iterations
}

#[test]
fn multigrid_iterations_do_not_grow_with_resolution() {
    let its: Vec<u32> = [32, 64, 128]
        .iter()
        .map(|&n| tank_iterations(n, Preconditioner::Multigrid))
        .collect();
    eprintln!("MGPCG iterations at 32^3, 64^3, 128^3: {its:?}");
    assert!(its.iter().all(|&i| i <= 20), "{its:?}");
    let (lo, hi) = (its.iter().min().unwrap(), its.iter().max().unwrap());
    assert!(hi - lo <= 3, "iteration counts vary too much: {its:?}");
    // Jacobi, by contrast, grows roughly linearly with n.
    let j: Vec<u32> = [16, 32]
        .iter()
        .map(|&n| tank_iterations(n, Preconditioner::Jacobi))
        .collect();
    assert!(j[1] > j[0] * 3 / 2, "{j:?}");
}

#[test]
fn irregular_geometry_converges_and_stays_resolution_independent() {
    let mut its = vec![];
    for (d, boundary) in [
        ([32, 32, 32], WALLS_OPEN_TOP),
        ([64, 64, 64], WALLS_OPEN_TOP),
        (
            [40, 24, 33],
            [
                Cell::Air,
                Cell::Solid,
                Cell::Solid,
                Cell::Air,
                Cell::Solid,
                Cell::Air,
            ],
        ),
        ([128, 64, 64], WALLS_OPEN_TOP),
        ([8, 12, 6], [Cell::Air; 6]),
        ([5, 7, 3], WALLS_OPEN_TOP),
    ] {
        let cells = irregular(d);
        let mut b = random_rhs(&cells, 11);
        project_sealed(d, boundary, &cells, &mut b);
        for pc in ALL {
            let (x, st) = solve(d, boundary, pc, &cells, &b, 1e-8);
            assert!(st.converged, "{d:?} {pc:?} {st:?}");
            let r = check_residual(d, boundary, &cells, &b, &x);
            assert!(r <= 1e-8 * 1.0001, "{d:?} {pc:?}: residual {r}");
            if pc == Preconditioner::Multigrid {
                its.push((d, st.iterations));
            }
        }
    }
    eprintln!("MGPCG iterations to 1e-8 on irregular geometry: {its:?}");
    assert!(its.iter().all(|(_, i)| *i <= 25), "{its:?}");
}

#[test]
fn sealed_box_is_solved_in_the_projected_sense() {
    // A closed box full of material: pure Neumann, A singular. b has a nonzero mean.
    for d in [[16, 16, 16], [33, 20, 9]] {
        let cells = vec![Cell::Fluid; len(d)];
        let b: Vec<f64> = random_rhs(&cells, 5).iter().map(|v| v + 0.3).collect();
        let mut bp = b.clone();
        project_sealed(d, SEALED, &cells, &mut bp);
        for pc in ALL {
            let (x, st) = solve(d, SEALED, pc, &cells, &b, 1e-8);
            assert!(
                st.converged && st.relative_residual.is_finite(),
                "{d:?} {pc:?} {st:?}"
            );
            assert!(x.iter().all(|x| x.is_finite()));
            let r = check_residual(d, SEALED, &cells, &bp, &x);
            assert!(r <= 1e-8 * 1.0001, "{d:?} {pc:?}: projected residual {r}");
            let mean = x.iter().sum::<f64>() / x.len() as f64;
            assert!(
                mean.abs() < 1e-10 * norm(&x),
                "{pc:?}: solution mean {mean}"
            );
            assert!(
                st.iterations <= 40 || pc == Preconditioner::Jacobi,
                "{pc:?} {st:?}"
            );
        }
    }
}

#[test]
fn sealed_and_open_regions_together() {
    // Two fluid regions split by a solid wall: the left one sealed, the right one open at the
    // top; plus isolated fluid cells enclosed by solid (zero rows of A).
    let d = [20, 12, 10];
    let mut cells = vec![Cell::Fluid; len(d)];
    for k in 0..d[2] {
        for j in 0..d[1] {
            for i in 9..12 {
                cells[idx(d, i, j, k)] = Cell::Solid;
            }
        }
        for i in 12..d[0] {
            cells[idx(d, i, d[1] - 1, k)] = Cell::Air;
        }
    }
    // A fluid cell inside the wall: a one-cell sealed region whose row of A is zero.
    cells[idx(d, 10, 5, 5)] = Cell::Fluid;
    let b = random_rhs(&cells, 9);
    let mut bp = b.clone();
    project_sealed(d, SEALED, &cells, &mut bp);
    for pc in ALL {
        let (x, st) = solve(d, SEALED, pc, &cells, &b, 1e-9);
        assert!(st.converged, "{pc:?} {st:?}");
        let r = check_residual(d, SEALED, &cells, &bp, &x);
        assert!(r <= 1e-9 * 1.0001, "{pc:?}: {r}");
        assert_eq!(
            x[idx(d, 10, 5, 5)],
            0.0,
            "a one-cell sealed region has zero mean alone"
        );
    }
}

#[test]
fn random_labels_with_many_components() {
    // Salt-and-pepper labels: many small components, isolated cells, sealed pockets.
    let d = [23, 17, 19];
    let mut rng = Rng::new(13);
    let cells: Vec<Cell> = (0..len(d))
        .map(|_| match rng.next() % 10 {
            0 => Cell::Air,
            1..=3 => Cell::Solid,
            _ => Cell::Fluid,
        })
        .collect();
    let boundary = [
        Cell::Solid,
        Cell::Fluid,
        Cell::Solid,
        Cell::Solid,
        Cell::Air,
        Cell::Solid,
    ];
    let mut b = random_rhs(&cells, 2);
    project_sealed(d, boundary, &cells, &mut b);
    for pc in ALL {
        let (x, st) = solve(d, boundary, pc, &cells, &b, 1e-8);
        assert!(st.converged, "{pc:?} {st:?}");
        let r = check_residual(d, boundary, &cells, &b, &x);
        assert!(r <= 1e-8 * 1.0001, "{pc:?}: {r}");
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let d = [48, 40, 36];
    let cells = irregular(d);
    let b = random_rhs(&cells, 21);
    for pc in ALL {
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut s = PoissonSolver::new(d, WALLS_OPEN_TOP).with_preconditioner(pc);
                let mut x = vec![0.0; len(d)];
                let st = s.solve(&cells, &b, &mut x, 1e-10, 2000);
                // A second solve reusing the buffers, with other labels in between.
                let mut y = vec![0.0; len(d)];
                s.solve(&tank(d, 0.3), &b, &mut y, 1e-6, 2000);
                let mut x2 = vec![0.0; len(d)];
                let st2 = s.solve(&cells, &b, &mut x2, 1e-10, 2000);
                assert_eq!(st, st2);
                assert!(
                    x.iter().zip(&x2).all(|(a, b)| a.to_bits() == b.to_bits()),
                    "buffer reuse changed the result"
                );
                (x, st)
            })
        };
        let (x1, s1) = run(1);
        for threads in [2, 3] {
            let (xn, sn) = run(threads);
            assert_eq!(s1, sn, "{pc:?} stats with {threads} threads");
            assert!(
                x1.iter().zip(&xn).all(|(a, b)| a.to_bits() == b.to_bits()),
                "{pc:?}: {threads} threads differ"
            );
        }
    }
}

#[test]
fn repeat_solve_on_the_same_cells_matches_a_fresh_solver() {
    // The second solve on unchanged cells reuses the hierarchy; from the first's result it
    // must match a fresh solver started there, bit for bit.
    let d = [40, 32, 28];
    let cells = irregular(d);
    let b = random_rhs(&cells, 5);
    for pc in ALL {
        let mut s = PoissonSolver::new(d, WALLS_OPEN_TOP).with_preconditioner(pc);
        let mut x = vec![0.0; len(d)];
        s.solve(&cells, &b, &mut x, 1e-3, 2000);
        let mut y = x.clone();
        let st = s.solve(&cells, &b, &mut x, 1e-9, 2000);
        let mut fresh = PoissonSolver::new(d, WALLS_OPEN_TOP).with_preconditioner(pc);
        let st_fresh = fresh.solve(&cells, &b, &mut y, 1e-9, 2000);
        assert!(st.converged, "{pc:?} {st:?}");
        assert_eq!(st, st_fresh, "{pc:?}");
        assert!(
            x.iter().zip(&y).all(|(a, b)| a.to_bits() == b.to_bits()),
            "{pc:?}: reused hierarchy differs"
        );
    }
}

#[test]
fn preconditioner_is_symmetric_and_positive() {
    for (d, boundary) in [
        ([32, 24, 20], WALLS_OPEN_TOP),
        ([8, 12, 6], [Cell::Air; 6]),
        ([16, 16, 16], SEALED),
    ] {
        let cells = if boundary == SEALED {
            vec![Cell::Fluid; len(d)]
        } else {
            irregular(d)
        };
        for (pc, tol) in [
            (Preconditioner::MultigridF64, 1e-10),
            (Preconditioner::Multigrid, 1e-5),
            (Preconditioner::Jacobi, 1e-14),
        ] {
            let mut s = PoissonSolver::new(d, boundary).with_preconditioner(pc);
            for seed in 0..3 {
                let r1 = random_rhs(&cells, 100 + seed);
                let r2 = random_rhs(&cells, 200 + seed);
                let (mut z1, mut z2) = (vec![0.0; len(d)], vec![0.0; len(d)]);
                s.apply_preconditioner(&cells, &r1, &mut z1);
                s.apply_preconditioner(&cells, &r2, &mut z2);
                let (a, b) = (dot(&r1, &z2), dot(&r2, &z1));
                let scale = norm(&r1) * norm(&z2);
                assert!((a - b).abs() <= tol * scale, "{d:?} {pc:?}: {a} vs {b}");
                assert!(dot(&r1, &z1) > 0.0, "{d:?} {pc:?}: not positive");
            }
        }
    }
}

#[test]
fn degenerate_inputs() {
    // No fluid, zero rhs, zero iterations allowed, exact start, empty grid, 1x1x1.
    let d = [6, 5, 4];
    for pc in ALL {
        let mut s = PoissonSolver::new(d, WALLS_OPEN_TOP).with_preconditioner(pc);
        let mut x = vec![1.0; len(d)];
        let st = s.solve(
            &vec![Cell::Air; len(d)],
            &vec![1.0; len(d)],
            &mut x,
            1e-6,
            100,
        );
        assert!(st.converged && st.iterations == 0 && x.iter().all(|x| *x == 0.0));

        let cells = tank(d, 0.5);
        let mut x = vec![1.0; len(d)];
        let st = s.solve(&cells, &vec![0.0; len(d)], &mut x, 1e-6, 100);
        assert!(st.converged && x.iter().all(|x| *x == 0.0), "{st:?}");

        let b = random_rhs(&cells, 4);
        let mut x = vec![0.0; len(d)];
        let st = s.solve(&cells, &b, &mut x, 1e-6, 0);
        assert!(!st.converged && st.iterations == 0 && (st.relative_residual - 1.0).abs() < 1e-12);

        let st = s.solve(&cells, &b, &mut x, 1e-10, 1000);
        assert!(st.converged);
        let st = s.solve(&cells, &b, &mut x, 1e-8, 1000);
        assert_eq!(st.iterations, 0, "warm start from the solution");

        let mut one = PoissonSolver::new([1, 1, 1], [Cell::Air; 6]).with_preconditioner(pc);
        let mut x = vec![0.0];
        let st = one.solve(&[Cell::Fluid], &[6.0], &mut x, 1e-12, 10);
        assert!(st.converged && (x[0] - 1.0).abs() < 1e-12, "{st:?} {x:?}");

        let mut empty = PoissonSolver::new([0, 4, 4], WALLS_OPEN_TOP).with_preconditioner(pc);
        let st = empty.solve(&[], &[], &mut [], 1e-6, 10);
        assert!(st.converged);
    }
}

/// The kernels work on the runs of the Fluid cells and leave the rest of their buffers as
/// they were, trusting it to be 0: a solver that solved a larger, different region first
/// must give the bits of a fresh one.
#[test]
fn a_reused_solver_gives_the_bits_of_a_fresh_one() {
    let d = [24, 20, 18];
    let big = irregular(d);
    // A sparse set elsewhere: two blobs on the floor and a column, far from `big`'s box edges.
    let mut small = vec![Cell::Air; len(d)];
    for k in 0..d[2] {
        for j in 0..d[1] {
            for i in 0..d[0] {
                let blob = j < 3 && ((2..6).contains(&i) || (15..22).contains(&i)) && k < 9;
                let column = (10..12).contains(&i) && (7..9).contains(&k);
                if blob || column {
                    small[idx(d, i, j, k)] = Cell::Fluid;
                }
            }
        }
    }
    for pc in ALL {
        let mut used = PoissonSolver::new(d, WALLS_OPEN_TOP).with_preconditioner(pc);
        let mut x = vec![0.0; len(d)];
        used.solve(&big, &random_rhs(&big, 3), &mut x, 1e-8, 200);
        let b = random_rhs(&small, 4);
        let mut again = vec![0.0; len(d)];
        let st = used.solve(&small, &b, &mut again, 1e-8, 200);
        let (fresh, st_fresh) = solve(d, WALLS_OPEN_TOP, pc, &small, &b, 1e-8);
        assert_eq!(st, st_fresh, "{pc:?}");
        assert!(
            again
                .iter()
                .zip(&fresh)
                .all(|(a, f)| a.to_bits() == f.to_bits()),
            "{pc:?}: a reused solver differs from a fresh one"
        );
        assert!(check_residual(d, WALLS_OPEN_TOP, &small, &b, &again) <= 1e-8);
    }
}

/// A rebuild clears only what the kernels read off the runs and only the old runs' cells off
/// the new ones: solving on `a`, then `b`, then `a` again (cells of consecutive substeps,
/// and a far smaller region) must give the bits of fresh solvers on each.
#[test]
fn alternating_cells_give_the_bits_of_fresh_solvers() {
    let d = [26, 22, 19];
    let a = irregular(d);
    // `a` with a slab moved: runs that grow, shrink and vanish.
    let mut b = a.clone();
    for k in 0..d[2] {
        for j in 0..d[1] {
            for i in 0..d[0] {
                let c = idx(d, i, j, k);
                if (k + i) % 7 == 0 && a[c] != Cell::Solid {
                    b[c] = Cell::Air;
                } else if j == 14 && (3..19).contains(&i) && a[c] == Cell::Air {
                    b[c] = Cell::Fluid;
                }
            }
        }
    }
    let mut c = vec![Cell::Air; len(d)];
    for k in 3..6 {
        for j in 0..4 {
            for i in 8..13 {
                c[idx(d, i, j, k)] = Cell::Fluid;
            }
        }
    }
    for pc in ALL {
        let mut used = PoissonSolver::new(d, WALLS_OPEN_TOP).with_preconditioner(pc);
        for (step, cells) in [&a, &b, &a, &c, &b, &a].into_iter().enumerate() {
            let rhs = random_rhs(cells, 10 + step as u64);
            let mut x = vec![1.0; len(d)];
            let st = used.solve(cells, &rhs, &mut x, 1e-8, 200);
            let mut y = vec![1.0; len(d)];
            let mut fresh = PoissonSolver::new(d, WALLS_OPEN_TOP).with_preconditioner(pc);
            let st_fresh = fresh.solve(cells, &rhs, &mut y, 1e-8, 200);
            assert_eq!(st, st_fresh, "{pc:?} step {step}");
            assert!(
                x.iter().zip(&y).all(|(p, q)| p.to_bits() == q.to_bits()),
                "{pc:?} step {step}: a reused solver differs from a fresh one"
            );
            let mut z = vec![0.0; len(d)];
            let mut zf = vec![0.0; len(d)];
            used.apply_preconditioner(cells, &rhs, &mut z);
            fresh.apply_preconditioner(cells, &rhs, &mut zf);
            assert!(
                z.iter().zip(&zf).all(|(p, q)| p.to_bits() == q.to_bits()),
                "{pc:?} step {step}: preconditioner differs"
            );
        }
    }
}

/// The kernels skip the long gaps of a row's run (see `grid::Segs`) and trust them to be 0:
/// a solver that last solved where the gaps are now (and one whose gaps move from solve to
/// solve) must give the bits of fresh solvers. Rows of scattered cells, as after a blast.
#[test]
fn gaps_that_held_fluid_give_the_bits_of_fresh_solvers() {
    let d = [48, 14, 12];
    // Fluid rows at both ends of x and, in `full`, across the middle too: the middle is a
    // gap of 30 cells in `ends`, and `holes` has gaps of 9 (split) and 5 (kept) elsewhere.
    let shape = |middle: bool, holes: bool| {
        let mut cells = vec![Cell::Air; len(d)];
        for k in 1..d[2] - 1 {
            for j in 0..8 {
                for i in 0..d[0] {
                    let end = !(9..39).contains(&i);
                    let hole = holes && ((12..21).contains(&i) || (27..32).contains(&i));
                    if end || (middle && !hole) {
                        cells[idx(d, i, j, k)] = Cell::Fluid;
                    }
                }
            }
        }
        cells
    };
    let (full, ends, holes) = (shape(true, false), shape(false, false), shape(true, true));
    let steps = [&full, &ends, &holes, &full, &holes, &ends];
    reused_gives_fresh_bits(d, WALLS_OPEN_TOP, &steps, 40);
}

/// One solver on the cells of `steps` in turn gives the statistics and the bits of a fresh
/// solver on each (right-hand sides from `seed` on), within the tolerance.
fn reused_gives_fresh_bits(d: Dims, boundary: Boundary, steps: &[&Vec<Cell>], seed: u64) {
    for pc in ALL {
        let mut used = PoissonSolver::new(d, boundary).with_preconditioner(pc);
        for (step, &cells) in steps.iter().enumerate() {
            let rhs = random_rhs(cells, seed + step as u64);
            let mut x = vec![1.0; len(d)];
            let st = used.solve(cells, &rhs, &mut x, 1e-8, 200);
            let mut y = vec![1.0; len(d)];
            let mut fresh = PoissonSolver::new(d, boundary).with_preconditioner(pc);
            let st_fresh = fresh.solve(cells, &rhs, &mut y, 1e-8, 200);
            assert_eq!(st, st_fresh, "{pc:?} step {step}");
            assert!(
                x.iter().zip(&y).all(|(p, q)| p.to_bits() == q.to_bits()),
                "{pc:?} step {step}: a reused solver differs from a fresh one"
            );
            assert!(check_residual(d, boundary, cells, &rhs, &x) <= 1e-8);
        }
    }
}

/// The same cells (or values) in a grid as wide as the solver's window along x: what the
/// solver of the wide grid solves, with Air beyond the window's cut sides.
fn narrow<T: Copy + Default>(d: Dims, cells: &[T], (x0, w): (usize, usize)) -> (Dims, Vec<T>) {
    let n = [w, d[1], d[2]];
    let mut out = vec![T::default(); len(n)];
    for k in 0..d[2] {
        for j in 0..d[1] {
            for i in 0..w {
                out[idx(n, i, j, k)] = cells[idx(d, x0 + i, j, k)];
            }
        }
    }
    (n, out)
}

/// A region in a wide grid is solved on a window of the grid along x (the Fluid cells with
/// a margin, in steps of 16 cells): the bits of a solver of a grid that is the window, with
/// Air beyond its cut sides, and zeros elsewhere; and, as the region moves (the window
/// with it, or to the whole width), the bits of fresh solvers.
#[test]
fn a_region_of_a_wide_grid_is_solved_on_its_window() {
    let d = [160, 24, 20];
    let blob = |x: std::ops::Range<usize>| {
        let mut cells = vec![Cell::Air; len(d)];
        for k in 1..d[2] - 1 {
            for j in 0..12 {
                for i in x.clone() {
                    // A heap with a rough top and a Solid post in it.
                    let post = (j..j + 3).contains(&5) && i == x.start + 6 && k == 8;
                    if post {
                        cells[idx(d, i, j, k)] = Cell::Solid;
                    } else if j < 8 + (i + k) % 4 {
                        cells[idx(d, i, j, k)] = Cell::Fluid;
                    }
                }
            }
        }
        cells
    };
    // Fluid at 36-75: the window is 32-79 (4 cells of margin, out to steps of 16), which
    // the coarse levels reach.
    let cells = blob(36..76);
    let boundary = WALLS_OPEN_TOP;
    for pc in ALL {
        let b = random_rhs(&cells, 50);
        let (x, st) = solve(d, boundary, pc, &cells, &b, 1e-8);
        assert!(st.converged, "{pc:?} {st:?}");
        assert!(check_residual(d, boundary, &cells, &b, &x) <= 1e-8);
        let (n, small) = narrow(d, &cells, (32, 48));
        let (_, sb) = narrow(d, &b, (32, 48));
        let mut sides = boundary;
        (sides[0], sides[1]) = (Cell::Air, Cell::Air);
        let (y, st_small) = solve(n, sides, pc, &small, &sb, 1e-8);
        assert_eq!(st, st_small, "{pc:?}");
        for k in 0..d[2] {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    let want = if (32..80).contains(&i) {
                        y[idx(n, i - 32, j, k)]
                    } else {
                        0.0
                    };
                    assert_eq!(x[idx(d, i, j, k)].to_bits(), want.to_bits(), "{pc:?}");
                }
            }
        }
    }
    // The region moves, its window with it, then spreads over the grid (the whole width).
    let (right, wide) = (blob(100..131), blob(10..150));
    reused_gives_fresh_bits(d, boundary, &[&cells, &right, &cells, &wide, &right], 60);
}
