//! Sealed Fluid components: 6-connected groups of Fluid cells with no Air neighbour.
//!
//! On such a component every row of `A` sums to zero, so `A` is singular there (pure
//! Neumann) with the constant as null vector, and `A x = b` is solvable only when `b` has
//! zero mean over it. The solver projects that mean out of `b`, the start guess and every
//! preconditioned residual, so CG runs in the range of `A` and returns the zero-mean solution.
//!
//! Labelling works on x-runs of Fluid cells (far fewer than cells): runs are found per row
//! in parallel, then a sequential union-find joins runs that overlap the row below (`j - 1`)
//! or behind (`k - 1`). Only runs with no Air neighbour ("quiet") can be sealed, and they are
//! few, so only they are joined: a group of them is open when one overlaps a run with Air.

use crate::grid::{
    Box3, Layout, Span, SyncPtr, AIR_BIT, FLUID_BIT, ROW_AIR, ROW_FLUID, ROW_ONE_RUN,
};
use crate::union_find::union;
use rayon::prelude::*;

#[derive(Clone, Copy, Default)]
struct Run {
    /// Padded index of the first cell.
    start: u32,
    len: u32,
    /// Padded `i` of the first cell.
    i0: u32,
    air: bool,
}

#[derive(Default)]
pub(crate) struct Components {
    row_start: Vec<u32>,
    runs: Vec<Run>,
    /// Per row of the box: it has a run with no Air neighbour.
    quiet: Vec<bool>,
    parent: Vec<u32>,
    /// Per run: quiet, and overlaps a run with Air in a neighbouring row.
    marked: Vec<bool>,
    /// The quiet runs, in order.
    quiet_runs: Vec<u32>,
    open: Vec<bool>,
    /// Sealed component of each root run (`u32::MAX`: open or not a root).
    comp: Vec<u32>,
    /// Runs of the sealed components, grouped: component `c` owns
    /// `sealed_runs[sealed_start[c]..sealed_start[c + 1]]`.
    sealed_runs: Vec<u32>,
    sealed_start: Vec<u32>,
    sealed_cells: Vec<f64>,
    /// Work items of [`Components::project`]: `(component, first, end)` into `sealed_runs`,
    /// at most `ITEM_RUNS` runs each, in component order. Fixed by the labels alone, so the
    /// sums do not depend on the thread count.
    items: Vec<(u32, u32, u32)>,
    item_sums: Vec<f64>,
    means: Vec<f64>,
}

const ITEM_RUNS: u32 = 64;

/// `f(first, len, air)` for each maximal run of Fluid cells of `codes` (offsets into it).
#[inline]
fn for_runs(codes: &[u8], mut f: impl FnMut(usize, usize, bool)) {
    let mut i = 0;
    while i < codes.len() {
        if codes[i] & FLUID_BIT == 0 {
            i += 1;
            continue;
        }
        let (first, mut air) = (i, false);
        while i < codes.len() && codes[i] & FLUID_BIT != 0 {
            air |= codes[i] & AIR_BIT != 0;
            i += 1;
        }
        f(first, i - first, air);
    }
}

impl Components {
    /// Number of sealed components found by the last [`Components::analyze`].
    pub fn sealed(&self) -> usize {
        self.sealed_cells.len()
    }

