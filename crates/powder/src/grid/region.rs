//! Boxes of cells, and loops over the nodes of a box: the grids do their work only where
//! there is something to move (particles for the MAC grid, smog for the smog field).

use rayon::prelude::*;

/// A box of cells, `lo..hi` per axis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Region {
    pub lo: [usize; 3],
    pub hi: [usize; 3],
}

impl Region {
    pub fn is_empty(&self) -> bool {
        (0..3).any(|a| self.lo[a] >= self.hi[a])
    }

    /// The nodes of lattice `a` on the faces of the region's cells.
    pub fn faces(&self, a: usize) -> Region {
        let mut r = *self;
        if !r.is_empty() {
            r.hi[a] += 1;
        }
        r
    }

    /// Grown by `by` on every side, within `n` cells.
    pub fn grown(&self, by: usize, n: [usize; 3]) -> Region {
        Region {
            lo: [0, 1, 2].map(|a| self.lo[a].saturating_sub(by)),
            hi: [0, 1, 2].map(|a| (self.hi[a] + by).min(n[a])),
        }
    }
}

/// Calls `f(index, node, value)` on every node of `r` in a lattice of `dims`, in parallel
/// over z slabs (each node is written by one call, so the order does not matter).
pub fn for_each_in<T: Send>(
    data: &mut [T],
    dims: [usize; 3],
    r: Region,
    f: impl Fn(usize, [usize; 3], &mut T) + Sync,
) {
    for_each_run(data, dims, r, |_, _| (r.lo[0], r.hi[0]), f);
}

/// As `for_each_in`, but `f(index, node, row)` takes each row of `r` at once: `row[q]` is
/// the node `q` after `node` along x, at `index + q`.
pub fn for_each_row_in<T: Send>(
    data: &mut [T],
    dims: [usize; 3],
    r: Region,
    f: impl Fn(usize, [usize; 3], &mut [T]) + Sync,
) {
    for_each_run_row(data, dims, r, |_, _| (r.lo[0], r.hi[0]), f);
}

/// Calls `f(k, plane_a, plane_b, per_plane[k])` on each z plane `k` of `r` in two arrays
/// of the layout of `dims` (the whole plane, not only `r`'s part), in parallel: for passes
/// that batch their work across rows.
pub fn for_each_plane2<A: Send, B: Send, C: Send>(
    a: &mut [A],
    b: &mut [B],
    per_plane: &mut [C],
    dims: [usize; 3],
    r: Region,
    f: impl Fn(usize, &mut [A], &mut [B], &mut C) + Sync,
) {
    if r.is_empty() {
        return;
    }
    let slab = dims[0] * dims[1];
    let planes = r.lo[2] * slab..r.hi[2] * slab;
    a[planes.clone()]
        .par_chunks_mut(slab)
        .zip(b[planes].par_chunks_mut(slab))
        .zip(&mut per_plane[r.lo[2]..r.hi[2]])
        .enumerate()
        .for_each(|(dk, ((pa, pb), c))| f(r.lo[2] + dk, pa, pb, c));
}

/// As `for_each_in`, but in row `(j, k)` only `i` in `run(j, k)` (clipped to `r`).
fn for_each_run<T: Send>(
    data: &mut [T],
    dims: [usize; 3],
    r: Region,
    run: impl Fn(usize, usize) -> (usize, usize) + Sync,
    f: impl Fn(usize, [usize; 3], &mut T) + Sync,
) {
    for_each_run_row(data, dims, r, run, |idx, [i, j, k], row| {
        for (q, v) in row.iter_mut().enumerate() {
            f(idx + q, [i + q, j, k], v);
        }
    });
}

/// As `for_each_run`, but `f(index, node, run)` takes each row's run at once: `run[q]` is
/// the node `q` after `node` along x, at `index + q`.
fn for_each_run_row<T: Send>(
    data: &mut [T],
    dims: [usize; 3],
    r: Region,
    run: impl Fn(usize, usize) -> (usize, usize) + Sync,
    f: impl Fn(usize, [usize; 3], &mut [T]) + Sync,
) {
    let mut none = vec![(); data.len()];
    for_each_run_row2(data, &mut none, dims, r, run, |i, node, row, _| {
        f(i, node, row)
    });
}

