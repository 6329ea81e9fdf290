//! Particle-grid transfers (Eq. 3-6): APIC, and FLIP and PIC as the same transfer without
//! the affine term.
//!
//! Particle to grid is a scatter. To keep it parallel, deterministic and free of atomics,
//! particles are sorted by cell (z slowest), split into fixed blocks of `BLOCK` z-slabs,
//! and each block scatters into its own small buffer; the buffers are then summed slab by
//! slab in block order. The result does not depend on the thread count.

use crate::grid::kernel::{gather8, trilinear, MacKernel, MacStencil};
use crate::grid::region::RowSpans;
use crate::grid::{FaceField, MacGrid, Region};
use crate::params::{Solver, TransferKind};
use crate::particles::{Particles, Spare};
use glam::{Mat3, Vec3, Vec3A, Vec4};
use rayon::prelude::*;
use std::sync::atomic::{AtomicU32, Ordering::Relaxed};

/// z-slabs of cells per scatter block. A particle touches nodes at most one slab outside
/// its block, so a block's buffer holds `BLOCK + 2` slabs.
pub const BLOCK: usize = 4;

/// Sorts particles by cell index (stable counting sort) and returns `cell_start`, of
/// length `cells + 1`: the particles of cell `c` are `cell_start[c]..cell_start[c + 1]`.
pub fn sort_by_cell(particles: &mut Particles, grid: &MacGrid, cell_start: &mut Vec<u32>) {
    sort_by_cell_with(particles, grid, cell_start, &mut SortScratch::default());
}

/// The sort's buffers, kept across steps.
#[derive(Clone, Debug, Default)]
pub struct SortScratch {
    /// Per chunk of the store: its smallest key and its counts per key from there.
    parts: Vec<(u32, Vec<u32>)>,
    /// Per chunk: where its next particle of each key goes.
    cursors: Vec<Vec<u32>>,
    /// The sorted order, written by the chunks in parallel (each slot once); after a
    /// removal, the kept particles in order (see `remove_marked`).
    slots: Slots,
    /// Whether the last sort moved any particle: `slots` holds its order only then.
    moved: bool,
    /// The permuted store is gathered here, then swapped in (all but `c`). Its words hold
    /// the particles' cell keys from the sort's start until the gather needs them.
    spare: Spare,
    /// `c` is gathered here by [`sort_by_cell_with`] only (the step's sort leaves it).
    spare_c: Vec<Mat3>,
}

/// Atomic only so that the chunks can write their disjoint slots from safe code: every
/// store is relaxed, which is a plain store on x86 and ARM.
#[derive(Debug, Default)]
struct Slots(Vec<AtomicU32>);

impl Clone for Slots {
    /// Scratch: a clone starts empty.
    fn clone(&self) -> Self {
        Self::default()
    }
}

/// Particles per chunk of the parallel sort, at least (smaller chunks cost more in
/// counts than they save).
const SORT_CHUNK: usize = 1 << 15;

/// `sort_by_cell` with buffers that live across steps. When no particle changed its place
/// in the order (a heap at rest), the store is left as it is.
pub fn sort_by_cell_with(
    particles: &mut Particles,
    grid: &MacGrid,
    cell_start: &mut Vec<u32>,
    s: &mut SortScratch,
) {
    sort_by_cell_but_c(particles, grid, cell_start, s);
    if s.moved {
        let slots = &s.slots.0;
        let c = &particles.c;
        s.spare_c.clear();
        s.spare_c.par_extend(
            (0..c.len())
                .into_par_iter()
                .map(|p| c[slots[p].load(Relaxed) as usize]),
        );
        std::mem::swap(&mut particles.c, &mut s.spare_c);
        // `c` is in the new order now: `affine` reads it in place.
        s.moved = false;
    }
}

