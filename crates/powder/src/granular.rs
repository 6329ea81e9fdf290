//! Sand as a fluid (Alg. 1 lines 5-6, Eq. 7-12; Zhu and Bridson 2005): after projection,
//! each Material cell is rigid if friction can stop its deformation within one step;
//! 6-connected rigid cells move as rigid bodies, the rest feel the frictional stress.

use crate::grid::region::RowSpans;
use crate::grid::{cell_index, face_dims, inner_faces, Label, MacGrid};
use crate::params::Material;
use glam::Vec3;
use powder_pressure::union_find::{find, union};
use rayon::prelude::*;

/// Symmetric 3x3 as `[xx, yy, zz, xy, xz, yz]`.
pub type Sym = [f32; 6];

#[inline]
fn sym_index(a: usize, b: usize) -> usize {
    match (a.min(b), a.max(b)) {
        (0, 0) => 0,
        (1, 1) => 1,
        (2, 2) => 2,
        (0, 1) => 3,
        (0, 2) => 4,
        _ => 5,
    }
}

/// Frobenius norm of a symmetric tensor.
#[inline]
pub fn frobenius(s: &Sym) -> f32 {
    (s[0] * s[0] + s[1] * s[1] + s[2] * s[2] + 2.0 * (s[3] * s[3] + s[4] * s[4] + s[5] * s[5]))
        .sqrt()
}

/// No group.
pub const NO_GROUP: u32 = u32::MAX;

/// Steps of `dt / 3` in which Eq. 12 is applied. A yielding cell's stress `s D` is, to
/// Eq. 12, a viscosity `s / rho` stepped explicitly, whose number `s dt / (rho dx^2)` is
/// the ratio of the friction to the stress that would stop the cell: just under 1 past
/// the yield test. An explicit step of `div(s D)` on a divergence-free velocity is stable
/// up to 1/3; in one step of `dt` the unstable modes packed the grains that the Explosion
/// blows against its walls into cells at 6.8 times rest (11 without the volume
/// correction's cap; tests/packing.rs). Three steps keep every one within 1/3 and friction
/// at full strength.
const FRICTION_SUBSTEPS: usize = 3;

/// Buffers reused across steps.
#[derive(Clone, Default)]
pub struct GranularScratch {
    rigid: Vec<bool>,
    /// The stress per cell, by component (`Sym`'s order): rows of one component load
    /// whole into the lanes of the friction's face loop.
    sigma: [Vec<f32>; 6],
    group: Vec<u32>,
    /// The runs of rigid cells along x, per z plane (`find_groups`).
    rigid_runs: Vec<PlaneRigidRuns>,
    /// Per rigid run (in index order), its union-find parent.
    parent: Vec<u32>,
    /// Per rigid run, its group.
    run_group: Vec<u32>,
    /// Runs of this step's Material cells, and of the last step's (`None` before the
    /// first): only those cells hold a nonzero `rigid`, `sigma` or `group`.
    fluid: Option<RowSpans>,
    last: Option<RowSpans>,
}

impl GranularScratch {
    /// Rigid group of each cell from the last `apply`, `NO_GROUP` for none.
    pub fn groups(&self) -> &[u32] {
        &self.group
    }
}

/// What the yield test found.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GranularReport {
    pub rigid_cells: u32,
    pub groups: u32,
}

/// Strides of the cells and of the face lattices: the kernels find neighbours by offsets,
/// not by coordinates.
#[derive(Clone, Copy)]
struct Strides {
    /// Of the cells along x, y, z.
    cell: [usize; 3],
    /// `face[a][b]`: of lattice `a` along axis `b`.
    face: [[usize; 3]; 3],
}

impl Strides {
    fn new(n: [usize; 3]) -> Self {
        let face = [0, 1, 2].map(|a| {
            let d = face_dims(n, a);
            [1, d[0], d[0] * d[1]]
        });
        Self {
            cell: [1, n[0], n[0] * n[1]],
            face,
        }
    }
}

/// Eq. 7: `D = (grad u + grad u^T) / 2` at the centre of cell `c`, by central differences
/// over Material neighbours (one-sided where a neighbour is not Material, so the free
/// surface and the walls add no false shear).
pub fn strain_rate(g: &MacGrid, c: [usize; 3]) -> Sym {
    let faces = [0, 1, 2].map(|a| g.vel[a].idx(c[0], c[1], c[2]));
    strain_rate_at(g, &Strides::new(g.n), g.cell(c[0], c[1], c[2]), c, faces)
}

/// [`strain_rate`] of the cell of index `c` and coordinates `ijk`, whose low face on
/// lattice `a` is node `faces[a]`.
#[inline]
fn strain_rate_at(g: &MacGrid, st: &Strides, c: usize, ijk: [usize; 3], faces: [usize; 3]) -> Sym {
    let inv_dx = 1.0 / g.dx;
    // Whether the neighbours below and above along each axis are Material.
    let material = [0, 1, 2].map(|b| {
        let lo = ijk[b] > 0 && g.label[c - st.cell[b]] == Label::Fluid;
        let up = ijk[b] + 1 < g.n[b] && g.label[c + st.cell[b]] == Label::Fluid;
        (lo, up)
    });
    let mut grad = [[0.0f32; 3]; 3]; // grad[a][b] = d u_a / d x_b
    for a in 0..3 {
        let (u, s, f) = (&g.vel[a].data, st.face[a], faces[a]);
        grad[a][a] = (u[f + s[a]] - u[f]) * inv_dx;
        // Component `a` at the centre of the cell whose low face is node `q`.
        let centre = |q: usize| 0.5 * (u[q] + u[q + s[a]]);
        for b in 0..3 {
            if b == a {
                continue;
            }
            grad[a][b] = match material[b] {
                (true, true) => (centre(f + s[b]) - centre(f - s[b])) * 0.5 * inv_dx,
                (true, false) => (centre(f) - centre(f - s[b])) * inv_dx,
                (false, true) => (centre(f + s[b]) - centre(f)) * inv_dx,
                (false, false) => 0.0,
            };
        }
    }
    let d = |a: usize, b: usize| 0.5 * (grad[a][b] + grad[b][a]);
    [d(0, 0), d(1, 1), d(2, 2), d(0, 1), d(0, 2), d(1, 2)]
}