/// As `for_each_run_row` on two arrays of the same layout at once.
fn for_each_run_row2<A: Send, B: Send>(
    a: &mut [A],
    b: &mut [B],
    dims: [usize; 3],
    r: Region,
    run: impl Fn(usize, usize) -> (usize, usize) + Sync,
    f: impl Fn(usize, [usize; 3], &mut [A], &mut [B]) + Sync,
) {
    if r.is_empty() {
        return;
    }
    let slab = dims[0] * dims[1];
    let planes = r.lo[2] * slab..r.hi[2] * slab;
    a[planes.clone()]
        .par_chunks_mut(slab)
        .zip(b[planes].par_chunks_mut(slab))
        .enumerate()
        .for_each(|(dk, (pa, pb))| {
            let k = r.lo[2] + dk;
            for j in r.lo[1]..r.hi[1] {
                let (lo, hi) = run(j, k);
                let (lo, hi) = (lo.max(r.lo[0]), hi.min(r.hi[0]));
                if lo < hi {
                    let l = lo + dims[0] * j;
                    let span = l..l + (hi - lo);
                    f(
                        l + k * slab,
                        [lo, j, k],
                        &mut pa[span.clone()],
                        &mut pb[span],
                    );
                }
            }
        });
}

/// The nodes of `r`, in parallel.
pub fn nodes_of(r: Region) -> impl ParallelIterator<Item = [usize; 3]> {
    nodes_in_runs(r, move |_, _| (r.lo[0], r.hi[0]))
}

/// As `nodes_of`, but in row `(j, k)` only `i` in `run(j, k)` (clipped to `r`).
fn nodes_in_runs(
    r: Region,
    run: impl Fn(usize, usize) -> (usize, usize) + Sync + Send + Copy,
) -> impl ParallelIterator<Item = [usize; 3]> {
    let (lo, hi) = (r.lo, r.hi);
    let ks = if r.is_empty() { 0..0 } else { lo[2]..hi[2] };
    ks.into_par_iter().flat_map_iter(move |k| {
        (lo[1]..hi[1]).flat_map(move |j| {
            let (a, b) = run(j, k);
            (a.max(lo[0])..b.min(hi[0])).map(move |i| [i, j, k])
        })
    })
}

impl Region {
    /// The whole grid of `n` cells.
    pub fn all(n: [usize; 3]) -> Region {
        Region { lo: [0; 3], hi: n }
    }

    /// The smallest box holding both.
    pub fn union(&self, o: &Region) -> Region {
        if self.is_empty() {
            return *o;
        }
        if o.is_empty() {
            return *self;
        }
        Region {
            lo: [0, 1, 2].map(|a| self.lo[a].min(o.lo[a])),
            hi: [0, 1, 2].map(|a| self.hi[a].max(o.hi[a])),
        }
    }

    /// Slabs `lo[2]..hi[2]` (empty for an empty region).
    pub fn slabs(&self) -> std::ops::Range<usize> {
        if self.is_empty() {
            0..0
        } else {
            self.lo[2]..self.hi[2]
        }
    }
}

/// Per row of cells (fixed `j, k`), the run of `i` that some work covers: a sparse set
/// tighter than a box, for loops that skip everything else.
#[derive(Clone, Debug, Default)]
pub struct RowSpans {
    n: [usize; 3],
    /// `[lo, hi)` per row `j + n_y k`; `lo == hi` for none.
    rows: Vec<[u32; 2]>,
}

impl RowSpans {
    pub fn new(n: [usize; 3]) -> Self {
        Self {
            n,
            rows: vec![[0, 0]; n[1] * n[2]],
        }
    }

    /// Spans of the cells within one cell (26 neighbours) of a `true` cell of `mask`,
    /// looking only inside `r` (which must hold every `true` cell).
    pub fn dilated(&mut self, mask: &[bool], r: Region) {
        let mut exact = RowSpans::new(self.n);
        exact.exact_where(r, |c| mask[c]);
        self.dilate_from(&exact);
    }

