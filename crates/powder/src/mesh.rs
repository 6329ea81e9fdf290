//! Mesh colliders: an OBJ reader, a triangle mesh sampled once into a signed distance grid,
//! and a procedural hand made of capsules (the paper's Fig. 1 ships no hand mesh).
//!
//! The sign comes from the generalized winding number (Jacobson, Kavan and Sorkine-Hornung,
//! "Robust inside-outside segmentation using generalized winding numbers", SIGGRAPH 2013),
//! so meshes with holes, or with all faces turned inwards, still have an inside. Far
//! clusters of triangles enter it as one dipole each (Barill et al., "Fast winding numbers
//! for soups and clouds", SIGGRAPH 2018, first-order term).

use std::f64::consts::PI;
use std::fmt;
use std::path::{Path, PathBuf};

use glam::{DVec3, Vec3};
use rayon::prelude::*;
use thiserror::Error;

/// What is wrong on one line of an OBJ file.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum ObjProblem {
    /// A coordinate or index that does not parse, or is not finite.
    #[error("bad number `{0}`")]
    BadNumber(String),
    /// A `v` line with fewer than 3 coordinates.
    #[error("vertex has {0} coordinates, needs 3")]
    ShortVertex(usize),
    /// An index that names no vertex defined so far (OBJ counts from 1; negative counts back).
    #[error("vertex index {index} out of range ({vertices} vertices so far)")]
    IndexOutOfRange { index: i64, vertices: usize },
    /// A face with fewer than 3 vertices.
    #[error("face has {0} vertices, needs at least 3")]
    ShortFace(usize),
    /// More vertices than a `u32` index can name.
    #[error("more than 2^32 vertices")]
    TooManyVertices,
}

/// Why a mesh could not be read or sampled.
#[derive(Debug, Error)]
pub enum MeshError {
    #[error("cannot read mesh file {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `file` is the path, or `<obj text>` for `from_obj_str`; `line` counts from 1.
    #[error("{file}:{line}: {problem}")]
    Parse {
        file: String,
        line: usize,
        problem: ObjProblem,
    },
    #[error("{file}: no triangles (no `f` line)")]
    NoTriangles { file: String },
    /// A mesh or spacing that cannot be sampled (the message says which).
    #[error("mesh SDF: {0}")]
    Sdf(String),
}

impl MeshError {
    /// The line (from 1) of a parse error.
    pub fn line(&self) -> Option<usize> {
        match self {
            MeshError::Parse { line, .. } => Some(*line),
            _ => None,
        }
    }
}

/// A triangle soup: positions and 0-based vertex indices.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriangleMesh {
    pub vertices: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// Reads OBJ text: `v` and `f` lines only (faces of 3+ vertices fan-triangulated,
    /// `i`, `i/t`, `i/t/n`, `i//n` and negative indices); everything else is ignored.
    pub fn from_obj_str(text: &str) -> Result<Self, MeshError> {
        parse_obj(text, "<obj text>")
    }

    /// Reads an OBJ file (not UTF-8 is tolerated: bad bytes become U+FFFD).
    pub fn from_obj_file(path: &Path) -> Result<Self, MeshError> {
        let bytes = std::fs::read(path).map_err(|source| MeshError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        parse_obj(
            &String::from_utf8_lossy(&bytes),
            &path.display().to_string(),
        )
    }

    /// Scaled about the origin by `scale`, then moved by `translate`. A negative scale
    /// mirrors, so the triangles are turned over to keep their outward orientation.
    pub fn transformed(&self, scale: f32, translate: Vec3) -> Self {
        let vertices = self
            .vertices
            .iter()
            .map(|&v| v * scale + translate)
            .collect();
        let triangles = if scale < 0.0 {
            self.triangles.iter().map(|&[a, b, c]| [a, c, b]).collect()
        } else {
            self.triangles.clone()
        };
        TriangleMesh {
            vertices,
            triangles,
        }
    }

    /// Bounds `(min, max)` of the vertices the triangles use (indices out of range are
    /// skipped); `(+inf, -inf)` when there are none.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.triangles
            .iter()
            .flatten()
            .filter_map(|&i| self.vertices.get(i as usize))
            .fold(
                (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
                |(lo, hi), &v| (lo.min(v), hi.max(v)),
            )
    }
}