/// [`sort_by_cell_with`] for every attribute but `c`, which stays in the order before the
/// sort: the step's, where `c` is read once more, by the transfer to the grid (through
/// [`SortScratch::affine`]), and then written by the transfer back (`grid_to_particles`)
/// in the new order. Moving `c` (36 of a particle's 69 bytes) was half of the sort's
/// traffic, and its spare copy 36 B a particle.
///
/// A stable counting sort in parallel: each chunk of the store counts its keys over the
/// range they span (a substep moves a particle one cell at most, so that range is its
/// cells and a slab either side), and scatters its particles after those of the same key
/// in earlier chunks. A stable sort has one result, so the chunking, which follows the
/// thread count, cannot change it.
pub fn sort_by_cell_but_c(
    particles: &mut Particles,
    grid: &MacGrid,
    cell_start: &mut Vec<u32>,
    s: &mut SortScratch,
) {
    s.moved = false;
    let cells = grid.cell_count();
    let n = particles.len();
    let keys = &mut s.spare.words;
    keys.clear();
    keys.par_extend(particles.x.par_iter().map(|&x| grid.cell_of(x) as u32));
    let keys = &s.spare.words;
    let chunk = n
        .div_ceil(rayon::current_num_threads().max(1))
        .max(SORT_CHUNK);
    let chunks = n.div_ceil(chunk);
    s.parts.resize_with(chunks, Default::default);
    s.parts
        .par_iter_mut()
        .zip(keys.par_chunks(chunk))
        .for_each(|((lo, count), keys)| {
            let (min, max) = keys
                .iter()
                .fold((u32::MAX, 0), |(a, b), &k| (a.min(k), b.max(k)));
            *lo = min;
            let len = (max - min) as usize + 1;
            count.clear();
            fit(count, len);
            count.resize(len, 0);
            for &k in keys {
                count[(k - min) as usize] += 1;
            }
        });
    let parts = &s.parts[..chunks];
    // The cells' counts, then their starts (`cell_start[c]` for cell `c`).
    cell_start.clear();
    cell_start.resize(cells + 1, 0);
    const CELLS: usize = 1 << 14;
    let block_sums: Vec<u32> = cell_start[1..]
        .par_chunks_mut(CELLS)
        .enumerate()
        .map(|(b, out)| {
            for (lo, count) in parts {
                add_overlap(out, b * CELLS, *lo as usize, count);
            }
            let mut sum = 0;
            for c in out.iter_mut() {
                sum += *c;
                *c = sum;
            }
            sum
        })
        .collect();
    let mut offset = 0;
    let block_offsets: Vec<u32> = block_sums
        .iter()
        .map(|&b| {
            offset += b;
            offset - b
        })
        .collect();
    cell_start[1..]
        .par_chunks_mut(CELLS)
        .zip(block_offsets)
        .for_each(|(out, o)| out.iter_mut().for_each(|c| *c += o));
    // A stable counting sort is the identity exactly when the keys are already in order.
    let sorted = keys.par_windows(2).all(|w| w[0] <= w[1]);
    if sorted {
        return;
    }
    // Each chunk's first slot per key: the key's start plus the earlier chunks' counts.
    s.cursors.resize_with(chunks, Vec::new);
    let starts = &cell_start[..];
    s.cursors[..chunks]
        .par_iter_mut()
        .enumerate()
        .for_each(|(p, cursor)| {
            let (lo, count) = &parts[p];
            cursor.clear();
            fit(cursor, count.len());
            cursor.extend_from_slice(&starts[*lo as usize..][..count.len()]);
            for (qlo, qcount) in &parts[..p] {
                add_overlap(cursor, *lo as usize, *qlo as usize, qcount);
            }
        });
    let slots = &mut s.slots.0;
    if slots.len() < n {
        slots.resize_with(n, || AtomicU32::new(0));
    }
    let slots = &slots[..n];
    s.cursors[..chunks]
        .par_iter_mut()
        .zip(keys.par_chunks(chunk))
        .enumerate()
        .for_each(|(p, (cursor, keys))| {
            let lo = parts[p].0;
            for (q, &k) in keys.iter().enumerate() {
                let at = &mut cursor[(k - lo) as usize];
                slots[*at as usize].store((p * chunk + q) as u32, Relaxed);
                *at += 1;
            }
        });
    particles.permute_but_c(n, |i| slots[i].load(Relaxed) as usize, &mut s.spare);
    s.moved = true;
}

/// Gives back most of an empty `v`'s buffer when it holds far more than `len`: one
/// substep of unsorted particles makes every chunk span the grid, and the buffers would
/// keep that size (2 x 4 B per cell and chunk) for the rest of the run.
fn fit(v: &mut Vec<u32>, len: usize) {
    if v.capacity() > 4 * len.max(1 << 12) {
        v.shrink_to(len);
    }
}

/// `out[c - first] += count[c - lo]` over the cells that both ranges hold.
fn add_overlap(out: &mut [u32], first: usize, lo: usize, count: &[u32]) {
    let from = first.max(lo);
    let to = (first + out.len()).min(lo + count.len());
    if from < to {
        out[from - first..to - first]
            .iter_mut()
            .zip(&count[from - lo..to - lo])
            .for_each(|(o, c)| *o += c);
    }
}

