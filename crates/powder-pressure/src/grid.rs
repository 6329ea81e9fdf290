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

/// Bit 0 of each byte of `w` set where that byte is `Cell::Fluid` (0), for bytes that are
/// `Cell`s (0 to 2): exact, with no carry between bytes.
#[inline]
fn fluid_bits(w: u64) -> u64 {
    const ONES: u64 = 0x0101_0101_0101_0101;
    ((w | (w >> 1)) & ONES) ^ ONES
}

/// Index of the first Fluid cell of `row`, 8 cells at a time.
fn first_fluid(row: &[Cell]) -> Option<usize> {
    let b = crate::as_bytes(row);
    let mut words = b.chunks_exact(8);
    for (at, w) in (0..).step_by(8).zip(&mut words) {
        let z = fluid_bits(u64::from_le_bytes(w.try_into().unwrap()));
        if z != 0 {
            return Some(at + z.trailing_zeros() as usize / 8);
        }
    }
    let tail = words.remainder();
    let at = b.len() - tail.len();
    tail.iter().position(|&v| v == 0).map(|i| at + i)
}

/// Index of the last Fluid cell of `row`, 8 cells at a time.
fn last_fluid(row: &[Cell]) -> Option<usize> {
    let b = crate::as_bytes(row);
    let mut words = b.rchunks_exact(8);
    let mut end = b.len();
    for w in &mut words {
        end -= 8;
        let z = fluid_bits(u64::from_le_bytes(w.try_into().unwrap()));
        if z != 0 {
            return Some(end + (63 - z.leading_zeros() as usize) / 8);
        }
    }
    words.remainder().iter().rposition(|&v| v == 0)
}

/// [`fine_labels`] of a grid that is the whole layout, into new buffers: the labels, the
/// runs and the box. For tests.
#[cfg(test)]
pub(crate) fn whole_labels(
    lay: &Layout,
    boundary: &[Cell; 6],
    cells: &[Cell],
) -> (Vec<Cell>, Runs, Option<Box3>) {
    let mut labels = vec![Cell::Solid; lay.len()];
    let mut runs = Runs::new();
    let mut boxes = vec![None; lay.s[2]];
    let all = Window::whole(lay);
    let bx = fine_labels(
        lay,
        all,
        boundary,
        cells,
        &mut labels,
        &mut runs,
        &mut boxes,
    );
    (labels, runs, bx)
}

/// A plane of [`fine_labels`]: its labels, runs and box.
type PlaneOut<'a> = ((&'a mut [Cell], &'a mut [[u32; 2]]), &'a mut Option<Box3>);

/// Where a layout's cells lie in the caller's grid: from `x0` along x, in the caller's rows
/// of `n0` cells (the other axes are the caller's).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Window {
    pub x0: usize,
    pub n0: usize,
}

impl Window {
    /// The caller's grid is the layout's.
    pub fn whole(lay: &Layout) -> Self {
        Self {
            x0: 0,
            n0: lay.n[0],
        }
    }

    /// The caller's index of padded interior cell `(i, j, k)` of `lay`.
    #[inline]
    pub fn at(&self, lay: &Layout, i: usize, j: usize, k: usize) -> usize {
        self.x0 + (i - 1) + self.n0 * ((j - 1) + lay.n[1] * (k - 1))
    }
}

/// The first and last `i` of the Fluid cells of `cells` (a grid of `dims`), `None` when
/// there are none.
pub(crate) fn fluid_x_extent(dims: [usize; 3], cells: &[Cell]) -> Option<(usize, usize)> {
    if dims.contains(&0) {
        return None;
    }
    let row = |r: &[Cell]| first_fluid(r).map(|a| (a, last_fluid(r).unwrap()));
    let both = |a: Option<(usize, usize)>, b: Option<(usize, usize)>| match (a, b) {
        (Some(a), Some(b)) => Some((a.0.min(b.0), a.1.max(b.1))),
        (a, b) => a.or(b),
    };
    let plane = |p: &[Cell]| p.chunks(dims[0]).map(row).fold(None, both);
    let plane_len = dims[0] * dims[1];
    if cells.len() >= PAR_MIN_CELLS {
        cells.par_chunks(plane_len).map(plane).reduce(|| None, both)
    } else {
        cells.chunks(plane_len).map(plane).fold(None, both)
    }
}