fn parse_obj(text: &str, file: &str) -> Result<TriangleMesh, MeshError> {
    let mut vertices: Vec<Vec3> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let mut face: Vec<u32> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let err = |problem| MeshError::Parse {
            file: file.to_string(),
            line: i + 1,
            problem,
        };
        let line = raw.split('#').next().unwrap_or("");
        let mut tokens = line.split_whitespace();
        match tokens.next() {
            Some("v") => {
                let mut c = [0.0f32; 3];
                for (k, slot) in c.iter_mut().enumerate() {
                    let tok = tokens
                        .next()
                        .ok_or_else(|| err(ObjProblem::ShortVertex(k)))?;
                    *slot = match tok.parse::<f32>() {
                        Ok(x) if x.is_finite() => x,
                        _ => return Err(err(ObjProblem::BadNumber(clip(tok)))),
                    };
                }
                if vertices.len() > u32::MAX as usize {
                    return Err(err(ObjProblem::TooManyVertices));
                }
                vertices.push(Vec3::from(c));
            }
            Some("f") => {
                face.clear();
                let n = vertices.len();
                for tok in tokens {
                    let head = tok.split('/').next().unwrap_or("");
                    let index: i64 = head
                        .parse()
                        .map_err(|_| err(ObjProblem::BadNumber(clip(tok))))?;
                    let resolved = match index {
                        i if i > 0 => Some(i - 1),
                        i if i < 0 => (n as i64).checked_add(i),
                        _ => None,
                    };
                    match resolved {
                        Some(r) if r >= 0 && (r as u64) < n as u64 => face.push(r as u32),
                        _ => return Err(err(ObjProblem::IndexOutOfRange { index, vertices: n })),
                    }
                }
                if face.len() < 3 {
                    return Err(err(ObjProblem::ShortFace(face.len())));
                }
                for k in 1..face.len() - 1 {
                    triangles.push([face[0], face[k], face[k + 1]]);
                }
            }
            _ => {}
        }
    }
    if triangles.is_empty() {
        return Err(MeshError::NoTriangles {
            file: file.to_string(),
        });
    }
    Ok(TriangleMesh {
        vertices,
        triangles,
    })
}

/// A token for an error message, at most 40 characters.
fn clip(tok: &str) -> String {
    match tok.char_indices().nth(40) {
        Some((end, _)) => format!("{}...", &tok[..end]),
        None => tok.to_string(),
    }
}

/// How `MeshSdf` samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SdfOptions {
    /// Samples of empty space added around the mesh bounds on every side (at least 1).
    pub margin: usize,
    /// A cluster of triangles counts as one dipole in the winding number when the sample is
    /// farther than `winding_beta` times the cluster's radius from its centre (Barill et al.
    /// 2018 use 2). `f32::INFINITY`: the exact sum over all triangles.
    pub winding_beta: f32,
}

impl Default for SdfOptions {
    fn default() -> Self {
        SdfOptions {
            margin: 3,
            winding_beta: 2.0,
        }
    }
}

/// Most samples a `MeshSdf` may have (4 GiB of `f32`).
pub const MAX_SAMPLES: usize = 1 << 30;

/// A triangle mesh sampled once into a signed distance grid (negative inside), m.
///
/// Samples lie at `origin + spacing * (i, j, k)`, x fastest; each holds the exact distance
/// to the nearest triangle, negative where the generalized winding number (Jacobson et al.
/// 2013) has magnitude above 1/2. Memory: 4 bytes per sample (one `f32`); the BVH used while
/// building is dropped. The samples do not depend on the thread count.
#[derive(Clone, PartialEq)]
pub struct MeshSdf {
    origin: Vec3,
    spacing: f32,
    dims: [usize; 3],
    values: Vec<f32>,
}

