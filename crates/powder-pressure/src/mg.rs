//! Geometric multigrid V-cycle used as the CG preconditioner (MGPCG after McAdams, Sifakis &
//! Teran 2010, "A parallel multigrid Poisson solver for fluids simulation on large grids").
//!
//! - Levels coarsen by 2 in every dimension (`ceil(n / 2)`) while all dimensions are at
//!   least 4. Coarse labels come from [`grid::coarse_labels`]: Air wins, as in McAdams et
//!   al., so that the free surface survives on every level, but for one Air child in eight,
//!   which is a rough surface and would erode it. Each level re-discretises the same
//!   operator on its own labels.
//! - Transfers: cell-centred trilinear prolongation `P` that extrapolates across walls
//!   instead of reading zeros there (see [`Weights`]), and restriction `R = P^T / 2`, both
//!   masked to the Fluid cells of their levels. Separable: one 1-D pass per axis.
//! - Smoother: red-black Gauss-Seidel, `nu` sweeps red-then-black before the coarse
//!   correction and black-then-red after it. The whole cycle is then a palindrome of
//!   half-sweeps, hence a symmetric operator, which CG needs. A half-sweep updates one colour
//!   from the other only, so it runs in parallel and gives the same bits on any thread count.
//! - Coarsest level: a fixed palindromic run of red-black half-sweeps, linear and symmetric
//!   (an inner CG would make the preconditioner nonlinear).
//!
//! Every cycle starts from a zero guess, so `M r` is a linear function of `r`. It is also
//! positive definite for a nonsingular `A`: a half-sweep is an `A`-orthogonal projection (the
//! cells of one colour are uncoupled), so a full sweep contracts in the `A`-norm, and the
//! coarse correction `P B R` with `R = P^T / 2` is semi-definite when the coarse solve `B`
//! is, which holds level by level down to the coarsest sweeps.
//!
//! Work is confined to runs. `bx` holds every Fluid cell of the level (level 0: their
//! bounding box; coarser levels: the parents of the finer box), and each row of it has a
//! run from its first Fluid cell to its last ([`grid::Runs`]): `diag` and `inv` are written
//! on the runs only, `x`, `b` and `res` on the runs' segments (the runs split at long gaps,
//! [`grid::Segs`]), `t1` and `t2` on the runs' parents and their neighbours (`t1r`, `t2r`),
//! so a cycle costs what the Fluid cells cost, not their box. Everything read off the
//! segments (`x`, `res`) or the runs (`t1`, `t2`) is 0 there (a new setup clears what the
//! old ones left), which is also what a kernel over the whole box would have put there.

use crate::grid::{self, Box3, Layout, Runs, Segs, Span, SyncPtr, COUNT_MASK};
use crate::Cell;
use rayon::prelude::*;