/// Eq. 7-12 on the projected grid velocity. `pressure` is the projection's, Pa.
pub fn apply(
    grid: &mut MacGrid,
    scratch: &mut GranularScratch,
    material: &Material,
    dt: f32,
) -> GranularReport {
    let cells = grid.cell_count();
    let rho = material.density;
    scratch.rigid.resize(cells, false);
    scratch.sigma.iter_mut().for_each(|s| s.resize(cells, 0.0));
    scratch.group.resize(cells, NO_GROUP);
    // Clear what the last step set (everything the first time), then work on the
    // Material cells only.
    let mut fluid = scratch.last.take().unwrap_or_else(|| RowSpans::new(grid.n));
    match scratch.fluid.as_ref() {
        // The flags and stresses in one pass over the old runs: one pass an array took
        // 2.0-2.4 ms a substep in the Explosion, these two 1.5-1.6.
        Some(last) => {
            let sigma = scratch.sigma.each_mut().map(|s| &mut s[..]);
            last.for_each_cell_row_n(&mut scratch.rigid, sigma, |_, _, rigid, sigma| {
                rigid.fill(false);
                sigma.into_iter().for_each(|s| s.fill(0.0));
            });
            last.for_each_cell(&mut scratch.group, |_, g| *g = NO_GROUP);
        }
        None => {
            scratch.rigid.par_iter_mut().for_each(|r| *r = false);
            for s in &mut scratch.sigma {
                s.par_iter_mut().for_each(|v| *v = 0.0);
            }
            scratch.group.par_iter_mut().for_each(|g| *g = NO_GROUP);
        }
    }
    fluid.copy_from(&grid.material);
    scratch.last = scratch.fluid.replace(fluid);
    let fluid = scratch.fluid.as_ref().expect("set above");

    // Eq. 8-10: frictional and rigid stress, and the yield test.
    stresses(
        grid,
        fluid,
        &mut scratch.rigid,
        &mut scratch.sigma,
        material,
        dt,
        true,
    );
    let (groups, refs) = find_groups(grid, scratch);
    let fluid = scratch.fluid.as_ref().expect("set above");
    project_rigid_groups(grid, fluid, &scratch.group, groups, &refs);
    // Eq. 12 in `FRICTION_SUBSTEPS` steps, the yielding cells' stress taken again before
    // each: see `FRICTION_SUBSTEPS`.
    let k = dt / (rho * FRICTION_SUBSTEPS as f32);
    for sub in 0..FRICTION_SUBSTEPS {
        if sub > 0 {
            let (rigid, sigma) = (&mut scratch.rigid, &mut scratch.sigma);
            stresses(grid, fluid, rigid, sigma, material, dt, false);
        }
        apply_frictional_stress(grid, fluid, &scratch.sigma, &scratch.group, k);
    }
    GranularReport {
        rigid_cells: fluid
            .par_runs()
            .map(|(c, m)| scratch.rigid[c..c + m].iter().filter(|&&r| r).count())
            .sum::<usize>() as u32,
        groups,
    }
}

/// Eq. 8-10 on the grid velocity as it is. With `decide`, the yield test too: rigid cells
/// take the stress that would stop them, `rho D dx^2 / dt`. Without, only the yielding
/// cells' stress is taken again (the rigid cells keep theirs).
fn stresses(
    g: &MacGrid,
    fluid: &RowSpans,
    rigid: &mut [bool],
    sigma: &mut [Vec<f32>; 6],
    material: &Material,
    dt: f32,
    decide: bool,
) {
    let (rho, dx) = (material.density, g.dx);
    let sin_phi = material.friction_angle.to_radians().sin();
    // |sigma_rigid|_F = rho |D|_F dx^2 / dt; friction supplies up to sqrt(3) sin(phi) p + c.
    let rigid_scale = rho * dx * dx / dt;
    let friction_per_pa = 3f32.sqrt() * sin_phi;
    let st = Strides::new(g.n);
    let sigma = sigma.each_mut().map(|s| &mut s[..]);
    fluid.for_each_cell_row_n(rigid, sigma, |c0, [i0, j, k], rigid, mut sigma| {
        let faces0 = [0, 1, 2].map(|a| g.vel[a].idx(i0, j, k));
        for (q, rigid) in rigid.iter_mut().enumerate() {
            let c = c0 + q;
            if g.label[c] != Label::Fluid || (!decide && *rigid) {
                continue;
            }
            let mut set = |s: Sym| sigma.iter_mut().zip(s).for_each(|(out, s)| out[q] = s);
            let d = strain_rate_at(g, &st, c, [i0 + q, j, k], faces0.map(|f| f + q));
            let norm_d = frobenius(&d);
            let p = g.pressure[c].max(0.0);
            // Signs: Eq. 12 adds `dt / rho div(sigma)`, and for that to resist
            // deformation (as friction must) the stress points along +D. The paper's
            // minus signs in Eq. 8-9 belong to Zhu and Bridson's opposite stress
            // convention; taken with Eq. 12 as printed they would speed shear up. Only
            // magnitudes enter Eq. 10.
            let friction = friction_per_pa * p;
            if decide && rigid_scale * norm_d <= friction + material.cohesion {
                *rigid = true;
                set(d.map(|x| rigid_scale * x));
            } else if norm_d > 0.0 && p > 0.0 {
                // Never more than would stop the cell in `dt` (a later substep sees a
                // smaller D): each substep's number stays within 1/3.
                let s = friction.min(rigid_scale * norm_d) / norm_d;
                set(d.map(|x| s * x));
            } else {
                set([0.0; 6]);
            }
        }
    });
}

/// One z plane's runs of rigid cells along x, row after row: row `j`'s are
/// `runs[start[j]..start[j + 1]]`, each `[lo, hi)`.
#[derive(Clone, Default)]
struct PlaneRigidRuns {
    start: Vec<u32>,
    runs: Vec<[u32; 2]>,
}

impl PlaneRigidRuns {
    fn row(&self, j: usize) -> &[[u32; 2]] {
        &self.runs[self.start[j] as usize..self.start[j + 1] as usize]
    }

    /// Each row `j` as `(j, place of its first run in the plane, its runs)`.
    fn rows(&self) -> impl Iterator<Item = (usize, usize, &[[u32; 2]])> {
        (0..self.start.len() - 1).map(|j| (j, self.start[j] as usize, self.row(j)))
    }
}