impl SortScratch {
    /// `Particles::remove_marked` with the sort's buffers: the kept particles' order goes
    /// into the slots of the sort's (which the transfer has read by now), so that it needs
    /// no buffer of its own.
    pub fn remove_marked(&mut self, particles: &mut Particles, remove: &[bool]) {
        const CHUNK: usize = 1 << 15;
        let n = remove.len();
        let slots = &mut self.slots.0;
        if slots.len() < n {
            slots.resize_with(n, || AtomicU32::new(0));
        }
        let slots = &slots[..n];
        // Each chunk's kept particles go after those of the chunks before it.
        let mut kept = 0;
        let firsts: Vec<usize> = remove
            .par_chunks(CHUNK)
            .map(|r| r.iter().filter(|&&r| !r).count())
            .collect::<Vec<_>>()
            .into_iter()
            .map(|count| {
                kept += count;
                kept - count
            })
            .collect();
        remove
            .par_chunks(CHUNK)
            .zip(firsts)
            .enumerate()
            .for_each(|(chunk, (remove, mut at))| {
                for (q, _) in remove.iter().enumerate().filter(|(_, &r)| !r) {
                    slots[at].store((chunk * CHUNK + q) as u32, Relaxed);
                    at += 1;
                }
            });
        particles.permute_but_c(kept, |p| slots[p].load(Relaxed) as usize, &mut self.spare);
        particles.compact_c(remove);
        // Every attribute is in the same order again (`c` compacted with the rest).
        self.moved = false;
    }

    /// `C` of the sorted particle `p`, from `c` in the order before the last
    /// [`sort_by_cell_but_c`] (in place after a sort that moved nothing, a full sort or a
    /// removal).
    pub fn affine<'a>(&'a self, c: &'a [Mat3]) -> impl Fn(usize) -> Mat3 + Sync + 'a {
        let (moved, slots) = (self.moved, &self.slots.0[..]);
        move |p| {
            if moved {
                c[slots[p].load(Relaxed) as usize]
            } else {
                c[p]
            }
        }
    }
}

/// `face_offset` per axis, one lane per lattice.
const OFFSET: [Vec3A; 3] = [
    Vec3A::new(0.0, 0.5, 0.5),
    Vec3A::new(0.5, 0.0, 0.5),
    Vec3A::new(0.5, 0.5, 0.0),
];

/// One block's private accumulators for the three lattices.
#[derive(Clone, Debug, Default)]
pub struct BlockBuffer {
    /// First global node slab held, per lattice.
    first_slab: [usize; 3],
    /// Slabs held, per lattice.
    slabs: [usize; 3],
    /// Mass and momentum per node, side by side (one cache line for both).
    mm: [Vec<[f32; 2]>; 3],
    /// Whether this step's particles reached the block (else its buffers are stale).
    used: bool,
}

/// Buffers reused across steps.
#[derive(Clone, Debug, Default)]
pub struct P2gScratch {
    blocks: Vec<BlockBuffer>,
    /// Runs of the cells within one cell of a particle's cell, of this transfer and the
    /// last (`None` before the first): a particle reaches only their faces, and every
    /// stage after the transfer changes faces of Material cells only, or sets faces to 0.
    near: Option<RowSpans>,
    last: Option<RowSpans>,
    occupied: Option<RowSpans>,
}

impl P2gScratch {
    pub fn new(grid: &MacGrid) -> Self {
        let nz = grid.n[2];
        let nblocks = nz.div_ceil(BLOCK);
        let blocks = (0..nblocks)
            .map(|b| {
                let mut buf = BlockBuffer::default();
                for a in 0..3 {
                    let dims = grid.vel[a].dims;
                    let lo = (b * BLOCK).saturating_sub(1);
                    let hi = ((b + 1) * BLOCK + 1).min(dims[2]);
                    buf.first_slab[a] = lo;
                    buf.slabs[a] = hi - lo;
                    let len = (hi - lo) * dims[0] * dims[1];
                    buf.mm[a] = vec![[0.0; 2]; len];
                }
                buf
            })
            .collect();
        Self {
            blocks,
            ..Self::default()
        }
    }
}

/// Eq. 3-4: face masses `m_ai = sum m_p w` and velocities from the momenta
/// `sum m_p w (v_pa + c_pa . (x_ai - x_p))` (the affine term only for APIC). Also keeps
/// the result in `vel_old` for FLIP. `cell_start` is from `sort_by_cell`. Sets the
/// grid's active region around the particles; only its faces are written.
pub fn particles_to_grid(
    particles: &Particles,
    grid: &mut MacGrid,
    cell_start: &[u32],
    transfer: TransferKind,
    scratch: &mut P2gScratch,
) {
    let c = |p: usize| particles.c[p];
    particles_to_grid_with(particles, c, grid, cell_start, transfer, scratch);
}