/// Float type of the cycle (f32 for speed, f64 for an exactly symmetric check).
pub(crate) trait Real:
    Copy
    + Send
    + Sync
    + Default
    + PartialOrd
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + 'static
{
    const ZERO: Self;
    fn from_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    fn to_f64(self) -> f64 {
        self as f64
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    fn from_f64(v: f64) -> Self {
        v
    }
    fn to_f64(self) -> f64 {
        self
    }
}

const RED: usize = 0;
const BLACK: usize = 1;

pub(crate) struct Level<T> {
    pub lay: Layout,
    /// Labels (empty on level 0, whose labels the solver owns).
    labels: Vec<Cell>,
    /// Number of non-Solid neighbours of a Fluid cell, 0 elsewhere (valid on the runs, only
    /// read there).
    diag: Vec<T>,
    /// `1 / diag`, and 0 for non-Fluid cells and Fluid cells with no non-Solid neighbour:
    /// it doubles as the Fluid mask of the cycle.
    inv: Vec<T>,
    /// The level's correction.
    pub x: Vec<T>,
    /// Right-hand side (on level 0, the CG residual narrowed to `T`).
    b: Vec<T>,
    /// Residual, restricted to the next level (empty on the coarsest).
    res: Vec<T>,
    /// Intermediates of the separable transfers to the next level: `[coarse x, fine y,
    /// fine z]` and `[coarse x, coarse y, fine z]` (empty on the coarsest).
    t1: Vec<T>,
    t2: Vec<T>,
    /// Transfer weights `w_P`, `w_Q` of each cell of this (coarse) level, from its label
    /// (empty on level 0), valid on `bx` grown by 1.
    wp: Vec<T>,
    wq: Vec<T>,
    bx: Box3,
    pub wb: Box3,
    /// Runs of the level's Fluid cells (see [`grid::Runs`]): every kernel of the level
    /// works on these only, the smoother on their segments (see [`grid::Segs`]).
    runs: Runs,
    segs: Segs,
    /// The last setup's segments, during a setup.
    old_segs: Segs,
    /// Coarse `i` runs of `t1` per fine row `(j, k)`, and of `t2` per row `(J, k)`: the
    /// parents of the runs and their neighbours (empty on the coarsest).
    t1r: Runs,
    t2r: Runs,
    /// Work of the planes of `bx` along z, summed from its first: where [`pipeline`] cuts.
    plane_work: Vec<usize>,
}

impl<T: Real> Level<T> {
    fn new(lay: Layout, first: bool, next: Option<Layout>) -> Self {
        let n = lay.len();
        let last = next.is_none();
        let (t1, t2) = match next {
            Some(c) => (
                vec![T::ZERO; c.s[0] * lay.s[1] * lay.s[2]],
                vec![T::ZERO; c.s[0] * c.s[1] * lay.s[2]],
            ),
            None => (Vec::new(), Vec::new()),
        };
        let v = |keep: bool| if keep { vec![T::ZERO; n] } else { Vec::new() };
        Self {
            lay,
            labels: if first {
                Vec::new()
            } else {
                vec![Cell::Air; n]
            },
            diag: vec![T::ZERO; n],
            inv: vec![T::ZERO; n],
            x: vec![T::ZERO; n],
            b: vec![T::ZERO; n],
            res: v(!last),
            t1,
            t2,
            wp: v(!first),
            wq: v(!first),
            bx: Box3 {
                lo: [1; 3],
                hi: [1; 3],
            },
            wb: Box3 {
                lo: [1; 3],
                hi: [1; 3],
            },
            // Sized now: a setup swaps them and allocates nothing.
            runs: vec![[0, 0]; lay.s[1] * lay.s[2]],
            segs: Segs::new(&lay),
            old_segs: Segs::new(&lay),
            t1r: Runs::new(),
            t2r: Runs::new(),
            plane_work: Vec::with_capacity(lay.s[2] + 1),
        }
    }

    /// Zeroes what this layout wrote where a kernel may read it unwritten: `x` and `res` on
    /// the segments, `t1` and `t2` (in rows of the next level's `next` layout) on their runs.
    /// Every buffer is then 0 but where a layout writes before it reads, and a new layout
    /// may start; the rest of the memory is not touched (pages never written stay unmapped).
    fn scrub(&mut self, next: Option<Layout>) {
        let (n, s0, s1) = (self.lay.len(), self.lay.s[0], self.lay.s[1]);
        self.old_segs.reset(&self.lay);
        for v in [&mut self.x, &mut self.res] {
            let m = n.min(v.len());
            let v = &mut v[..m];
            grid::zero_stale_segs(&self.segs, &self.old_segs, s0, s1, v, T::ZERO);
        }
        if let Some(c) = next {
            let rows = [(&mut self.t1, &self.t1r), (&mut self.t2, &self.t2r)];
            for (v, runs) in rows {
                for (r, &run) in runs.iter().enumerate() {
                    let row = &mut v[c.s[0] * r..c.s[0] * (r + 1)];
                    grid::clear_stale_row(row, run, [0, 0], T::ZERO);
                }
            }
        }
    }

    /// The level on layout `lay`, no larger than the one it was made for, after a
    /// [`Level::scrub`]: its buffers keep their memory and length.
    fn relayout(&mut self, lay: Layout) {
        debug_assert!(self.x.len() >= lay.len(), "a layout the buffers hold");
        self.runs.clear();
        self.runs.resize(lay.s[1] * lay.s[2], [0, 0]);
        self.segs.reset(&lay);
        self.old_segs.reset(&lay);
        // Sized again on the next setup (see `transfer_runs`): `t1` and `t2` are 0.
        self.t1r.clear();
        self.t2r.clear();
        self.plane_work.clear();
        self.lay = lay;
    }

    fn par(&self) -> bool {
        self.lay.par(self.wb.cells())
    }

    /// `plane_work` for the segments: a smoother's cost, their cells and a little per
    /// segment.
    fn weigh_planes(&mut self) {
        let bx = self.bx;
        let sp = Span::new(&self.lay, self.wb, &self.runs).with_segs(&self.segs);
        let mut sum = 0;
        self.plane_work.clear();
        self.plane_work.push(0);
        for k in bx.lo[2]..=bx.hi[2] {
            sum += sp.segs(k).map(|(_, _, len)| len + ROW_WORK).sum::<usize>();
            self.plane_work.push(sum);
        }
    }

    /// `diag` and `inv` on the runs from the codes of each cell (see [`grid::diag_codes`]).
    /// A cell that is not Fluid has code 0, which gives the same `diag = inv = 0` as a Fluid
    /// cell with no non-Solid neighbour.
    fn set_diag(&mut self, codes: Codes) {
        let (sy, sz) = (self.lay.sy(), self.lay.sz());
        let wb = self.wb;
        let sp = Span::new(&self.lay, wb, &self.runs);
        let (k0, k1) = (wb.lo[2], wb.hi[2]);
        let par = self.par();
        let one = T::from_f64(1.0);
        let f = |(d, (dg, iv)): (usize, (&mut [T], &mut [T]))| {
            let k = k0 + d;
            let mut buf = [0u8; CHUNK];
            for j in wb.lo[1]..=wb.hi[1] {
                let Some((i0, len)) = sp.row(j, k) else {
                    continue;
                };
                let mut i = i0;
                while i < i0 + len {
                    let n = (i0 + len - i).min(CHUNK);
                    let l = i + sy * j;
                    let c = l + sz * k;
                    let cd: &[u8] = match codes {
                        Codes::Given(codes) => &codes[c..c + n],
                        Codes::Labels(labels) => {
                            grid::code_row(labels, c, sy, sz, &mut buf[..n]);
                            &buf[..n]
                        }
                    };
                    // A division (`1 / c` rounds alike in f32 and, narrowed, in f64: see
                    // the tests) vectorises where a table lookup does not.
                    for ((dg, iv), c) in dg[l..l + n].iter_mut().zip(&mut iv[l..l + n]).zip(cd) {
                        let c = c & COUNT_MASK;
                        let v = T::from_f64(c as f64);
                        // Divided unconditionally (1 / 0 is only discarded): no branch.
                        let q = one / v;
                        *dg = v;
                        *iv = if c > 0 { q } else { T::ZERO };
                    }
                    i += n;
                }
            }
        };
        let dg = &mut self.diag[k0 * sz..(k1 + 1) * sz];
        let iv = &mut self.inv[k0 * sz..(k1 + 1) * sz];
        if par {
            dg.par_chunks_mut(sz)
                .zip(iv.par_chunks_mut(sz))
                .enumerate()
                .for_each(f);
        } else {
            dg.chunks_mut(sz)
                .zip(iv.chunks_mut(sz))
                .enumerate()
                .for_each(f);
        }
    }
}

impl<T: Real> Level<T> {
    /// Clears what the last setup left in `x` and `res` (see [`grid::Segs`]): the smoother
    /// and the transfers read them off the segments. Both are written on all of the
    /// segments before they are read, so only the old segments' cells off the new ones need
    /// it. `b` is only read on the segments, `diag` and `inv` on the runs, where they are
    /// written first.
    fn zero_stale(&mut self) {
        let (n, s0, s1) = (self.lay.len(), self.lay.s[0], self.lay.s[1]);
        for v in [&mut self.x, &mut self.res] {
            let m = n.min(v.len());
            let v = &mut v[..m];
            grid::zero_stale_segs(&self.old_segs, &self.segs, s0, s1, v, T::ZERO);
        }
    }

    /// `wp` and `wq` from the labels on `bx` grown by 1 (ghosts included): the transfers
    /// read them nowhere else.
    fn set_weights(&mut self, w: &Weights<T>, labels: &[Cell]) {
        let (sy, sz) = (self.lay.sy(), self.lay.sz());
        let (lo, hi) = (self.bx.lo.map(|p| p - 1), self.bx.hi.map(|p| p + 1));
        let (i0, n) = (lo[0], hi[0] + 1 - lo[0]);
        let at = |c: Cell| (w.wp[c as usize], w.wq[c as usize]);
        let (fluid, air, solid) = (at(Cell::Fluid), at(Cell::Air), at(Cell::Solid));
        let f = move |(d, (wp, wq)): (usize, (&mut [T], &mut [T]))| {
            let k = lo[2] + d;
            for j in lo[1]..=hi[1] {
                let l = i0 + sy * j;
                let c = l + sz * k;
                for ((wp, wq), lab) in wp[l..l + n]
                    .iter_mut()
                    .zip(&mut wq[l..l + n])
                    .zip(&labels[c..c + n])
                {
                    // The weights of the label as a sum of each label's times 0 or 1
                    // (exact), which vectorises where a table lookup does not.
                    let l = *lab as u8;
                    let is = |c: Cell| T::from_f64(u8::from(l == c as u8) as f64);
                    let (f, a, s) = (is(Cell::Fluid), is(Cell::Air), is(Cell::Solid));
                    *wp = fluid.0 * f + air.0 * a + solid.0 * s;
                    *wq = fluid.1 * f + air.1 * a + solid.1 * s;
                }
            }
        };
        let par = self.par();
        let wp = &mut self.wp[lo[2] * sz..(hi[2] + 1) * sz];
        let wq = &mut self.wq[lo[2] * sz..(hi[2] + 1) * sz];
        if par {
            wp.par_chunks_mut(sz)
                .zip(wq.par_chunks_mut(sz))
                .enumerate()
                .for_each(f);
        } else {
            wp.chunks_mut(sz)
                .zip(wq.chunks_mut(sz))
                .enumerate()
                .for_each(f);
        }
    }
}

/// Where [`Level::set_diag`] finds the codes of a level.
#[derive(Clone, Copy)]
enum Codes<'a> {
    /// Stored (level 0's, from the solver).
    Given(&'a [u8]),
    /// Computed from the level's labels, a chunk at a time.
    Labels(&'a [Cell]),
}

/// Cells per chunk of a row in [`Pass::plane`] (its stack buffer).
const CHUNK: usize = 256;

/// Transfer weights by the label of a coarse cell, indexed by `Cell as usize`. Along one axis
/// a fine cell takes `w_P x_P + w_Q x_Q` from its parent `P` and the parent's neighbour `Q`
/// on its side, with `(w_P, w_Q)` chosen by what `Q` is: trilinear `(3/4, 1/4)` when Fluid;
/// `(1, 0)` when Solid (constant extrapolation: the Neumann condition); `(air_wp, 0)` when
/// Air (`1/2`: linear extrapolation to 0 at the face, the Dirichlet condition). Plain
/// trilinear weights with zeros outside the Fluid would pull the correction towards 0 at
/// every wall.
#[derive(Clone, Copy)]
struct Weights<T> {
    wp: [T; 4],
    wq: [T; 4],
}

impl<T: Real> Weights<T> {
    fn new(air_wp: f64) -> Self {
        let (f, a, s) = (
            Cell::Fluid as usize,
            Cell::Air as usize,
            Cell::Solid as usize,
        );
        let mut wp = [T::ZERO; 4];
        let mut wq = [T::ZERO; 4];
        wp[f] = T::from_f64(0.75);
        wq[f] = T::from_f64(0.25);
        wp[s] = T::from_f64(1.0);
        wp[a] = T::from_f64(air_wp);
        Self { wp, wq }
    }
}

/// Parent and the other coarse neighbour of padded fine coordinate `p` (padded coarse);
/// ghost coordinate 0 is read as 1 (only zeros are transferred there).
#[inline]
fn parents(p: usize) -> (usize, usize) {
    let u = p.max(1) - 1;
    let q = u / 2 + 1;
    (q, if u & 1 == 0 { q - 1 } else { q + 1 })
}

/// Fine rows `2C - 2 ..= 2C + 1` (padded) seen by coarse rows `lo..=hi`, kept in storage.
fn window(lo: usize, hi: usize, s: usize) -> std::ops::RangeInclusive<usize> {
    (2 * lo - 2)..=(2 * hi + 1).min(s - 1)
}

// The transfers are separable: one 1-D pass per axis, x then y then z for restriction and
// the reverse for prolongation, each pass with weights from the coarse labels at the pass's
// mixed coordinates (coarse on the axes already done, parents on the others). Each
// prolongation pass is the exact transpose of the matching restriction pass, so
// `R = P^T / 2` holds and the cycle stays symmetric. For coarse target `C` along an axis,
// the four fine cells `2C-2 ..= 2C+1` (padded) get weights
// `w_Q[l(C)], w_P[l(C-1)], w_P[l(C+1)], w_Q[l(C)]`.

/// `f.t1r` and `f.t2r` from the runs of `f`: fine row `(j, k)` covers coarse `i` from the
/// parent of its first cell minus 1 to that of its last plus 1 (every coarse cell whose
/// window of fine cells `2i - 2 ..= 2i + 1` reaches the run, and every one that
/// `prolong_add` reads for it); row `(J, k)` the union of the fine rows `2J - 2 ..= 2J + 1`.
///
/// Also clears what the last runs left in `t1` and `t2` off the new ones (see
/// [`grid::Runs`]): the transfers write every cell of these runs before reading it.
fn transfer_runs<T: Real>(f: &mut Level<T>, c: &Level<T>) {
    let (fs1, fs2) = (f.lay.s[1], f.lay.s[2]);
    let (cs0, cs1) = (c.lay.s[0], c.lay.s[1]);
    // Sized on the first setup; empty runs until then, as `t1` and `t2` are 0.
    if f.t1r.len() != fs1 * fs2 {
        f.t1r.clear();
        f.t1r.resize(fs1 * fs2, [0, 0]);
        f.t2r.clear();
        f.t2r.resize(cs1 * fs2, [0, 0]);
    }
    let par = f.par();
    let g = |(((runs, t1r), t1), (t2r, t2)): PlaneRuns<T>| {
        let p = |i: u32| (i - 1) / 2 + 1;
        for (j, (&[lo, hi], old)) in runs.iter().zip(t1r.iter_mut()).enumerate() {
            let new = if lo < hi {
                [p(lo) - 1, p(hi - 1) + 2]
            } else {
                [0, 0]
            };
            grid::clear_stale_row(&mut t1[cs0 * j..cs0 * (j + 1)], *old, new, T::ZERO);
            *old = new;
        }
        let t1r = &*t1r;
        for (jc, old) in t2r.iter_mut().enumerate() {
            let (mut lo, mut hi) = (u32::MAX, 0);
            for &[l, h] in &t1r[(2 * jc).saturating_sub(2)..(2 * jc + 2).min(fs1)] {
                if l < h {
                    (lo, hi) = (lo.min(l), hi.max(h));
                }
            }
            let new = if lo < hi { [lo, hi] } else { [0, 0] };
            grid::clear_stale_row(&mut t2[cs0 * jc..cs0 * (jc + 1)], *old, new, T::ZERO);
            *old = new;
        }
    };
    let (t1p, t2p) = (cs0 * fs1, cs0 * cs1);
    if par {
        f.runs
            .par_chunks(fs1)
            .zip(f.t1r.par_chunks_mut(fs1))
            .zip(f.t1.par_chunks_mut(t1p))
            .zip(f.t2r.par_chunks_mut(cs1).zip(f.t2.par_chunks_mut(t2p)))
            .for_each(g);
    } else {
        f.runs
            .chunks(fs1)
            .zip(f.t1r.chunks_mut(fs1))
            .zip(f.t1.chunks_mut(t1p))
            .zip(f.t2r.chunks_mut(cs1).zip(f.t2.chunks_mut(t2p)))
            .for_each(g);
    }
}

/// A plane of [`transfer_runs`]: the runs, `t1r` and `t1`, `t2r` and `t2`.
type PlaneRuns<'a, T> = (
    ((&'a [[u32; 2]], &'a mut [[u32; 2]]), &'a mut [T]),
    (&'a mut [[u32; 2]], &'a mut [T]),
);

/// The run `r` clipped to `lo..=hi`, as (first, length).
#[inline]
fn clip(r: [u32; 2], lo: usize, hi: usize) -> Option<(usize, usize)> {
    let (a, b) = ((r[0] as usize).max(lo), (r[1] as usize).min(hi + 1));
    // Not `then_some`: its `b - a` overflows (a panic in debug builds) when the run misses.
    if a < b {
        Some((a, b - a))
    } else {
        None
    }
}

/// `c.b = R f.res = P^T f.res / 2` on coarse Fluid cells of `c.bx`. The 1/2 accounts for the
/// unscaled operator: `P^T A P` is about twice the re-discretised coarse operator.
fn restrict<T: Real>(f: &mut Level<T>, c: &mut Level<T>) {
    let (fl, cl) = (f.lay, c.lay);
    let (fsy, fsz) = (fl.sy(), fl.sz());
    let (csy, csz) = (cl.sy(), cl.sz());
    let cs0 = cl.s[0];
    let (fs1, cs1) = (fl.s[1], cl.s[1]);
    let bx = c.bx;
    let (ilo, ihi) = (bx.lo[0], bx.hi[0]);
    let (wp, wq) = (&c.wp, &c.wq);
    // The weights of coarse row (j, k) from `i0`.
    let wrow = |j: usize, k: usize, i0: usize| csy * j + csz * k + i0;
    let (t1r, t2r) = (&f.t1r, &f.t2r);
    let jw = window(bx.lo[1], bx.hi[1], fl.s[1]);
    let kw = window(bx.lo[2], bx.hi[2], fl.s[2]);
    let par = fl.par(f.wb.cells());
    let (t1_plane, t2_plane) = (cs0 * fs1, cs0 * cs1);
    // t1[I, j, k]: x restricted, then t2[I, J, k]: y, a fine plane at a time (y reads the
    // plane of t1 that x has just left in cache).
    {
        let res = &f.res;
        let g = |(d, (t1, t2)): (usize, (&mut [T], &mut [T]))| {
            let k = kw.start() + d;
            let pk = parents(k).0;
            for j in jw.clone() {
                let Some((i0, n)) = clip(t1r[j + fs1 * k], ilo, ihi) else {
                    continue;
                };
                let w0 = wrow(parents(j).0, pk, i0);
                let (wq0, wpm, wpp) = (
                    &wq[w0..w0 + n],
                    &wp[w0 - 1..w0 - 1 + n],
                    &wp[w0 + 1..w0 + 1 + n],
                );
                // Coarse `i` reads fine `2i - 2 ..= 2i + 1`: the pairs `a` from `2i - 2` and
                // `b` from `2i`. Pairs, not `r[2t + d]`, so that it vectorises.
                let r = &res[fsy * j + fsz * k + 2 * i0 - 2..][..2 * n + 2];
                let out = &mut t1[cs0 * j + i0..][..n];
                for ((((o, a), b), (wq0, wpm)), wpp) in out
                    .iter_mut()
                    .zip(r.chunks_exact(2))
                    .zip(r[2..].chunks_exact(2))
                    .zip(wq0.iter().zip(wpm))
                    .zip(wpp)
                {
                    *o = *wq0 * (a[0] + b[1]) + *wpm * a[1] + *wpp * b[0];
                }
            }
            for j in bx.lo[1]..=bx.hi[1] {
                let Some((i0, n)) = clip(t2r[j + cs1 * k], ilo, ihi) else {
                    continue;
                };
                let (w0, wm, wpl) = (wrow(j, pk, i0), wrow(j - 1, pk, i0), wrow(j + 1, pk, i0));
                let (wq0, wpm, wpp) = (&wq[w0..w0 + n], &wp[wm..wm + n], &wp[wpl..wpl + n]);
                let r = |dj: usize| &t1[cs0 * (2 * j - 2 + dj) + i0..][..n];
                let (a, b, c, e) = (r(0), r(1), r(2), r(3));
                let out = &mut t2[cs0 * j + i0..][..n];
                for t in 0..n {
                    out[t] = wq0[t] * (a[t] + e[t]) + wpm[t] * b[t] + wpp[t] * c[t];
                }
            }
        };
        let t1 = &mut f.t1[kw.start() * t1_plane..(kw.end() + 1) * t1_plane];
        let t2 = &mut f.t2[kw.start() * t2_plane..(kw.end() + 1) * t2_plane];
        if par {
            t1.par_chunks_mut(t1_plane)
                .zip(t2.par_chunks_mut(t2_plane))
                .enumerate()
                .for_each(g);
        } else {
            t1.chunks_mut(t1_plane)
                .zip(t2.chunks_mut(t2_plane))
                .enumerate()
                .for_each(g);
        }
    }
    restrict_z(f, c);
}

/// The last pass of [`restrict`]: `c.b[I, J, K]` from `f.t2[I, J, k]` along z, masked to
/// the coarse Fluid cells.
fn restrict_z<T: Real>(f: &Level<T>, c: &mut Level<T>) {
    let cl = c.lay;
    let (csy, csz) = (cl.sy(), cl.sz());
    let cs0 = cl.s[0];
    let t2_plane = cs0 * cl.s[1];
    let bx = c.bx;
    let (wp, wq) = (&c.wp, &c.wq);
    let wrow = |j: usize, k: usize, i0: usize| csy * j + csz * k + i0;
    let sp = Span::new(&c.lay, c.wb, &c.runs);
    let par = f.lay.par(f.wb.cells());
    let (t2, inv) = (&f.t2, &c.inv);
    let half = T::from_f64(0.5);
    let g = |(d, b): (usize, &mut [T])| {
        let k = bx.lo[2] + d;
        for j in bx.lo[1]..=bx.hi[1] {
            let Some((i0, n)) = sp.row(j, k) else {
                continue;
            };
            let (w0, wm, wpl) = (wrow(j, k, i0), wrow(j, k - 1, i0), wrow(j, k + 1, i0));
            let (wq0, wpm, wpp) = (&wq[w0..w0 + n], &wp[wm..wm + n], &wp[wpl..wpl + n]);
            let r = |dk: usize| &t2[cs0 * j + t2_plane * (2 * k - 2 + dk) + i0..][..n];
            let (a, bb, cc, e) = (r(0), r(1), r(2), r(3));
            let iv = &inv[w0..w0 + n];
            let out = &mut b[csy * j + i0..][..n];
            for t in 0..n {
                let v = half * (wq0[t] * (a[t] + e[t]) + wpm[t] * bb[t] + wpp[t] * cc[t]);
                out[t] = if iv[t] > T::ZERO { v } else { T::ZERO };
            }
        }
    };
    let b = &mut c.b[bx.lo[2] * csz..(bx.hi[2] + 1) * csz];
    if par {
        b.par_chunks_mut(csz).enumerate().for_each(g);
    } else {
        b.chunks_mut(csz).enumerate().for_each(g);
    }
}

/// What the z and y passes of [`prolong_add`] read: the coarse level's `x` and weights,
/// and the runs of `t1` and `t2` within the coarse cells the fine box reads.
struct Prolong<'a, T> {
    cx: &'a [T],
    wp: &'a [T],
    wq: &'a [T],
    /// Coarse strides, coarse and fine row counts per plane.
    csy: usize,
    csz: usize,
    cs0: usize,
    cs1: usize,
    fs1: usize,
    /// Coarse cells read by the fine box: its parents and their neighbours.
    cb: Box3,
    t1r: &'a Runs,
    t2r: &'a Runs,
}

impl<'a, T: Real> Prolong<'a, T> {
    fn new(c: &'a Level<T>, fl: &Layout, fb: Box3, t1r: &'a Runs, t2r: &'a Runs) -> Self {
        let cl = c.lay;
        Self {
            cx: &c.x,
            wp: &c.wp,
            wq: &c.wq,
            csy: cl.sy(),
            csz: cl.sz(),
            cs0: cl.s[0],
            cs1: cl.s[1],
            fs1: fl.s[1],
            cb: Box3 {
                lo: fb.parents().lo.map(|p| p - 1),
                hi: fb.parents().hi.map(|p| p + 1),
            },
            t1r,
            t2r,
        }
    }

    /// Coarse row `(j, k)` from `ci0`.
    #[inline]
    fn crow(&self, j: usize, k: usize, ci0: usize) -> usize {
        self.csy * j + self.csz * k + ci0
    }

    /// `t2[I, J, k]` from z on fine plane `k` (`t2` is that plane's).
    #[inline]
    fn z_plane(&self, k: usize, t2: &mut [T]) {
        let (kp, kq) = parents(k);
        let (clo, chi) = (self.cb.lo[0], self.cb.hi[0]);
        for j in self.cb.lo[1]..=self.cb.hi[1] {
            let Some((ci0, cn)) = clip(self.t2r[j + self.cs1 * k], clo, chi) else {
                continue;
            };
            let (rp, rq) = (self.crow(j, kp, ci0), self.crow(j, kq, ci0));
            let (wpq, wqq) = (&self.wp[rq..rq + cn], &self.wq[rq..rq + cn]);
            let (xp, xq) = (&self.cx[rp..rp + cn], &self.cx[rq..rq + cn]);
            let out = &mut t2[self.cs0 * j + ci0..][..cn];
            for t in 0..cn {
                out[t] = wpq[t] * xp[t] + wqq[t] * xq[t];
            }
        }
    }

    /// `t1[I, j, k]` from y on fine row `(j, k)` (`t2` and `t1` are plane `k`'s); false
    /// when the row has no run.
    #[inline]
    fn y_row(&self, j: usize, k: usize, t2: &[T], t1: &mut [T]) -> bool {
        let (clo, chi) = (self.cb.lo[0], self.cb.hi[0]);
        let Some((ci0, cn)) = clip(self.t1r[j + self.fs1 * k], clo, chi) else {
            return false;
        };
        let (jp, jq) = parents(j);
        let w = self.crow(jq, parents(k).0, ci0);
        let (wpq, wqq) = (&self.wp[w..w + cn], &self.wq[w..w + cn]);
        let cs0 = self.cs0;
        let a = &t2[cs0 * jp + ci0..][..cn];
        let b = &t2[cs0 * jq + ci0..][..cn];
        let out = &mut t1[cs0 * j + ci0..][..cn];
        for t in 0..cn {
            out[t] = wpq[t] * a[t] + wqq[t] * b[t];
        }
        true
    }
}

/// `f.x += P c.x` on the Fluid cells of `f`'s runs: the transpose of [`restrict`] (without
/// the 1/2).
fn prolong_add<T: Real>(c: &Level<T>, f: &mut Level<T>) {
    let fl = f.lay;
    let (fsy, fsz) = (fl.sy(), fl.sz());
    let fb = f.bx;
    let pr = Prolong::new(c, &fl, fb, &f.t1r, &f.t2r);
    let (csy, csz, cs0) = (pr.csy, pr.csz, pr.cs0);
    let sp = Span::new(&f.lay, f.wb, &f.runs);
    let (wp, wq) = (pr.wp, pr.wq);
    let par = fl.par(f.wb.cells());
    let (t1_plane, t2_plane) = (cs0 * fl.s[1], cs0 * pr.cs1);
    // A fine plane at a time, each pass reading what the one before has just left in cache:
    // t2[I, J, k] from z, then row by row t1[I, j, k] from y and x += from x, masked.
    let inv = &f.inv;
    let g = |d: usize, x: &mut [T], t1: &mut [T], t2: &mut [T]| {
        let k = fb.lo[2] + d;
        let kp = parents(k).0;
        pr.z_plane(k, t2);
        for j in fb.lo[1]..=fb.hi[1] {
            if !pr.y_row(j, k, t2, t1) {
                continue;
            }
            let Some((i_lo, n)) = sp.row(j, k) else {
                continue;
            };
            let i_hi = i_lo + n - 1;
            let (q_lo, q_hi) = (parents(i_lo).0, parents(i_hi).0);
            let w = csy * parents(j).0 + csz * kp;
            let (wpr, wqr) = (&wp[w..w + cs0], &wq[w..w + cs0]);
            let tr = &t1[cs0 * j..][..cs0];
            let row = fsy * j;
            let (xr, ir) = (&mut x[row..row + fl.s[0]], &inv[row + fsz * k..][..fl.s[0]]);
            // Fine `2q - 1` reads coarse `q` and `q - 1`, fine `2q` reads `q` and `q + 1` (see
            // `parents`), with the weights of the latter.
            let lo = |q: usize| wpr[q - 1] * tr[q] + wqr[q - 1] * tr[q - 1];
            let hi = |q: usize| wpr[q + 1] * tr[q] + wqr[q + 1] * tr[q + 1];
            // The sum outside the branch: a select, which vectorises.
            let add = |x: &mut T, iv: T, v: T| {
                let s = *x + v;
                *x = if iv > T::ZERO { s } else { *x };
            };
            // The ends of the run that are half a pair, then the pairs `(2q - 1, 2q)`.
            let (mut a, mut b) = (i_lo, i_hi + 1);
            if a % 2 == 0 {
                add(&mut xr[a], ir[a], hi(q_lo));
                a += 1;
            }
            if b % 2 == 0 && a < b {
                b -= 1;
                add(&mut xr[b], ir[b], lo(q_hi));
            }
            let q = a.div_ceil(2);
            let m = (b - a) / 2;
            let (tc, tm, tp) = (&tr[q..][..m], &tr[q - 1..][..m], &tr[q + 1..][..m]);
            let (pm, qm) = (&wpr[q - 1..][..m], &wqr[q - 1..][..m]);
            let (pp, qp) = (&wpr[q + 1..][..m], &wqr[q + 1..][..m]);
            for (t, (x, iv)) in xr[a..b]
                .chunks_exact_mut(2)
                .zip(ir[a..b].chunks_exact(2))
                .enumerate()
            {
                add(&mut x[0], iv[0], pm[t] * tc[t] + qm[t] * tm[t]);
                add(&mut x[1], iv[1], pp[t] * tc[t] + qp[t] * tp[t]);
            }
        }
    };
    let x = &mut f.x[fb.lo[2] * fsz..(fb.hi[2] + 1) * fsz];
    let t1 = &mut f.t1[fb.lo[2] * t1_plane..(fb.hi[2] + 1) * t1_plane];
    let t2 = &mut f.t2[fb.lo[2] * t2_plane..(fb.hi[2] + 1) * t2_plane];
    if par {
        x.par_chunks_mut(fsz)
            .zip(t1.par_chunks_mut(t1_plane).zip(t2.par_chunks_mut(t2_plane)))
            .enumerate()
            .for_each(|(d, (x, (t1, t2)))| g(d, x, t1, t2));
    } else {
        x.chunks_mut(fsz)
            .zip(t1.chunks_mut(t1_plane).zip(t2.chunks_mut(t2_plane)))
            .enumerate()
            .for_each(|(d, (x, (t1, t2)))| g(d, x, t1, t2));
    }
}

pub(crate) struct Multigrid<T> {
    pub levels: Vec<Level<T>>,
    /// Red-black sweeps before and after the coarse correction on each level.
    pub nu: usize,
    /// Black-red sweep pairs after the first red half-sweep on the coarsest level.
    pub coarse_pairs: usize,
    w: Weights<T>,
}

/// The number of levels on `lay0`: halved while every dimension is at least 4, 16 levels at
/// most.
pub(crate) fn level_count(lay0: Layout) -> usize {
    let (mut lay, mut count) = (lay0, 1);
    while count < 16 && lay.n.iter().all(|&v| v >= 4) {
        (lay, count) = (lay.coarse(), count + 1);
    }
    count
}

/// Black-red pairs on the coarsest level `lay`: enough to carry information across it;
/// capped for grids too thin to coarsen at all, where the "coarsest" level is the fine one.
fn coarse_pairs(lay: &Layout) -> usize {
    (2 * lay.n.into_iter().max().unwrap() + 4).min(32)
}

impl<T: Real> Multigrid<T> {
    pub fn new(lay0: Layout) -> Self {
        let lays: Vec<Layout> = std::iter::successors(Some(lay0), |l| Some(l.coarse()))
            .take(level_count(lay0))
            .collect();
        let levels: Vec<Level<T>> = lays
            .iter()
            .enumerate()
            .map(|(l, lay)| Level::new(*lay, l == 0, lays.get(l + 1).copied()))
            .collect();
        Self {
            levels,
            nu: 2,
            coarse_pairs: coarse_pairs(lays.last().unwrap()),
            w: Weights::new(0.5),
        }
    }

    /// The hierarchy on a new fine layout with as many levels, no larger than the one it was
    /// made for: what the present one wrote is zeroed first, in its own layout.
    pub fn relayout(&mut self, lay0: Layout) {
        let nl = self.levels.len();
        assert_eq!(level_count(lay0), nl, "a new layout keeps the levels");
        for l in 0..nl {
            let next = self.levels.get(l + 1).map(|c| c.lay);
            self.levels[l].scrub(next);
        }
        let mut lay = lay0;
        for lv in &mut self.levels {
            lv.relayout(lay);
            lay = lay.coarse();
        }
        self.coarse_pairs = coarse_pairs(&self.levels[nl - 1].lay);
    }

    /// Rebuilds labels, diagonals and boxes for new fine labels (`diag0` as built by
    /// [`grid::diag_codes`] on `bx0` grown by 2, `runs0` and `segs0` the labels' runs and
    /// segments).
    pub fn setup(
        &mut self,
        fine_labels: &[Cell],
        diag0: &[u8],
        bx0: Box3,
        runs0: &[[u32; 2]],
        segs0: &Segs,
        boundary: &[Cell; 6],
    ) {
        let nl = self.levels.len();
        let l0 = &mut self.levels[0];
        l0.bx = bx0;
        l0.wb = bx0.grow(2, &l0.lay);
        l0.runs.clear();
        l0.runs.extend_from_slice(runs0);
        std::mem::swap(&mut l0.segs, &mut l0.old_segs);
        l0.segs.copy_from(segs0);
        l0.zero_stale();
        // The code of a cell that is not Fluid is 0.
        l0.set_diag(Codes::Given(diag0));
        for l in 1..self.levels.len() {
            let (head, tail) = self.levels.split_at_mut(l);
            let (f, c) = (&head[l - 1], &mut tail[0]);
            let fl: &[Cell] = if l == 1 { fine_labels } else { &f.labels };
            let labels = &mut c.labels[..c.lay.len()];
            grid::coarse_labels(&f.lay, fl, &c.lay, boundary, labels);
            c.bx = f.bx.parents();
            c.wb = c.bx.grow(2, &c.lay);
            grid::fluid_runs(&c.lay, &c.labels, &c.bx, &mut c.runs);
            std::mem::swap(&mut c.segs, &mut c.old_segs);
            c.segs.build(&c.lay, &c.labels, &c.runs);
            c.zero_stale();
            let labels = std::mem::take(&mut c.labels);
            c.set_diag(Codes::Labels(&labels));
            c.set_weights(&self.w, &labels);
            c.labels = labels;
        }
        for l in 0..nl - 1 {
            let (head, tail) = self.levels.split_at_mut(l + 1);
            transfer_runs(&mut head[l], &tail[0]);
        }
        self.levels.iter_mut().for_each(Level::weigh_planes);
    }

    /// Leaves `M r` in `levels[0].x` (valid on `levels[0].wb`).
    pub fn vcycle(&mut self, r: &[f64]) {
        to_level(r, &mut self.levels[0]);
        self.vcycle_loaded();
    }

    /// Level 0's right-hand side, which [`Multigrid::vcycle_loaded`] reads (on its `wb`).
    pub fn rhs0_mut(&mut self) -> &mut [T] {
        &mut self.levels[0].b
    }

    /// [`Multigrid::vcycle`] of the `r` already narrowed into [`Multigrid::rhs0_mut`].
    pub fn vcycle_loaded(&mut self) {
        let nl = self.levels.len();
        for l in 0..nl - 1 {
            let (head, tail) = self.levels.split_at_mut(l + 1);
            pre_smooth(&mut head[l], self.nu);
            restrict(&mut head[l], &mut tail[0]);
        }
        coarse_solve(&mut self.levels[nl - 1], self.coarse_pairs);
        for l in (0..nl - 1).rev() {
            let (head, tail) = self.levels.split_at_mut(l + 1);
            prolong_add(&tail[0], &mut head[l]);
            post_smooth(&mut head[l], self.nu);
        }
    }
}

/// `lv.b = r` (narrowed to `T`) on `lv.wb`.
fn to_level<T: Real>(r: &[f64], lv: &mut Level<T>) {
    let lay = lv.lay;
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = lv.wb;
    let sp = Span::new(&lay, wb, &lv.runs).with_segs(&lv.segs);
    let (k0, k1) = (wb.lo[2], wb.hi[2]);
    let f = |(d, b): (usize, &mut [T])| {
        let k = k0 + d;
        for (j, i0, n) in sp.segs(k) {
            let l = i0 + sy * j;
            let c = l + sz * k;
            for (b, r) in b[l..l + n].iter_mut().zip(&r[c..c + n]) {
                *b = T::from_f64(*r);
            }
        }
    };
    let par = lv.par();
    let b = &mut lv.b[k0 * sz..(k1 + 1) * sz];
    if par {
        b.par_chunks_mut(sz).enumerate().for_each(f);
    } else {
        b.chunks_mut(sz).enumerate().for_each(f);
    }
}

/// `(R B)^nu` from a zero guess, then the residual.
fn pre_smooth<T: Real>(lv: &mut Level<T>, nu: usize) {
    let ns = 2 * nu + 1;
    pipeline(lv, ns, |s| match s {
        0 => Stage::InitRed,
        s if s + 1 == ns => Stage::Residual,
        s => Stage::Sweep(if s & 1 == 1 { BLACK } else { RED }),
    });
}

/// `(B R)^nu`: the mirror image of [`pre_smooth`].
fn post_smooth<T: Real>(lv: &mut Level<T>, nu: usize) {
    pipeline(lv, 2 * nu, |s| {
        Stage::Sweep(if s & 1 == 0 { BLACK } else { RED })
    });
}

/// `R (B R)^pairs` from a zero guess: a palindrome, so a symmetric operator.
fn coarse_solve<T: Real>(lv: &mut Level<T>, pairs: usize) {
    pipeline(lv, 1 + 2 * pairs, |s| match s {
        0 => Stage::InitRed,
        s => Stage::Sweep(if s & 1 == 1 { BLACK } else { RED }),
    });
}

/// One pass of a smoother over the planes of a level: the first red half-sweep from zero,
/// a half-sweep of one colour, or the residual (`tests` keeps each as a whole-level pass).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stage {
    InitRed,
    Sweep(usize),
    Residual,
}