/// Labels 6-connected rigid cells with group ids; returns the count and each group's
/// reference point (mean cell centre), m.
///
/// Groups are numbered in the order of their first cell (by index), and their centres
/// summed in integers, exact in any order. Runs of rigid cells along x are joined where
/// they overlap a run of the row before along y or z: the runs are found and the groups
/// written plane by plane in parallel, and only the joins (one per touching pair of runs)
/// go on one thread. A flood fill cell by cell, all on one thread, took 3.9-7.5 ms a
/// substep in the Explosion (this 0.7-0.9 on two), and summed the centres in f32 in its
/// order of visit, exact only while a sum stays below 2^23 half cells: the Explosion's
/// largest group (210k cells) had its centre 0.06 mm off.
fn find_groups(grid: &MacGrid, s: &mut GranularScratch) -> (u32, Vec<Vec3>) {
    // `group` is `NO_GROUP` everywhere (see `apply`); rigid cells are Material cells.
    let n = grid.n;
    let (nx, ny) = (n[0], n[1]);
    let fluid = s.fluid.as_ref().expect("set by apply");
    s.rigid_runs.resize_with(n[2], Default::default);
    let rigid = &s.rigid;
    s.rigid_runs
        .par_iter_mut()
        .enumerate()
        .for_each(|(k, plane)| {
            plane.start.clear();
            plane.runs.clear();
            for j in 0..ny {
                plane.start.push(plane.runs.len() as u32);
                let (lo, hi) = fluid.row(None, j, k);
                let row = &rigid[nx * (j + ny * k)..][..nx];
                let mut i = lo;
                while i < hi {
                    if !row[i] {
                        i += 1;
                        continue;
                    }
                    let first = i;
                    while i < hi && row[i] {
                        i += 1;
                    }
                    plane.runs.push([first as u32, i as u32]);
                }
            }
            plane.start.push(plane.runs.len() as u32);
        });
    // Runs in index order: plane `k`'s are `first[k]..first[k + 1]`.
    let mut first = Vec::with_capacity(n[2] + 1);
    first.push(0usize);
    for plane in &s.rigid_runs {
        first.push(first[first.len() - 1] + plane.runs.len());
    }
    let parent = &mut s.parent;
    parent.clear();
    parent.extend(0..first[n[2]] as u32);
    let overlap = |a: [u32; 2], b: [u32; 2]| a[0] < b[1] && b[0] < a[1];
    // Joins each run of `row` (its runs from index `at`) with the runs of `beside` (from
    // `at_beside`) that it overlaps; both lists are in order of `i`.
    let mut join = |row: &[[u32; 2]], at: usize, beside: &[[u32; 2]], at_beside: usize| {
        let mut q = 0;
        for (p, &r) in row.iter().enumerate() {
            while q < beside.len() && beside[q][1] <= r[0] {
                q += 1;
            }
            let mut t = q;
            while t < beside.len() && overlap(r, beside[t]) {
                union(parent, (at + p) as u32, (at_beside + t) as u32);
                t += 1;
            }
        }
    };
    for (k, plane) in s.rigid_runs.iter().enumerate() {
        for (j, at, row) in plane.rows() {
            if row.is_empty() {
                continue;
            }
            let at = first[k] + at;
            if j > 0 {
                join(
                    row,
                    at,
                    plane.row(j - 1),
                    first[k] + plane.start[j - 1] as usize,
                );
            }
            if k > 0 {
                let below = &s.rigid_runs[k - 1];
                join(
                    row,
                    at,
                    below.row(j),
                    first[k - 1] + below.start[j] as usize,
                );
            }
        }
    }
    // Groups in the order of their first run, which holds their first cell and is their
    // root (`union` keeps the smallest); the sums of their cells' coordinates, exactly.
    let mut sums: Vec<[u64; 4]> = Vec::new();
    let run_group = &mut s.run_group;
    run_group.clear();
    for (k, plane) in s.rigid_runs.iter().enumerate() {
        for (j, at, row) in plane.rows() {
            let at = first[k] + at;
            for (p, &[lo, hi]) in row.iter().enumerate() {
                let root = find(parent, (at + p) as u32) as usize;
                let id = if root == at + p {
                    sums.push([0; 4]);
                    sums.len() as u32 - 1
                } else {
                    run_group[root]
                };
                run_group.push(id);
                let (len, [lo, hi]) = ((hi - lo) as u64, [lo as u64, hi as u64]);
                let sum = &mut sums[id as usize];
                sum[0] += len;
                sum[1] += (lo + hi - 1) * len / 2;
                sum[2] += j as u64 * len;
                sum[3] += k as u64 * len;
            }
        }
    }
    let (run_group, runs) = (&s.run_group, &s.rigid_runs);
    s.group
        .par_chunks_mut(nx * ny)
        .zip(runs)
        .enumerate()
        .for_each(|(k, (cells, plane))| {
            for (j, at, row) in plane.rows() {
                for (p, &[lo, hi]) in row.iter().enumerate() {
                    let id = run_group[first[k] + at + p];
                    cells[nx * j + lo as usize..nx * j + hi as usize].fill(id);
                }
            }
        });
    let refs = sums
        .iter()
        .map(|&[count, i, j, k]| {
            let mean = |sum: u64| ((sum as f64 / count as f64 + 0.5) * grid.dx as f64) as f32;
            Vec3::new(mean(i), mean(j), mean(k))
        })
        .collect::<Vec<_>>();
    (refs.len() as u32, refs)
}

/// The group a face belongs to: that of a rigid cell on either side, unless it touches a
/// solid (whose velocity it keeps).
#[inline]
pub fn face_group(g: &MacGrid, group: &[u32], a: usize, f: [usize; 3]) -> u32 {
    FaceRow::new(g, a, f[1], f[2]).group(g, group, f[0])
}

/// The cells either side of the faces `i` of row `(j, k)` of lattice `a`, by offsets: the
/// cell above face `i` is `base + i`, the one below `base + i - step`, where inside.
#[derive(Clone, Copy)]
pub(crate) struct FaceRow {
    a: usize,
    base: usize,
    step: usize,
    /// The row's coordinate along `a` (unused for `a = 0`, where it is `i`).
    along: usize,
    n_a: usize,
    /// Beyond the grid below and above along `a`: Solid for a wall, Air for an open side.
    beyond: [Label; 2],
}

impl FaceRow {
    #[inline]
    pub(crate) fn new(g: &MacGrid, a: usize, j: usize, k: usize) -> Self {
        let n = g.n;
        let beyond = |side: usize| {
            if g.open[side] {
                Label::Air
            } else {
                Label::Solid
            }
        };
        Self {
            a,
            base: n[0] * (j + n[1] * k),
            step: [1, n[0], n[0] * n[1]][a],
            along: [0, j, k][a],
            n_a: n[a],
            beyond: [beyond(2 * a), beyond(2 * a + 1)],
        }
    }

    #[inline]
    fn along(&self, i: usize) -> usize {
        if self.a == 0 {
            i
        } else {
            self.along
        }
    }

    /// The cell above face `i`, if inside the grid.
    #[inline]
    pub(crate) fn above(&self, i: usize) -> Option<usize> {
        (self.along(i) < self.n_a).then_some(self.base + i)
    }

    /// The cell below face `i`, if inside the grid.
    #[inline]
    pub(crate) fn below(&self, i: usize) -> Option<usize> {
        (self.along(i) > 0).then(|| self.base + i - self.step)
    }

    /// [`MacGrid::face_sides`] of face `i`.
    #[inline]
    pub(crate) fn sides(&self, label: &[Label], i: usize) -> (Label, Label) {
        let lo = self.below(i).map_or(self.beyond[0], |c| label[c]);
        let hi = self.above(i).map_or(self.beyond[1], |c| label[c]);
        (lo, hi)
    }