impl fmt::Debug for MeshSdf {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("MeshSdf")
            .field("origin", &self.origin)
            .field("spacing", &self.spacing)
            .field("dims", &self.dims)
            .finish_non_exhaustive()
    }
}

impl MeshSdf {
    /// Samples `mesh` every `spacing` m (e.g. the simulation's `dx` or `dx / 2`).
    ///
    /// # Panics
    /// Where `try_new` gives an error: no triangles, an index out of range, a vertex not
    /// finite, `spacing` not positive, or more than `MAX_SAMPLES` samples.
    pub fn new(mesh: &TriangleMesh, spacing: f32) -> Self {
        match Self::try_new(mesh, spacing, SdfOptions::default()) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        }
    }

    /// `new` with options, and an error instead of a panic.
    pub fn try_new(
        mesh: &TriangleMesh,
        spacing: f32,
        options: SdfOptions,
    ) -> Result<Self, MeshError> {
        Self::try_new_within(mesh, spacing, options, None)
    }

    /// `try_new` sampling only where the mesh bounds meet `region` (plus the margin): a
    /// mesh much larger than the simulation domain costs no more than the domain. Values
    /// inside the region are the same as without it; outside the sampled box `sdf` only
    /// grows with the distance to it, whatever the mesh is there.
    pub fn try_new_within(
        mesh: &TriangleMesh,
        spacing: f32,
        options: SdfOptions,
        region: Option<(Vec3, Vec3)>,
    ) -> Result<Self, MeshError> {
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(MeshError::Sdf(format!(
                "spacing {spacing} must be positive and finite"
            )));
        }
        if mesh.triangles.is_empty() {
            return Err(MeshError::Sdf("the mesh has no triangles".into()));
        }
        let mut tris = Vec::with_capacity(mesh.triangles.len());
        for (t, tri) in mesh.triangles.iter().enumerate() {
            let mut p = [Vec3::ZERO; 3];
            for (slot, &i) in p.iter_mut().zip(tri) {
                *slot = *mesh.vertices.get(i as usize).ok_or_else(|| {
                    MeshError::Sdf(format!("triangle {t} names vertex {i}, out of range"))
                })?;
                if !slot.is_finite() {
                    return Err(MeshError::Sdf(format!("vertex {i} is not finite")));
                }
            }
            tris.push(p);
        }
        let (origin, dims) = Self::layout_within(mesh, spacing, options, region)?;
        let total = dims.iter().product();
        let (mesh_lo, mesh_hi) = mesh.bounds();

        let bvh = Bvh::build(&tris);
        let beta = options.winding_beta;
        let [nx, ny, _] = dims;
        // One x-row per task, in order: each sample starts its nearest-triangle search from
        // the previous sample's triangle, which prunes well and keeps the result independent
        // of the thread count.
        let mut values = vec![0.0f32; total];
        values.par_chunks_mut(nx).enumerate().for_each_init(
            || Vec::with_capacity(64),
            |stack: &mut Vec<u32>, (row, out)| {
                let (j, k) = (row % ny, row / ny);
                let mut hint = 0u32;
                for (i, v) in out.iter_mut().enumerate() {
                    let p = origin + Vec3::new(i as f32, j as f32, k as f32) * spacing;
                    let (d2, t) = bvh.nearest2(p, hint, stack);
                    hint = t;
                    let d = d2.sqrt();
                    // Outside the mesh bounds is outside by definition (the outer shell
                    // always is, unless a region cuts the mesh).
                    let beyond = p.cmplt(mesh_lo).any() || p.cmpgt(mesh_hi).any();
                    let inside = !beyond && bvh.winding(p, beta, stack).abs() > 0.5;
                    *v = if inside { -d } else { d };
                }
            },
        );
        Ok(MeshSdf {
            origin,
            spacing,
            dims,
            values,
        })
    }

    /// Where the samples of `mesh` at `spacing` would lie, without sampling: the grid's
    /// origin and samples per axis. Errors as `try_new` for a spacing that is not
    /// positive or more than `MAX_SAMPLES` samples, so that a caller can weigh the cost
    /// (4 bytes a sample) before paying it.
    pub fn layout(
        mesh: &TriangleMesh,
        spacing: f32,
        options: SdfOptions,
    ) -> Result<(Vec3, [usize; 3]), MeshError> {
        Self::layout_within(mesh, spacing, options, None)
    }

    /// `layout` of `try_new_within`.
    pub fn layout_within(
        mesh: &TriangleMesh,
        spacing: f32,
        options: SdfOptions,
        region: Option<(Vec3, Vec3)>,
    ) -> Result<(Vec3, [usize; 3]), MeshError> {
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(MeshError::Sdf(format!(
                "spacing {spacing} must be positive and finite"
            )));
        }
        let (mut lo, mut hi) = mesh.bounds();
        if !(lo.is_finite() && hi.is_finite()) {
            return Err(MeshError::Sdf(
                "the mesh has no finite vertices in use".into(),
            ));
        }
        if let Some((rlo, rhi)) = region {
            // Where the mesh misses the region on an axis, a flat slab at its nearest side.
            // The start stays on the unclipped lattice, so that the samples are the same.
            let start = lo.clamp(rlo, rhi.max(rlo));
            let skip = ((start - lo) / spacing).floor().max(Vec3::ZERO);
            lo += skip * spacing;
            hi = hi.clamp(lo, rhi.max(lo));
        }
        let margin = options.margin.max(1) as f32 * spacing;
        let origin = lo - Vec3::splat(margin);
        let extent = (hi + Vec3::splat(margin) - origin) / spacing;
        let mut dims = [0usize; 3];
        for a in 0..3 {
            let n = extent[a].ceil() + 1.0;
            if !(n.is_finite() && n < MAX_SAMPLES as f32) {
                return Err(MeshError::Sdf(format!(
                    "spacing {spacing} gives too many samples"
                )));
            }
            dims[a] = (n as usize).max(2);
        }
        dims.iter()
            .try_fold(1usize, |acc, &n| acc.checked_mul(n))
            .filter(|&t| t <= MAX_SAMPLES)
            .ok_or_else(|| {
                MeshError::Sdf(format!(
                    "{dims:?} samples at spacing {spacing}: more than {MAX_SAMPLES}"
                ))
            })?;
        Ok((origin, dims))
    }

    /// Signed distance at `p`, m: trilinear inside the grid; outside it, the value at the
    /// nearest point of the grid box plus the distance to the box (positive, growing).
    pub fn sdf(&self, p: Vec3) -> f32 {
        let [nx, ny, _] = self.dims;
        let top = Vec3::new(
            (self.dims[0] - 1) as f32,
            (self.dims[1] - 1) as f32,
            (self.dims[2] - 1) as f32,
        );
        let f = (p - self.origin) / self.spacing;
        let fc = f.max(Vec3::ZERO).min(top);
        let away = (f - fc).length() * self.spacing;
        let mut i0 = [0usize; 3];
        let mut t = [0.0f32; 3];
        for a in 0..3 {
            i0[a] = (fc[a].floor() as usize).min(self.dims[a] - 2);
            t[a] = fc[a] - i0[a] as f32;
        }
        let at = |di: usize, dj: usize, dk: usize| {
            self.values[((i0[2] + dk) * ny + i0[1] + dj) * nx + i0[0] + di]
        };
        let lerp = |a: f32, b: f32, s: f32| a + (b - a) * s;
        let x00 = lerp(at(0, 0, 0), at(1, 0, 0), t[0]);
        let x10 = lerp(at(0, 1, 0), at(1, 1, 0), t[0]);
        let x01 = lerp(at(0, 0, 1), at(1, 0, 1), t[0]);
        let x11 = lerp(at(0, 1, 1), at(1, 1, 1), t[0]);
        let v = lerp(lerp(x00, x10, t[1]), lerp(x01, x11, t[1]), t[2]);
        v + away
    }

    /// The grid box `(min, max)`: the mesh bounds plus the margin.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        let n = Vec3::new(
            (self.dims[0] - 1) as f32,
            (self.dims[1] - 1) as f32,
            (self.dims[2] - 1) as f32,
        );
        (self.origin, self.origin + n * self.spacing)
    }

    pub fn spacing(&self) -> f32 {
        self.spacing
    }

    /// Samples per axis.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// The samples, x fastest, then y, then z.
    pub fn values(&self) -> &[f32] {
        &self.values
    }
}

