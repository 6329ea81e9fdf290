//! Pressure Poisson solver on a labelled regular grid.
//!
//! Solves `A x = b` on the `Fluid` cells of an `nx * ny * nz` grid (x fastest:
//! `idx = i + nx * (j + ny * k)`), where `A` is the 7-point Laplacian scaled by `dx^2`:
//! `(A x)_c = sum over the 6 neighbours n that are not Solid of (x_c - x_n)`, with `x_n = 0`
//! for `Air` neighbours (free surface, Dirichlet) and no term for `Solid` ones (Neumann).
//! Cells beyond the grid are whatever `boundary` says for that side (a `Fluid` side is read
//! as `Air`).
//!
//! The solver is conjugate gradient preconditioned by a geometric multigrid V-cycle (MGPCG,
//! McAdams, Sifakis & Teran 2010), or by the diagonal (Jacobi) for comparison; see
//! [`Preconditioner`]. The V-cycle coarsens by 2 per axis with Air-dominant coarse labels
//! (one Air child in eight aside), re-discretises the operator on every level, smooths with
//! two red-black Gauss-Seidel sweeps before and after the coarse correction (in mirrored
//! order, so the cycle is symmetric), uses trilinear transfers that extrapolate across Solid
//! and Air instead of reading zeros there, and ends in a fixed number of red-black sweeps on
//! the coarsest grid. Iteration counts stay flat as the grid grows (6 to `1e-6` for a
//! half-full tank at 32^3 to 128^3).
//!
//! Results are bit-for-bit reproducible whatever the rayon thread count: every reduction is
//! summed plane by plane in a fixed order, and the smoother is red-black.
//!
//! **Sealed regions.** A 6-connected group of Fluid cells with no Air neighbour (a closed
//! box full of material) makes `A` singular: constants on it are in the null space, and
//! `A x = b` has a solution only when `b` sums to zero there. The solver removes the mean of
//! `b` over each such group, solves that projected system, and returns the solution with zero
//! mean over the group; [`SolveStats::relative_residual`] then refers to the projected `b`.

mod components;
mod grid;
mod mg;
pub mod union_find;

/// The tests' random numbers (xorshift64), the same stream in every module.
#[cfg(test)]
mod test_rng {
    use crate::Cell;

    pub struct Rng(pub u64);

    impl Rng {
        pub fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }

        /// Uniform in `[-0.5, 0.5)`.
        pub fn f(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        }

        /// Fluid with probability `fluid` percent, else Air or Solid.
        pub fn cell(&mut self, fluid: u64) -> Cell {
            match self.next() % 100 {
                r if r < fluid => Cell::Fluid,
                r if r.is_multiple_of(2) => Cell::Air,
                _ => Cell::Solid,
            }
        }
    }
}

use components::Components;
use grid::{Box3, Layout, Runs, Segs, Span, Window, COUNT_MASK, FLUID_BIT};
use mg::{Multigrid, Real};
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
    /// `|b - A x|_2 / |b|_2` at exit (0 when `b = 0`), recomputed from `x` at the end. With
    /// sealed regions `b` is the projected right-hand side (see the crate docs).
    pub relative_residual: f64,
    pub converged: bool,
}

/// Grid sizes `[nx, ny, nz]`.
pub type Dims = [usize; 3];

/// Preconditioner of the conjugate gradient.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Preconditioner {
    /// The inverse diagonal: cheap per iteration, but iterations grow with the grid size.
    Jacobi,
    /// A multigrid V-cycle computed in f32 (the CG itself stays f64); iteration counts stay
    /// nearly constant as the grid grows.
    #[default]
    Multigrid,
    /// The same V-cycle in f64: symmetric to f64 rounding, slower. For checks.
    MultigridF64,
}

/// The solver's [`Span`] with its segments, borrowing only its `runs` and `segs` fields.
macro_rules! span {
    ($s:expr) => {
        Span::new(&$s.lay, $s.wb, &$s.runs).with_segs(&$s.segs)
    };
}