    /// Groups of the cells above and below face `i` (`NO_GROUP` beyond the grid).
    #[inline]
    fn groups(&self, group: &[u32], i: usize) -> [u32; 2] {
        let side = |c: Option<usize>| c.map_or(NO_GROUP, |c| group[c]);
        [side(self.above(i)), side(self.below(i))]
    }

    /// Whether none of faces `i..i + m` has a grouped cell on either side (`groups` is
    /// `[NO_GROUP; 2]` for each), tested over the cells' slices at once.
    #[inline]
    fn none_grouped(&self, group: &[u32], i: usize, m: usize) -> bool {
        let free = |cells: &[u32]| cells.iter().fold(true, |f, &g| f & (g == NO_GROUP));
        if self.a == 0 {
            // The faces' cells along x: `i - 1` (from face 1 on) to `i + m - 1` (to the
            // last cell).
            let (lo, hi) = (i.saturating_sub(1), (i + m).min(self.n_a));
            return lo >= hi || free(&group[self.base + lo..self.base + hi]);
        }
        let above = self.along < self.n_a;
        let below = self.along > 0;
        (!above || free(&group[self.base + i..][..m]))
            && (!below || free(&group[self.base + i - self.step..][..m]))
    }

    /// [`face_group`] of face `i`.
    #[inline]
    pub(crate) fn group(&self, g: &MacGrid, group: &[u32], i: usize) -> u32 {
        let ids = self.groups(group, i);
        // Most faces have no rigid side: no need for their labels.
        if ids == [NO_GROUP; 2] {
            return NO_GROUP;
        }
        let (lo, hi) = self.sides(&g.label, i);
        face_group_of(ids, lo, hi)
    }
}

/// [`face_group`] from the face's [`FaceRow::groups`] and its sides `lo`, `hi`.
#[inline]
fn face_group_of([above, below]: [u32; 2], lo: Label, hi: Label) -> u32 {
    if lo == Label::Solid || hi == Label::Solid {
        NO_GROUP
    } else if above != NO_GROUP {
        above
    } else {
        below
    }
}

/// Rigid-motion basis of component `a` at offset `r`: `u_a = phi . [u_bar; omega]`,
/// since `(omega x r)_a = omega . (r x e_a)`.
#[inline]
fn basis(a: usize, r: Vec3) -> [f64; 6] {
    let mut e = Vec3::ZERO;
    e[a] = 1.0;
    let rx = r.cross(e);
    let mut phi = [0.0f64; 6];
    phi[a] = 1.0;
    phi[3] = rx.x as f64;
    phi[4] = rx.y as f64;
    phi[5] = rx.z as f64;
    phi
}

/// A face between a rigid group's cell and a solid.
struct Contact {
    group: u32,
    axis: usize,
    /// +1 when the solid is on the high side of the face, -1 when on the low side.
    sign: f32,
    r: Vec3,
    mu: f32,
    /// Momentum the solid took from this face by pinning it, kg m/s (>= 0).
    pinned: f64,
    /// Normal velocity of the solid at the face, m/s (moving colliders).
    solid_u: f32,
}

/// A face of a rigid group, found by the sums for the projection to set.
struct RigidFace {
    idx: usize,
    group: u32,
    /// Offset from the group's reference point, m.
    r: Vec3,
}

/// z-slabs per block of the group sums.
const SUM_BLOCK: usize = 4;
/// Faces per chunk of a row that the group sums pass over at once when no cell beside them
/// is in a group.
const GROUP_CHUNK: usize = 16;
/// Up to this many groups, each block sums into its own dense table.
const DENSE_GROUPS: usize = 512;

/// Per-group sums over faces: the 6x6 Gram matrix and right-hand side of the rigid fit,
/// the momentum before projection, and the contacts with solids.
struct GroupSums {
    gram: Vec<[f64; 36]>,
    rhs: Vec<[f64; 6]>,
    old_momentum: Vec<[f64; 3]>,
    contacts: Vec<Contact>,
}

impl GroupSums {
    fn new(ng: usize) -> Self {
        Self {
            gram: vec![[0.0; 36]; ng],
            rhs: vec![[0.0; 6]; ng],
            old_momentum: vec![[0.0; 3]; ng],
            contacts: Vec::new(),
        }
    }

    fn add(&mut self, o: GroupSums) {
        for g in 0..self.gram.len() {
            for q in 0..36 {
                self.gram[g][q] += o.gram[g][q];
            }
            for q in 0..6 {
                self.rhs[g][q] += o.rhs[g][q];
            }
            for q in 0..3 {
                self.old_momentum[g][q] += o.old_momentum[g][q];
            }
        }
        self.contacts.extend(o.contacts);
    }
}

/// The sums over the faces of lattice `a` in z-slabs `k0..k1` (only faces of the runs
/// `fluid` of the Material cells can have a rigid side), and the faces of the groups there.
#[allow(clippy::too_many_arguments)]
fn sum_faces(
    grid: &MacGrid,
    fluid: &RowSpans,
    group: &[u32],
    refs: &[Vec3],
    ng: usize,
    a: usize,
    k0: usize,
    k1: usize,
) -> (GroupSums, Vec<RigidFace>) {
    let mut out = GroupSums::new(ng);
    let mut faces = Vec::new();
    let off = crate::grid::face_offset(a);
    let r = grid.active_faces(a);
    for k in k0.max(r.lo[2])..k1.min(r.hi[2]) {
        for j in r.lo[1]..r.hi[1] {
            let (lo, hi) = fluid.row(Some(a), j, k);
            let row = FaceRow::new(grid, a, j, k);
            let row_idx = grid.vel[a].idx(0, j, k);
            let (i0, i1) = (lo.max(r.lo[0]), hi.min(r.hi[0]));
            // A run across scattered dust (the Explosion's) has long stretches without a
            // group: chunks of such faces go at once.
            let busy = (i0..i1)
                .step_by(GROUP_CHUNK)
                .filter(|&c| !row.none_grouped(group, c, GROUP_CHUNK.min(i1 - c)))
                .flat_map(|c| c..(c + GROUP_CHUNK).min(i1));
            for i in busy {
                // A face with no rigid side is neither in a group nor a contact.
                let ids = row.groups(group, i);
                if ids == [NO_GROUP; 2] {
                    continue;
                }
                let f = [i, j, k];
                let pos = (Vec3::new(i as f32, j as f32, k as f32) + off) * grid.dx;
                let idx = row_idx + i;
                let m = grid.mass[a].data[idx] as f64;
                let (lo, hi) = row.sides(&grid.label, i);
                let id = face_group_of(ids, lo, hi);
                if id == NO_GROUP {
                    // Only a face between Material and a solid can be a contact.
                    let touches = matches!(
                        (lo, hi),
                        (Label::Fluid, Label::Solid) | (Label::Solid, Label::Fluid)
                    );
                    if !touches {
                        continue;
                    }
                    if let Some(c) = contact(grid, group, a, f, pos, refs) {
                        let approach = (grid.vel_old[a].data[idx] - c.solid_u) * c.sign;
                        out.contacts.push(Contact {
                            pinned: m * approach.max(0.0) as f64,
                            ..c
                        });
                    }
                    continue;
                }
                let r = pos - refs[id as usize];
                faces.push(RigidFace { idx, group: id, r });
                if m == 0.0 {
                    continue;
                }
                let phi = basis(a, r);
                let u = grid.vel[a].data[idx] as f64;
                out.old_momentum[id as usize][a] += m * grid.vel_old[a].data[idx] as f64;
                let (gm, rh) = (&mut out.gram[id as usize], &mut out.rhs[id as usize]);
                // `phi` is 0 but for `phi[a] = 1` and the two components of `r x e_a`
                // across `a`: the other terms add zeros, skipping them changes no bit.
                let nz = [a, 3 + (a + 1) % 3, 3 + (a + 2) % 3];
                for p in nz {
                    rh[p] += m * u * phi[p];
                    for q in nz {
                        gm[p * 6 + q] += m * phi[p] * phi[q];
                    }
                }
            }
        }
    }
    (out, faces)
}