    /// The run of row `(j, k)` of lattice `a` (`None`: cells): on a face lattice, the
    /// faces of the runs of the cells either side, so that every face a covered cell
    /// reads is covered too.
    #[inline]
    pub fn row(&self, lattice: Option<usize>, j: usize, k: usize) -> (usize, usize) {
        let n = self.n;
        let get = |j: usize, k: usize| -> [u32; 2] {
            if j < n[1] && k < n[2] {
                self.rows[j + n[1] * k]
            } else {
                [0, 0]
            }
        };
        let union = |a: [u32; 2], b: [u32; 2]| -> [u32; 2] {
            match (a[0] < a[1], b[0] < b[1]) {
                (true, true) => [a[0].min(b[0]), a[1].max(b[1])],
                (true, false) => a,
                (false, _) => b,
            }
        };
        let s = match lattice {
            None => get(j, k),
            Some(0) => {
                let s = get(j, k);
                if s[0] < s[1] {
                    [s[0], s[1] + 1]
                } else {
                    s
                }
            }
            Some(1) => union(get(j, k), if j > 0 { get(j - 1, k) } else { [0, 0] }),
            Some(_) => union(get(j, k), if k > 0 { get(j, k - 1) } else { [0, 0] }),
        };
        (s[0] as usize, s[1] as usize)
    }

    /// As `for_each_in` on lattice `lattice` (`None`: cells) of dims `dims`, but within
    /// `r` only the runs of each row.
    pub fn for_each<T: Send>(
        &self,
        data: &mut [T],
        lattice: Option<usize>,
        dims: [usize; 3],
        r: Region,
        f: impl Fn(usize, [usize; 3], &mut T) + Sync,
    ) {
        for_each_run(data, dims, r, |j, k| self.row(lattice, j, k), f);
    }

    /// As `for_each`, but `f(index, node, run)` takes each row's run at once (`run[q]` is
    /// the node `q` after `node` along x): for kernels that find neighbours by offsets.
    pub fn for_each_row<T: Send>(
        &self,
        data: &mut [T],
        lattice: Option<usize>,
        dims: [usize; 3],
        r: Region,
        f: impl Fn(usize, [usize; 3], &mut [T]) + Sync,
    ) {
        for_each_run_row(data, dims, r, |j, k| self.row(lattice, j, k), f);
    }

    /// As [`RowSpans::for_each_row`] on two arrays of the same layout at once.
    pub fn for_each_row2<A: Send, B: Send>(
        &self,
        a: &mut [A],
        b: &mut [B],
        lattice: Option<usize>,
        dims: [usize; 3],
        r: Region,
        f: impl Fn(usize, [usize; 3], &mut [A], &mut [B]) + Sync,
    ) {
        for_each_run_row2(a, b, dims, r, |j, k| self.row(lattice, j, k), f);
    }

    /// The nodes of `r` on lattice `lattice` within the runs, in parallel.
    pub fn nodes(
        &self,
        lattice: Option<usize>,
        r: Region,
    ) -> impl ParallelIterator<Item = [usize; 3]> + '_ {
        nodes_in_runs(r, move |j, k| self.row(lattice, j, k))
    }
}

impl RowSpans {
    /// Exact runs of the cells of `r` where `is(cell index)`: per row, from the first such
    /// cell to the last (rows outside `r` have none).
    pub fn exact_where(&mut self, r: Region, is: impl Fn(usize) -> bool + Sync) {
        self.exact_rows(r, |_| false, is);
    }

    /// As [`RowSpans::exact_where`] on the cells that hold a particle, from `cell_start`
    /// of `transfer::sort_by_cell` (cell `c` holds `cell_start[c]..cell_start[c + 1]`): a
    /// row of `r` without particles is passed over in one test.
    pub fn exact_occupied(&mut self, r: Region, cell_start: &[u32]) {
        self.exact_rows(
            r,
            |base| cell_start[base + r.hi[0]] == cell_start[base + r.lo[0]],
            |c| cell_start[c + 1] > cell_start[c],
        );
    }