/// [`particles_to_grid`] with particle `p`'s `C` from `affine_of(p)` (the step's, from the
/// order before its sort: see [`sort_by_cell_but_c`]).
pub fn particles_to_grid_with(
    particles: &Particles,
    affine_of: impl Fn(usize) -> Mat3 + Sync,
    grid: &mut MacGrid,
    cell_start: &[u32],
    transfer: TransferKind,
    scratch: &mut P2gScratch,
) {
    let old_active = grid.active;
    grid.set_active(&particles.x);
    // After the first call, every nonzero face lies in the runs of `last`, which
    // `clear_left` clears below: no stage between transfers writes a nonzero outside the
    // faces of a Material cell and their lattice neighbours (the extrapolation).
    if scratch.near.is_none() {
        grid.clear_outside_active(old_active);
    }
    let n = grid.n;
    // The faces the particles reach; those of the last step's are cleared below.
    let mut occupied = scratch.occupied.take().unwrap_or_else(|| RowSpans::new(n));
    occupied.exact_occupied(grid.active, cell_start);
    let mut near = scratch.last.take().unwrap_or_else(|| RowSpans::new(n));
    near.dilate_from(&occupied);
    scratch.occupied = Some(occupied);
    let last = scratch.near.replace(near);
    let near = scratch.near.as_ref().expect("set above");
    // The first time, every active row (the grid may hold anything).
    let row_of = |a: usize, j: usize, k: usize, r: &Region| match &last {
        Some(_) => {
            let (lo, hi) = near.row(Some(a), j, k);
            (lo.max(r.lo[0]), hi.min(r.hi[0]).max(lo.max(r.lo[0])))
        }
        None => (r.lo[0], r.hi[0]),
    };
    let dx = grid.dx;
    let inv_dx = 1.0 / dx;
    let slab_cells = n[0] * n[1];
    let dims = [grid.vel[0].dims, grid.vel[1].dims, grid.vel[2].dims];
    let affine = transfer == TransferKind::Apic;
    let faces = [0, 1, 2].map(|a| grid.active_faces(a));
    let kernel = MacKernel::new(inv_dx, dims);
    let stride = dims.map(|d| [d[0], d[0] * d[1]]);

    if let Some(last) = &last {
        for a in 0..3 {
            let r = faces[a];
            for f in [&mut grid.vel[a], &mut grid.mass[a], &mut grid.vel_old[a]] {
                clear_left(&mut f.data, f.dims, a, last, near, r);
            }
        }
    }
    scratch
        .blocks
        .par_iter_mut()
        .enumerate()
        .for_each(|(b, buf)| {
            let c0 = (b * BLOCK).min(n[2]) * slab_cells;
            let c1 = ((b + 1) * BLOCK).min(n[2]) * slab_cells;
            let range = cell_start[c0] as usize..cell_start[c1] as usize;
            // An empty block adds nothing; the merge skips it.
            buf.used = !range.is_empty();
            if !buf.used {
                return;
            }
            for a in 0..3 {
                // Only the active rows can receive anything.
                let (d, r) = (dims[a], faces[a]);
                for s in 0..buf.slabs[a] {
                    let k = buf.first_slab[a] + s;
                    if k < r.lo[2] || k >= r.hi[2] {
                        continue;
                    }
                    for j in r.lo[1]..r.hi[1] {
                        let row = (s * d[1] + j) * d[0];
                        let (lo, hi) = row_of(a, j, k, &r);
                        buf.mm[a][row + lo..row + hi].fill([0.0; 2]);
                    }
                }
            }
            // Lane `a` of each `Vec3A` is lattice `a`, with its scalar arithmetic.
            let first = buf.first_slab;
            for p in range {
                let x = particles.x[p];
                let m = particles.m[p];
                let c = if affine { affine_of(p) } else { Mat3::ZERO };
                let st = kernel.stencil(x);
                let (w0, w1, w2) = (st.lanes(0), st.lanes(1), st.lanes(2));
                // Row `a` of `C` is lattice `a`'s: column `d` holds component `d` of all three.
                let (rx, ry, rz) = (
                    Vec3A::from(c.x_axis),
                    Vec3A::from(c.y_axis),
                    Vec3A::from(c.z_axis),
                );
                // `x0 - x` per lattice, `x0` its node (0, 0, 0): the affine velocity at node
                // (di, dj, dk) is `u0 + step . (di, dj, dk)`.
                let off = |d: usize| (st.base_lanes(d) + OFFSET[d]) * dx - Vec3A::splat(x[d]);
                let u0 = Vec3A::from(particles.v[p]) + (rx * off(0) + ry * off(1) + rz * off(2));
                let (sx, sy, sz) = (rx * dx, ry * dx, rz * dx);
                let at = |a: usize| {
                    let b = st.lattice(a).0;
                    b[0] + stride[a][0] * b[1] + stride[a][1] * (b[2] - first[a])
                };
                let at = [at(0), at(1), at(2)];
                for dk in 0..2 {
                    for dj in 0..2 {
                        let wjk = m * w1[dj] * w2[dk];
                        let ujk = u0 + sy * dj as f32 + sz * dk as f32;
                        let mw = [wjk * w0[0], wjk * w0[1]];
                        let mu = [mw[0] * (ujk + sx * 0.0), mw[1] * (ujk + sx * 1.0)];
                        // Nodes (0, dj, dk) and (1, dj, dk) of a lattice are side by side:
                        // one 4-lane add for their masses and momenta.
                        for a in 0..3 {
                            let q = at[a] + stride[a][0] * dj + stride[a][1] * dk;
                            let pair = <&mut [[f32; 2]; 2]>::try_from(&mut buf.mm[a][q..q + 2])
                                .expect("two nodes");
                            let add = Vec4::new(mw[0][a], mu[0][a], mw[1][a], mu[1][a]);
                            let sum =
                                Vec4::new(pair[0][0], pair[0][1], pair[1][0], pair[1][1]) + add;
                            *pair = [[sum.x, sum.y], [sum.z, sum.w]];
                        }
                    }
                }
            }
        });

    scratch.last = last;
    let near = scratch.near.as_ref().expect("set above");
    let first = scratch.last.is_none();
    let row_of = |a: usize, j: usize, k: usize, r: &Region| {
        if first {
            (r.lo[0], r.hi[0])
        } else {
            let (lo, hi) = near.row(Some(a), j, k);
            (lo.max(r.lo[0]), hi.min(r.hi[0]).max(lo.max(r.lo[0])))
        }
    };
    let blocks = &scratch.blocks;
    for a in 0..3 {
        let d = dims[a];
        let slab = d[0] * d[1];
        let r = faces[a];
        let (vel, mass, old) = (&mut grid.vel[a], &mut grid.mass[a], &mut grid.vel_old[a]);
        let ks = r.slabs();
        vel.data[ks.start * slab..ks.end * slab]
            .par_chunks_mut(slab)
            .zip(mass.data[ks.start * slab..ks.end * slab].par_chunks_mut(slab))
            .zip(old.data[ks.start * slab..ks.end * slab].par_chunks_mut(slab))
            .enumerate()
            .for_each(|(ds, ((vel, mass), old))| {
                let s = ks.start + ds;
                let b_lo = (s + 1).saturating_sub(BLOCK + 1) / BLOCK;
                let b_hi = ((s + 1) / BLOCK).min(blocks.len().saturating_sub(1));
                for j in r.lo[1]..r.hi[1] {
                    let (lo, hi) = row_of(a, j, s, &r);
                    let row = j * d[0] + lo..j * d[0] + hi;
                    // The rows of the blocks that hold slab `s`, in block order (at most
                    // three candidates, each slab lies in one or two).
                    let mut src: [&[[f32; 2]]; 3] = [&[]; 3];
                    let mut n = 0;
                    for buf in &blocks[b_lo..=b_hi] {
                        let f = buf.first_slab[a];
                        if buf.used && s >= f && s < f + buf.slabs[a] {
                            let off = (s - f) * slab;
                            src[n] = &buf.mm[a][off + row.start..off + row.end];
                            n += 1;
                        }
                    }
                    let (vel, mass, old) =
                        (&mut vel[row.clone()], &mut mass[row.clone()], &mut old[row]);
                    match n {
                        0 => merge_row([], vel, mass, old),
                        1 => merge_row([src[0]], vel, mass, old),
                        2 => merge_row([src[0], src[1]], vel, mass, old),
                        _ => merge_row(src, vel, mass, old),
                    }
                }
            });
    }
}

