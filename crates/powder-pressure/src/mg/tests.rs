//! Tests of the multigrid, with the passes one after another (kept here as the
//! references) that the pipelined smoothers must match to the bit.

use super::*;
use crate::{PoissonSolver, Preconditioner};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn f(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }
}

/// Random values on the runs of `lv` (0 elsewhere, as the kernels expect).
fn fill_runs<T: Real>(lv: &Level<T>, v: &mut [T], rng: &mut Rng) {
    let (sy, sz) = (lv.lay.sy(), lv.lay.sz());
    let sp = Span::new(&lv.lay, lv.wb, &lv.runs);
    v.iter_mut().for_each(|v| *v = T::ZERO);
    for k in lv.wb.lo[2]..=lv.wb.hi[2] {
        for j in lv.wb.lo[1]..=lv.wb.hi[1] {
            if let Some((i0, n)) = sp.row(j, k) {
                for i in i0..i0 + n {
                    v[i + sy * j + sz * k] = T::from_f64(rng.f());
                }
            }
        }
    }
}

fn bits<T: Real>(v: &[T]) -> Vec<u64> {
    v.iter().map(|v| v.to_f64().to_bits()).collect()
}

/// The pipelined smoothers give the bits of the passes one after another, in any
/// number of slabs, on every level.
fn pipelined_smoothing_matches<T: Real>(mg: &mut Multigrid<T>, rng: &mut Rng) {
    let nl = mg.levels.len();
    for l in 0..nl {
        let lv = &mut mg.levels[l];
        let mut b = std::mem::take(&mut lv.b);
        fill_runs(lv, &mut b, rng);
        lv.b = b;
        let mut x0 = lv.x.clone();
        fill_runs(lv, &mut x0, rng);
        let last = l + 1 == nl;
        let cases: Vec<Vec<Stage>> = vec![
            vec![
                Stage::InitRed,
                Stage::Sweep(BLACK),
                Stage::Sweep(RED),
                Stage::Sweep(BLACK),
                Stage::Residual,
            ],
            vec![
                Stage::Sweep(BLACK),
                Stage::Sweep(RED),
                Stage::Sweep(BLACK),
                Stage::Sweep(RED),
            ],
            std::iter::once(Stage::InitRed)
                .chain((0..5).flat_map(|_| [Stage::Sweep(BLACK), Stage::Sweep(RED)]))
                .collect(),
        ];
        // What the smoothers run, on the same stages.
        let smoothers: [fn(&mut Level<T>); 3] = [
            |lv| pre_smooth(lv, 2),
            |lv| post_smooth(lv, 2),
            |lv| coarse_solve(lv, 5),
        ];
        for (stages, smoother) in cases.into_iter().zip(smoothers) {
            if last && stages.contains(&Stage::Residual) {
                continue;
            }
            lv.x.copy_from_slice(&x0);
            lv.res.iter_mut().for_each(|r| *r = T::from_f64(7.0));
            for &st in &stages {
                match st {
                    Stage::InitRed => init_red(lv),
                    Stage::Sweep(c) => half_sweep(lv, c),
                    Stage::Residual => residual(lv),
                }
            }
            let (want_x, want_res) = (bits(&lv.x), bits(&lv.res));
            let fluid = lv.runs.iter().any(|r| r[0] < r[1]);
            assert!(!fluid || want_x.iter().any(|&b| b != 0));
            for slabs in 1..=4 {
                lv.x.copy_from_slice(&x0);
                lv.res.iter_mut().for_each(|r| *r = T::from_f64(7.0));
                pipeline_in(lv, stages.len(), |s| stages[s], slabs);
                assert!(
                    bits(&lv.x) == want_x,
                    "x, level {l}, {slabs} slabs, {stages:?}"
                );
                assert!(bits(&lv.res) == want_res, "res, level {l}, {slabs} slabs");
            }
            lv.x.copy_from_slice(&x0);
            lv.res.iter_mut().for_each(|r| *r = T::from_f64(7.0));
            smoother(lv);
            assert!(bits(&lv.x) == want_x && bits(&lv.res) == want_res);
        }
    }
}

/// `set_diag` divides where it used `1 / c` computed in f64 and narrowed.
#[test]
fn inverse_counts_round_as_in_f64() {
    for c in 1..=6u8 {
        let v = c as f64;
        assert_eq!(
            (1.0 / v as f32).to_bits(),
            ((1.0 / v) as f32).to_bits(),
            "{c}"
        );
        assert_eq!(f32::from_f64(1.0) / f32::from_f64(v), (1.0 / v) as f32);
    }
}

#[test]
fn pipelined_smoothing_is_the_passes_one_after_another() {
    let dims = [37, 29, 61];
    let boundary = [
        Cell::Solid,
        Cell::Air,
        Cell::Solid,
        Cell::Air,
        Cell::Solid,
        Cell::Solid,
    ];
    let mut rng = Rng(0x1234_5678_9abc_def1);
    let cells: Vec<Cell> = (0..dims.iter().product::<usize>())
        .map(|_| match rng.next() % 10 {
            0 => Cell::Solid,
            1 => Cell::Air,
            _ => Cell::Fluid,
        })
        .collect();
    for precond in [Preconditioner::Multigrid, Preconditioner::MultigridF64] {
        let mut solver = PoissonSolver::new(dims, boundary).with_preconditioner(precond);
        assert!(solver.prepare(&cells));
        if let Some(mg) = &mut solver.mg32 {
            pipelined_smoothing_matches(mg, &mut rng);
        }
        if let Some(mg) = &mut solver.mg64 {
            pipelined_smoothing_matches(mg, &mut rng);
        }
        assert!(solver.mg32.is_some() != solver.mg64.is_some());
    }
}