/// Triangles per BVH leaf.
const LEAF: usize = 4;

#[derive(Clone, Copy)]
struct Node {
    lo: Vec3,
    hi: Vec3,
    /// Leaf: first triangle; inner: the right child (the left one follows the node).
    first_or_right: u32,
    /// Triangles in a leaf; 0 for an inner node.
    count: u32,
    /// Area-weighted centroid, vector area (sum of n A) and the radius about the centroid
    /// that holds every vertex: the node's dipole for the winding number.
    centre: Vec3,
    area: Vec3,
    radius: f32,
}

/// Bounding volume hierarchy (median split on the longest axis), triangles in leaf order.
struct Bvh {
    nodes: Vec<Node>,
    tris: Vec<[Vec3; 3]>,
}

impl Bvh {
    fn build(tris: &[[Vec3; 3]]) -> Bvh {
        let cents: Vec<Vec3> = tris.iter().map(|t| (t[0] + t[1] + t[2]) / 3.0).collect();
        let mut order: Vec<u32> = (0..tris.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * tris.len() / LEAF + 1);
        build_node(&mut nodes, &mut order, 0, tris, &cents);
        let tris = order.iter().map(|&i| tris[i as usize]).collect();
        Bvh { nodes, tris }
    }

    /// Squared distance from `p` to the nearest triangle, and that triangle; the search
    /// starts from triangle `hint`.
    fn nearest2(&self, p: Vec3, hint: u32, stack: &mut Vec<u32>) -> (f32, u32) {
        let mut tri = hint.min(self.tris.len() as u32 - 1);
        let mut best = triangle_dist2(p, &self.tris[tri as usize]);
        stack.clear();
        stack.push(0);
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n as usize];
            if box_dist2(node, p) >= best {
                continue;
            }
            if node.count > 0 {
                let s = node.first_or_right as usize;
                for (t, tr) in self.tris[s..s + node.count as usize].iter().enumerate() {
                    let d = triangle_dist2(p, tr);
                    if d < best {
                        best = d;
                        tri = (s + t) as u32;
                    }
                }
            } else {
                let (l, r) = (n + 1, node.first_or_right);
                let dl = box_dist2(&self.nodes[l as usize], p);
                let dr = box_dist2(&self.nodes[r as usize], p);
                let (near, far, dn, df) = if dl <= dr {
                    (l, r, dl, dr)
                } else {
                    (r, l, dr, dl)
                };
                if df < best {
                    stack.push(far);
                }
                if dn < best {
                    stack.push(near);
                }
            }
        }
        (best, tri)
    }

    /// Generalized winding number at `q` (Jacobson et al. 2013): the triangles' solid
    /// angles over 4 pi; clusters farther than `beta` radii enter as dipoles.
    fn winding(&self, q: Vec3, beta: f32, stack: &mut Vec<u32>) -> f64 {
        let qd = q.as_dvec3();
        let mut omega = 0.0f64;
        stack.clear();
        stack.push(0);
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n as usize];
            let d = node.centre - q;
            let r2 = d.length_squared();
            if beta.is_finite() && r2 > (beta * node.radius).powi(2) {
                let dd = node.centre.as_dvec3() - qd;
                omega += dd.dot(node.area.as_dvec3()) / dd.length().powi(3);
            } else if node.count > 0 {
                let s = node.first_or_right as usize;
                for t in &self.tris[s..s + node.count as usize] {
                    omega += solid_angle(qd, t);
                }
            } else {
                stack.push(node.first_or_right);
                stack.push(n + 1);
            }
        }
        omega / (4.0 * PI)
    }
}