/// Reusable solver: buffers are allocated once per grid size.
///
/// It works on the part of the caller's grid along x that holds the Fluid cells (see
/// [`window_for`]): a region in a wide grid costs what it would in a grid of its own width.
pub struct PoissonSolver {
    dims: Dims,
    boundary: Boundary,
    /// The layout of the window of the caller's grid the solver works on, and the window.
    lay: Layout,
    from: Window,
    precond: Preconditioner,
    /// Padded labels of the last `solve`.
    labels: Vec<Cell>,
    /// The caller's cells of the last rebuild.
    last_cells: Vec<Cell>,
    /// Whether the cells `prepare` last ran on had a Fluid cell (`None`: nothing prepared).
    /// A solve on the same cells reuses the hierarchy.
    prepared: Option<bool>,
    /// Per-cell codes (see `grid::diag_codes`), valid on the runs (only read there), and
    /// the summary of each row of `wb`.
    codes: Vec<u8>,
    row_codes: Vec<u8>,
    plane_boxes: Vec<Option<Box3>>,
    /// Bounding box of the Fluid cells, and that grown by 2: everything is computed on `wb`.
    bx: Box3,
    wb: Box3,
    /// Runs of the Fluid cells in each row of `wb` (see [`grid::Runs`]).
    runs: Runs,
    /// The runs' segments (see [`grid::Segs`]), where the CG's kernels work, and the last
    /// cells' ones.
    segs: Segs,
    old_segs: Segs,
    x: Vec<f64>,
    r: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
    bp: Vec<f64>,
    partial: Vec<f64>,
    comps: Components,
    mg32: Option<Multigrid<f32>>,
    mg64: Option<Multigrid<f64>>,
}

impl PoissonSolver {
    pub fn new(dims: Dims, boundary: Boundary) -> Self {
        let lay = Layout::new(dims);
        let n = lay.len();
        assert!(
            n < u32::MAX as usize,
            "grid too large for 32-bit run indices"
        );
        let unit = Box3 {
            lo: [1; 3],
            hi: [1; 3],
        };
        Self {
            dims,
            boundary,
            lay,
            from: Window::whole(&lay),
            precond: Preconditioner::Jacobi,
            labels: vec![Cell::Air; n],
            last_cells: Vec::new(),
            prepared: None,
            codes: vec![0; n],
            row_codes: vec![0; lay.s[1] * lay.s[2]],
            plane_boxes: vec![None; lay.s[2]],
            bx: unit,
            wb: unit,
            // Sized now: a rebuild swaps them and allocates nothing.
            runs: vec![[0, 0]; lay.s[1] * lay.s[2]],
            segs: Segs::new(&lay),
            old_segs: Segs::new(&lay),
            x: vec![0.0; n],
            r: vec![0.0; n],
            z: vec![0.0; n],
            p: vec![0.0; n],
            q: vec![0.0; n],
            bp: vec![0.0; n],
            partial: vec![0.0; lay.s[2]],
            comps: Components::default(),
            mg32: None,
            mg64: None,
        }
        .with_preconditioner(Preconditioner::default())
    }

    /// Chooses the preconditioner (allocating its buffers now, not in `solve`).
    pub fn with_preconditioner(mut self, precond: Preconditioner) -> Self {
        self.precond = precond;
        self.prepared = None;
        self.mg32 = None;
        self.mg64 = None;
        match precond {
            Preconditioner::Jacobi => {}
            Preconditioner::Multigrid => self.mg32 = Some(Multigrid::new(self.lay)),
            Preconditioner::MultigridF64 => self.mg64 = Some(Multigrid::new(self.lay)),
        }
        self
    }

    /// Moves the solver to the window `[x0, x0 + w)` of the caller's grid along x. What the
    /// present layout wrote where a kernel may read it unwritten is zeroed first, in that
    /// layout (`x`, `z` and `p` on the segments, the multigrid's own); the buffers keep their
    /// memory and length, and pages never written stay unmapped.
    fn move_window(&mut self, (x0, w): (usize, usize)) {
        let (n, s0, s1) = (self.lay.len(), self.lay.s[0], self.lay.s[1]);
        self.old_segs.reset(&self.lay);
        for v in [&mut self.x, &mut self.z, &mut self.p] {
            grid::zero_stale_segs(&self.segs, &self.old_segs, s0, s1, &mut v[..n], 0.0);
        }
        let [n0, n1, n2] = self.dims;
        let lay = Layout::new([w, n1, n2]);
        self.lay = lay;
        self.from = Window { x0, n0 };
        self.segs.reset(&lay);
        self.old_segs.reset(&lay);
        if let Some(mg) = &mut self.mg32 {
            mg.relayout(lay);
        }
        if let Some(mg) = &mut self.mg64 {
            mg.relayout(lay);
        }
        self.prepared = None;
    }

    /// The sides of the window: the caller's, Air where the window cuts the grid.
    fn sides(&self) -> Boundary {
        let mut sides = self.boundary;
        if self.from.x0 > 0 {
            sides[0] = Cell::Air;
        }
        if self.from.x0 + self.lay.n[0] < self.dims[0] {
            sides[1] = Cell::Air;
        }
        sides
    }