/// The passes `stage(0..ns)` one after another, as the whole-level passes of `tests` would
/// run them, but plane by plane: stage `s` runs on plane `k` right after stage `s - 1` on
/// plane `k + 1`, so the few planes in flight stay in cache instead of the whole level going
/// through memory once a pass. Same bits: a half-sweep reads only the
/// other colour, which the stage before wrote on planes `k - 1 ..= k + 1` and the stage after
/// has not yet overwritten there, and `residual` reads the last sweep's planes likewise.
///
/// In parallel the planes are cut into slabs: each slab runs the stages that need nothing
/// from its neighbours (stage `s` `s` planes short of each inner cut, a trapezoid), then the
/// gaps around the cuts are filled (stage `s` on the `2s` planes around a cut, in the same
/// order). Any cut gives the same bits, so the cuts share the work out evenly: a heap's
/// planes are far from equal (35 to 1,146 cells in Throwing at frame 30).
fn pipeline<T: Real>(lv: &mut Level<T>, ns: usize, stage: impl Fn(usize) -> Stage + Sync) {
    let slabs = match rayon::current_num_threads() {
        t if t > 1 && lv.par() => {
            // A few slabs per thread, so that a busy core balances out, as many as fit, and
            // a whole number per thread: 3 slabs take 2 threads as long as 4 do.
            let planes = lv.bx.hi[2] + 1 - lv.bx.lo[2];
            let most = (4 * t).min(planes / slab_thickness(ns));
            if most > t {
                most - most % t
            } else {
                most
            }
        }
        _ => 1,
    };
    pipeline_in(lv, ns, stage, slabs);
}