/// Padded labels of the fine grid from the caller's cells (the window `from` of them), and
/// the runs of their Fluid cells (as [`fluid_runs`] would find them in the returned box);
/// returns the bounding box of the Fluid cells (padded coordinates), `None` when there are
/// none.
pub(crate) fn fine_labels(
    lay: &Layout,
    from: Window,
    boundary: &[Cell; 6],
    cells: &[Cell],
    labels: &mut [Cell],
    runs: &mut Runs,
    plane_boxes: &mut [Option<Box3>],
) -> Option<Box3> {
    let n0 = lay.n[0];
    let (s0, s1, pl) = (lay.s[0], lay.s[1], lay.sz());
    runs.clear();
    runs.resize(s1 * lay.s[2], [0, 0]);
    let f = |(k, ((plane, pr), pb)): (usize, PlaneOut)| {
        let mut bx: Option<Box3> = None;
        for j in 0..s1 {
            label_row(
                lay,
                boundary,
                j,
                k,
                &mut plane[s0 * j..s0 * (j + 1)],
                |row| {
                    let src = &cells[from.at(lay, 1, j, k)..][..n0];
                    row.copy_from_slice(src);
                    // Most rows have no Fluid cell: one fold over the row finds them.
                    if crate::as_bytes(src).iter().fold(u8::MAX, |m, &v| m.min(v)) != 0 {
                        return;
                    }
                    let a = first_fluid(src).unwrap();
                    let b = last_fluid(&src[a..]).unwrap() + a;
                    let (a, b) = (a + 1, b + 1);
                    pr[j] = [a as u32, b as u32 + 1];
                    let e = bx.get_or_insert(Box3 {
                        lo: [a, j, k],
                        hi: [b, j, k],
                    });
                    e.lo[0] = e.lo[0].min(a);
                    e.hi[0] = e.hi[0].max(b);
                    e.hi[1] = j;
                },
            );
        }
        *pb = bx;
    };
    if lay.par(lay.len()) {
        labels
            .par_chunks_mut(pl)
            .zip(runs.par_chunks_mut(s1))
            .zip(plane_boxes.par_iter_mut())
            .enumerate()
            .for_each(f);
    } else {
        labels
            .chunks_mut(pl)
            .zip(runs.chunks_mut(s1))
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

/// `v` as bytes.
fn u16_bytes_mut(v: &mut [u16]) -> &mut [u8] {
    // SAFETY: every byte is a valid `u8`, which has no alignment requirement; the slice
    // covers the memory of `v` and borrows it as `v` is borrowed.
    unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr().cast::<u8>(), 2 * v.len()) }
}

/// Coarse cells per chunk of a row in [`coarse_labels`] (its stack buffer).
const LABEL_CHUNK: usize = 128;