    pub fn preconditioner(&self) -> Preconditioner {
        self.precond
    }

    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// Solves `A x = b` to `|b - A x| <= tolerance |b|` (2-norms over the Fluid cells),
    /// starting from `x`, in at most `max_iterations` CG iterations. Entries of `x` outside
    /// Fluid cells are set to 0. With sealed regions, `b` and the start are projected first
    /// (see the crate docs). A non-finite `b` gives `x = 0` and an infinite residual.
    ///
    /// Allocates nothing once the first calls have sized the sealed-region bookkeeping and
    /// the lists of segments (a rebuild allocates only for more segments than ever).
    ///
    /// Runs on a rayon worker: called from outside the pool, every parallel kernel would
    /// otherwise be injected into it and waited for across threads, some 50 wake-ups per
    /// iteration (a third of the solve's CPU time at one thread on a 64^3 grid).
    pub fn solve(
        &mut self,
        cells: &[Cell],
        b: &[f64],
        x: &mut [f64],
        tolerance: f64,
        max_iterations: u32,
    ) -> SolveStats {
        rayon::scope(|_| self.solve_on_worker(cells, b, x, tolerance, max_iterations))
    }

    fn solve_on_worker(
        &mut self,
        cells: &[Cell],
        b: &[f64],
        x: &mut [f64],
        tolerance: f64,
        max_iterations: u32,
    ) -> SolveStats {
        let n = self.dims.iter().product::<usize>();
        assert_eq!(cells.len(), n, "cells has the wrong length");
        assert_eq!(b.len(), n, "b has the wrong length");
        assert_eq!(x.len(), n, "x has the wrong length");
        let done = |x: &mut [f64], relative_residual: f64| {
            x.par_iter_mut().for_each(|x| *x = 0.0);
            SolveStats {
                iterations: 0,
                relative_residual,
                converged: relative_residual == 0.0,
            }
        };
        if !self.prepare(cells) {
            return done(x, 0.0);
        }
        let lay = self.lay;
        copy_in(
            &lay,
            self.from,
            &span!(self),
            &self.codes,
            b,
            &mut self.bp,
            &mut self.partial,
        );
        self.comps.project(&mut self.bp);
        let bnorm = dot(&lay, &span!(self), &self.bp, &self.bp, &mut self.partial).sqrt();
        if bnorm == 0.0 {
            return done(x, 0.0);
        }
        if !bnorm.is_finite() {
            return done(x, f64::INFINITY);
        }
        copy_in(
            &lay,
            self.from,
            &span!(self),
            &self.codes,
            x,
            &mut self.x,
            &mut self.partial,
        );
        self.comps.project(&mut self.x);
        let rr = residual(
            &lay,
            &span!(self),
            &self.codes,
            &self.bp,
            &self.x,
            &mut self.r,
            &mut self.partial,
        );
        let mut res = rr.sqrt() / bnorm;
        let mut it = 0;
        if res > tolerance && max_iterations > 0 {
            // Without sealed regions `z` is the cycle's output itself: the CG update narrows
            // `r` into the cycle's input and `p` reads the output, with no `z` in between.
            let fused = self.comps.sealed() == 0 && self.precond != Preconditioner::Jacobi;
            let mut rz = self.precondition(fused, false);
            self.update_p(fused, None);
            while rz > 0.0 {
                let pq = laplacian(
                    &lay,
                    &span!(self),
                    &self.codes,
                    &self.p,
                    &mut self.q,
                    &mut self.partial,
                );
                // `p . A p > 0` for every nonzero `p` in the range of `A`; anything else is a
                // breakdown (or NaN): stop rather than divide by it.
                if pq.is_nan() || pq <= 0.0 {
                    break;
                }
                let alpha = rz / pq;
                let rr = self.cg_step(fused, alpha);
                it += 1;
                res = rr.sqrt() / bnorm;
                if res.is_nan() || res <= tolerance || it >= max_iterations {
                    break;
                }
                let rz_new = self.precondition(fused, fused);
                let beta = rz_new / rz;
                rz = rz_new;
                self.update_p(fused, Some(beta));
            }
        }
        // Report the true residual, not the recurrence's.
        let rr = residual(
            &lay,
            &span!(self),
            &self.codes,
            &self.bp,
            &self.x,
            &mut self.r,
            &mut self.partial,
        );
        res = rr.sqrt() / bnorm;
        copy_out(&lay, self.from, &self.wb, &self.x, x);
        SolveStats {
            iterations: it,
            relative_residual: res,
            converged: res <= tolerance,
        }
    }

    /// `z = M r` for the preconditioner `M` of this solver on `cells` (with the sealed-region
    /// projection applied before and after), in the caller's layout. For tests.
    #[doc(hidden)]
    pub fn apply_preconditioner(&mut self, cells: &[Cell], r: &[f64], z: &mut [f64]) {
        if !self.prepare(cells) {
            z.iter_mut().for_each(|z| *z = 0.0);
            return;
        }
        let lay = self.lay;
        copy_in(
            &lay,
            self.from,
            &span!(self),
            &self.codes,
            r,
            &mut self.r,
            &mut self.partial,
        );
        self.comps.project(&mut self.r);
        self.precondition(false, false);
        copy_out(&lay, self.from, &self.wb, &self.z, z);
    }