fn build_node(
    nodes: &mut Vec<Node>,
    order: &mut [u32],
    offset: usize,
    tris: &[[Vec3; 3]],
    cents: &[Vec3],
) -> u32 {
    let idx = nodes.len();
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    let (mut clo, mut chi) = (lo, hi);
    let (mut wsum, mut csum, mut area) = (0.0f64, DVec3::ZERO, DVec3::ZERO);
    for &t in order.iter() {
        let [a, b, c] = tris[t as usize];
        lo = lo.min(a).min(b).min(c);
        hi = hi.max(a).max(b).max(c);
        let ct = cents[t as usize];
        clo = clo.min(ct);
        chi = chi.max(ct);
        let n = 0.5 * (b - a).as_dvec3().cross((c - a).as_dvec3());
        let w = n.length();
        wsum += w;
        csum += w * ct.as_dvec3();
        area += n;
    }
    let centre = if wsum > 0.0 {
        (csum / wsum).as_vec3()
    } else {
        (lo + hi) * 0.5
    };
    let radius = order
        .iter()
        .flat_map(|&t| tris[t as usize])
        .map(|v| v.distance(centre))
        .fold(0.0f32, f32::max);
    nodes.push(Node {
        lo,
        hi,
        first_or_right: offset as u32,
        count: order.len() as u32,
        centre,
        area: area.as_vec3(),
        radius,
    });
    if order.len() <= LEAF {
        return idx as u32;
    }
    let e = chi - clo;
    let axis = if e.x >= e.y && e.x >= e.z {
        0
    } else if e.y >= e.z {
        1
    } else {
        2
    };
    let mid = order.len() / 2;
    order.select_nth_unstable_by(mid, |&a, &b| {
        cents[a as usize][axis]
            .total_cmp(&cents[b as usize][axis])
            .then(a.cmp(&b))
    });
    let (left, right) = order.split_at_mut(mid);
    build_node(nodes, left, offset, tris, cents);
    let r = build_node(nodes, right, offset + mid, tris, cents);
    nodes[idx].first_or_right = r;
    nodes[idx].count = 0;
    idx as u32
}