/// Coarse labels: a coarse cell with a Fluid child is Fluid unless more than one in eight
/// of its children that are not Solid are Air ([`coarse_label`]); else it is Air if any
/// child is Air, else Solid. Children beyond an odd-sized fine grid are ignored.
///
/// McAdams et al. 2010 make a coarse cell Air if any child is, so that the free surface is
/// kept on every level. On a heap that erodes the rough top and the layers one or two cells
/// deep: they get no coarse correction and make the slow tail of the solve. One Air child
/// in eight is such roughness; more is a surface or the holes of sparse grains, where a
/// Fluid coarse cell would be a stiffer problem than its children's and the correction
/// overshoots. Measured (iterations a substep, all rounds, to 1e-6): Throwing at frame 31
/// 13.7 -> 11.2, Sandstorm and Interaction 2 at 13-14 12.7 -> 11.0 and 11.0 -> 9.0, and
/// `powder bench --resolution` 10.6 -> 9.1 at 64^3 and 11.4 -> 11.1 at 128^3 (at most 15
/// -> 19). Two Fluid children to one Air took 26% fewer on the heaps, but 24% and 87% more
/// at 64^3 and 128^3 on the sparse ball of `--resolution` (1 particle per cell).
///
/// By chunks of a row: the children's counts of the (up to 4) fine rows are added cell by
/// cell, then pairwise, which vectorises where a loop over each coarse cell's children does
/// not.
pub(crate) fn coarse_labels(
    fine: &Layout,
    fine_labels: &[Cell],
    lay: &Layout,
    boundary: &[Cell; 6],
    labels: &mut [Cell],
) {
    let (s0, pl) = (lay.s[0], lay.sz());
    let fb = crate::as_bytes(fine_labels);
    // Padded children of padded coarse `p` along an axis of fine size `n`.
    let kids = |p: usize, n: usize| (2 * p - 1)..=(2 * p).min(n);
    // A child's count: Fluid 1, Air 16, Solid 0 (at most 8 of each fit in a nibble).
    let count = |c: u8| (1 + 15 * c) * (1 - (c >> 1));
    let f = |(k, plane): (usize, &mut [Cell])| {
        let mut acc = [0u16; LABEL_CHUNK];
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
                    let mut i0 = 0;
                    while i0 < row.len() {
                        let m = (row.len() - i0).min(LABEL_CHUNK);
                        // Fine cells `2 i0 + 1 ..` (padded): both children of each coarse
                        // cell but the last one's second beyond an odd grid (left 0).
                        let nf = (n0 - 2 * i0).min(2 * m);
                        let pairs = &mut acc[..m];
                        let acc = u16_bytes_mut(pairs);
                        acc[nf..].fill(0);
                        let first = &fb[rows[0] + 2 * i0 + 1..][..nf];
                        for (a, &c) in acc.iter_mut().zip(first) {
                            *a = count(c);
                        }
                        for &r in &rows[1..] {
                            let src = &fb[r + 2 * i0 + 1..][..nf];
                            for (a, &c) in acc.iter_mut().zip(src) {
                                *a += count(c);
                            }
                        }
                        // Both children of a coarse cell in one 16-bit lane, which
                        // vectorises where pairs of bytes do not.
                        for (out, &w) in row[i0..i0 + m].iter_mut().zip(&*pairs) {
                            let t = ((w & 0xff) + (w >> 8)) as u8;
                            *out = coarse_label(t & 15, t >> 4);
                        }
                        i0 += m;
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

/// The label of a coarse cell with `fluid` Fluid and `air` Air children: Fluid where at
/// most one in eight of those are Air (see [`coarse_labels`]).
#[inline(always)]
fn coarse_label(fluid: u8, air: u8) -> Cell {
    if fluid > 0 && fluid >= 7 * air {
        Cell::Fluid
    } else if air > 0 {
        Cell::Air
    } else {
        Cell::Solid
    }
}

/// [`coarse_labels`] cell by cell, the reference of its tests.
#[cfg(test)]
pub(crate) fn coarse_labels_reference(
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
                    for (i, out) in (1..).zip(row.iter_mut()) {
                        let (lo, hi) = (2 * i - 1, (2 * i).min(n0));
                        let (mut fluid, mut air) = (0, 0);
                        for &r in rows {
                            for c in (lo..=hi).map(|i| fine_labels[r + i]) {
                                fluid += u8::from(c == Cell::Fluid);
                                air += u8::from(c == Cell::Air);
                            }
                        }
                        *out = coarse_label(fluid, air);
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

/// `diag0` codes of the `out.len()` cells from padded index `c`, in byte arithmetic that
/// vectorises (`Cell` is Fluid 0, Air 1, Solid 2: `l >> 1` is 1 on Solid, `l & 1` on Air).
#[inline(always)]
pub(crate) fn code_row(labels: &[Cell], c: usize, sy: usize, sz: usize, out: &mut [u8]) {
    let n = out.len();
    let [lc, lw, le, ls, ln, ld, lu] = stencil_rows(crate::as_bytes(labels), c, n, sy, sz);
    for t in 0..n {
        let solid =
            (lw[t] >> 1) + (le[t] >> 1) + (ls[t] >> 1) + (ln[t] >> 1) + (ld[t] >> 1) + (lu[t] >> 1);
        let air = (lw[t] | le[t] | ls[t] | ln[t] | ld[t] | lu[t]) & 1;
        let code = FLUID_BIT | (6 - solid) | (air * AIR_BIT);
        out[t] = if lc[t] == Cell::Fluid as u8 { code } else { 0 };
    }
}

/// Row summary of [`diag_codes`]: the row has a Fluid cell.
pub(crate) const ROW_FLUID: u8 = FLUID_BIT;
/// Row summary: a cell of the row's run has an Air neighbour.
pub(crate) const ROW_AIR: u8 = AIR_BIT;
/// Row summary: every cell of the row's run is Fluid (it is one run of Fluid cells).
pub(crate) const ROW_ONE_RUN: u8 = FLUID_BIT << 1;

/// `diag0` codes on the runs of `sp` (cells outside them are not touched), and a summary of
/// each padded row `j + s[1] k` of `sp.wb` in `rows` (`ROW_*` bits, 0 for a row without
/// Fluid cells).
pub(crate) fn diag_codes(
    lay: &Layout,
    labels: &[Cell],
    sp: &Span,
    codes: &mut [u8],
    rows: &mut [u8],
) {
    let (s1, sy, sz) = (lay.s[1], lay.sy(), lay.sz());
    let wb = sp.wb;
    let (k0, k1) = (wb.lo[2], wb.hi[2]);
    let f = |(d, (plane, rows)): (usize, (&mut [u8], &mut [u8]))| {
        let k = k0 + d;
        for (j, row) in rows
            .iter_mut()
            .enumerate()
            .take(wb.hi[1] + 1)
            .skip(wb.lo[1])
        {
            let Some((i0, n)) = sp.row(j, k) else {
                *row = 0;
                continue;
            };
            let l = i0 + sy * j;
            let out = &mut plane[l..l + n];
            code_row(labels, l + sz * k, sy, sz, out);
            let (and, or) = out.iter().fold((u8::MAX, 0), |(a, o), &c| (a & c, o | c));
            *row = (or & (ROW_FLUID | ROW_AIR)) | ((and & FLUID_BIT) << 1);
        }
    };
    let codes = &mut codes[k0 * sz..(k1 + 1) * sz];
    let rows = &mut rows[k0 * s1..(k1 + 1) * s1];
    if lay.par(wb.cells()) {
        codes
            .par_chunks_mut(sz)
            .zip(rows.par_chunks_mut(s1))
            .enumerate()
            .for_each(f);
    } else {
        codes
            .chunks_mut(sz)
            .zip(rows.chunks_mut(s1))
            .enumerate()
            .for_each(f);
    }
}

/// [`diag_codes`] with the neighbours in an array: the reference of its tests.
#[cfg(test)]
pub(crate) fn diag_codes_reference(lay: &Layout, labels: &[Cell], sp: &Span, codes: &mut [u8]) {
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
/// only (the CG and the smoother on their [`Segs`]), so a solve costs what the Fluid cells
/// cost, not their bounding box.
///
/// Every buffer that a kernel reads off the runs (a stencil's neighbours, a transfer's
/// window) is 0 there: nothing else is ever written, and a rebuild clears what the old runs
/// left ([`clear_stale_row`], [`zero_stale_segs`]). Outside them the true values are 0 too
/// (0 off the Fluid cells, or a transfer of such zeros), so reading there needs no mask.
/// Buffers read only on the runs, where they are written first, may keep old values off
/// them.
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
            let row = &labels[sy * j + sz * k..][bx.lo[0]..=bx.hi[0]];
            if let Some(a) = first_fluid(row) {
                let b = last_fluid(&row[a..]).unwrap() + a;
                rows[j] = [(bx.lo[0] + a) as u32, (bx.lo[0] + b + 1) as u32];
            }
        }
    };
    if lay.par(bx.cells()) {
        runs.par_chunks_mut(s1).enumerate().for_each(f);
    } else {
        runs.chunks_mut(s1).enumerate().for_each(f);
    }
}

/// Sets `row` to 0 on the run `old` off the run `new` (clipped to the row).
#[inline]
pub(crate) fn clear_stale_row<T: Copy>(row: &mut [T], old: [u32; 2], new: [u32; 2], zero: T) {
    let (a, b) = (old[0] as usize, (old[1] as usize).min(row.len()));
    // Most rows keep their run.
    if a >= b || old == new {
        return;
    }
    let (c, d) = (new[0] as usize, new[1] as usize);
    if c >= d {
        row[a..b].fill(zero);
        return;
    }
    row[a..b.min(c).max(a)].fill(zero);
    row[d.max(a).min(b)..b].fill(zero);
}

/// Non-Fluid cells between two Fluid cells of a run from which [`Segs`] splits it: below
/// this a stretch costs less to sweep than to start anew.
pub(crate) const SEG_GAP: usize = 8;

/// Each row's run cut into the stretches that hold its Fluid cells: a run is split wherever
/// [`SEG_GAP`] or more cells that are not Fluid lie between two Fluid cells. Scattered
/// grains (an explosion, a falling stream) leave runs that are mostly gaps: the Explosion's
/// runs hold 2-3 times its Fluid cells, its segments 1.1 times.
///
/// The kernels that touch only Fluid cells and their stencils (the CG's, the smoother's)
/// work on the segments; the transfers and the labels' setup on the whole runs. A buffer
/// that a stencil reads is therefore 0 off the segments, gaps included: written on the
/// segments only, it is cleared where old segments are not new ones ([`zero_stale_segs`]).
pub(crate) struct Segs {
    /// Per plane: the range of `list` that holds its segments.
    planes: Vec<[u32; 2]>,
    /// The segments `[j, lo, hi]` (row `j`, padded `i` in `lo..hi`), plane by plane and
    /// row by row: a kernel visits only rows that have one.
    list: Vec<[u32; 3]>,
    /// Each plane's segments while they are found, in parallel.
    found: Vec<Vec<[u32; 3]>>,
}

impl Segs {
    pub fn new(lay: &Layout) -> Self {
        Self {
            planes: vec![[0, 0]; lay.s[2]],
            list: Vec::new(),
            found: vec![Vec::new(); lay.s[2]],
        }
    }

    /// The segments of plane `k`.
    #[inline]
    pub fn plane(&self, k: usize) -> &[[u32; 3]] {
        let [a, b] = self.planes[k];
        &self.list[a as usize..b as usize]
    }

    /// The segments of `runs` over `labels` (a level's padded labels and its runs). The
    /// lists keep their capacity: only more segments than ever allocate.
    pub fn build(&mut self, lay: &Layout, labels: &[Cell], runs: &[[u32; 2]]) {
        let (s1, sy, sz) = (lay.s[1], lay.sy(), lay.sz());
        debug_assert_eq!(self.found.len(), lay.s[2]);
        let f = |(k, (list, runs)): (usize, SegPlane)| {
            list.clear();
            for (j, &[lo, hi]) in runs.iter().enumerate() {
                if lo >= hi {
                    continue;
                }
                let (lo, hi) = (lo as usize, hi as usize);
                let cells = &labels[sy * j + sz * k..][lo..hi];
                let (mut a, mut last) = (lo, lo);
                for (i, cell) in (lo..).zip(cells).skip(1) {
                    if *cell == Cell::Fluid {
                        if i - last > SEG_GAP {
                            list.push([j as u32, a as u32, last as u32 + 1]);
                            a = i;
                        }
                        last = i;
                    }
                }
                list.push([j as u32, a as u32, hi as u32]);
            }
        };
        if lay.par(lay.len()) {
            let planes = self.found.par_iter_mut().zip(runs.par_chunks(s1));
            planes.enumerate().for_each(f);
        } else {
            self.found
                .iter_mut()
                .zip(runs.chunks(s1))
                .enumerate()
                .for_each(f);
        }
        self.list.clear();
        for (range, found) in self.planes.iter_mut().zip(&self.found) {
            let at = self.list.len() as u32;
            self.list.extend_from_slice(found);
            *range = [at, self.list.len() as u32];
        }
    }

    /// No segments, for `lay` (a new layout), keeping the capacity where it has as many
    /// planes.
    pub fn reset(&mut self, lay: &Layout) {
        if self.planes.len() == lay.s[2] {
            self.planes.fill([0, 0]);
            self.list.clear();
        } else {
            *self = Segs::new(lay);
        }
    }

    /// Makes `self` a copy of `other` (the same layout), keeping its capacity.
    pub fn copy_from(&mut self, other: &Segs) {
        self.planes.copy_from_slice(&other.planes);
        self.list.clear();
        self.list.extend_from_slice(&other.list);
    }
}

/// A plane of [`Segs::build`]: its list of segments and its runs.
type SegPlane<'a> = (&'a mut Vec<[u32; 3]>, &'a [[u32; 2]]);

/// Sets `row` to 0 on the segments `old` off the segments `new`, `[lo, hi)` each (both in
/// order; clipped to the row).
pub(crate) fn clear_stale_segs<T: Copy>(
    row: &mut [T],
    old: impl Iterator<Item = [u32; 2]>,
    new: impl Iterator<Item = [u32; 2]>,
    zero: T,
) {
    let mut new = new.map(|[c, d]| (c as usize, d as usize)).peekable();
    for [a, b] in old {
        let (mut a, b) = (a as usize, (b as usize).min(row.len()));
        while a < b {
            // The first new segment that ends past `a`: it may cover the next old one too.
            while new.next_if(|&(_, d)| d <= a).is_some() {}
            match new.peek() {
                Some(&(c, d)) if c < b => {
                    if a < c {
                        row[a..c].fill(zero);
                    }
                    a = d;
                }
                _ => {
                    row[a..b].fill(zero);
                    a = b;
                }
            }
        }
    }
}

/// Sets `v` to 0 on the cells of the segments `old` that are not in `new` (rows of `row_len`
/// entries, `rows` rows per plane): for a buffer written on its segments only, this
/// restores "0 off the segments".
pub(crate) fn zero_stale_segs<T: Copy + Send + Sync>(
    old: &Segs,
    new: &Segs,
    row_len: usize,
    rows: usize,
    v: &mut [T],
    zero: T,
) {
    if v.is_empty() {
        return;
    }
    let f = |(k, plane): (usize, &mut [T])| {
        let (old, new) = (old.plane(k), new.plane(k));
        if old == new {
            return;
        }
        // Row by row: the old row's segments against the new row's.
        let mut n = 0;
        let mut o = 0;
        while o < old.len() {
            let j = old[o][0];
            let o_end = o + old[o..].iter().take_while(|s| s[0] == j).count();
            while n < new.len() && new[n][0] < j {
                n += 1;
            }
            let n_end = n + new[n..].iter().take_while(|s| s[0] == j).count();
            let row = &mut plane[row_len * j as usize..row_len * (j as usize + 1)];
            let seg = |s: &[u32; 3]| [s[1], s[2]];
            clear_stale_segs(
                row,
                old[o..o_end].iter().map(seg),
                new[n..n_end].iter().map(seg),
                zero,
            );
            (o, n) = (o_end, n_end);
        }
    };
    if v.len() >= PAR_MIN_CELLS {
        v.par_chunks_mut(row_len * rows).enumerate().for_each(f);
    } else {
        v.chunks_mut(row_len * rows).enumerate().for_each(f);
    }
}

/// A level's box `wb` (its planes and rows) with the runs of each row, and where a kernel
/// works on them, their segments.
#[derive(Clone, Copy)]
pub(crate) struct Span<'a> {
    pub wb: Box3,
    runs: &'a [[u32; 2]],
    segs: Option<&'a Segs>,
    rows: usize,
}

impl<'a> Span<'a> {
    pub fn new(lay: &Layout, wb: Box3, runs: &'a [[u32; 2]]) -> Self {
        Self {
            wb,
            runs,
            segs: None,
            rows: lay.s[1],
        }
    }

    /// The span whose [`Span::segs`] are `segs` (of the same runs).
    pub fn with_segs(self, segs: &'a Segs) -> Self {
        Self {
            segs: Some(segs),
            ..self
        }
    }

    /// First padded `i` and length of the run of row `(j, k)`, `None` when empty.
    #[inline]
    pub fn row(&self, j: usize, k: usize) -> Option<(usize, usize)> {
        let [lo, hi] = self.runs[j + self.rows * k];
        (lo < hi).then_some((lo as usize, (hi - lo) as usize))
    }

    /// Row, first padded `i` and length of each segment of plane `k`, in order.
    #[inline]
    pub fn segs(&self, k: usize) -> impl Iterator<Item = (usize, usize, usize)> + 'a {
        let plane = self.segs.expect("a span with segments").plane(k);
        plane
            .iter()
            .map(|&[j, lo, hi]| (j as usize, lo as usize, (hi - lo) as usize))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::Rng;

    const DIMS: [[usize; 3]; 5] = [[7, 5, 9], [8, 6, 4], [1, 3, 2], [33, 2, 5], [300, 4, 3]];

    /// Bit for bit the labels of the cell-by-cell reference, odd sizes and long rows (more
    /// than one chunk) included.
    #[test]
    fn coarse_labels_match_the_reference() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        for dims in DIMS {
            for fluid in [0, 30, 90, 100] {
                let fine = Layout::new(dims);
                let lay = fine.coarse();
                let fl: Vec<Cell> = (0..fine.len()).map(|_| rng.cell(fluid)).collect();
                let boundary = [0; 6].map(|_| rng.cell(20));
                let mut want = vec![Cell::Fluid; lay.len()];
                let mut got = vec![Cell::Fluid; lay.len()];
                coarse_labels_reference(&fine, &fl, &lay, &boundary, &mut want);
                coarse_labels(&fine, &fl, &lay, &boundary, &mut got);
                assert_eq!(got, want, "{dims:?} {fluid}%");
            }
        }
    }

    /// A coarse cell with a Fluid child is Fluid unless more than one in eight of its
    /// children that are not Solid are Air; else Air if any is Air, else Solid: the rule on
    /// one 2 x 2 x 2 block.
    #[test]
    fn coarse_cells_are_fluid_unless_an_eighth_of_their_open_children_are_air() {
        use Cell::{Air as A, Fluid as F, Solid as S};
        let cases: [([Cell; 8], Cell); 9] = [
            ([F; 8], F),
            ([A; 8], A),
            ([S; 8], S),
            ([F, S, S, S, S, S, S, S], F),
            ([A, S, S, S, S, S, S, S], A),
            ([A, F, F, F, F, F, F, F], F),
            ([F, A, F, F, S, F, F, F], A),
            ([F, F, A, S, S, S, S, S], A),
            ([F, F, F, F, F, F, A, A], A),
        ];
        let fine = Layout::new([2, 2, 2]);
        let lay = fine.coarse();
        for (children, want) in cases {
            let mut fl = vec![Cell::Solid; fine.len()];
            for (q, c) in children.into_iter().enumerate() {
                fl[fine.idx(1 + (q & 1), 1 + (q >> 1 & 1), 1 + (q >> 2))] = c;
            }
            for f in [coarse_labels, coarse_labels_reference] {
                let mut got = vec![Cell::Air; lay.len()];
                f(&fine, &fl, &lay, &[Cell::Solid; 6], &mut got);
                assert_eq!(got[lay.idx(1, 1, 1)], want, "{children:?}");
            }
        }
    }

    /// `fine_labels` and `fluid_runs` find the first and last Fluid cell of every row, as a
    /// plain search does.
    #[test]
    fn runs_are_the_first_and_last_fluid_cells() {
        let mut rng = Rng(0x2545_f491_4f6c_dd1d);
        for dims in DIMS {
            for fluid in [0, 2, 30, 100] {
                let lay = Layout::new(dims);
                let cells: Vec<Cell> = (0..dims.iter().product())
                    .map(|_| rng.cell(fluid))
                    .collect();
                let boundary = [Cell::Air; 6];
                let (labels, runs, bx) = whole_labels(&lay, &boundary, &cells);
                let mut want = vec![[0u32; 2]; lay.s[1] * lay.s[2]];
                let mut want_box: Option<Box3> = None;
                for k in 1..=dims[2] {
                    for j in 1..=dims[1] {
                        let row =
                            |i: usize| cells[(i - 1) + dims[0] * ((j - 1) + dims[1] * (k - 1))];
                        let fl: Vec<usize> =
                            (1..=dims[0]).filter(|&i| row(i) == Cell::Fluid).collect();
                        for i in 1..=dims[0] {
                            assert_eq!(labels[lay.idx(i, j, k)], row(i));
                        }
                        if let (Some(&a), Some(&b)) = (fl.first(), fl.last()) {
                            want[j + lay.s[1] * k] = [a as u32, b as u32 + 1];
                            let e = want_box.get_or_insert(Box3 {
                                lo: [a, j, k],
                                hi: [b, j, k],
                            });
                            e.lo = [e.lo[0].min(a), e.lo[1].min(j), e.lo[2].min(k)];
                            e.hi = [e.hi[0].max(b), e.hi[1].max(j), e.hi[2].max(k)];
                        }
                    }
                }
                assert_eq!(bx, want_box, "{dims:?} {fluid}%");
                assert!(runs == want, "{dims:?} {fluid}%");
                if let Some(bx) = bx {
                    let mut again = Runs::new();
                    fluid_runs(&lay, &labels, &bx, &mut again);
                    assert!(again == want, "{dims:?} {fluid}%");
                }
            }
        }
    }

    /// `diag_codes` gives the codes of the reference on every run.
    #[test]
    fn diag_codes_match_the_reference() {
        let mut rng = Rng(0x5851_f42d_4c95_7f2d);
        for dims in DIMS {
            for fluid in [2, 30, 70, 100] {
                let lay = Layout::new(dims);
                let cells: Vec<Cell> = (0..dims.iter().product())
                    .map(|_| rng.cell(fluid))
                    .collect();
                let boundary = [0; 6].map(|_| rng.cell(0));
                let (labels, runs, found) = whole_labels(&lay, &boundary, &cells);
                let Some(bx) = found else {
                    continue;
                };
                let sp = Span::new(&lay, bx.grow(2, &lay), &runs);
                let mut want = vec![0xffu8; lay.len()];
                let mut got = want.clone();
                diag_codes_reference(&lay, &labels, &sp, &mut want);
                let mut rows = vec![0xffu8; lay.s[1] * lay.s[2]];
                diag_codes(&lay, &labels, &sp, &mut got, &mut rows);
                assert!(got == want, "{dims:?} {fluid}%");
            }
        }
    }

    /// Random labels with gaps of every length along x, their runs and their segments.
    fn random_segs(rng: &mut Rng, lay: &Layout) -> (Vec<Cell>, Runs, Segs) {
        let fluid = rng.next() % 60 + 10;
        let labels: Vec<Cell> = (0..lay.len())
            .map(|c| {
                let [s0, s1, _] = lay.s;
                let [i, j, k] = [c % s0, c / s0 % s1, c / (s0 * s1)];
                if [i, j, k]
                    .into_iter()
                    .zip(lay.n)
                    .any(|(p, n)| p == 0 || p > n)
                {
                    Cell::Solid
                } else {
                    rng.cell(fluid)
                }
            })
            .collect();
        let bx = Box3 {
            lo: [1; 3],
            hi: lay.n,
        };
        let mut runs = Runs::new();
        fluid_runs(lay, &labels, &bx, &mut runs);
        let mut segs = Segs::new(lay);
        segs.build(lay, &labels, &runs);
        (labels, runs, segs)
    }

    /// The segments of a run start and end on Fluid cells, hold all of its Fluid cells, and
    /// split it exactly where `SEG_GAP` or more cells that are not Fluid lie between two.
    #[test]
    fn segments_split_the_runs_at_long_gaps_only() {
        let mut rng = Rng(0x2545_f491_4f6c_dd1d);
        let lay = Layout::new([61, 5, 4]);
        for _ in 0..50 {
            let (labels, runs, segs) = random_segs(&mut rng, &lay);
            for k in 0..lay.s[2] {
                for j in 0..lay.s[1] {
                    let row = &labels[lay.idx(0, j, k)..][..lay.s[0]];
                    let fluid: Vec<usize> =
                        (0..row.len()).filter(|&i| row[i] == Cell::Fluid).collect();
                    // The reference: a new segment wherever the gap from the last Fluid cell
                    // is long enough.
                    let mut want: Vec<[u32; 3]> = Vec::new();
                    for (q, &i) in fluid.iter().enumerate() {
                        match want.last_mut() {
                            Some(s) if i - fluid[q - 1] - 1 < SEG_GAP => s[2] = i as u32 + 1,
                            _ => want.push([j as u32, i as u32, i as u32 + 1]),
                        }
                    }
                    let got: Vec<[u32; 3]> = segs
                        .plane(k)
                        .iter()
                        .filter(|s| s[0] == j as u32)
                        .copied()
                        .collect();
                    assert_eq!(got, want, "row {j} plane {k}");
                    let [lo, hi] = runs[j + lay.s[1] * k];
                    if let (Some(a), Some(b)) = (got.first(), got.last()) {
                        assert_eq!([a[1], b[2]], [lo, hi], "the run's ends");
                    }
                }
            }
            // In order, row by row.
            for k in 0..lay.s[2] {
                let p = segs.plane(k);
                assert!(p
                    .windows(2)
                    .all(|w| (w[0][0], w[0][2]) < (w[1][0], w[1][1])));
            }
        }
    }

    /// `zero_stale_segs` clears exactly the old segments' cells that the new ones miss.
    #[test]
    fn zero_stale_segs_clears_the_old_segments_off_the_new() {
        let mut rng = Rng(0x0123_4567_89ab_cdef);
        let lay = Layout::new([45, 4, 3]);
        let (row_len, rows) = (lay.s[0], lay.s[1]);
        let inside = |segs: &Segs, c: usize| {
            let (i, j, k) = (c % row_len, c / row_len % rows, c / (row_len * rows));
            let hit =
                |s: &&[u32; 3]| s[0] as usize == j && (s[1] as usize..s[2] as usize).contains(&i);
            segs.plane(k).iter().any(|s| hit(&s))
        };
        for _ in 0..100 {
            let (_, _, old) = random_segs(&mut rng, &lay);
            let (_, _, new) = random_segs(&mut rng, &lay);
            let mut v = vec![1u8; lay.len()];
            zero_stale_segs(&old, &new, row_len, rows, &mut v, 0);
            for (c, v) in v.iter().enumerate() {
                let want = u8::from(!inside(&old, c) || inside(&new, c));
                assert_eq!(*v, want, "cell {c}");
            }
        }
    }
}