    /// Labels, codes, sealed components and the multigrid hierarchy for `cells`; false when
    /// there is no Fluid cell. Nothing is rebuilt when `cells` are those of the last call (a
    /// solve polishing an earlier one on the same cells).
    fn prepare(&mut self, cells: &[Cell]) -> bool {
        if let Some(fluid) = self.prepared {
            if as_bytes(&self.last_cells) == as_bytes(cells) {
                return fluid;
            }
        }
        let cur = (self.from.x0, self.lay.n[0]);
        let window = window_for(self.dims, cur, grid::fluid_x_extent(self.dims, cells));
        if window != cur {
            self.move_window(window);
        }
        let fluid = self.rebuild(cells);
        self.last_cells.clear();
        self.last_cells.extend_from_slice(cells);
        self.prepared = Some(fluid);
        fluid
    }

    fn rebuild(&mut self, cells: &[Cell]) -> bool {
        let (lay, sides) = (self.lay, self.sides());
        let found = grid::fine_labels(
            &lay,
            self.from,
            &sides,
            cells,
            &mut self.labels,
            &mut self.runs,
            &mut self.plane_boxes,
        );
        std::mem::swap(&mut self.segs, &mut self.old_segs);
        self.segs.build(&lay, &self.labels, &self.runs);
        // What the last cells left (see `grid::Segs`), in the vectors read off the segments:
        // `x` and `p` by the stencil, `x` and `z` by `copy_out` over all of `wb`. Each is
        // written on all of the segments before it is read, so only the old segments' cells
        // off the new ones need clearing. The others are only read on the segments.
        let (old, segs, runs) = (&self.old_segs, &self.segs, &self.runs);
        let (x, z, p) = (&mut self.x, &mut self.z, &mut self.p);
        let clear = || {
            for v in [x, z, p] {
                let v = &mut v[..lay.len()];
                grid::zero_stale_segs(old, segs, lay.s[0], lay.s[1], v, 0.0);
            }
        };
        let Some(bx) = found else {
            clear();
            return false;
        };
        self.bx = bx;
        self.wb = bx.grow(2, &lay);
        let sp = Span::new(&lay, self.wb, runs);
        let (labels, boundary) = (&self.labels, &sides);
        let (codes, rows) = (&mut self.codes, &mut self.row_codes);
        let (comps, mg32, mg64) = (&mut self.comps, &mut self.mg32, &mut self.mg64);
        // The steps below write disjoint data: in parallel, so that the serial and the
        // memory-bound ones overlap with the rest.
        rayon::join(clear, || {
            grid::diag_codes(&lay, labels, &sp, codes, rows);
            let (codes, rows) = (&*codes, &*rows);
            rayon::join(
                || comps.analyze(&lay, &bx, codes, rows, &sp),
                || {
                    if let Some(mg) = mg32 {
                        mg.setup(labels, codes, bx, runs, segs, boundary);
                    }
                    if let Some(mg) = mg64 {
                        mg.setup(labels, codes, bx, runs, segs, boundary);
                    }
                },
            )
        });
        true
    }

    /// `x += alpha p`, `r -= alpha q`, returns `r . r`; when `fused`, also narrows `r` into
    /// the cycle's input.
    fn cg_step(&mut self, fused: bool, alpha: f64) -> f64 {
        let (lay, wb) = (self.lay, span!(self));
        let (x, r, p, q, part) = (
            &mut self.x,
            &mut self.r,
            &self.p,
            &self.q,
            &mut self.partial,
        );
        match (fused, &mut self.mg32, &mut self.mg64) {
            (true, Some(mg), _) => cg_update(&lay, &wb, x, r, p, q, alpha, mg.rhs0_mut(), part),
            (true, _, Some(mg)) => cg_update(&lay, &wb, x, r, p, q, alpha, mg.rhs0_mut(), part),
            _ => cg_update::<f64>(&lay, &wb, x, r, p, q, alpha, &mut [], part),
        }
    }

    /// `p = z + beta p` (`p = z` for `None`), `z` from the cycle's output when `fused`.
    fn update_p(&mut self, fused: bool, beta: Option<f64>) {
        let (lay, wb) = (self.lay, span!(self));
        let (p, part) = (&mut self.p, &mut self.partial);
        match (fused, &self.mg32, &self.mg64) {
            (true, Some(mg), _) => p_update(&lay, &wb, &mg.levels[0].x, p, beta, part),
            (true, _, Some(mg)) => p_update(&lay, &wb, &mg.levels[0].x, p, beta, part),
            _ => p_update(&lay, &wb, &self.z, p, beta, part),
        }
    }