/// Eq. 11: each group's face velocities become the rigid motion `u_bar + omega x (x - x_bar)`
/// closest to them in the face-mass norm (a 6x6 least-squares solve), which keeps the
/// group's linear and angular momentum. Two things make it a rigid body among solids:
///
/// - Contacts: the projection lets a free-sided heap spread like a liquid, so its mean
///   velocity still sinks; a plain fit would carry that into the floor. Contacts the fit
///   would push into a solid are made to hold (`u . n = 0` there, by a stiff penalty).
/// - Friction (Eq. 18 for the body as a whole): the tangential momentum drops by at most
///   `mu` times the normal impulse the solids gave the group this step. Braking only the
///   faces that touch would make the next fit tip the body into the floor.
fn project_rigid_groups(
    grid: &mut MacGrid,
    fluid: &RowSpans,
    group: &[u32],
    groups: u32,
    refs: &[Vec3],
) {
    if groups == 0 {
        return;
    }
    let ng = groups as usize;
    // Sums per group over its faces, in parallel over fixed blocks of z-slabs and added in
    // block order (deterministic for any thread count); a dense table per block while the
    // groups are few, else one sequential pass.
    let blocks: Vec<(usize, usize, usize)> = (0..3)
        .flat_map(|a| {
            let nz = grid.vel[a].dims[2];
            (0..nz.div_ceil(SUM_BLOCK))
                .map(move |b| (a, b * SUM_BLOCK, ((b + 1) * SUM_BLOCK).min(nz)))
        })
        .collect();
    let sum =
        |&(a, k0, k1): &(usize, usize, usize)| sum_faces(grid, fluid, group, refs, ng, a, k0, k1);
    let (sums, faces): (Vec<GroupSums>, Vec<Vec<RigidFace>>) = if ng <= DENSE_GROUPS {
        blocks.par_iter().map(sum).unzip()
    } else {
        let mut acc = GroupSums::new(ng);
        let faces = blocks
            .iter()
            .map(|b| {
                let (s, faces) = sum(b);
                acc.add(s);
                faces
            })
            .collect();
        (vec![acc], faces)
    };
    let mut total = GroupSums::new(ng);
    for s in sums {
        total.add(s);
    }
    let GroupSums {
        gram,
        rhs,
        old_momentum,
        contacts,
    } = total;
    let mut motion: Vec<[f64; 6]> = gram
        .iter()
        .zip(&rhs)
        .map(|(g, r)| solve_psd6(g, r))
        .collect();

    // Contacts the free fit drives into a solid hold: penalty rows
    // `W (phi_n . x - u_solid)^2`.
    let mut constrained = gram.clone();
    let mut constrained_rhs = rhs.clone();
    let mut touched = vec![false; ng];
    for c in &contacts {
        let gid = c.group as usize;
        let phi = basis(c.axis, c.r);
        let un: f64 = (0..6).map(|p| phi[p] * motion[gid][p]).sum();
        if (un - c.solid_u as f64) * c.sign as f64 > 0.0 {
            let w = 1e6 * gram[gid][0].max(gram[gid][7]).max(gram[gid][14]);
            for p in 0..6 {
                constrained_rhs[gid][p] += w * c.solid_u as f64 * phi[p];
                for q in 0..6 {
                    constrained[gid][p * 6 + q] += w * phi[p] * phi[q];
                }
            }
            touched[gid] = true;
        }
    }
    for gid in 0..ng {
        if touched[gid] {
            motion[gid] = solve_psd6(&constrained[gid], &constrained_rhs[gid]);
        }
    }

    // Coulomb friction of each group against each axis' contacts.
    let mut normal_impulse = vec![[0.0f64; 3]; ng];
    let mut mu_sum = vec![[0.0f64; 3]; ng];
    let mut count = vec![[0u32; 3]; ng];
    let mut lever = vec![[0.0f64; 3]; ng];
    for c in &contacts {
        let gid = c.group as usize;
        normal_impulse[gid][c.axis] += c.pinned;
        mu_sum[gid][c.axis] += c.mu as f64;
        count[gid][c.axis] += 1;
        let mut in_plane = c.r;
        in_plane[c.axis] = 0.0;
        lever[gid][c.axis] += in_plane.length() as f64;
    }
    for gid in 0..ng {
        let g = &gram[gid];
        let momentum = |x: &[f64; 6], a: usize| (0..6).map(|q| g[a * 6 + q] * x[q]).sum::<f64>();
        for a in 0..3 {
            if count[gid][a] == 0 {
                continue;
            }
            let jn =
                normal_impulse[gid][a] + (momentum(&motion[gid], a) - old_momentum[gid][a]).abs();
            let mu = mu_sum[gid][a] / count[gid][a] as f64;
            let (t1, t2) = ((a + 1) % 3, (a + 2) % 3);
            let (p1, p2) = (momentum(&motion[gid], t1), momentum(&motion[gid], t2));
            let pt = (p1 * p1 + p2 * p2).sqrt();
            if pt > 0.0 {
                let drop = (mu * jn).min(pt);
                for (t, pt_t) in [(t1, p1), (t2, p2)] {
                    if g[t * 6 + t] > 0.0 {
                        motion[gid][t] -= pt_t / pt * drop / g[t * 6 + t];
                    }
                }
            }
            // Spin about the contact normal meets the same friction at the contacts'
            // mean lever arm (torsional friction), or a heap would turn forever.
            let spin = 3 + a;
            let l = momentum(&motion[gid], spin);
            let arm = lever[gid][a] / count[gid][a] as f64;
            if l != 0.0 && g[spin * 6 + spin] > 0.0 {
                let drop = (mu * jn * arm).min(l.abs());
                motion[gid][spin] -= l.signum() * drop / g[spin * 6 + spin];
            }
        }
    }

    // The groups' faces, block by block (`blocks` are in lattice order, and each lattice's
    // are its consecutive chunks of `SUM_BLOCK` slabs).
    let mut faces = faces.iter();
    for a in 0..3 {
        let field = &mut grid.vel[a];
        let chunk = SUM_BLOCK * field.slab();
        let lists: Vec<_> = faces
            .by_ref()
            .take(field.dims[2].div_ceil(SUM_BLOCK))
            .collect();
        let motion = &motion;
        field
            .data
            .par_chunks_mut(chunk)
            .zip(lists)
            .enumerate()
            .for_each(|(b, (vel, list))| {
                for f in list {
                    let phi = basis(a, f.r);
                    let sol = &motion[f.group as usize];
                    vel[f.idx - b * chunk] = (0..6).map(|p| phi[p] * sol[p]).sum::<f64>() as f32;
                }
            });
    }
}