    /// Finds the sealed components among the Fluid cells in `bx`, from the codes of
    /// [`crate::grid::diag_codes`] and its summary of each padded row (`rows`).
    /// Only the runs of `sp` are scanned (they hold every Fluid cell).
    pub fn analyze(&mut self, lay: &Layout, bx: &Box3, codes: &[u8], rows: &[u8], sp: &Span) {
        let (s1, sy, sz) = (lay.s[1], lay.sy(), lay.sz());
        let nj = bx.hi[1] + 1 - bx.lo[1];
        let nk = bx.hi[2] + 1 - bx.lo[2];
        let nrows = nj * nk;
        let par = lay.par(bx.cells());
        // Row `jj + nj d` of the box: its summary, and its base index and range of codes.
        let summary = |jj: usize, d: usize| rows[bx.lo[1] + jj + s1 * (bx.lo[2] + d)];
        let range = |jj: usize, d: usize| {
            let (j, k) = (bx.lo[1] + jj, bx.lo[2] + d);
            let base = sy * j + sz * k;
            let (i0, n) = sp.row(j, k).expect("a row with Fluid cells has a run");
            (base, i0, &codes[base + i0..base + i0 + n])
        };

        // Runs per row, and whether the row has a quiet run (no Air neighbour): only quiet
        // runs can be sealed.
        self.row_start.clear();
        self.row_start.resize(nrows + 1, 0);
        self.quiet.clear();
        self.quiet.resize(nrows, false);
        let count = |(d, (n, q)): (usize, (&mut [u32], &mut [bool]))| {
            for (jj, (n, q)) in n.iter_mut().zip(q).enumerate() {
                let s = summary(jj, d);
                if s & ROW_FLUID == 0 {
                    continue;
                }
                if s & ROW_ONE_RUN != 0 {
                    *n = 1;
                    *q = s & ROW_AIR == 0;
                } else {
                    for_runs(range(jj, d).2, |_, _, air| {
                        *n += 1;
                        *q |= !air;
                    });
                }
            }
        };
        let (counts, quiet) = (&mut self.row_start[1..], &mut self.quiet[..]);
        if par {
            counts
                .par_chunks_mut(nj)
                .zip(quiet.par_chunks_mut(nj))
                .enumerate()
                .for_each(count);
        } else {
            counts
                .chunks_mut(nj)
                .zip(quiet.chunks_mut(nj))
                .enumerate()
                .for_each(count);
        }
        self.sealed_cells.clear();
        self.sealed_start.clear();
        self.sealed_runs.clear();
        self.items.clear();
        if !self.quiet.contains(&true) {
            return;
        }
        for r in 0..nrows {
            self.row_start[r + 1] += self.row_start[r];
        }

        // Place the runs of the rows that the joins below read: the quiet rows and their
        // neighbours. The others keep their numbers but are never read.
        let total = self.row_start[nrows] as usize;
        self.runs.clear();
        self.runs.resize(total, Run::default());
        let rp = SyncPtr::new(&mut self.runs);
        let (row_start, quiet) = (&self.row_start, &self.quiet);
        let fill = |d: usize| {
            for jj in 0..nj {
                let r = jj + nj * d;
                let near = quiet[r]
                    || (jj > 0 && quiet[r - 1])
                    || (jj + 1 < nj && quiet[r + 1])
                    || (d > 0 && quiet[r - nj])
                    || (d + 1 < nk && quiet[r + nj]);
                if !near || row_start[r] == row_start[r + 1] {
                    continue;
                }
                let (base, i0, c) = range(jj, d);
                let mut at = row_start[r] as usize;
                let single = row_start[r + 1] as usize == at + 1;
                let mut put = |first: usize, len: usize, air: bool| {
                    // SAFETY: row `r` writes only `runs[row_start[r]..row_start[r + 1]]`.
                    unsafe {
                        *rp.get().add(at) = Run {
                            start: (base + i0 + first) as u32,
                            len: len as u32,
                            i0: (i0 + first) as u32,
                            air,
                        };
                    }
                    at += 1;
                };
                if single {
                    // One run: the whole range, with Air unless the row is quiet.
                    put(0, c.len(), !quiet[r]);
                } else {
                    for_runs(c, put);
                }
            }
        };
        if par {
            (0..nk).into_par_iter().for_each(fill);
        } else {
            (0..nk).for_each(fill);
        }

        // Join overlapping quiet runs of neighbouring rows (`j - 1`, `k - 1`), and mark the
        // quiet runs that overlap a run with Air. A sealed component is a group of quiet
        // runs joined this way with no mark: the rest are open, and need no joining.
        self.parent.clear();
        self.parent.extend(0..total as u32);
        self.marked.clear();
        self.marked.resize(total, false);
        let (runs, parent, marked, rs) = (
            &self.runs,
            &mut self.parent,
            &mut self.marked,
            &self.row_start,
        );
        let mut join = |a: usize, b: usize| {
            if !(quiet[a] || quiet[b]) {
                return;
            }
            let (mut p, pe) = (rs[a] as usize, rs[a + 1] as usize);
            let (mut q, qe) = (rs[b] as usize, rs[b + 1] as usize);
            while p < pe && q < qe {
                let (ra, rb) = (runs[p], runs[q]);
                let (ea, eb) = (ra.i0 + ra.len, rb.i0 + rb.len);
                if ra.i0 < eb && rb.i0 < ea {
                    match (ra.air, rb.air) {
                        (false, false) => union(parent, p as u32, q as u32),
                        (false, true) => marked[p] = true,
                        (true, false) => marked[q] = true,
                        (true, true) => {}
                    }
                }
                if ea <= eb {
                    p += 1;
                } else {
                    q += 1;
                }
            }
        };
        for d in 0..nk {
            for jj in 0..nj {
                let r = jj + nj * d;
                if jj > 0 {
                    join(r, r - 1);
                }
                if d > 0 {
                    join(r, r - nj);
                }
            }
        }
        self.quiet_runs.clear();
        for r in (0..nrows).filter(|&r| quiet[r]) {
            let runs = rs[r]..rs[r + 1];
            self.quiet_runs
                .extend(runs.filter(|&p| !self.runs[p as usize].air));
        }

        // Open flags per root of quiet runs: open when one of the group is marked.
        self.open.clear();
        self.open.resize(total, false);
        for &r in &self.quiet_runs {
            let r = r as usize;
            // Parents have smaller indices (see `union`) and are quiet too, so in index order
            // this flattens every quiet run onto its root.
            let p = self.parent[r] as usize;
            self.parent[r] = self.parent[p];
            self.open[self.parent[r] as usize] |= self.marked[r];
        }
        if self
            .quiet_runs
            .iter()
            .all(|&r| self.open[self.parent[r as usize] as usize])
        {
            return;
        }
        // Sealed roots get component numbers in run order.
        self.comp.clear();
        self.comp.resize(total, u32::MAX);
        for &r in &self.quiet_runs {
            let root = self.parent[r as usize] as usize;
            if !self.open[root] && self.comp[root] == u32::MAX {
                self.comp[root] = self.sealed_cells.len() as u32;
                self.sealed_cells.push(0.0);
            }
        }
        let nc = self.sealed_cells.len();
        self.sealed_start.resize(nc + 1, 0);
        for &r in &self.quiet_runs {
            let c = self.comp[self.parent[r as usize] as usize];
            if c != u32::MAX {
                self.sealed_start[c as usize + 1] += 1;
                self.sealed_cells[c as usize] += self.runs[r as usize].len as f64;
            }
        }
        for c in 0..nc {
            self.sealed_start[c + 1] += self.sealed_start[c];
        }
        self.sealed_runs.resize(self.sealed_start[nc] as usize, 0);
        // Reuse `means` as the fill cursor of each component.
        self.means.clear();
        self.means
            .extend(self.sealed_start[..nc].iter().map(|&s| s as f64));
        for &r in &self.quiet_runs {
            let c = self.comp[self.parent[r as usize] as usize];
            if c != u32::MAX {
                let at = self.means[c as usize] as usize;
                self.sealed_runs[at] = r;
                self.means[c as usize] += 1.0;
            }
        }
        for c in 0..nc {
            let (mut a, end) = (self.sealed_start[c], self.sealed_start[c + 1]);
            while a < end {
                let b = (a + ITEM_RUNS).min(end);
                self.items.push((c as u32, a, b));
                a = b;
            }
        }
    }