    /// `z = M r` (projected), returns `r . z`. When `fused` (no sealed regions) `z` is left
    /// in the cycle's output only, and with `loaded` the cycle's input is already `r`.
    fn precondition(&mut self, fused: bool, loaded: bool) -> f64 {
        let (lay, wb) = (self.lay, span!(self));
        let rz = match self.precond {
            Preconditioner::Jacobi => jacobi(
                &lay,
                &wb,
                &self.codes,
                &self.r,
                &mut self.z,
                &mut self.partial,
            ),
            Preconditioner::Multigrid => {
                let mg = self.mg32.as_mut().expect("multigrid allocated");
                let z = (!fused).then_some(&mut self.z[..]);
                cycle(mg, loaded, &lay, &wb, &self.r, z, &mut self.partial)
            }
            Preconditioner::MultigridF64 => {
                let mg = self.mg64.as_mut().expect("multigrid allocated");
                let z = (!fused).then_some(&mut self.z[..]);
                cycle(mg, loaded, &lay, &wb, &self.r, z, &mut self.partial)
            }
        };
        if self.comps.sealed() == 0 {
            return rz;
        }
        self.comps.project(&mut self.z);
        dot(&lay, &wb, &self.r, &self.z, &mut self.partial)
    }
}

/// Cells kept beyond the Fluid cells along x when the window moves, and the step it moves by
/// (its ends are multiples of it): a move zeroes what the old layout wrote and rebuilds the
/// hierarchy, so it should be rare.
const WINDOW_MARGIN: usize = 4;
const WINDOW_STEP: usize = 16;

/// The range `(x0, w)` of a grid of `dims` along x that a solver on Fluid cells spanning
/// `extent` (their first and last `i`) works on, `cur` being the present one:
///
/// - `cur` while it holds the Fluid cells and two more cells on either side that are not
///   cut off (the stencil and the diagonal's count reach one: the fine operator is the
///   whole grid's), unless a new range would be more than a step narrower;
/// - else the Fluid cells and [`WINDOW_MARGIN`] more on either side, out to multiples of
///   [`WINDOW_STEP`];
/// - the whole width where that is less than two steps narrower, or has fewer multigrid
///   levels.
///
/// Why: a small region's short rows in a wide grid cost about twice as much per cell as in
/// a grid of the region's width (Interaction 2's smog, 61 of 128 cells wide: 23-31 against
/// 16-19 ms a solve). Only the preconditioner sees the cut (Air beyond it on the coarse
/// levels), so the solution meets the same tolerance.
fn window_for(dims: Dims, cur: (usize, usize), extent: Option<(usize, usize)>) -> (usize, usize) {
    let n0 = dims[0];
    let Some((lo, hi)) = extent else {
        return cur;
    };
    let a = lo.saturating_sub(WINDOW_MARGIN) / WINDOW_STEP * WINDOW_STEP;
    let b = ((hi + WINDOW_MARGIN + 1).div_ceil(WINDOW_STEP) * WINDOW_STEP).min(n0);
    let levels = |w: usize| mg::level_count(Layout::new([w, dims[1], dims[2]]));
    let new = if n0 - (b - a) < 2 * WINDOW_STEP || levels(b - a) != levels(n0) {
        (0, n0)
    } else {
        (a, b - a)
    };
    let (x0, w) = cur;
    let holds = (x0 == 0 || lo >= x0 + 2) && (x0 + w == n0 || hi + 2 < x0 + w);
    if holds && w <= new.1 + WINDOW_STEP {
        cur
    } else {
        new
    }
}

/// The cells as bytes (a fast comparison).
fn as_bytes(cells: &[Cell]) -> &[u8] {
    // SAFETY: `Cell` is `repr(u8)`, so its slice is a valid `u8` slice of the same length.
    unsafe { std::slice::from_raw_parts(cells.as_ptr().cast::<u8>(), cells.len()) }
}

// CG kernels on padded f64 vectors over the segments of the runs of `wb` (`Span`). Every
// vector is 0 on the non-Fluid cells, inside the segments and (see `grid::Segs`) off them.

/// Padded `dst = src` on Fluid cells, 0 elsewhere on the segments (`src` in the caller's
/// layout, whose window `from` the solver's is).
fn copy_in(
    lay: &Layout,
    from: Window,
    sp: &Span,
    codes: &[u8],
    src: &[f64],
    dst: &mut [f64],
    partial: &mut [f64],
) {
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = sp.wb;
    grid::reduce_planes(lay, &wb, dst, partial, |k, d| {
        // Runs hold Fluid cells only, which are interior.
        for (j, i0, n) in sp.segs(k) {
            let l = sy * j;
            let s = &src[from.at(lay, i0, j, k)..][..n];
            let c = &codes[l + sz * k + i0..][..n];
            for ((d, s), c) in d[l + i0..l + i0 + n].iter_mut().zip(s).zip(c) {
                *d = if c & FLUID_BIT != 0 { *s } else { 0.0 };
            }
        }
        0.0
    });
}