    /// `exact_where`, passing over the rows (by their first cell's index) that `empty` rules
    /// out at once.
    fn exact_rows(
        &mut self,
        r: Region,
        empty: impl Fn(usize) -> bool + Sync,
        is: impl Fn(usize) -> bool + Sync,
    ) {
        let n = self.n;
        let (nx, ny) = (n[0], n[1]);
        self.rows.par_iter_mut().for_each(|s| *s = [0, 0]);
        if r.is_empty() {
            return;
        }
        self.rows[r.lo[2] * ny..r.hi[2] * ny]
            .par_chunks_mut(ny)
            .enumerate()
            .for_each(|(dk, rows)| {
                let k = r.lo[2] + dk;
                for j in r.lo[1]..r.hi[1] {
                    let base = nx * (j + ny * k);
                    if empty(base) {
                        continue;
                    }
                    if let Some(lo) = (r.lo[0]..r.hi[0]).find(|&i| is(base + i)) {
                        let hi = (lo..r.hi[0]).rev().find(|&i| is(base + i)).unwrap() + 1;
                        rows[j] = [lo as u32, hi as u32];
                    }
                }
            });
    }

    /// The runs of `src` grown to every cell within one cell (26 neighbours) of a covered
    /// one.
    pub fn dilate_from(&mut self, src: &RowSpans) {
        let n = self.n;
        let ny = n[1];
        let exact = &src.rows;
        self.rows
            .par_chunks_mut(ny)
            .enumerate()
            .for_each(|(k, rows)| {
                for (j, out) in rows.iter_mut().enumerate() {
                    let (mut lo, mut hi) = (u32::MAX, 0u32);
                    for kk in k.saturating_sub(1)..(k + 2).min(n[2]) {
                        for jj in j.saturating_sub(1)..(j + 2).min(ny) {
                            let [l, h] = exact[jj + ny * kk];
                            if l < h {
                                lo = lo.min(l);
                                hi = hi.max(h);
                            }
                        }
                    }
                    *out = if lo < hi {
                        [lo.saturating_sub(1), (hi + 1).min(n[0] as u32)]
                    } else {
                        [0, 0]
                    };
                }
            });
    }

    /// Copies the runs of `src` (of the same grid) without allocating.
    pub fn copy_from(&mut self, src: &RowSpans) {
        self.rows.copy_from_slice(&src.rows);
    }

    /// The run `[lo, hi)` of each row `j + n_y k` of cells, for passes that find the runs
    /// of several sets at once (`grid::label_cells`).
    pub(crate) fn rows_mut(&mut self) -> &mut [[u32; 2]] {
        &mut self.rows
    }