    /// Subtracts from `v` its mean over each sealed component.
    pub fn project(&mut self, v: &mut [f64]) {
        let nc = self.sealed();
        if nc == 0 {
            return;
        }
        let (runs, sr) = (&self.runs, &self.sealed_runs);
        let run = |r: u32| {
            let run = runs[r as usize];
            run.start as usize..(run.start + run.len) as usize
        };
        let vr: &[f64] = v;
        self.items
            .par_iter()
            .map(|&(_, a, b)| {
                sr[a as usize..b as usize]
                    .iter()
                    .map(|&r| vr[run(r)].iter().sum::<f64>())
                    .sum::<f64>()
            })
            .collect_into_vec(&mut self.item_sums);
        // Items are in component order: add each component's partial sums in that order.
        self.means.clear();
        self.means.resize(nc, 0.0);
        for (&(c, _, _), s) in self.items.iter().zip(&self.item_sums) {
            self.means[c as usize] += s;
        }
        for (m, n) in self.means.iter_mut().zip(&self.sealed_cells) {
            *m /= n;
        }
        let means = &self.means;
        let vp = SyncPtr::new(v);
        self.items.par_iter().for_each(|&(c, a, b)| {
            let m = means[c as usize];
            for &r in &sr[a as usize..b as usize] {
                let cells = run(r);
                // SAFETY: runs are disjoint and each belongs to one item.
                let s = unsafe {
                    std::slice::from_raw_parts_mut(vp.get().add(cells.start), cells.len())
                };
                s.iter_mut().for_each(|x| *x -= m);
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid;
    use crate::test_rng::Rng;
    use crate::Cell;

    /// Sealed components by a flood fill over cells: each as its sorted padded cell indices,
    /// in the order of their first cell.
    fn flood(lay: &Layout, labels: &[Cell]) -> Vec<Vec<usize>> {
        let (sy, sz) = (lay.sy(), lay.sz());
        let mut seen = vec![false; lay.len()];
        let mut out = Vec::new();
        for c in 0..lay.len() {
            if labels[c] != Cell::Fluid || seen[c] {
                continue;
            }
            let (mut stack, mut cells, mut air) = (vec![c], Vec::new(), false);
            seen[c] = true;
            while let Some(c) = stack.pop() {
                cells.push(c);
                for n in [c - 1, c + 1, c - sy, c + sy, c - sz, c + sz] {
                    match labels[n] {
                        Cell::Air => air = true,
                        Cell::Fluid if !seen[n] => {
                            seen[n] = true;
                            stack.push(n);
                        }
                        _ => {}
                    }
                }
            }
            if !air {
                cells.sort_unstable();
                out.push(cells);
            }
        }
        out
    }

    /// The sealed components, their cell counts and order match a flood fill, with few or
    /// many quiet runs, one-run rows and rows of several runs.
    #[test]
    fn sealed_components_match_a_flood_fill() {
        let mut rng = Rng(0x3c6e_f372_fe94_f82b);
        let mut comps = Components::default();
        for dims in [[9, 7, 6], [16, 5, 8], [3, 4, 2], [40, 6, 5]] {
            for (fluid, air) in [(60, 1), (85, 0), (50, 10), (97, 1), (30, 0)] {
                let lay = Layout::new(dims);
                let cells: Vec<Cell> = (0..dims.iter().product())
                    .map(|_| match rng.next() % 100 {
                        r if r < fluid => Cell::Fluid,
                        r if r < fluid + air => Cell::Air,
                        _ => Cell::Solid,
                    })
                    .collect();
                let boundary = [Cell::Solid; 6];
                let (labels, runs, found) = grid::whole_labels(&lay, &boundary, &cells);
                let Some(bx) = found else {
                    continue;
                };
                let sp = Span::new(&lay, bx.grow(2, &lay), &runs);
                let mut codes = vec![0xffu8; lay.len()];
                let mut rows = vec![0xffu8; lay.s[1] * lay.s[2]];
                grid::diag_codes(&lay, &labels, &sp, &mut codes, &mut rows);
                comps.analyze(&lay, &bx, &codes, &rows, &sp);
                let want = flood(&lay, &labels);
                let got: Vec<Vec<usize>> = (0..comps.sealed())
                    .map(|c| {
                        let rs = comps.sealed_start[c] as usize..comps.sealed_start[c + 1] as usize;
                        let mut cells: Vec<usize> = comps.sealed_runs[rs]
                            .iter()
                            .flat_map(|&r| {
                                let r = comps.runs[r as usize];
                                r.start as usize..(r.start + r.len) as usize
                            })
                            .collect();
                        cells.sort_unstable();
                        cells
                    })
                    .collect();
                assert_eq!(got, want, "{dims:?} {fluid}% {air}%");
                for (c, cells) in want.iter().enumerate() {
                    assert_eq!(comps.sealed_cells[c], cells.len() as f64);
                }
            }
        }
    }
}
