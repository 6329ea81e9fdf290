//! Padded storage, boxes and the per-level label and diagonal builders shared by CG and the
//! multigrid hierarchy.
//!
//! Every internal field is stored with a ghost layer so stencils need no bounds checks: the
//! interior `0..n` of a dimension lives at padded `1..=n`, and the storage size is
//! `2 * ceil(n / 2) + 2` (one extra zero layer when `n` is odd) so the 4-wide restriction
//! window of every coarse cell stays inside the fine storage.

use crate::Cell;
use rayon::prelude::*;

/// `diag0` codes: bits 0-2 hold the number of non-Solid neighbours of a Fluid cell.
pub(crate) const COUNT_MASK: u8 = 0x07;
/// The cell has an Air neighbour (it touches the Dirichlet boundary).
pub(crate) const AIR_BIT: u8 = 0x08;
/// The cell is Fluid (the code of every other cell is 0).
pub(crate) const FLUID_BIT: u8 = 0x10;

/// Grids smaller than this run their loops on one thread: rayon's overhead would dominate.
const PAR_MIN_CELLS: usize = 16 * 1024;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Layout {
    /// Interior size.
    pub n: [usize; 3],
    /// Storage size (padded).
    pub s: [usize; 3],
}

impl Layout {
    pub fn new(n: [usize; 3]) -> Self {
        Self {
            n,
            s: n.map(|v| 2 * v.div_ceil(2) + 2),
        }
    }
    pub fn len(&self) -> usize {
        self.s[0] * self.s[1] * self.s[2]
    }
    /// Stride of `j` (one row).
    pub fn sy(&self) -> usize {
        self.s[0]
    }
    /// Stride of `k` (one plane).
    pub fn sz(&self) -> usize {
        self.s[0] * self.s[1]
    }
    pub fn idx(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.s[0] * (j + self.s[1] * k)
    }
    pub fn coarse(&self) -> Self {
        Self::new(self.n.map(|v| v.div_ceil(2)))
    }
    /// Whether loops over `cells` cells are worth splitting across threads.
    pub fn par(&self, cells: usize) -> bool {
        cells >= PAR_MIN_CELLS
    }
}

/// An inclusive box of padded coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Box3 {
    pub lo: [usize; 3],
    pub hi: [usize; 3],
}

impl Box3 {
    /// The parents of every cell of the box (padded `p` has parent `(p - 1) / 2 + 1`).
    pub fn parents(&self) -> Self {
        Self {
            lo: self.lo.map(|p| (p - 1) / 2 + 1),
            hi: self.hi.map(|p| (p - 1) / 2 + 1),
        }
    }
    /// Grown by `m` cells, kept off the outermost storage layer (so every neighbour of a cell
    /// in the box is in storage, and that layer is never written and stays 0).
    pub fn grow(&self, m: usize, lay: &Layout) -> Self {
        Self {
            lo: self.lo.map(|p| p.saturating_sub(m).max(1)),
            hi: [0, 1, 2].map(|d| (self.hi[d] + m).min(lay.s[d] - 2)),
        }
    }
    pub fn cells(&self) -> usize {
        (0..3).map(|d| self.hi[d] + 1 - self.lo[d]).product()
    }
}

/// A raw pointer that may cross threads. Used only where the writes of parallel tasks are
/// provably disjoint and no task reads what another writes (red-black sweeps, disjoint runs).
#[derive(Clone, Copy)]
pub(crate) struct SyncPtr<T>(*mut T);
unsafe impl<T: Send> Send for SyncPtr<T> {}
unsafe impl<T: Send> Sync for SyncPtr<T> {}
impl<T> SyncPtr<T> {
    pub fn new(s: &mut [T]) -> Self {
        Self(s.as_mut_ptr())
    }
    /// A method (not the field) so closures capture the whole `Sync` wrapper.
    pub fn get(self) -> *mut T {
        self.0
    }
}

/// The `n` cells from padded index `c` and the same run shifted to each of the six
/// neighbours (`c, -x, +x, -y, +y, -z, +z`). Equal-length slices let the compiler drop bounds
/// checks and vectorise the stencil loops.
#[inline(always)]
pub(crate) fn stencil_rows<T>(v: &[T], c: usize, n: usize, sy: usize, sz: usize) -> [&[T]; 7] {
    [
        &v[c..c + n],
        &v[c - 1..c - 1 + n],
        &v[c + 1..c + 1 + n],
        &v[c - sy..c - sy + n],
        &v[c + sy..c + sy + n],
        &v[c - sz..c - sz + n],
        &v[c + sz..c + sz + n],
    ]
}