/// One row of the merge, fused with Eq. 4's division: the faces' masses and velocities
/// from the blocks' sums `src`, added from 0 in block order. Also copies the velocities to
/// `old` (for FLIP).
#[inline(always)]
fn merge_row<const N: usize>(
    src: [&[[f32; 2]]; N],
    vel: &mut [f32],
    mass: &mut [f32],
    old: &mut [f32],
) {
    let len = vel.len();
    let (mass, old) = (&mut mass[..len], &mut old[..len]);
    let src = src.map(|r| &r[..len]);
    for q in 0..len {
        let (mut m, mut p) = (0.0f32, 0.0f32);
        for r in &src {
            m += r[q][0];
            p += r[q][1];
        }
        let u = if m > 0.0 { p / m } else { 0.0 };
        (mass[q], vel[q], old[q]) = (m, u, u);
    }
}

/// Sets to 0 the faces of lattice `a` in the runs of `last` that the merge of this transfer
/// does not write (those of `near` within `r`).
fn clear_left(
    data: &mut [f32],
    d: [usize; 3],
    a: usize,
    last: &RowSpans,
    near: &RowSpans,
    r: Region,
) {
    let slab = d[0] * d[1];
    data.par_chunks_mut(slab)
        .enumerate()
        .for_each(|(k, plane)| {
            for j in 0..d[1] {
                let (l0, l1) = last.row(Some(a), j, k);
                if l0 >= l1 {
                    continue;
                }
                let inside = (r.lo[1]..r.hi[1]).contains(&j) && (r.lo[2]..r.hi[2]).contains(&k);
                let (c0, c1) = near.row(Some(a), j, k);
                let (c0, c1) = (c0.max(r.lo[0]), c1.min(r.hi[0]));
                let row = &mut plane[j * d[0]..(j + 1) * d[0]];
                if !inside || c0 >= c1 {
                    row[l0..l1].fill(0.0);
                } else {
                    row[l0..l1.min(c0).max(l0)].fill(0.0);
                    row[c1.max(l0).min(l1)..l1].fill(0.0);
                }
            }
        });
}