/// The contact a face of lattice `a` makes if it lies between a rigid cell and a solid.
fn contact(
    g: &MacGrid,
    group: &[u32],
    a: usize,
    f: [usize; 3],
    pos: Vec3,
    refs: &[Vec3],
) -> Option<Contact> {
    let (lo, hi) = g.face_sides(a, f);
    let (cell, sign, solid) = match (lo, hi) {
        (Label::Fluid, Label::Solid) => {
            let mut c = f;
            c[a] -= 1;
            (c, 1.0, if f[a] == g.n[a] { None } else { Some(f) })
        }
        (Label::Solid, Label::Fluid) => {
            let mut s = f;
            let solid = if f[a] == 0 {
                None
            } else {
                s[a] -= 1;
                Some(s)
            };
            (f, -1.0, solid)
        }
        _ => return None,
    };
    let id = group[g.cell(cell[0], cell[1], cell[2])];
    if id == NO_GROUP {
        return None;
    }
    let mu = solid.map_or(g.wall_friction, |s| {
        g.solid_friction[g.cell(s[0], s[1], s[2])]
    });
    Some(Contact {
        group: id,
        axis: a,
        sign,
        r: pos - refs[id as usize],
        mu,
        pinned: 0.0,
        solid_u: g.solid_face_velocity(a, f),
    })
}