/// First half-sweep from a zero guess, over all of the runs: red cells get `b / diag`
/// (their black neighbours are 0), every other cell 0. This also clears what the previous
/// cycle left. The reference of [`Stage::InitRed`].
fn init_red<T: Real>(lv: &mut Level<T>) {
    let lay = lv.lay;
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = lv.wb;
    let sp = Span::new(&lay, wb, &lv.runs);
    let (inv, b) = (&lv.inv, &lv.b);
    let (k0, k1) = (wb.lo[2], wb.hi[2]);
    let f = |(d, x): (usize, &mut [T])| {
        let k = k0 + d;
        for j in wb.lo[1]..=wb.hi[1] {
            let Some((i0, n)) = sp.row(j, k) else {
                continue;
            };
            let l = i0 + sy * j;
            let c = l + sz * k;
            let (bb, iv, out) = (&b[c..c + n], &inv[c..c + n], &mut x[l..l + n]);
            // Red cells of this row are those at even offsets when the first is red.
            let first_red = (i0 + j + k) & 1 == RED;
            for t in 0..n {
                let red = (t & 1 == 0) == first_red;
                out[t] = if red && iv[t] > T::ZERO {
                    bb[t] * iv[t]
                } else {
                    T::ZERO
                };
            }
        }
    };
    let par = lv.par();
    let x = &mut lv.x[k0 * sz..(k1 + 1) * sz];
    if par {
        x.par_chunks_mut(sz).enumerate().for_each(f);
    } else {
        x.chunks_mut(sz).enumerate().for_each(f);
    }
}

/// One Gauss-Seidel half-sweep over the cells of `color` in the runs.
///
/// Each row is computed in chunks for every cell, which vectorises, and only the cells of
/// `color` are stored: those values read only the other colour, which this sweep never
/// writes, so the order of the stores does not matter. `(b + sum) * inv` is 0 on non-Fluid
/// cells (`b` is finite there and `inv` 0), so no mask is needed. Even planes run before
/// odd ones. The reference of [`Stage::Sweep`].
fn half_sweep<T: Real>(lv: &mut Level<T>, color: usize) {
    let lay = lv.lay;
    let (sy, sz) = (lay.sy(), lay.sz());
    let bx = lv.bx;
    let sp = Span::new(&lay, lv.wb, &lv.runs);
    let (inv, b) = (&lv.inv, &lv.b);
    let xp = SyncPtr::new(&mut lv.x);
    let plane = |k: usize| {
        let x = xp.get();
        let mut tmp = [T::ZERO; CHUNK];
        for j in bx.lo[1]..=bx.hi[1] {
            let Some((i0, len)) = sp.row(j, k) else {
                continue;
            };
            // Offset of the first `color` cell of the row (chunks have even length).
            let off = (i0 + j + k + color) & 1;
            let row = sy * j + sz * k;
            let mut i = i0;
            while i < i0 + len {
                let n = (i0 + len - i).min(CHUNK);
                let c = row + i;
                let (bb, iv) = (&b[c..c + n], &inv[c..c + n]);
                // SAFETY: every index is inside storage (the runs are off the outermost layer).
                // This task alone writes plane `k`, and no task writes planes `k +- 1` while
                // it runs (see above); raw reads and writes, never references into `x`.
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
    };
    for parity in 0..2 {
        let k0 = bx.lo[2] + parity;
        if k0 <= bx.hi[2] {
            (k0..=bx.hi[2]).step_by(2).for_each(plane);
        }
    }
}

/// `res = b - A x` on Fluid cells, 0 elsewhere, over the runs. The reference of
/// [`Stage::Residual`].
fn residual<T: Real>(lv: &mut Level<T>) {
    let lay = lv.lay;
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = lv.wb;
    let sp = Span::new(&lay, wb, &lv.runs);
    let (inv, diag, x, b) = (&lv.inv, &lv.diag, &lv.x, &lv.b);
    let (k0, k1) = (wb.lo[2], wb.hi[2]);
    let f = |(d, res): (usize, &mut [T])| {
        let k = k0 + d;
        for j in wb.lo[1]..=wb.hi[1] {
            let Some((i0, n)) = sp.row(j, k) else {
                continue;
            };
            let l = i0 + sy * j;
            let c = l + sz * k;
            let [xc, xw, xe, xs, xn, xd, xu] = grid::stencil_rows(x, c, n, sy, sz);
            let (bb, dg, iv) = (&b[c..c + n], &diag[c..c + n], &inv[c..c + n]);
            let out = &mut res[l..l + n];
            for t in 0..n {
                let s = xw[t] + xe[t] + xs[t] + xn[t] + xd[t] + xu[t];
                let v = bb[t] + s - dg[t] * xc[t];
                out[t] = if iv[t] > T::ZERO { v } else { T::ZERO };
            }
        }
    };
    let par = lv.par();
    let res = &mut lv.res[k0 * sz..(k1 + 1) * sz];
    if par {
        res.par_chunks_mut(sz).enumerate().for_each(f);
    } else {
        res.chunks_mut(sz).enumerate().for_each(f);
    }
}
