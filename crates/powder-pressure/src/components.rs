//! Sealed Fluid components: 6-connected groups of Fluid cells with no Air neighbour.
//!
//! On such a component every row of `A` sums to zero, so `A` is singular there (pure
//! Neumann) with the constant as null vector, and `A x = b` is solvable only when `b` has
//! zero mean over it. The solver projects that mean out of `b`, the start guess and every
//! preconditioned residual, so CG runs in the range of `A` and returns the zero-mean solution.
//!
//! Labelling works on x-runs of Fluid cells (far fewer than cells): runs are found per row
//! in parallel, then a sequential union-find joins runs that overlap the row below (`j - 1`)
//! or behind (`k - 1`).

use crate::grid::{Box3, Layout, Span, SyncPtr, AIR_BIT, FLUID_BIT};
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
    parent: Vec<u32>,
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

fn find(parent: &mut [u32], mut a: u32) -> u32 {
    while parent[a as usize] != a {
        // Path halving.
        let g = parent[parent[a as usize] as usize];
        parent[a as usize] = g;
        a = g;
    }
    a
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    // The smaller index becomes the root: the result does not depend on merge order.
    if ra < rb {
        parent[rb as usize] = ra;
    } else if rb < ra {
        parent[ra as usize] = rb;
    }
}

impl Components {
    /// Number of sealed components found by the last [`Components::analyze`].
    pub fn sealed(&self) -> usize {
        self.sealed_cells.len()
    }