    /// The covered cells in increasing index order (one thread).
    pub fn cells(&self) -> impl Iterator<Item = usize> + '_ {
        let (nx, ny) = (self.n[0], self.n[1]);
        self.rows
            .iter()
            .enumerate()
            .flat_map(move |(r, &[lo, hi])| {
                let base = nx * (r % ny) + nx * ny * (r / ny);
                (lo as usize..hi as usize).map(move |i| base + i)
            })
    }

    /// The runs as `(index of the first cell, cells)`, in parallel and in no set order: for
    /// reductions whose result does not depend on it (a largest value, a count).
    pub fn par_runs(&self) -> impl ParallelIterator<Item = (usize, usize)> + '_ {
        let nx = self.n[0];
        self.rows
            .par_iter()
            .enumerate()
            .filter(|(_, s)| s[0] < s[1])
            .map(move |(r, &[lo, hi])| (nx * r + lo as usize, (hi - lo) as usize))
    }

    /// Calls `f(cell index, value)` on the covered cells of `data` (a cell array), in
    /// parallel over z slabs.
    pub fn for_each_cell<T: Send>(&self, data: &mut [T], f: impl Fn(usize, &mut T) + Sync) {
        let mut none = vec![(); data.len()];
        self.for_each_cell2(data, &mut none, |c, a, _| f(c, a));
    }

    /// As [`RowSpans::for_each_cell`] on two cell arrays at once.
    pub fn for_each_cell2<A: Send, B: Send>(
        &self,
        a: &mut [A],
        b: &mut [B],
        f: impl Fn(usize, &mut A, &mut B) + Sync,
    ) {
        self.for_each_cell_row2(a, b, |c, _, ra, rb| {
            for (q, (va, vb)) in ra.iter_mut().zip(rb).enumerate() {
                f(c + q, va, vb);
            }
        });
    }

    /// As [`RowSpans::for_each_cell2`], but `f(index, cell, run_a, run_b)` takes each
    /// row's run at once (`run_a[q]` is the cell `q` after `cell` along x, at `index + q`):
    /// for kernels that find neighbours by offsets.
    pub fn for_each_cell_row2<A: Send, B: Send>(
        &self,
        a: &mut [A],
        b: &mut [B],
        f: impl Fn(usize, [usize; 3], &mut [A], &mut [B]) + Sync,
    ) {
        self.for_each_cell_row_n(a, [b], |c, ijk, ra, [rb]| f(c, ijk, ra, rb));
    }

    /// As [`RowSpans::for_each_cell_row2`] with `N` cell arrays in place of `b`, each cut to
    /// the run as `a` is (a field stored by component).
    pub fn for_each_cell_row_n<A: Send, B: Send, const N: usize>(
        &self,
        a: &mut [A],
        b: [&mut [B]; N],
        f: impl Fn(usize, [usize; 3], &mut [A], [&mut [B]; N]) + Sync,
    ) {
        let (nx, ny) = (self.n[0], self.n[1]);
        // Each array's planes, side by side (as far as all of them reach, as `zip` would).
        let mut chunks = b.map(|b| b.chunks_mut(nx * ny));
        let planes: Vec<[&mut [B]; N]> = std::iter::from_fn(|| {
            let plane = chunks.each_mut().map(Iterator::next);
            plane
                .iter()
                .all(Option::is_some)
                .then(|| plane.map(Option::unwrap))
        })
        .collect();
        a.par_chunks_mut(nx * ny)
            .zip(planes)
            .zip(self.rows.par_chunks(ny))
            .enumerate()
            .for_each(|(k, ((pa, mut pb), rows))| {
                for (j, &[lo, hi]) in rows.iter().enumerate() {
                    let (l, h) = (nx * j + lo as usize, nx * j + hi as usize);
                    if l < h {
                        let rb = pb.each_mut().map(|p| &mut p[l..h]);
                        f(l + nx * ny * k, [lo as usize, j, k], &mut pa[l..h], rb);
                    }
                }
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `par_runs` covers the cells `cells` does, each once.
    #[test]
    fn the_parallel_runs_are_the_cells() {
        let n = [9, 7, 6];
        let mut spans = RowSpans::new(n);
        spans.exact_where(Region::all(n), |c| c % 7 == 3 || c % 11 == 0);
        let mut from_runs: Vec<usize> = spans.par_runs().flat_map(|(c, m)| c..c + m).collect();
        from_runs.sort_unstable();
        let cells: Vec<usize> = spans.cells().collect();
        assert!(cells.len() > 100);
        assert_eq!(from_runs, cells);
    }

    /// Every cell next to a marked one is in its row's run, and every face of a covered
    /// cell is in the run of its face row.
    #[test]
    fn dilated_runs_cover_the_neighbours_and_their_faces() {
        let n = [9, 7, 6];
        let lin = |c: [usize; 3]| c[0] + n[0] * (c[1] + n[1] * c[2]);
        let mut mask = vec![false; n[0] * n[1] * n[2]];
        for c in [[0, 0, 0], [4, 3, 2], [8, 6, 5], [2, 6, 0]] {
            mask[lin(c)] = true;
        }
        let mut spans = RowSpans::new(n);
        spans.dilated(&mask, Region::all(n));
        let inside = |l: Option<usize>, c: [usize; 3]| {
            let (lo, hi) = spans.row(l, c[1], c[2]);
            (lo..hi).contains(&c[0])
        };
        let mut covered = 0;
        for c in nodes_of(Region::all(n)).collect::<Vec<_>>() {
            let near = (0..mask.len()).any(|q| {
                let m = [q % n[0], (q / n[0]) % n[1], q / (n[0] * n[1])];
                mask[q] && (0..3).all(|d| m[d].abs_diff(c[d]) <= 1)
            });
            if near {
                assert!(
                    inside(None, c),
                    "cell {c:?} next to a marked cell is not covered"
                );
            }
            if inside(None, c) {
                covered += 1;
                for a in 0..3 {
                    let mut hi = c;
                    hi[a] += 1;
                    assert!(inside(Some(a), c) && inside(Some(a), hi), "faces of {c:?}");
                }
            }
        }
        // Tighter than the box: four marks cover far fewer than all 378 cells.
        assert!(covered < 200, "{covered}");
    }
}