/// Solves the 6x6 normal equations `G x = r` (G symmetric positive semi-definite) by
/// Gaussian elimination with full pivoting. Directions with no support (a pivot below
/// `1e-12` of the largest diagonal, e.g. rotation of a single cell about an axis) get zero:
/// any solution of consistent normal equations gives the same projection.
pub fn solve_psd6(g: &[f64; 36], r: &[f64; 6]) -> [f64; 6] {
    let mut a = *g;
    let mut b = *r;
    let mut perm = [0usize, 1, 2, 3, 4, 5];
    let scale = (0..6).map(|i| a[i * 6 + i]).fold(0.0f64, f64::max);
    let mut rank = 6;
    for col in 0..6 {
        // Largest remaining diagonal as pivot (symmetric pivoting keeps symmetry).
        let (mut best, mut bv) = (col, a[col * 6 + col]);
        for d in col + 1..6 {
            if a[d * 6 + d] > bv {
                best = d;
                bv = a[d * 6 + d];
            }
        }
        if bv <= 1e-12 * scale || bv <= 0.0 {
            rank = col;
            break;
        }
        if best != col {
            for k in 0..6 {
                a.swap(col * 6 + k, best * 6 + k);
            }
            for k in 0..6 {
                a.swap(k * 6 + col, k * 6 + best);
            }
            b.swap(col, best);
            perm.swap(col, best);
        }
        let piv = a[col * 6 + col];
        for row in col + 1..6 {
            let f = a[row * 6 + col] / piv;
            if f == 0.0 {
                continue;
            }
            for k in col..6 {
                a[row * 6 + k] -= f * a[col * 6 + k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut y = [0.0f64; 6];
    for row in (0..rank).rev() {
        let mut s = b[row];
        for k in row + 1..rank {
            s -= a[row * 6 + k] * y[k];
        }
        y[row] = s / a[row * 6 + row];
    }
    let mut x = [0.0f64; 6];
    for (i, &p) in perm.iter().enumerate() {
        x[p] = y[i];
    }
    x
}

/// Eq. 12: `u += dt / rho div(sigma_f)` on faces outside the rigid groups that have a
/// Material side and no Solid side. `k = dt / rho`.
fn apply_frictional_stress(
    grid: &mut MacGrid,
    fluid: &RowSpans,
    sigma: &[Vec<f32>; 6],
    group: &[u32],
    k: f32,
) {
    let n = grid.n;
    let inv_dx = 1.0 / grid.dx;
    // Cell strides; a stress outside the grid reads as 0.
    let st = [1, n[0], n[0] * n[1]];
    for a in 0..3 {
        let dims = grid.vel[a].dims;
        let mut vel = std::mem::take(&mut grid.vel[a].data);
        let g = &*grid;
        let s_at = |inside: bool, c: usize, comp: usize| -> f32 {
            if inside {
                sigma[comp][c]
            } else {
                0.0
            }
        };
        let stress = |f: [usize; 3], row: &FaceRow, u: &mut f32| {
            let (lo, hi) = row.sides(&g.label, f[0]);
            if lo == Label::Solid
                || hi == Label::Solid
                || (lo != Label::Fluid && hi != Label::Fluid)
            {
                return;
            }
            if face_group_of(row.groups(group, f[0]), lo, hi) != NO_GROUP {
                return;
            }
            // The cells above (`h`, at `f`) and below (`l`) the face; on lattice `a` the
            // other coordinates are always inside the grid. `h` and `l` wrap when outside
            // and are then never read.
            let (h_in, l_in) = (f[a] < n[a], f[a] > 0);
            let h = g.cell(f[0], f[1], f[2]);
            let l = h.wrapping_sub(st[a]);
            let aa = sym_index(a, a);
            let mut div = (s_at(h_in, h, aa) - s_at(l_in, l, aa)) * inv_dx;
            for b in (0..3).filter(|&b| b != a) {
                let ab = sym_index(a, b);
                let edge = |inside: bool, shift: usize| {
                    0.25 * (s_at(l_in, l, ab)
                        + s_at(h_in, h, ab)
                        + s_at(l_in && inside, l.wrapping_add(shift), ab)
                        + s_at(h_in && inside, h.wrapping_add(shift), ab))
                };
                let up = edge(f[b] + 1 < n[b], st[b]);
                let down = edge(f[b] > 0, st[b].wrapping_neg());
                div += (up - down) * inv_dx;
            }
            *u += k * div;
        };
        let label = &g.label;
        fluid.for_each_row(&mut vel, Some(a), dims, g.active_faces(a), |_, f0, us| {
            let row = FaceRow::new(g, a, f0[1], f0[2]);
            let (q0, q1) = inner_faces(n, a, f0[a], us.len());
            // Faces between two cells: the same sums as `stress`, by rows of cells. Along
            // x, the faces whose edge neighbours across x are all inside go by lanes; the
            // ends of the row, which may have one beyond the grid, go one by one.
            let q1 = q1.max(q0);
            let (v0, v1) = if a == 0 {
                (q0, q1)
            } else {
                // `f[0] = f0[0] + q` within `1..n[0] - 1`.
                let lo = 1usize.saturating_sub(f0[0]).clamp(q0, q1);
                (lo, (n[0] - 1).saturating_sub(f0[0]).clamp(lo, q1))
            };
            let h0 = cell_index(n, f0);
            let on_row = FaceLanes {
                a,
                n,
                st,
                f0,
                label,
                group,
                sigma,
                inv_dx,
                k,
            };
            for q in (q0..v0).chain(v1..q1) {
                on_row.one(h0 + q, q, &mut us[q]);
            }
            for c in (v0..v1).step_by(FACE_LANES) {
                let m = FACE_LANES.min(v1 - c);
                on_row.lanes(h0 + c, &mut us[c..c + m]);
            }
            for q in (0..q0).chain(q1..us.len()) {
                stress([f0[0] + q, f0[1], f0[2]], &row, &mut us[q]);
            }
        });
        grid.vel[a].data = vel;
    }
}

/// Faces per chunk of [`FaceLanes::lanes`].
const FACE_LANES: usize = 32;

/// What [`apply_frictional_stress`] reads for the faces of one row of lattice `a` that
/// lie between two cells: `one` takes a face, `lanes` a run of them at once, with the
/// same sums in the same order, so the same bits.
struct FaceLanes<'a> {
    a: usize,
    n: [usize; 3],
    /// Cell strides.
    st: [usize; 3],
    /// The row's first face.
    f0: [usize; 3],
    label: &'a [Label],
    group: &'a [u32],
    sigma: &'a [Vec<f32>; 6],
    inv_dx: f32,
    k: f32,
}

impl FaceLanes<'_> {
    /// Whether a face with cells `lo` and `hi` either side and their groups is left alone:
    /// it touches a solid, has no Material side, or has a rigid side (a group's faces move
    /// with the group).
    ///
    /// Without short circuits, so that a run of faces can test by lanes: with `||` the
    /// tests took more of `lanes`' instructions than its stresses (in the Explosion).
    #[inline(always)]
    fn skipped(lo: Label, hi: Label, g_lo: u32, g_hi: u32) -> bool {
        (lo == Label::Solid)
            | (hi == Label::Solid)
            | ((lo != Label::Fluid) & (hi != Label::Fluid))
            | (g_hi != NO_GROUP)
            | (g_lo != NO_GROUP)
    }

    /// Face `q` of the row, whose high cell is `h`.
    #[inline]
    fn one(&self, h: usize, q: usize, u: &mut f32) {
        let (a, n, st, sigma) = (self.a, self.n, self.st, self.sigma);
        let l = h - st[a];
        if Self::skipped(self.label[l], self.label[h], self.group[l], self.group[h]) {
            return;
        }
        let f = [self.f0[0] + q, self.f0[1], self.f0[2]];
        let s_at = |inside: bool, c: usize, comp: usize| if inside { sigma[comp][c] } else { 0.0 };
        let aa = sym_index(a, a);
        let mut div = (sigma[aa][h] - sigma[aa][l]) * self.inv_dx;
        for b in (0..3).filter(|&b| b != a) {
            let ab = sym_index(a, b);
            let edge = |inside: bool, shift: usize| {
                0.25 * (sigma[ab][l]
                    + sigma[ab][h]
                    + s_at(inside, l.wrapping_add(shift), ab)
                    + s_at(inside, h.wrapping_add(shift), ab))
            };
            let up = edge(f[b] + 1 < n[b], st[b]);
            let down = edge(f[b] > 0, st[b].wrapping_neg());
            div += (up - down) * self.inv_dx;
        }
        *u += self.k * div;
    }

    /// The `us.len() <= FACE_LANES` faces from the one whose high cell is `h`, every edge
    /// neighbour across x inside the grid.
    #[inline]
    fn lanes(&self, h: usize, us: &mut [f32]) {
        let (a, n, st, sigma) = (self.a, self.n, self.st, self.sigma);
        let m = us.len();
        let l = h - st[a];
        let (inv_dx, aa) = (self.inv_dx, sym_index(a, a));
        let (lab_l, lab_h) = (&self.label[l..][..m], &self.label[h..][..m]);
        let (g_l, g_h) = (&self.group[l..][..m], &self.group[h..][..m]);
        let mut skip = [true; FACE_LANES];
        let mut any = false;
        for q in 0..m {
            skip[q] = Self::skipped(lab_l[q], lab_h[q], g_l[q], g_h[q]);
            any |= !skip[q];
        }
        // Most faces of a heap are inside its rigid groups, and those come in blocks.
        if !any {
            return;
        }
        let mut div = [0.0f32; FACE_LANES];
        let (s_h, s_l) = (&sigma[aa][h..][..m], &sigma[aa][l..][..m]);
        for q in 0..m {
            div[q] = (s_h[q] - s_l[q]) * inv_dx;
        }
        let zeros = [0.0f32; FACE_LANES];
        for b in (0..3).filter(|&b| b != a) {
            let s = &sigma[sym_index(a, b)];
            // The edge neighbours one cell up and down along `b`, zeros beyond the grid
            // (only along y or z here, and then for the whole row).
            let row = |c: usize| &s[c..][..m];
            let (up_in, down_in) = if b == 0 {
                (true, true)
            } else {
                (self.f0[b] + 1 < n[b], self.f0[b] > 0)
            };
            let zeros = (&zeros[..m], &zeros[..m]);
            let (s_l, s_h) = (row(l), row(h));
            let (l_up, h_up) = if up_in {
                (row(l + st[b]), row(h + st[b]))
            } else {
                zeros
            };
            let (l_dn, h_dn) = if down_in {
                (row(l - st[b]), row(h - st[b]))
            } else {
                zeros
            };
            for q in 0..m {
                let up = 0.25 * (s_l[q] + s_h[q] + l_up[q] + h_up[q]);
                let down = 0.25 * (s_l[q] + s_h[q] + l_dn[q] + h_dn[q]);
                div[q] += (up - down) * inv_dx;
            }
        }
        for q in 0..m {
            us[q] = if skip[q] {
                us[q]
            } else {
                us[q] + self.k * div[q]
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::region::Region;
    use crate::Rng;

    /// The groups are the 6-connected sets of rigid cells, numbered in the order of their
    /// first cell, as a flood fill cell by cell finds them; each reference point is the
    /// mean of its cells' centres.
    #[test]
    fn groups_are_the_connected_rigid_cells_in_order_of_their_first_cell() {
        let n = [23, 9, 8];
        let grid = MacGrid::closed(n);
        let cells = n.iter().product::<usize>();
        let mut rng = Rng::new(3);
        for density in [0.2, 0.45, 0.7] {
            let rigid: Vec<bool> = (0..cells).map(|_| rng.next_f32() < density).collect();
            let mut fluid = RowSpans::new(n);
            fluid.exact_where(Region::all(n), |c| rigid[c] || c % 7 == 0);
            let mut s = GranularScratch {
                rigid: rigid.clone(),
                group: vec![NO_GROUP; cells],
                fluid: Some(fluid),
                ..Default::default()
            };
            let (count, refs) = find_groups(&grid, &mut s);
            // Cell by cell from each seed in index order, the centres summed in f64.
            let (mut want, mut sums) = (vec![NO_GROUP; cells], Vec::<[f64; 4]>::new());
            for seed in 0..cells {
                if !rigid[seed] || want[seed] != NO_GROUP {
                    continue;
                }
                let id = sums.len() as u32;
                sums.push([0.0; 4]);
                let mut stack = vec![seed];
                want[seed] = id;
                while let Some(c) = stack.pop() {
                    let ijk = grid.cell_coords(c);
                    let sum = &mut sums[id as usize];
                    sum[0] += 1.0;
                    for a in 0..3 {
                        sum[a + 1] += ijk[a] as f64 + 0.5;
                        for up in [false, true] {
                            let mut q = ijk;
                            match up {
                                true if q[a] + 1 < n[a] => q[a] += 1,
                                false if q[a] > 0 => q[a] -= 1,
                                _ => continue,
                            }
                            let q = grid.cell(q[0], q[1], q[2]);
                            if rigid[q] && want[q] == NO_GROUP {
                                want[q] = id;
                                stack.push(q);
                            }
                        }
                    }
                }
            }
            assert_eq!(s.group, want, "density {density}");
            assert_eq!(count as usize, sums.len());
            assert!(count >= 2, "{count} groups at {density}");
            for (r, sum) in refs.iter().zip(&sums) {
                for a in 0..3 {
                    let mean = (sum[a + 1] / sum[0] * grid.dx as f64) as f32;
                    assert!(
                        (r[a] - mean).abs() <= 2.0 * f32::EPSILON * mean,
                        "{r} {sum:?}"
                    );
                }
            }
        }
    }

    /// `FaceLanes::lanes` gives the bits of `FaceLanes::one` face by face, on every run of
    /// faces between two cells whose x neighbours are inside, with Solid, Air and rigid
    /// cells mixed in and stresses that include `-0.0`.
    #[test]
    fn friction_lanes_are_the_faces_one_by_one() {
        let n = [37, 6, 5];
        let cells = n[0] * n[1] * n[2];
        let mut s = 11u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        let label: Vec<Label> = (0..cells)
            .map(|_| match (next() * 10.0) as u32 {
                0 => Label::Solid,
                1 | 2 => Label::Air,
                _ => Label::Fluid,
            })
            .collect();
        let group: Vec<u32> = (0..cells)
            .map(|_| if next() < 0.2 { 3 } else { NO_GROUP })
            .collect();
        let sigma: [Vec<f32>; 6] = std::array::from_fn(|_| {
            (0..cells)
                .map(|_| match (next() * 20.0) as u32 {
                    0 => -0.0,
                    1 => 0.0,
                    _ => (next() - 0.5) * 1e3,
                })
                .collect()
        });
        let st = [1, n[0], n[0] * n[1]];
        let mut checked = 0;
        for a in 0..3 {
            let dims = face_dims(n, a);
            for k in 0..dims[2] {
                for j in 0..dims[1] {
                    let f0 = [0, j, k];
                    let (q0, q1) = inner_faces(n, a, f0[a], dims[0]);
                    if q0 >= q1 {
                        continue;
                    }
                    let (v0, v1) = if a == 0 { (q0, q1) } else { (1, n[0] - 1) };
                    let row = FaceLanes {
                        a,
                        n,
                        st,
                        f0,
                        label: &label,
                        group: &group,
                        sigma: &sigma,
                        inv_dx: 64.0,
                        k: 3e-4,
                    };
                    let h0 = cell_index(n, f0);
                    let start: Vec<f32> = (0..dims[0]).map(|_| next() - 0.5).collect();
                    for m in [1, 5, FACE_LANES] {
                        let (mut one, mut lanes) = (start.clone(), start.clone());
                        for q in v0..v1 {
                            row.one(h0 + q, q, &mut one[q]);
                        }
                        for c in (v0..v1).step_by(m) {
                            let len = m.min(v1 - c);
                            row.lanes(h0 + c, &mut lanes[c..c + len]);
                        }
                        let bits = |v: &[f32]| v.iter().map(|u| u.to_bits()).collect::<Vec<_>>();
                        assert_eq!(bits(&lanes), bits(&one), "lattice {a}, row {j} {k}, by {m}");
                        checked += (0..dims[0]).filter(|&q| one[q] != start[q]).count();
                    }
                }
            }
        }
        // The stress moved faces on every lattice (not a test of empty rows).
        assert!(checked > 300, "{checked} faces moved");
    }

    /// `FaceRow::none_grouped` holds exactly when every face of the chunk has no grouped
    /// cell either side, on every lattice, row and chunk (the walls' rows and the row's
    /// ends included), with groups sparse enough that both answers come up.
    #[test]
    fn a_chunk_without_groups_is_one_whose_faces_have_none() {
        let n = [23, 5, 4];
        let g = MacGrid::closed(n);
        let mut rng = Rng::new(5);
        let group: Vec<u32> = (0..g.cell_count())
            .map(|_| {
                if rng.next_f32() < 0.11 {
                    (rng.next_u64() % 3) as u32
                } else {
                    NO_GROUP
                }
            })
            .collect();
        let mut seen = [0; 2];
        for a in 0..3 {
            let dims = face_dims(n, a);
            for k in 0..dims[2] {
                for j in 0..dims[1] {
                    let row = FaceRow::new(&g, a, j, k);
                    for i in 0..dims[0] {
                        for m in 1..=(dims[0] - i).min(GROUP_CHUNK) {
                            let none = (i..i + m).all(|f| row.groups(&group, f) == [NO_GROUP; 2]);
                            assert_eq!(
                                row.none_grouped(&group, i, m),
                                none,
                                "lattice {a}, row {j} {k}, faces {i}..{}",
                                i + m
                            );
                            seen[usize::from(none)] += 1;
                        }
                    }
                }
            }
        }
        assert!(seen[0] > 1000 && seen[1] > 1000, "{seen:?}");
    }
}