fn box_dist2(node: &Node, p: Vec3) -> f32 {
    let d = (node.lo - p).max(p - node.hi).max(Vec3::ZERO);
    d.length_squared()
}

/// Signed solid angle of triangle `t` seen from `q` (Van Oosterom and Strackee 1983):
/// positive when `q` is behind the counter-clockwise side.
fn solid_angle(q: DVec3, t: &[Vec3; 3]) -> f64 {
    let a = t[0].as_dvec3() - q;
    let b = t[1].as_dvec3() - q;
    let c = t[2].as_dvec3() - q;
    let (la, lb, lc) = (a.length(), b.length(), c.length());
    let det = a.dot(b.cross(c));
    let den = la * lb * lc + a.dot(b) * lc + a.dot(c) * lb + b.dot(c) * la;
    2.0 * det.atan2(den)
}

/// Squared distance from `p` to triangle `t` (closest point by Voronoi regions, Ericson,
/// Real-Time Collision Detection 5.1.5); degenerate triangles fall back to their edges.
fn triangle_dist2(p: Vec3, t: &[Vec3; 3]) -> f32 {
    let [a, b, c] = *t;
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return ap.length_squared();
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return bp.length_squared();
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return cp.length_squared();
    }
    let vc = d1 * d4 - d3 * d2;
    let vb = d5 * d2 - d1 * d6;
    let va = d3 * d6 - d5 * d4;
    let q = if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        a + ab * (d1 / (d1 - d3))
    } else if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        a + ac * (d2 / (d2 - d6))
    } else if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))
    } else {
        let s = 1.0 / (va + vb + vc);
        a + ab * (vb * s) + ac * (vc * s)
    };
    let d = (p - q).length_squared();
    if d.is_finite() {
        d
    } else {
        segment_dist2(p, a, b)
            .min(segment_dist2(p, b, c))
            .min(segment_dist2(p, c, a))
    }
}