/// Fewest planes in a slab of a pipeline of `ns` stages: the gaps of neighbouring cuts
/// must not meet.
fn slab_thickness(ns: usize) -> usize {
    2 * ns + 2
}

/// Most slabs of a pipeline.
const MAX_SLABS: usize = 128;
/// What a row costs a smoother besides its cells, in cells.
const ROW_WORK: usize = 8;

/// Cuts `cuts[t]` (planes from the first, `cuts.len() - 1` slabs) where the planes below
/// hold `t / slabs` of the work, `work[k]` being that of the planes below `k`; each slab
/// has `thick` planes at least, which `slabs * thick` planes allow.
fn slab_cuts(work: &[usize], thick: usize, cuts: &mut [usize]) {
    let (planes, slabs) = (work.len() - 1, cuts.len() - 1);
    let total = work[planes];
    cuts[0] = 0;
    cuts[slabs] = planes;
    for t in 1..slabs {
        let share = work.partition_point(|&w| w * slabs < total * t);
        let d = share.max(cuts[t - 1] + thick);
        cuts[t] = d.min(planes - (slabs - t) * thick);
    }
}

/// [`pipeline`] in at most `slabs` slabs (fewer where they would be too thin).
fn pipeline_in<T: Real>(
    lv: &mut Level<T>,
    ns: usize,
    stage: impl Fn(usize) -> Stage + Sync,
    slabs: usize,
) {
    let bx = lv.bx;
    let (k0, k1) = (bx.lo[2], bx.hi[2] + 1);
    let planes = k1 - k0;
    let thick = slab_thickness(ns);
    let slabs = slabs.min(planes / thick).clamp(1, MAX_SLABS);
    let mut cuts = [0; MAX_SLABS + 1];
    if slabs > 1 {
        debug_assert_eq!(lv.plane_work.len(), planes + 1, "plane_work is the runs'");
        slab_cuts(&lv.plane_work, thick, &mut cuts[..=slabs]);
    }
    let pass = Pass::new(lv);
    let run = |lo: &dyn Fn(usize) -> usize, hi: &dyn Fn(usize) -> usize| {
        let (first, last) = (
            (0..ns).map(lo).min().unwrap(),
            (0..ns).map(hi).max().unwrap(),
        );
        // Stage `s` on plane `k` at time `k + s`, lower stages first.
        for time in first..last + ns {
            for s in 0..ns {
                let Some(k) = time.checked_sub(s) else {
                    break;
                };
                if lo(s) <= k && k < hi(s) {
                    pass.plane(stage(s), k);
                }
            }
        }
    };
    if slabs == 1 {
        run(&|_| k0, &|_| k1);
        return;
    }
    let cut = |t: usize| k0 + cuts[t];
    (0..slabs).into_par_iter().for_each(|t| {
        let (a, e) = (cut(t), cut(t + 1));
        let inner = (t > 0, t + 1 < slabs);
        run(&|s| a + if inner.0 { s } else { 0 }, &|s| {
            e - if inner.1 { s } else { 0 }
        });
    });
    (1..slabs).into_par_iter().for_each(|t| {
        let c = cut(t);
        run(&|s| c - s, &|s| c + s);
    });
}