/// `f(k, plane k of out)` for the planes of `bx`; returns the sum of what `f` returns, added
/// plane by plane in order so the result does not depend on the thread count.
pub(crate) fn reduce_planes<T, F>(
    lay: &Layout,
    bx: &Box3,
    out: &mut [T],
    partial: &mut [f64],
    f: F,
) -> f64
where
    T: Send,
    F: Fn(usize, &mut [T]) -> f64 + Sync + Send,
{
    let pl = lay.sz();
    let (k0, k1) = (bx.lo[2], bx.hi[2]);
    let out = &mut out[k0 * pl..(k1 + 1) * pl];
    let partial = &mut partial[k0..=k1];
    if lay.par(bx.cells()) {
        out.par_chunks_mut(pl)
            .zip(partial.par_iter_mut())
            .enumerate()
            .for_each(|(d, (o, s))| *s = f(k0 + d, o));
    } else {
        out.chunks_mut(pl)
            .zip(partial.iter_mut())
            .enumerate()
            .for_each(|(d, (o, s))| *s = f(k0 + d, o));
    }
    partial.iter().sum()
}

/// Like [`reduce_planes`] with nothing written: the sum of `f(k)` over the planes of `bx`.
pub(crate) fn sum_planes<F>(lay: &Layout, bx: &Box3, partial: &mut [f64], f: F) -> f64
where
    F: Fn(usize) -> f64 + Sync + Send,
{
    let (k0, k1) = (bx.lo[2], bx.hi[2]);
    let partial = &mut partial[k0..=k1];
    if lay.par(bx.cells()) {
        partial
            .par_iter_mut()
            .enumerate()
            .for_each(|(d, s)| *s = f(k0 + d));
    } else {
        partial
            .iter_mut()
            .enumerate()
            .for_each(|(d, s)| *s = f(k0 + d));
    }
    partial.iter().sum()
}

/// Like [`reduce_planes`] with two outputs.
pub(crate) fn reduce_planes2<F>(
    lay: &Layout,
    bx: &Box3,
    a: &mut [f64],
    b: &mut [f64],
    partial: &mut [f64],
    f: F,
) -> f64
where
    F: Fn(usize, &mut [f64], &mut [f64]) -> f64 + Sync + Send,
{
    let pl = lay.sz();
    let (k0, k1) = (bx.lo[2], bx.hi[2]);
    let a = &mut a[k0 * pl..(k1 + 1) * pl];
    let b = &mut b[k0 * pl..(k1 + 1) * pl];
    let partial = &mut partial[k0..=k1];
    if lay.par(bx.cells()) {
        a.par_chunks_mut(pl)
            .zip(b.par_chunks_mut(pl))
            .zip(partial.par_iter_mut())
            .enumerate()
            .for_each(|(d, ((a, b), s))| *s = f(k0 + d, a, b));
    } else {
        a.chunks_mut(pl)
            .zip(b.chunks_mut(pl))
            .zip(partial.iter_mut())
            .enumerate()
            .for_each(|(d, ((a, b), s))| *s = f(k0 + d, a, b));
    }
    partial.iter().sum()
}

/// What lies beyond the grid on the side a ghost cell is on. A Fluid boundary makes no sense
/// (there are no unknowns there) and is read as Air.
fn ghost_label(lay: &Layout, boundary: &[Cell; 6], i: usize, j: usize, k: usize) -> Cell {
    let side = if i == 0 {
        0
    } else if i > lay.n[0] {
        1
    } else if j == 0 {
        2
    } else if j > lay.n[1] {
        3
    } else if k == 0 {
        4
    } else {
        5
    };
    match boundary[side] {
        Cell::Fluid => Cell::Air,
        c => c,
    }
}

/// Fills row `(j, k)` of padded labels: ghosts from `boundary`, interior cells by `inner`
/// (given the `n[0]` interior cells of the row) when the row is an interior one.
fn label_row(
    lay: &Layout,
    boundary: &[Cell; 6],
    j: usize,
    k: usize,
    row: &mut [Cell],
    inner: impl FnOnce(&mut [Cell]),
) {
    let n0 = lay.n[0];
    if (1..=lay.n[1]).contains(&j) && (1..=lay.n[2]).contains(&k) {
        row[0] = ghost_label(lay, boundary, 0, j, k);
        row[n0 + 1..].fill(ghost_label(lay, boundary, n0 + 1, j, k));
        inner(&mut row[1..=n0]);
    } else {
        row.fill(ghost_label(lay, boundary, 1, j, k));
    }
}

