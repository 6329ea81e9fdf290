//! Tests of the multigrid, with the passes one after another (kept here as the
//! references) that the pipelined smoothers must match to the bit.

use super::*;
use crate::test_rng::Rng;
use crate::{PoissonSolver, Preconditioner};

/// Random values on the segments of `lv` (0 elsewhere, as the kernels expect).
fn fill_segs<T: Real>(lv: &Level<T>, v: &mut [T], rng: &mut Rng) {
    let (sy, sz) = (lv.lay.sy(), lv.lay.sz());
    let sp = Span::new(&lv.lay, lv.wb, &lv.runs).with_segs(&lv.segs);
    v.iter_mut().for_each(|v| *v = T::ZERO);
    for k in lv.wb.lo[2]..=lv.wb.hi[2] {
        for (j, i0, n) in sp.segs(k) {
            for i in i0..i0 + n {
                v[i + sy * j + sz * k] = T::from_f64(rng.f());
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
        fill_segs(lv, &mut b, rng);
        lv.b = b;
        let mut x0 = lv.x.clone();
        fill_segs(lv, &mut x0, rng);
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
            for slabs in 1..=5 {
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
    pipelined_smoothing_on(|_, rng| rng.next() % 10)
}

/// As above on planes of very different work (Fluid ever likelier up z, as in a heap against
/// a wall), which the balanced cuts place far from equal thirds.
#[test]
fn pipelined_smoothing_on_uneven_planes_is_the_passes_one_after_another() {
    pipelined_smoothing_on(|k, rng| if rng.next() % 61 < k as u64 { 2 } else { 1 })
}

fn pipelined_smoothing_on(kind: impl Fn(usize, &mut Rng) -> u64) {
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
    let plane = dims[0] * dims[1];
    let cells: Vec<Cell> = (0..dims.iter().product::<usize>())
        .map(|c| match kind(c / plane, &mut rng) {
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

/// First half-sweep from a zero guess, over the segments: red cells get `b / diag`
/// (their black neighbours are 0), every other cell 0. This also clears what the previous
/// cycle left. The reference of [`Stage::InitRed`].
fn init_red<T: Real>(lv: &mut Level<T>) {
    let lay = lv.lay;
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = lv.wb;
    let sp = Span::new(&lay, wb, &lv.runs).with_segs(&lv.segs);
    let (inv, b) = (&lv.inv, &lv.b);
    let (k0, k1) = (wb.lo[2], wb.hi[2]);
    let f = |(d, x): (usize, &mut [T])| {
        let k = k0 + d;
        for (j, i0, n) in sp.segs(k) {
            let l = i0 + sy * j;
            let c = l + sz * k;
            let (bb, iv, out) = (&b[c..c + n], &inv[c..c + n], &mut x[l..l + n]);
            // Red cells of a segment are at even offsets when its first is red.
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

/// One Gauss-Seidel half-sweep over the cells of `color` in the segments.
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
    let sp = Span::new(&lay, lv.wb, &lv.runs).with_segs(&lv.segs);
    let (inv, b) = (&lv.inv, &lv.b);
    let xp = SyncPtr::new(&mut lv.x);
    let plane = |k: usize| {
        let x = xp.get();
        let mut tmp = [T::ZERO; CHUNK];
        for (j, i0, len) in sp.segs(k) {
            // Offset of the segment's first `color` cell (chunks have even length).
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

/// `res = b - A x` on Fluid cells, 0 elsewhere, over the segments. The reference of
/// [`Stage::Residual`].
fn residual<T: Real>(lv: &mut Level<T>) {
    let lay = lv.lay;
    let (sy, sz) = (lay.sy(), lay.sz());
    let wb = lv.wb;
    let sp = Span::new(&lay, wb, &lv.runs).with_segs(&lv.segs);
    let (inv, diag, x, b) = (&lv.inv, &lv.diag, &lv.x, &lv.b);
    let (k0, k1) = (wb.lo[2], wb.hi[2]);
    let f = |(d, res): (usize, &mut [T])| {
        let k = k0 + d;
        for (j, i0, n) in sp.segs(k) {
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

/// The transfers give the bits of their passes one after another, on every level and any
/// number of threads.
fn transfers_match<T: Real>(mg: &mut Multigrid<T>, rng: &mut Rng) {
    let pools: Vec<rayon::ThreadPool> = [1, 2, 3]
        .into_iter()
        .map(|n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
        })
        .collect();
    let seven = T::from_f64(7.0);
    for l in 0..mg.levels.len() - 1 {
        let (head, tail) = mg.levels.split_at_mut(l + 1);
        let (f, c) = (&mut head[l], &mut tail[0]);
        let mut res = std::mem::take(&mut f.res);
        fill_segs(f, &mut res, rng);
        f.res = res;
        c.b.iter_mut().for_each(|b| *b = seven);
        restrict_passes(f, c);
        let want = bits(&c.b);
        // Not all-Air (which coarsening tends to on these labels).
        let fluid = c.inv.iter().any(|&v| v > T::ZERO);
        assert!(
            !fluid
                || want
                    .iter()
                    .any(|&b| b != 0 && b != seven.to_f64().to_bits())
        );
        for pool in &pools {
            c.b.iter_mut().for_each(|b| *b = seven);
            pool.install(|| restrict(f, c));
            assert!(bits(&c.b) == want, "restrict, level {l}");
        }
        let mut cx = std::mem::take(&mut c.x);
        fill_segs(c, &mut cx, rng);
        c.x = cx;
        let mut x0 = f.x.clone();
        fill_segs(f, &mut x0, rng);
        f.x.copy_from_slice(&x0);
        prolong_add_passes(c, f);
        let want = bits(&f.x);
        assert!(!fluid || want != bits(&x0));
        for pool in &pools {
            f.x.copy_from_slice(&x0);
            pool.install(|| prolong_add(c, f));
            assert!(bits(&f.x) == want, "prolong_add, level {l}");
        }
    }
}

#[test]
fn transfers_are_their_passes_one_after_another() {
    let boundary = [
        Cell::Solid,
        Cell::Air,
        Cell::Solid,
        Cell::Air,
        Cell::Solid,
        Cell::Solid,
    ];
    let mut rng = Rng(0x2545_f491_4f6c_dd1d);
    // Short runs, and runs longer than a chunk of `prolong_add`.
    for (dims, solid, air) in [([37, 29, 61], 10, 10), ([530, 6, 9], 1, 1)] {
        let cells: Vec<Cell> = (0..dims.iter().product::<usize>())
            .map(|_| match rng.next() % 100 {
                r if r < solid => Cell::Solid,
                r if r < solid + air => Cell::Air,
                _ => Cell::Fluid,
            })
            .collect();
        for precond in [Preconditioner::Multigrid, Preconditioner::MultigridF64] {
            let mut solver = PoissonSolver::new(dims, boundary).with_preconditioner(precond);
            assert!(solver.prepare(&cells));
            if let Some(mg) = &mut solver.mg32 {
                transfers_match(mg, &mut rng);
            }
            if let Some(mg) = &mut solver.mg64 {
                transfers_match(mg, &mut rng);
            }
        }
    }
}

/// [`restrict`] as three whole-level passes, x then y then z, through `t1` and `t2`: the
/// reference.
fn restrict_passes<T: Real>(f: &mut Level<T>, c: &mut Level<T>) {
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
    // t1[I, j, k]: x restricted.
    let t1_plane = cs0 * fl.s[1];
    {
        let res = &f.res;
        let g = |(d, t1): (usize, &mut [T])| {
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
                // Coarse `i` reads fine `2i - 2 ..= 2i + 1`.
                let r = &res[fsy * j + fsz * k + 2 * i0 - 2..][..2 * n + 2];
                let out = &mut t1[cs0 * j + i0..][..n];
                for t in 0..n {
                    let q = 2 * t;
                    out[t] = wq0[t] * (r[q] + r[q + 3]) + wpm[t] * r[q + 1] + wpp[t] * r[q + 2];
                }
            }
        };
        let t1 = &mut f.t1[kw.start() * t1_plane..(kw.end() + 1) * t1_plane];
        if par {
            t1.par_chunks_mut(t1_plane).enumerate().for_each(g);
        } else {
            t1.chunks_mut(t1_plane).enumerate().for_each(g);
        }
    }
    // t2[I, J, k]: then y.
    let t2_plane = cs0 * cl.s[1];
    {
        let t1 = &f.t1;
        let g = |(d, t2): (usize, &mut [T])| {
            let k = kw.start() + d;
            let pk = parents(k).0;
            for j in bx.lo[1]..=bx.hi[1] {
                let Some((i0, n)) = clip(t2r[j + cs1 * k], ilo, ihi) else {
                    continue;
                };
                let (w0, wm, wpl) = (wrow(j, pk, i0), wrow(j - 1, pk, i0), wrow(j + 1, pk, i0));
                let (wq0, wpm, wpp) = (&wq[w0..w0 + n], &wp[wm..wm + n], &wp[wpl..wpl + n]);
                let r = |dj: usize| &t1[cs0 * (2 * j - 2 + dj) + t1_plane * k + i0..][..n];
                let (a, b, c, e) = (r(0), r(1), r(2), r(3));
                let out = &mut t2[cs0 * j + i0..][..n];
                for t in 0..n {
                    out[t] = wq0[t] * (a[t] + e[t]) + wpm[t] * b[t] + wpp[t] * c[t];
                }
            }
        };
        let t2 = &mut f.t2[kw.start() * t2_plane..(kw.end() + 1) * t2_plane];
        if par {
            t2.par_chunks_mut(t2_plane).enumerate().for_each(g);
        } else {
            t2.chunks_mut(t2_plane).enumerate().for_each(g);
        }
    }
    // b[I, J, K]: then z, masked (the pass `restrict` keeps as it was).
    restrict_z(f, c);
}

/// Coarse cells per chunk of a row in the last pass of [`prolong_add_passes`] (its stack
/// buffer).
const PAIRS: usize = 128;

/// [`prolong_add`] as three whole-level passes, z then y then x: the reference (the z and
/// y rows are `Prolong`'s, as the fused version computes them).
fn prolong_add_passes<T: Real>(c: &Level<T>, f: &mut Level<T>) {
    let fl = f.lay;
    let (fsy, fsz) = (fl.sy(), fl.sz());
    let fb = f.bx;
    let pr = Prolong::new(c, &fl, fb, &f.t1r, &f.t2r);
    let (csy, csz, cs0) = (pr.csy, pr.csz, pr.cs0);
    let sp = Span::new(&f.lay, f.wb, &f.runs);
    let (wp, wq) = (pr.wp, pr.wq);
    let par = fl.par(f.wb.cells());
    let (t1_plane, t2_plane) = (cs0 * fl.s[1], cs0 * pr.cs1);
    // t2[I, J, k] from z.
    {
        let g = |(d, t2): (usize, &mut [T])| pr.z_plane(fb.lo[2] + d, t2);
        let t2 = &mut f.t2[fb.lo[2] * t2_plane..(fb.hi[2] + 1) * t2_plane];
        if par {
            t2.par_chunks_mut(t2_plane).enumerate().for_each(g);
        } else {
            t2.chunks_mut(t2_plane).enumerate().for_each(g);
        }
    }
    // t1[I, j, k] from y.
    {
        let t2 = &f.t2;
        let g = |(d, t1): (usize, &mut [T])| {
            let k = fb.lo[2] + d;
            let t2 = &t2[t2_plane * k..][..t2_plane];
            for j in fb.lo[1]..=fb.hi[1] {
                pr.y_row(j, k, t2, t1);
            }
        };
        let t1 = &mut f.t1[fb.lo[2] * t1_plane..(fb.hi[2] + 1) * t1_plane];
        if par {
            t1.par_chunks_mut(t1_plane).enumerate().for_each(g);
        } else {
            t1.chunks_mut(t1_plane).enumerate().for_each(g);
        }
    }
    // x += from x, masked.
    {
        let (t1, inv) = (&f.t1, &f.inv);
        let g = |(d, x): (usize, &mut [T])| {
            let k = fb.lo[2] + d;
            let kp = parents(k).0;
            let mut tmp = [T::ZERO; 2 * PAIRS];
            for j in fb.lo[1]..=fb.hi[1] {
                let Some((i_lo, n)) = sp.row(j, k) else {
                    continue;
                };
                let i_hi = i_lo + n - 1;
                let (q_lo, q_hi) = (parents(i_lo).0, parents(i_hi).0);
                let w = csy * parents(j).0 + csz * kp;
                let (wpr, wqr) = (&wp[w..w + cs0], &wq[w..w + cs0]);
                let tr = &t1[cs0 * j + t1_plane * k..][..cs0];
                let row = fsy * j;
                let (xr, ir) = (&mut x[row..row + fl.s[0]], &inv[row + fsz * k..][..fl.s[0]]);
                // By coarse cell `q`: fine `2q - 1` reads `q` and `q - 1`, fine `2q` reads `q`
                // and `q + 1` (see `parents`); contiguous slices, so it vectorises.
                let mut q0 = q_lo;
                while q0 <= q_hi {
                    let m = (q_hi + 1 - q0).min(PAIRS);
                    let (tc, tm, tp) = (&tr[q0..][..m], &tr[q0 - 1..][..m], &tr[q0 + 1..][..m]);
                    let (pm, qm) = (&wpr[q0 - 1..][..m], &wqr[q0 - 1..][..m]);
                    let (pp, qp) = (&wpr[q0 + 1..][..m], &wqr[q0 + 1..][..m]);
                    for t in 0..m {
                        tmp[2 * t] = pm[t] * tc[t] + qm[t] * tm[t];
                        tmp[2 * t + 1] = pp[t] * tc[t] + qp[t] * tp[t];
                    }
                    // Fine cells `2 q0 - 1 ..= 2 (q0 + m) - 2`, clipped to the box.
                    let base = 2 * q0 - 1;
                    let (f0, f1) = (base.max(i_lo), (base + 2 * m - 1).min(i_hi));
                    let v = &tmp[f0 - base..=f1 - base];
                    for ((x, iv), v) in xr[f0..=f1].iter_mut().zip(&ir[f0..=f1]).zip(v) {
                        *x = if *iv > T::ZERO { *x + *v } else { *x };
                    }
                    q0 += m;
                }
            }
        };
        let x = &mut f.x[fb.lo[2] * fsz..(fb.hi[2] + 1) * fsz];
        if par {
            x.par_chunks_mut(fsz).enumerate().for_each(g);
        } else {
            x.chunks_mut(fsz).enumerate().for_each(g);
        }
    }
}

#[test]
fn slab_cuts_share_the_work_out() {
    let cuts_of = |per_plane: &[usize], thick: usize, slabs: usize| {
        let work: Vec<usize> = std::iter::once(0)
            .chain(per_plane.iter().scan(0, |w, &p| {
                *w += p;
                Some(*w)
            }))
            .collect();
        let mut cuts = vec![0; slabs + 1];
        slab_cuts(&work, thick, &mut cuts);
        (work, cuts)
    };
    // Equal planes: equal slabs.
    assert_eq!(cuts_of(&[5; 60], 10, 4).1, [0, 15, 30, 45, 60]);
    // Planes of work k: each slab within one plane's work of a quarter, the upper ones thinner.
    let per_plane: Vec<usize> = (0..120).collect();
    let (work, cuts) = cuts_of(&per_plane, 12, 4);
    let quarter = work[120] / 4;
    for t in 0..4 {
        let (a, e) = (cuts[t], cuts[t + 1]);
        assert!(e - a >= 12, "{cuts:?}");
        assert!((work[e] - work[a]).abs_diff(quarter) <= 120, "{cuts:?}");
    }
    assert_eq!(cuts[1], 61);
    // Work k^2 on fewer planes: the top slabs as thin as allowed.
    let per_plane: Vec<usize> = (0..64).map(|k| k * k).collect();
    assert_eq!(cuts_of(&per_plane, 12, 4).1, [0, 28, 40, 52, 64]);
    // All the work in the last plane: the slabs as thin as allowed below it.
    let mut last = vec![0; 60];
    last[59] = 100;
    assert_eq!(cuts_of(&last, 10, 3).1, [0, 40, 50, 60]);
    // No work at all: still slabs thick enough.
    assert_eq!(cuts_of(&[0; 30], 10, 3).1, [0, 10, 20, 30]);
}