/// Caller's `dst` from padded `src`: `src` on `wb`, 0 elsewhere (`dst` in the caller's
/// layout, whose window `from` the solver's is).
fn copy_out(lay: &Layout, from: Window, wb: &Box3, src: &[f64], dst: &mut [f64]) {
    let (n0, n1) = (from.n0, lay.n[1]);
    if dst.is_empty() {
        return;
    }
    let (i0, i1) = (wb.lo[0], wb.hi[0].min(lay.n[0]));
    let f = |(k, d): (usize, &mut [f64])| {
        let kp = k + 1;
        for (j, row) in (1..).zip(d.chunks_mut(n0)) {
            row.fill(0.0);
            if (wb.lo[1]..=wb.hi[1]).contains(&j) && (wb.lo[2]..=wb.hi[2]).contains(&kp) && i0 <= i1
            {
                let (a, b) = (from.x0 + i0 - 1, from.x0 + i1);
                row[a..b].copy_from_slice(&src[lay.idx(i0, j, kp)..=lay.idx(i1, j, kp)]);
            }
        }
    };
    if lay.par(dst.len()) {
        dst.par_chunks_mut(n0 * n1).enumerate().for_each(f);
    } else {
        dst.chunks_mut(n0 * n1).enumerate().for_each(f);
    }
}

/// `sum a b` over the segments.
fn dot(lay: &Layout, sp: &Span, a: &[f64], b: &[f64], partial: &mut [f64]) -> f64 {
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = sp.wb;
    // -0.0 is where `Sum` starts, as the rows' sums did.
    grid::sum_planes(lay, &wb, partial, |k| {
        by_rows(sp, k, -0.0, |j, i0, n, sum| {
            let row = sy * j + sz * k + i0;
            let (a, b) = (&a[row..row + n], &b[row..row + n]);
            a.iter().zip(b).fold(sum, |s, (a, b)| s + a * b)
        })
    })
}

/// The sum over the rows of plane `k` of each row's fold `f(j, i0, n, sum)` over its
/// segments from `init`: the sums of the whole runs, rounded alike, as their gaps' terms are
/// zeros.
#[inline(always)]
fn by_rows(
    sp: &Span,
    k: usize,
    init: f64,
    mut f: impl FnMut(usize, usize, usize, f64) -> f64,
) -> f64 {
    let (mut acc, mut sum, mut row) = (0.0, init, usize::MAX);
    for (j, i0, n) in sp.segs(k) {
        if j != row {
            acc += sum;
            (sum, row) = (init, j);
        }
        sum = f(j, i0, n, sum);
    }
    acc + sum
}

/// `out = A v` along one row of `n` cells from padded index `c` (`base` is added to the
/// result: `b - A v` with `base = b` and `sign = -1`); returns `acc + sum w . out` with
/// `w = v` or `out` itself, per `dot_with_v`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn stencil_row(
    codes: &[u8],
    v: &[f64],
    c: usize,
    n: usize,
    sy: usize,
    sz: usize,
    base: Option<&[f64]>,
    out: &mut [f64],
    mut acc: f64,
) -> f64 {
    let [vc, vw, ve, vs, vn, vd, vu] = grid::stencil_rows(v, c, n, sy, sz);
    let cd = &codes[c..c + n];
    let out = &mut out[..n];
    match base {
        None => {
            for t in 0..n {
                let s = vw[t] + ve[t] + vs[t] + vn[t] + vd[t] + vu[t];
                let a = (cd[t] & COUNT_MASK) as f64 * vc[t] - s;
                let a = if cd[t] & FLUID_BIT != 0 { a } else { 0.0 };
                out[t] = a;
                acc += vc[t] * a;
            }
        }
        Some(b) => {
            let b = &b[c..c + n];
            for t in 0..n {
                let s = vw[t] + ve[t] + vs[t] + vn[t] + vd[t] + vu[t];
                let a = (cd[t] & COUNT_MASK) as f64 * vc[t] - s;
                let r = if cd[t] & FLUID_BIT != 0 {
                    b[t] - a
                } else {
                    0.0
                };
                out[t] = r;
                acc += r * r;
            }
        }
    }
    acc
}

/// `q = A p`, returns `p . q`.
fn laplacian(
    lay: &Layout,
    sp: &Span,
    codes: &[u8],
    p: &[f64],
    q: &mut [f64],
    partial: &mut [f64],
) -> f64 {
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = sp.wb;
    grid::reduce_planes(lay, &wb, q, partial, |k, q| {
        by_rows(sp, k, 0.0, |j, i0, n, sum| {
            let l = i0 + sy * j;
            stencil_row(codes, p, l + sz * k, n, sy, sz, None, &mut q[l..], sum)
        })
    })
}

