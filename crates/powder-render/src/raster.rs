//! Splatting spheres into a depth buffer: each sphere is tested only on the pixels of its
//! projected footprint, binned into bands of rows that rayon fills in parallel, each band
//! with its own slice of the z-buffer.

use rayon::prelude::*;

/// Rows per band: 16 rows of a 960-pixel image keep the band's buffers in L2.
pub const BAND: usize = 16;

/// The pixels `[x0, x1) x [y0, y1)` a sphere may cover, already clipped to the image;
/// empty when `x0 >= x1` or `y0 >= y1`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Footprint {
    pub x0: u32,
    pub x1: u32,
    pub y0: u32,
    pub y1: u32,
}

impl Footprint {
    pub const EMPTY: Footprint = Footprint {
        x0: 0,
        x1: 0,
        y0: 0,
        y1: 0,
    };

    /// The pixels whose centres may lie within `radius` of (`cx`, `cy`).
    pub fn around(cx: f32, cy: f32, radius: f32, width: usize, height: usize) -> Footprint {
        let clip = |v: f32, n: usize| v.clamp(0.0, n as f32) as u32;
        Footprint {
            x0: clip((cx - radius - 0.5).floor(), width),
            x1: clip((cx + radius + 0.5).ceil(), width),
            y0: clip((cy - radius - 0.5).floor(), height),
            y1: clip((cy + radius + 0.5).ceil(), height),
        }
    }

    fn is_empty(&self) -> bool {
        self.x0 >= self.x1 || self.y0 >= self.y1
    }
}

/// Nearest sphere per pixel: its depth and index (`NONE` where none covers the pixel).
#[derive(Clone, Debug)]
pub struct DepthBuffer {
    pub width: usize,
    pub height: usize,
    pub depth: Vec<f32>,
    pub id: Vec<u32>,
}

pub const NONE: u32 = u32::MAX;

/// Rasterises every sphere `p` over its footprint: `hit(p, x, y)` is its depth at pixel
/// (x, y), if it covers it. The nearer depth wins, the lower index on a tie, so the result
/// does not depend on thread count or timing. `init` is the depth already there (static
/// geometry), or infinity.
pub fn rasterise(
    width: usize,
    height: usize,
    feet: &[Footprint],
    init: Option<&[f32]>,
    hit: impl Fn(u32, usize, usize) -> Option<f32> + Sync,
) -> DepthBuffer {
    let bands = height.div_ceil(BAND);
    // Counting sort of spheres by band: each band's list stays in index order.
    let mut start = vec![0u32; bands + 1];
    for f in feet.iter().filter(|f| !f.is_empty()) {
        for b in f.y0 as usize / BAND..=(f.y1 as usize - 1) / BAND {
            start[b + 1] += 1;
        }
    }
    for b in 0..bands {
        start[b + 1] += start[b];
    }
    let mut fill = start.clone();
    let mut items = vec![0u32; start[bands] as usize];
    for (p, f) in feet.iter().enumerate().filter(|(_, f)| !f.is_empty()) {
        for b in f.y0 as usize / BAND..=(f.y1 as usize - 1) / BAND {
            items[fill[b] as usize] = p as u32;
            fill[b] += 1;
        }
    }

    let mut depth = match init {
        Some(d) => d.to_vec(),
        None => vec![f32::INFINITY; width * height],
    };
    let mut id = vec![NONE; width * height];
    depth
        .par_chunks_mut(BAND * width)
        .zip(id.par_chunks_mut(BAND * width))
        .enumerate()
        .for_each(|(b, (depth, id))| {
            let (row0, row1) = (b * BAND, ((b + 1) * BAND).min(height));
            for &p in &items[start[b] as usize..start[b + 1] as usize] {
                let f = feet[p as usize];
                for y in (f.y0 as usize).max(row0)..(f.y1 as usize).min(row1) {
                    let row = (y - row0) * width;
                    for x in f.x0 as usize..f.x1 as usize {
                        if let Some(z) = hit(p, x, y) {
                            let i = row + x;
                            if z < depth[i] {
                                depth[i] = z;
                                id[i] = p;
                            }
                        }
                    }
                }
            }
        });
    DepthBuffer {
        width,
        height,
        depth,
        id,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearer_wins_and_ties_go_to_the_lower_index() {
        // (centre, radius, depth): 0 and 1 tie at (5, 5); 2 is nearer there; 3 is apart.
        let spheres = [
            ((5.0, 5.0), 2.0, 2.0),
            ((5.0, 5.0), 2.0, 2.0),
            ((6.0, 5.0), 1.0, 1.0),
            ((30.0, 30.0), 20.0, 1.0),
        ];
        let feet: Vec<Footprint> = spheres
            .iter()
            .map(|&((x, y), r, _)| Footprint::around(x, y, r, 40, 40))
            .collect();
        let b = rasterise(40, 40, &feet, None, |p, x, y| {
            let ((cx, cy), r, z) = spheres[p as usize];
            let (dx, dy) = (x as f32 + 0.5 - cx, y as f32 + 0.5 - cy);
            (dx * dx + dy * dy <= r * r).then_some(z)
        });
        assert_eq!(b.id[5 * 40 + 5], 2);
        assert_eq!(b.id[4 * 40 + 4], 0);
        assert_eq!(b.depth[4 * 40 + 4], 2.0);
        assert_eq!(b.id[39 * 40 + 39], 3);
        assert_eq!(b.id[16 * 40 + 16], 3);
        assert_eq!(b.id[0], NONE);
        assert_eq!(b.depth[0], f32::INFINITY);
    }
}