/// A level's arrays for [`pipeline`], the written ones by pointer: the tasks of a pipeline
/// write disjoint planes of `x` and `res` and never read a plane another task writes.
struct Pass<'a, T> {
    sy: usize,
    sz: usize,
    sp: Span<'a>,
    b: &'a [T],
    inv: &'a [T],
    diag: &'a [T],
    x: SyncPtr<T>,
    res: SyncPtr<T>,
    len: usize,
}

impl<'a, T: Real> Pass<'a, T> {
    fn new(lv: &'a mut Level<T>) -> Self {
        let lay = lv.lay;
        Self {
            sy: lay.sy(),
            sz: lay.sz(),
            sp: Span::new(&lay, lv.wb, &lv.runs).with_segs(&lv.segs),
            b: &lv.b,
            inv: &lv.inv,
            diag: &lv.diag,
            len: lv.x.len(),
            x: SyncPtr::new(&mut lv.x),
            res: SyncPtr::new(&mut lv.res),
        }
    }

    /// Stage `st` on plane `k`.
    fn plane(&self, st: Stage, k: usize) {
        let (sy, sz) = (self.sy, self.sz);
        let (b, inv, diag) = (self.b, self.inv, self.diag);
        let x = self.x.get();
        let mut tmp = [T::ZERO; CHUNK];
        for (j, i0, len) in self.sp.segs(k) {
            let row = sy * j + sz * k;
            debug_assert!(row + i0 + len + sz < self.len && row + i0 > sz);
            match st {
                Stage::InitRed => {
                    let c = row + i0;
                    let (bb, iv) = (&b[c..c + len], &inv[c..c + len]);
                    // Red cells of a segment are at even offsets when its first is red.
                    let first_red = (i0 + j + k) & 1 == RED;
                    for t in 0..len {
                        let red = (t & 1 == 0) == first_red;
                        let v = if red && iv[t] > T::ZERO {
                            bb[t] * iv[t]
                        } else {
                            T::ZERO
                        };
                        // SAFETY: inside storage; this task alone touches plane `k` now.
                        unsafe { x.add(c + t).write(v) };
                    }
                }
                Stage::Sweep(color) => {
                    // Offset of the segment's first `color` cell (chunks have even length).
                    let off = (i0 + j + k + color) & 1;
                    let mut i = i0;
                    while i < i0 + len {
                        let n = (i0 + len - i).min(CHUNK);
                        let c = row + i;
                        let (bb, iv) = (&b[c..c + n], &inv[c..c + n]);
                        // SAFETY: every index is inside storage (the runs are off the
                        // outermost layer); this task alone writes plane `k`, and no task
                        // writes planes `k +- 1` while it runs (see `pipeline`). Raw reads
                        // and writes only.
                        unsafe {
                            for t in 0..n {
                                let q = c + t;
                                let s = x.add(q - 1).read()
                                    + x.add(q + 1).read()
                                    + x.add(q - sy).read()
                                    + x.add(q + sy).read()
                                    + x.add(q - sz).read()
                                    + x.add(q + sz).read();
                                tmp[t] = (bb[t] + s) * iv[t];
                            }
                            for t in (off..n).step_by(2) {
                                x.add(c + t).write(tmp[t]);
                            }
                        }
                        i += n;
                    }
                }
                Stage::Residual => {
                    let res = self.res.get();
                    let mut i = i0;
                    while i < i0 + len {
                        let n = (i0 + len - i).min(CHUNK);
                        let c = row + i;
                        let (bb, dg, iv) = (&b[c..c + n], &diag[c..c + n], &inv[c..c + n]);
                        // SAFETY: as above; no task writes `x` on planes `k - 1 ..= k + 1`
                        // now, and this task alone writes plane `k` of `res`.
                        unsafe {
                            for t in 0..n {
                                let q = c + t;
                                let s = x.add(q - 1).read()
                                    + x.add(q + 1).read()
                                    + x.add(q - sy).read()
                                    + x.add(q + sy).read()
                                    + x.add(q - sz).read()
                                    + x.add(q + sz).read();
                                let v = bb[t] + s - dg[t] * x.add(q).read();
                                tmp[t] = if iv[t] > T::ZERO { v } else { T::ZERO };
                            }
                            std::ptr::copy_nonoverlapping(tmp.as_ptr(), res.add(c), n);
                        }
                        i += n;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