/// Padded labels of the fine grid from the caller's cells; returns the bounding box of the
/// Fluid cells (padded coordinates), `None` when there are none.
pub(crate) fn fine_labels(
    lay: &Layout,
    boundary: &[Cell; 6],
    cells: &[Cell],
    labels: &mut [Cell],
    plane_boxes: &mut [Option<Box3>],
) -> Option<Box3> {
    let [n0, n1, _] = lay.n;
    let (s0, pl) = (lay.s[0], lay.sz());
    let f = |(k, (plane, pb)): (usize, (&mut [Cell], &mut Option<Box3>))| {
        let mut bx: Option<Box3> = None;
        for j in 0..lay.s[1] {
            label_row(
                lay,
                boundary,
                j,
                k,
                &mut plane[s0 * j..s0 * (j + 1)],
                |row| {
                    let src = &cells[n0 * ((j - 1) + n1 * (k - 1))..][..n0];
                    row.copy_from_slice(src);
                    let first = src.iter().position(|c| *c == Cell::Fluid);
                    if let (Some(a), Some(b)) = (first, src.iter().rposition(|c| *c == Cell::Fluid))
                    {
                        let (a, b) = (a + 1, b + 1);
                        let e = bx.get_or_insert(Box3 {
                            lo: [a, j, k],
                            hi: [b, j, k],
                        });
                        e.lo[0] = e.lo[0].min(a);
                        e.hi[0] = e.hi[0].max(b);
                        e.hi[1] = j;
                    }
                },
            );
        }
        *pb = bx;
    };
    if lay.par(lay.len()) {
        labels
            .par_chunks_mut(pl)
            .zip(plane_boxes.par_iter_mut())
            .enumerate()
            .for_each(f);
    } else {
        labels
            .chunks_mut(pl)
            .zip(plane_boxes.iter_mut())
            .enumerate()
            .for_each(f);
    }
    plane_boxes
        .iter()
        .flatten()
        .fold(None, |acc: Option<Box3>, b| {
            Some(match acc {
                None => *b,
                Some(a) => Box3 {
                    lo: [0, 1, 2].map(|d| a.lo[d].min(b.lo[d])),
                    hi: [0, 1, 2].map(|d| a.hi[d].max(b.hi[d])),
                },
            })
        })
}

/// Coarse labels: a coarse cell is Air if any of its children is Air (so the free surface
/// is kept on every level, as in McAdams et al. 2010), else Fluid if any child is Fluid, else
/// Solid. Children beyond an odd-sized fine grid are ignored.
pub(crate) fn coarse_labels(
    fine: &Layout,
    fine_labels: &[Cell],
    lay: &Layout,
    boundary: &[Cell; 6],
    labels: &mut [Cell],
) {
    let (s0, pl) = (lay.s[0], lay.sz());
    // Padded children of padded coarse `p` along an axis of fine size `n`.
    let kids = |p: usize, n: usize| (2 * p - 1)..=(2 * p).min(n);
    let f = |(k, plane): (usize, &mut [Cell])| {
        for j in 0..lay.s[1] {
            label_row(
                lay,
                boundary,
                j,
                k,
                &mut plane[s0 * j..s0 * (j + 1)],
                |row| {
                    // Starts of the (up to 4) fine rows of the children.
                    let mut rows = [0usize; 4];
                    let mut nr = 0;
                    for kk in kids(k, fine.n[2]) {
                        for jj in kids(j, fine.n[1]) {
                            rows[nr] = fine.sy() * jj + fine.sz() * kk;
                            nr += 1;
                        }
                    }
                    let rows = &rows[..nr];
                    let n0 = fine.n[0];
                    // One bit per label (`1 << Cell`), or-ed over the children.
                    let bit = |c: Cell| 1u8 << (c as u8);
                    for (i, out) in (1..).zip(row.iter_mut()) {
                        let (lo, hi) = (2 * i - 1, (2 * i).min(n0));
                        let mut m = 0u8;
                        for &r in rows {
                            m |= bit(fine_labels[r + lo]) | bit(fine_labels[r + hi]);
                        }
                        *out = if m & bit(Cell::Air) != 0 {
                            Cell::Air
                        } else if m & bit(Cell::Fluid) != 0 {
                            Cell::Fluid
                        } else {
                            Cell::Solid
                        };
                    }
                },
            );
        }
    };
    if lay.par(fine.len()) {
        labels.par_chunks_mut(pl).enumerate().for_each(f);
    } else {
        labels.chunks_mut(pl).enumerate().for_each(f);
    }
}