    /// Finds the sealed components among the Fluid cells in `bx` (codes from
    /// [`crate::grid::diag_codes`]).
    /// Only the runs of `sp` are scanned (they hold every Fluid cell).
    pub fn analyze(&mut self, lay: &Layout, bx: &Box3, codes: &[u8], sp: &Span) {
        let (sy, sz) = (lay.sy(), lay.sz());
        let nj = bx.hi[1] + 1 - bx.lo[1];
        let nk = bx.hi[2] + 1 - bx.lo[2];
        let nrows = nj * nk;
        let row_base = |r: usize| sy * (bx.lo[1] + r % nj) + sz * (bx.lo[2] + r / nj);
        // The row's run as an inclusive range (empty: `1..=0`).
        let range = |r: usize| match sp.row(bx.lo[1] + r % nj, bx.lo[2] + r / nj) {
            Some((i0, n)) => (i0, i0 + n - 1),
            None => (1, 0),
        };
        let fluid = |c: usize| codes[c] & FLUID_BIT != 0;

        // Count runs per row, then place them.
        self.row_start.clear();
        self.row_start.resize(nrows + 1, 0);
        let par = lay.par(bx.cells());
        let count = |(r, n): (usize, &mut u32)| {
            let base = row_base(r);
            let (i0, i1) = range(r);
            if i0 > i1 {
                *n = 0;
                return;
            }
            // The range starts on a Fluid cell: one run, and one more at every cell that is
            // Fluid after one that is not (a sum that vectorises, unlike a scan with state).
            let row = &codes[base + i0..=base + i1];
            let f = |c: u8| ((c & FLUID_BIT) >> 4) as u32;
            *n = 1 + row[1..]
                .iter()
                .zip(row)
                .map(|(&c, &p)| f(c) & (1 - f(p)))
                .sum::<u32>();
        };
        if par {
            self.row_start[1..]
                .par_iter_mut()
                .enumerate()
                .for_each(count);
        } else {
            self.row_start[1..].iter_mut().enumerate().for_each(count);
        }
        for r in 0..nrows {
            self.row_start[r + 1] += self.row_start[r];
        }
        let total = self.row_start[nrows] as usize;
        self.runs.clear();
        self.runs.resize(total, Run::default());
        let rp = SyncPtr::new(&mut self.runs);
        let row_start = &self.row_start;
        let fill = |r: usize| {
            let base = row_base(r);
            let (i0, i1) = range(r);
            let mut at = row_start[r] as usize;
            if row_start[r + 1] as usize == at + 1 {
                // One run: the whole range, which starts and ends on Fluid cells.
                let air = codes[base + i0..=base + i1].iter().fold(0, |a, &c| a | c) & AIR_BIT != 0;
                // SAFETY: row `r` writes only `runs[row_start[r]..row_start[r + 1]]`.
                unsafe {
                    *rp.get().add(at) = Run {
                        start: (base + i0) as u32,
                        len: (i1 + 1 - i0) as u32,
                        i0: i0 as u32,
                        air,
                    };
                }
                return;
            }
            let mut i = i0;
            while i <= i1 {
                if !fluid(base + i) {
                    i += 1;
                    continue;
                }
                let first = i;
                let mut air = false;
                while i <= i1 && fluid(base + i) {
                    air |= codes[base + i] & AIR_BIT != 0;
                    i += 1;
                }
                // SAFETY: row `r` writes only `runs[row_start[r]..row_start[r + 1]]`.
                unsafe {
                    *rp.get().add(at) = Run {
                        start: (base + first) as u32,
                        len: (i - first) as u32,
                        i0: first as u32,
                        air,
                    };
                }
                at += 1;
            }
        };
        if par {
            (0..nrows).into_par_iter().for_each(fill);
        } else {
            (0..nrows).for_each(fill);
        }

        // Join overlapping runs of neighbouring rows.
        self.parent.clear();
        self.parent.extend(0..total as u32);
        let (runs, parent, rs) = (&self.runs, &mut self.parent, &self.row_start);
        let join = |parent: &mut [u32], a: usize, b: usize| {
            let (mut p, pe) = (rs[a] as usize, rs[a + 1] as usize);
            let (mut q, qe) = (rs[b] as usize, rs[b + 1] as usize);
            while p < pe && q < qe {
                let (ra, rb) = (runs[p], runs[q]);
                let (ea, eb) = (ra.i0 + ra.len, rb.i0 + rb.len);
                if ra.i0 < eb && rb.i0 < ea {
                    union(parent, p as u32, q as u32);
                }
                if ea <= eb {
                    p += 1;
                } else {
                    q += 1;
                }
            }
        };
        for r in 0..nrows {
            if r % nj > 0 {
                join(parent, r, r - 1);
            }
            if r >= nj {
                join(parent, r, r - nj);
            }
        }

        // Open flags per root; sealed roots get component numbers in run order.
        self.open.clear();
        self.open.resize(total, false);
        for r in 0..total {
            // Parents have smaller indices (see `union`), so in index order this flattens
            // every run onto its root.
            let p = self.parent[r] as usize;
            self.parent[r] = self.parent[p];
            self.open[self.parent[r] as usize] |= self.runs[r].air;
        }
        self.sealed_cells.clear();
        self.sealed_start.clear();
        self.sealed_runs.clear();
        if (0..total).all(|r| self.open[self.parent[r] as usize]) {
            return;
        }
        self.comp.clear();
        self.comp.resize(total, u32::MAX);
        for r in 0..total {
            let root = self.parent[r] as usize;
            if !self.open[root] && self.comp[root] == u32::MAX {
                self.comp[root] = self.sealed_cells.len() as u32;
                self.sealed_cells.push(0.0);
            }
        }
        let nc = self.sealed_cells.len();
        self.sealed_start.resize(nc + 1, 0);
        for r in 0..total {
            let c = self.comp[self.parent[r] as usize];
            if c != u32::MAX {
                self.sealed_start[c as usize + 1] += 1;
                self.sealed_cells[c as usize] += self.runs[r].len as f64;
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
        for r in 0..total {
            let c = self.comp[self.parent[r] as usize];
            if c != u32::MAX {
                let at = self.means[c as usize] as usize;
                self.sealed_runs[at] = r as u32;
                self.means[c as usize] += 1.0;
            }
        }
        self.items.clear();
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