/// Eq. 5-6: particle velocities (and for APIC the affine `C`) from the grid. FLIP adds the
/// grid's change since the transfer to the particle's own velocity and blends with PIC.
pub fn grid_to_particles(particles: &mut Particles, grid: &MacGrid, solver: &Solver) {
    let inv_dx = 1.0 / grid.dx;
    let ratio = solver.flip_ratio;
    let (vel, old) = (&grid.vel, &grid.vel_old);
    let dims = [vel[0].dims, vel[1].dims, vel[2].dims];
    let kernel = MacKernel::new(inv_dx, dims);
    let it = particles
        .x
        .par_iter()
        .zip(particles.v.par_iter_mut())
        .zip(particles.c.par_iter_mut());
    // One loop per transfer, each with its lattices unrolled.
    match solver.transfer {
        TransferKind::Apic => it.for_each(|((&x, v), c)| {
            let st = kernel.stencil(x);
            let (u, grad) = apic_sample(&st, vel, dims);
            *v = Vec3::from(u);
            // Row `a` of `C` is lattice `a`'s gradient: column `d` holds component `d` of
            // all three.
            *c = Mat3::from_cols(
                Vec3::from(grad[0] * inv_dx),
                Vec3::from(grad[1] * inv_dx),
                Vec3::from(grad[2] * inv_dx),
            );
        }),
        TransferKind::Flip => it.for_each(|((&x, v), c)| {
            let st = kernel.stencil(x);
            let mut new_v = Vec3::ZERO;
            let mut change = Vec3::ZERO;
            for a in 0..3 {
                let (base, w) = st.lattice(a);
                let now = gather8(&vel[a].data, dims[a], base);
                let before = gather8(&old[a].data, dims[a], base);
                let diff = std::array::from_fn(|q| now[q] - before[q]);
                new_v[a] = trilinear(&now, &w);
                change[a] = trilinear(&diff, &w);
            }
            *v = (*v + change) * ratio + new_v * (1.0 - ratio);
            *c = Mat3::ZERO;
        }),
        TransferKind::Pic => it.for_each(|((&x, v), c)| {
            let st = kernel.stencil(x);
            for a in 0..3 {
                let (base, w) = st.lattice(a);
                v[a] = trilinear(&gather8(&vel[a].data, dims[a], base), &w);
            }
            *c = Mat3::ZERO;
        }),
    }
}