/// `r = b - A x`, returns `r . r`. Cells of the segments that are not Fluid get 0.
fn residual(
    lay: &Layout,
    sp: &Span,
    codes: &[u8],
    b: &[f64],
    x: &[f64],
    r: &mut [f64],
    partial: &mut [f64],
) -> f64 {
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = sp.wb;
    grid::reduce_planes(lay, &wb, r, partial, |k, r| {
        by_rows(sp, k, 0.0, |j, i0, n, sum| {
            let l = i0 + sy * j;
            stencil_row(codes, x, l + sz * k, n, sy, sz, Some(b), &mut r[l..], sum)
        })
    })
}

/// `x += alpha p`, `r -= alpha q`, returns `r . r`; also `narrow = r` (as `T`) unless
/// `narrow` is empty (the multigrid's input, saving it a pass over `r`).
#[allow(clippy::too_many_arguments)]
fn cg_update<T: Real>(
    lay: &Layout,
    sp: &Span,
    x: &mut [f64],
    r: &mut [f64],
    p: &[f64],
    q: &[f64],
    alpha: f64,
    narrow: &mut [T],
    partial: &mut [f64],
) -> f64 {
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = sp.wb;
    let (k0, k1) = (wb.lo[2], wb.hi[2]);
    let f = |k: usize, x: &mut [f64], r: &mut [f64], mut nr: Option<&mut [T]>| {
        let mut acc = 0.0;
        for (j, i0, n) in sp.segs(k) {
            let row = sy * j;
            let (lo, hi) = (row + i0, row + i0 + n - 1);
            let (p, q) = (&p[lo + sz * k..=hi + sz * k], &q[lo + sz * k..=hi + sz * k]);
            let (x, r) = (&mut x[lo..=hi], &mut r[lo..=hi]);
            match nr.as_deref_mut() {
                Some(nr) => {
                    let nr = &mut nr[lo..=hi];
                    for ((((x, r), p), q), nr) in x.iter_mut().zip(r).zip(p).zip(q).zip(nr) {
                        *x += alpha * p;
                        *r -= alpha * q;
                        *nr = T::from_f64(*r);
                        acc += *r * *r;
                    }
                }
                None => {
                    for (((x, r), p), q) in x.iter_mut().zip(r).zip(p).zip(q) {
                        *x += alpha * p;
                        *r -= alpha * q;
                        acc += *r * *r;
                    }
                }
            }
        }
        acc
    };
    if narrow.is_empty() {
        return grid::reduce_planes2(lay, &wb, x, r, partial, |k, x, r| f(k, x, r, None));
    }
    let pl = sz;
    let x = &mut x[k0 * pl..(k1 + 1) * pl];
    let r = &mut r[k0 * pl..(k1 + 1) * pl];
    let narrow = &mut narrow[k0 * pl..(k1 + 1) * pl];
    let partial = &mut partial[k0..=k1];
    if lay.par(wb.cells()) {
        x.par_chunks_mut(pl)
            .zip(r.par_chunks_mut(pl))
            .zip(narrow.par_chunks_mut(pl))
            .zip(partial.par_iter_mut())
            .enumerate()
            .for_each(|(d, (((x, r), nr), s))| *s = f(k0 + d, x, r, Some(nr)));
    } else {
        x.chunks_mut(pl)
            .zip(r.chunks_mut(pl))
            .zip(narrow.chunks_mut(pl))
            .zip(partial.iter_mut())
            .enumerate()
            .for_each(|(d, (((x, r), nr), s))| *s = f(k0 + d, x, r, Some(nr)));
    }
    partial.iter().sum()
}

/// `p = z + beta p` (`p = z` when `beta` is `None`), `z` widened from `T`.
fn p_update<T: Real>(
    lay: &Layout,
    sp: &Span,
    z: &[T],
    p: &mut [f64],
    beta: Option<f64>,
    partial: &mut [f64],
) {
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = sp.wb;
    grid::reduce_planes(lay, &wb, p, partial, |k, p| {
        for (j, i0, n) in sp.segs(k) {
            let row = sy * j;
            let (lo, hi) = (row + i0, row + i0 + n - 1);
            let z = &z[lo + sz * k..=hi + sz * k];
            match beta {
                Some(beta) => p[lo..=hi]
                    .iter_mut()
                    .zip(z)
                    .for_each(|(p, z)| *p = z.to_f64() + beta * *p),
                None => p[lo..=hi]
                    .iter_mut()
                    .zip(z)
                    .for_each(|(p, z)| *p = z.to_f64()),
            }
        }
        0.0
    });
}