fn segment_dist2(p: Vec3, a: Vec3, b: Vec3) -> f32 {
    let ab = b - a;
    let l2 = ab.length_squared();
    let s = if l2 > 0.0 {
        ((p - a).dot(ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * s)).length_squared()
}

/// A right hand as capsules `(a, b, radius)` for the paper's Fig. 1.
///
/// Pose: held up, fingers pointing +y, palm facing +x, thumb on the +z side; `wrist` is the
/// bottom of the palm on its mid-plane (x = wrist.x), and the middle fingertip (the top of
/// its last capsule) is `scale` m above it. `curl` scales the finger joint angles
/// (0: flat; 1: slightly curled towards +x, 12/20/12 degrees at the three joints).
///
/// ```text
///   seen from +x (the palm), +y up, +z to the left
///
///                middle
///          index   |   ring
///            |     |     |   little     fingers: 3 capsules each, joined at
///            o     o     o     |        the joints (o), spread a little
///            o     o     o     o
///            o     o     o     o        knuckles at 0.50-0.56 scale
///    thumb   |     |     |     |
///      o     |     |     |     |        palm: 4 capsules, base to knuckles
///       o    |     |     |     |
///        o  [===================]      wrist capsule along z
///                    ^ wrist
/// ```
/// Order: the wrist capsule; for the index, middle, ring and little finger in turn, its palm
/// capsule then its 3 segments from the knuckle out (so index 8 is the middle fingertip);
/// last the thumb's 3 capsules (metacarpal first), out towards +z and, with `curl`,
/// forwards to +x. The palm is about 0.46 scale wide and 0.14 thick.
pub fn procedural_hand(wrist: Vec3, scale: f32, curl: f32) -> Vec<(Vec3, Vec3, f32)> {
    let v = Vec3::new;
    let mut caps: Vec<(Vec3, Vec3, f32)> = vec![(v(0.0, 0.075, -0.11), v(0.0, 0.075, 0.11), 0.075)];
    // (z at the knuckle, knuckle height, spread towards +z in degrees, lengths, radius)
    let fingers: [(f32, f32, f32, [f32; 3], f32); 4] = [
        (0.165, 0.545, 6.0, [0.21, 0.12, 0.09], 1.0),
        (0.055, 0.56, 0.0, [0.22, 0.135, 0.095], 1.0),
        (-0.055, 0.545, -4.0, [0.20, 0.13, 0.09], 0.95),
        (-0.16, 0.50, -10.0, [0.16, 0.10, 0.08], 0.85),
    ];
    let joints = [12.0f32, 20.0, 12.0];
    let radii = [0.05f32, 0.045, 0.04];
    let mut middle_tip = 0.0f32;
    for (f, &(z, ky, spread, lengths, size)) in fingers.iter().enumerate() {
        let knuckle = v(0.0, ky, z);
        caps.push((v(0.0, 0.12, 0.8 * z), knuckle, 0.07 * size));
        let phi = spread.to_radians();
        let (mut p, mut theta) = (knuckle, 0.0f32);
        for s in 0..3 {
            theta += curl * joints[s].to_radians();
            let dir = v(
                theta.sin(),
                theta.cos() * phi.cos(),
                theta.cos() * phi.sin(),
            );
            let q = p + dir * lengths[s];
            let r = radii[s] * size;
            caps.push((p, q, r));
            if f == 1 {
                middle_tip = middle_tip.max(p.y.max(q.y) + r);
            }
            p = q;
        }
    }
    let thumb = [
        (v(0.25, 0.75, 0.6), 0.24, 0.065),
        (v(0.25, 0.9, 0.35), 0.17, 0.05),
        (v(0.3, 0.93, 0.2), 0.13, 0.045),
    ];
    let mut p = v(0.02, 0.10, 0.15);
    for (dir, len, r) in thumb {
        let d = v(dir.x * curl, dir.y, dir.z).normalize();
        let q = p + d * len;
        caps.push((p, q, r));
        p = q;
    }
    let k = scale / middle_tip;
    caps.into_iter()
        .map(|(a, b, r)| (wrist + a * k, wrist + b * k, r * k))
        .collect()
}