/// Trilinear value and, for Eq. 6, the gradient of the weights times the values (per
/// cell, not yet divided by `dx`), summed in loop order `dk, dj, di`. The three lattices
/// go in the lanes of a `Vec3A`: lane `a` does lattice `a`'s scalar arithmetic exactly.
/// Returns `u` and the gradient's components `[x, y, z]`, each by lattice.
#[inline(always)]
fn apic_sample(
    st: &MacStencil,
    vel: &[FaceField; 3],
    dims: [[usize; 3]; 3],
) -> (Vec3A, [Vec3A; 3]) {
    const SIGN: [f32; 2] = [-1.0, 1.0];
    // Spelled out: neither `[0, 1, 2].map(..)` nor a closure was inlined (a fifth of the
    // pass).
    let vals = [
        gather8(&vel[0].data, dims[0], st.lattice(0).0),
        gather8(&vel[1].data, dims[1], st.lattice(1).0),
        gather8(&vel[2].data, dims[2], st.lattice(2).0),
    ];
    let (w0, w1, w2) = (st.lanes(0), st.lanes(1), st.lanes(2));
    let mut u = Vec3A::ZERO;
    let mut grad = [Vec3A::ZERO; 3];
    for dk in 0..2 {
        for dj in 0..2 {
            let wjk = w1[dj] * w2[dk];
            for di in 0..2 {
                let q = di + 2 * dj + 4 * dk;
                let ui = Vec3A::new(vals[0][q], vals[1][q], vals[2][q]);
                u += w0[di] * wjk * ui;
                grad[0] += (SIGN[di] * wjk) * ui;
                grad[1] += (w0[di] * SIGN[dj] * w2[dk]) * ui;
                grad[2] += (w0[di] * w1[dj] * SIGN[dk]) * ui;
            }
        }
    }
    (u, grad)
}