/// Jacobi: `z = r / diag` on Fluid cells with a non-Solid neighbour; returns `r . z`.
fn jacobi(
    lay: &Layout,
    sp: &Span,
    codes: &[u8],
    r: &[f64],
    z: &mut [f64],
    partial: &mut [f64],
) -> f64 {
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = sp.wb;
    grid::reduce_planes(lay, &wb, z, partial, |k, z| {
        let mut acc = 0.0;
        for (j, i0, n) in sp.segs(k) {
            let l = i0 + sy * j;
            let c = l + sz * k;
            let (cd, r, z) = (&codes[c..c + n], &r[c..c + n], &mut z[l..l + n]);
            for t in 0..n {
                let d = (cd[t] & COUNT_MASK) as f64;
                let v = if cd[t] & FLUID_BIT != 0 && d > 0.0 {
                    r[t] / d
                } else {
                    0.0
                };
                z[t] = v;
                acc += r[t] * v;
            }
        }
        acc
    })
}

/// One V-cycle on `r` (already the cycle's input when `loaded`), then `from_cycle`.
fn cycle<T: Real>(
    mg: &mut Multigrid<T>,
    loaded: bool,
    lay: &Layout,
    wb: &Span,
    r: &[f64],
    z: Option<&mut [f64]>,
    partial: &mut [f64],
) -> f64 {
    if loaded {
        mg.vcycle_loaded();
    } else {
        mg.vcycle(r);
    }
    from_cycle(lay, wb, &mg.levels[0].x, r, z, partial)
}

/// `z = x` (the cycle's output, widened; not stored when `z` is `None`), returns `r . z`.
fn from_cycle<T: Real>(
    lay: &Layout,
    sp: &Span,
    x: &[T],
    r: &[f64],
    z: Option<&mut [f64]>,
    partial: &mut [f64],
) -> f64 {
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = sp.wb;
    let Some(z) = z else {
        // The same sums in the same order as below.
        return grid::sum_planes(lay, &wb, partial, |k| {
            let mut acc = 0.0;
            for (j, i0, n) in sp.segs(k) {
                let (lo, hi) = (sy * j + sz * k + i0, sy * j + sz * k + i0 + n - 1);
                for (x, r) in x[lo..=hi].iter().zip(&r[lo..=hi]) {
                    acc += r * x.to_f64();
                }
            }
            acc
        });
    };
    grid::reduce_planes(lay, &wb, z, partial, |k, z| {
        let mut acc = 0.0;
        for (j, i0, n) in sp.segs(k) {
            let row = sy * j;
            let (lo, hi) = (row + i0, row + i0 + n - 1);
            let (x, r) = (&x[lo + sz * k..=hi + sz * k], &r[lo + sz * k..=hi + sz * k]);
            for ((z, x), r) in z[lo..=hi].iter_mut().zip(x).zip(r) {
                *z = x.to_f64();
                acc += r * *z;
            }
        }
        acc
    })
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
    let beyond = match side {
        0 => i == 0,
        1 => i + 1 == nx,
        2 => j == 0,
        3 => j + 1 == ny,
        4 => k == 0,
        _ => k + 1 == nz,
    };
    if beyond {
        let c = match boundary[side] {
            Cell::Fluid => Cell::Air,
            c => c,
        };
        return (c, usize::MAX);
    }
    let (ii, jj, kk) = match side {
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

/// `out = A x` (0 outside Fluid cells). A plain cell-by-cell reference implementation,
/// independent of the solver's internals.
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The window holds the Fluid cells with a margin on multiples of a step, stays put while
    /// it holds them, and is the whole width where it would save little or lose a level.
    #[test]
    fn the_window_follows_the_fluid_cells_in_steps() {
        let d = [128, 128, 64];
        let whole = (0, 128);
        // Interaction 2's smog: cells 21-81 of 128.
        assert_eq!(window_for(d, whole, Some((21, 81))), (16, 80));
        // It holds 23-83 with two cells to spare on each side: kept.
        assert_eq!(window_for(d, (16, 80), Some((23, 83))), (16, 80));
        // 17 is within two cells of the cut at 16: moved, out to the grid's side.
        assert_eq!(window_for(d, (16, 80), Some((17, 83))), (0, 96));
        // More than a step narrower than the present window: moved in.
        assert_eq!(window_for(d, (0, 128), Some((40, 80))), (32, 64));
        assert_eq!(window_for(d, (0, 96), Some((40, 80))), (32, 64));
        assert_eq!(window_for(d, (16, 80), Some((40, 80))), (16, 80));
        // 48 cells wide has a level fewer than 128 (z is 64): the whole width.
        assert_eq!(window_for(d, whole, Some((40, 60))), whole);
        // No Fluid cells: kept.
        assert_eq!(window_for(d, (16, 80), None), (16, 80));
        // Under two steps narrower than the grid: the whole width.
        assert_eq!(window_for(d, (16, 80), Some((5, 120))), whole);
        // A grid too narrow to cut.
        assert_eq!(window_for([40, 40, 40], (0, 40), Some((18, 20))), (0, 40));
    }
}