/// `diag0` codes on the runs of `sp`; cells outside them are not touched.
pub(crate) fn diag_codes(lay: &Layout, labels: &[Cell], sp: &Span, codes: &mut [u8]) {
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = sp.wb;
    let (k0, k1) = (wb.lo[2], wb.hi[2]);
    let f = |(d, plane): (usize, &mut [u8])| {
        let k = k0 + d;
        for j in wb.lo[1]..=wb.hi[1] {
            let Some((i0, n)) = sp.row(j, k) else {
                continue;
            };
            let l = i0 + sy * j;
            let [lc, lw, le, ls, ln, ld, lu] = stencil_rows(labels, l + sz * k, n, sy, sz);
            for (t, out) in plane[l..l + n].iter_mut().enumerate() {
                let nb = [lw[t], le[t], ls[t], ln[t], ld[t], lu[t]];
                let count = nb.iter().filter(|c| **c != Cell::Solid).count() as u8;
                let air = nb.contains(&Cell::Air);
                *out = if lc[t] == Cell::Fluid {
                    FLUID_BIT | count | if air { AIR_BIT } else { 0 }
                } else {
                    0
                };
            }
        }
    };
    let codes = &mut codes[k0 * sz..(k1 + 1) * sz];
    if lay.par(wb.cells()) {
        codes.par_chunks_mut(sz).enumerate().for_each(f);
    } else {
        codes.chunks_mut(sz).enumerate().for_each(f);
    }
}

/// Per padded row `j + s[1] k` of a level, the half-open run `[lo, hi)` of padded `i` from
/// its first Fluid cell to its last (`lo == hi`: none). The kernels work on these runs
/// only, so a solve costs what the Fluid cells cost, not their bounding box.
///
/// Every buffer is 0 outside the runs: nothing else is ever written, and a rebuild clears
/// the old runs first ([`zero_runs`]). Outside them the true values are 0 too (0 off the
/// Fluid cells, or a transfer of such zeros), so reading there needs no mask.
pub(crate) type Runs = Vec<[u32; 2]>;

/// Runs of the Fluid cells of `labels` in `bx` (every other row empty).
pub(crate) fn fluid_runs(lay: &Layout, labels: &[Cell], bx: &Box3, runs: &mut Runs) {
    let (s1, sy, sz) = (lay.s[1], lay.sy(), lay.sz());
    runs.clear();
    runs.resize(s1 * lay.s[2], [0, 0]);
    let f = |(k, rows): (usize, &mut [[u32; 2]])| {
        if k < bx.lo[2] || k > bx.hi[2] {
            return;
        }
        for j in bx.lo[1]..=bx.hi[1] {
            let row = &labels[sy * j + sz * k..][..sy];
            let lo = (bx.lo[0]..=bx.hi[0]).find(|&i| row[i] == Cell::Fluid);
            if let Some(lo) = lo {
                let hi = (lo..=bx.hi[0])
                    .rev()
                    .find(|&i| row[i] == Cell::Fluid)
                    .unwrap()
                    + 1;
                rows[j] = [lo as u32, hi as u32];
            }
        }
    };
    if lay.par(bx.cells()) {
        runs.par_chunks_mut(s1).enumerate().for_each(f);
    } else {
        runs.chunks_mut(s1).enumerate().for_each(f);
    }
}

/// Sets `v` to 0 on `runs` (rows of `row_len` entries, `rows` rows per plane; a run may
/// index past a shorter row, which is clipped).
pub(crate) fn zero_runs<T: Copy + Send + Sync>(
    runs: &[[u32; 2]],
    row_len: usize,
    rows: usize,
    v: &mut [T],
    zero: T,
) {
    if v.is_empty() || runs.is_empty() {
        return;
    }
    v.par_chunks_mut(row_len * rows)
        .zip(runs.par_chunks(rows))
        .for_each(|(plane, runs)| {
            for (j, &[lo, hi]) in runs.iter().enumerate() {
                let hi = (hi as usize).min(row_len);
                if (lo as usize) < hi {
                    plane[row_len * j + lo as usize..row_len * j + hi].fill(zero);
                }
            }
        });
}

/// A level's box `wb` (its planes and rows) with the runs of each row.
#[derive(Clone, Copy)]
pub(crate) struct Span<'a> {
    pub wb: Box3,
    runs: &'a [[u32; 2]],
    rows: usize,
}

impl<'a> Span<'a> {
    pub fn new(lay: &Layout, wb: Box3, runs: &'a [[u32; 2]]) -> Self {
        Self {
            wb,
            runs,
            rows: lay.s[1],
        }
    }
    /// First padded `i` and length of the run of row `(j, k)`, `None` when empty.
    #[inline]
    pub fn row(&self, j: usize, k: usize) -> Option<(usize, usize)> {
        let [lo, hi] = self.runs[j + self.rows * k];
        (lo < hi).then_some((lo as usize, (hi - lo) as usize))
    }
}