/// Angular momentum about `origin` carried by the grid, `sum m_f (x_f - origin) x u_f e_a`,
/// kg m^2/s, in f64. With APIC, P2G preserves the particles' angular momentum including
/// the affine part, so this is also the particles' (the conservation tests use it).
pub fn grid_angular_momentum(grid: &MacGrid, origin: Vec3) -> [f64; 3] {
    let mut l = [0.0f64; 3];
    for a in 0..3 {
        let f = &grid.vel[a];
        let m = &grid.mass[a];
        let off = crate::grid::face_offset(a);
        for k in 0..f.dims[2] {
            for j in 0..f.dims[1] {
                for i in 0..f.dims[0] {
                    let idx = f.idx(i, j, k);
                    let mu = m.data[idx] as f64 * f.data[idx] as f64;
                    if mu == 0.0 {
                        continue;
                    }
                    let r = (Vec3::new(i as f32, j as f32, k as f32) + off) * grid.dx - origin;
                    let r = [r.x as f64, r.y as f64, r.z as f64];
                    let mut u = [0.0; 3];
                    u[a] = mu;
                    l[0] += r[1] * u[2] - r[2] * u[1];
                    l[1] += r[2] * u[0] - r[0] * u[2];
                    l[2] += r[0] * u[1] - r[1] * u[0];
                }
            }
        }
    }
    l
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Domain;
    use crate::particles::Kind;

    /// The parallel sort gives what a stable sort by cell gives, on any number of chunks:
    /// a nearly sorted store (particles a cell from where they were) with unsorted new
    /// particles at its end, as after a substep with splits.
    #[test]
    fn the_chunked_sort_is_the_stable_sort() {
        let domain = Domain {
            resolution: [24, 20, 16],
            cell_size: 0.1,
            open: [false; 6],
        };
        let grid = MacGrid::new(&domain, &[], 0.5);
        let mut seed = 5u64;
        let mut unit = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        let size = grid.size();
        let mut p = Particles::default();
        // Sorted by cell, then jittered by up to a cell; then 20k anywhere.
        let cells = grid.cell_count();
        for i in 0..200_000u32 {
            let c = i as usize * cells / 200_000;
            let [a, b, d] = grid.cell_coords(c);
            let centre = (Vec3::new(a as f32, b as f32, d as f32) + 0.5) * 0.1;
            let jitter = Vec3::new(unit(), unit(), unit()) * 0.2 - 0.1;
            p.push(centre + jitter, Vec3::splat(i as f32), 1.0, Kind::Grain, i);
        }
        for i in 0..20_000u32 {
            let x = Vec3::new(unit(), unit(), unit()) * size;
            p.push(x, Vec3::ZERO, 2.0, Kind::Dust, 200_000 + i);
        }
        for (i, c) in p.c.iter_mut().enumerate() {
            *c = Mat3::from_diagonal(Vec3::new(i as f32, -(i as f32), 0.5));
        }
        let keys: Vec<usize> = p.x.iter().map(|&x| grid.cell_of(x)).collect();
        let mut order: Vec<u32> = (0..p.len() as u32).collect();
        order.sort_by_key(|&i| keys[i as usize]);
        let mut want = p.clone();
        want.permute_into(&order, &mut Spare::default());
        let mut want_start = vec![0u32; cells + 1];
        for &k in &keys {
            want_start[k + 1] += 1;
        }
        for c in 0..cells {
            want_start[c + 1] += want_start[c];
        }
        for threads in [1, 3, 8] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut got = p.clone();
            let mut start = Vec::new();
            pool.install(|| {
                sort_by_cell_with(&mut got, &grid, &mut start, &mut SortScratch::default())
            });
            assert_eq!(start, want_start, "{threads} threads");
            assert!(got == want, "{threads} threads: not the stable order");
            // The step's sort: the same but for `c`, which is read through the order.
            let (mut got, mut s) = (p.clone(), SortScratch::default());
            pool.install(|| sort_by_cell_but_c(&mut got, &grid, &mut start, &mut s));
            assert_eq!(got.c, p.c, "{threads} threads: c moved");
            let affine = s.affine(&got.c);
            got.c = (0..got.len()).map(affine).collect();
            assert!(got == want, "{threads} threads: not the stable order");
            // Sorted already: nothing moves, and `c` is read in place.
            let sorted_c = got.c.clone();
            sort_by_cell_but_c(&mut got, &grid, &mut start, &mut s);
            let affine = s.affine(&got.c);
            assert!((0..got.len()).all(|q| affine(q) == sorted_c[q]));
        }
        // After a full sort, or a removal, every attribute is in one order: `affine` reads
        // `c` in place.
        let (mut full, mut s) = (p.clone(), SortScratch::default());
        sort_by_cell_with(&mut full, &grid, &mut Vec::new(), &mut s);
        let affine = s.affine(&full.c);
        assert!((0..full.len()).all(|q| affine(q) == full.c[q]));
        let (mut kept, mut s) = (p.clone(), SortScratch::default());
        sort_by_cell_but_c(&mut kept, &grid, &mut Vec::new(), &mut s);
        kept.c = (0..kept.len()).map(s.affine(&kept.c)).collect();
        // Several of the removal's chunks, and runs of removed particles across them.
        let remove: Vec<bool> = (0..kept.len())
            .map(|q| q % 3 == 0 || (70_000..140_000).contains(&q))
            .collect();
        let mut want = kept.clone();
        want.retain_mask(&remove.iter().map(|r| !r).collect::<Vec<_>>());
        s.remove_marked(&mut kept, &remove);
        assert!(kept == want, "the removal is not retain_mask");
        let affine = s.affine(&kept.c);
        assert!((0..kept.len()).all(|q| affine(q) == kept.c[q]));
    }

    /// The step's transfers (the sort leaving `C`, the transfer reading it through the
    /// order, `grid_to_particles` writing it back) give the grid and the particles that the
    /// sort of every attribute gives, to the bit, under APIC.
    #[test]
    fn the_transfer_reads_c_through_the_sort() {
        let domain = Domain {
            resolution: [12, 10, 14],
            cell_size: 0.1,
            open: [false; 6],
        };
        let base = MacGrid::new(&domain, &[], 0.5);
        let mut rng = crate::sampling::Rng::new(9);
        let mut p = Particles::default();
        let size = base.size();
        for i in 0..30_000u32 {
            let x = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * size;
            let v = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) - 0.5;
            p.push(x, v, 1.0 + rng.next_f32(), Kind::Grain, i);
        }
        for c in p.c.iter_mut() {
            let mut r = || Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) - 0.5;
            *c = Mat3::from_cols(r(), r(), r()) * 10.0;
        }
        let solver = crate::params::Params::default().solver;
        assert_eq!(solver.transfer, TransferKind::Apic);
        let run = |step: bool| {
            let (mut p, mut grid) = (p.clone(), base.clone());
            let (mut start, mut sort) = (Vec::new(), SortScratch::default());
            let mut scratch = P2gScratch::new(&grid);
            if step {
                sort_by_cell_but_c(&mut p, &grid, &mut start, &mut sort);
                let affine = sort.affine(&p.c);
                particles_to_grid_with(
                    &p,
                    affine,
                    &mut grid,
                    &start,
                    solver.transfer,
                    &mut scratch,
                );
            } else {
                sort_by_cell_with(&mut p, &grid, &mut start, &mut sort);
                particles_to_grid(&p, &mut grid, &start, solver.transfer, &mut scratch);
            }
            grid_to_particles(&mut p, &grid, &solver);
            (p, grid)
        };
        let ((p1, g1), (p2, g2)) = (run(false), run(true));
        let bits = |v: &[f32]| v.iter().map(|u| u.to_bits()).collect::<Vec<_>>();
        for a in 0..3 {
            assert_eq!(bits(&g1.vel[a].data), bits(&g2.vel[a].data), "lattice {a}");
            assert_eq!(
                bits(&g1.mass[a].data),
                bits(&g2.mass[a].data),
                "lattice {a}"
            );
        }
        assert!(p1 == p2, "the particles after the transfers differ");
        // The test means something only if the sort moved particles and `C` mattered.
        assert!(p1.id != p.id);
        assert!(g1.vel[0].data.iter().any(|&u| u != 0.0));
    }
}
