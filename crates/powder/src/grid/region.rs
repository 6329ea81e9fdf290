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
    if r.is_empty() {
        return;
    }
    let slab = dims[0] * dims[1];
    data[r.lo[2] * slab..r.hi[2] * slab]
        .par_chunks_mut(slab)
        .enumerate()
        .for_each(|(dk, plane)| {
            let k = r.lo[2] + dk;
            for j in r.lo[1]..r.hi[1] {
                for i in r.lo[0]..r.hi[0] {
                    let l = i + dims[0] * j;
                    f(l + k * slab, [i, j, k], &mut plane[l]);
                }
            }
        });
}

/// The nodes of `r`, in parallel.
pub fn nodes_of(r: Region) -> impl ParallelIterator<Item = [usize; 3]> {
    let (lo, hi) = (r.lo, r.hi);
    let ks = if r.is_empty() { 0..0 } else { lo[2]..hi[2] };
    ks.into_par_iter().flat_map_iter(move |k| {
        (lo[1]..hi[1]).flat_map(move |j| (lo[0]..hi[0]).map(move |i| [i, j, k]))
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
