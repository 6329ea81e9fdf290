//! The picture of one frame. A `Stage` holds what stays the same through a run (camera,
//! floor and colliders per pixel, the colliders' shadow); `Stage::render` draws a frame.

use crate::camera::{View, DEFAULT_FOV};
use crate::raster::{rasterise, DepthBuffer, Footprint, NONE};
use crate::volume::Volume;
use crate::{linear, srgb, Image, Options, COLLIDER, DUST, FLOOR, SAND};
use glam::Vec3;
use powder::{Collider, Kind, Placed};
use powder_io::PlyFrame;
use rayon::prelude::*;
use std::time::Instant;

mod smog;
use smog::SmogField;

/// Towards the sun: from the upper left and a little in front of the default camera, so
/// that shadows fall right and back, where the camera sees them. Its y component must
/// stay the largest: the smog's light sweep runs down the grid's y axis.
const SUN_DIR: Vec3 = Vec3::new(-0.42, 0.84, 0.34);
const SUN: Vec3 = Vec3::new(1.58, 1.5, 1.36);
/// Ambient light from the sky (normal up) and bounced from the ground (normal down).
const SKY_AMBIENT: Vec3 = Vec3::new(0.56, 0.62, 0.72);
const GROUND_AMBIENT: Vec3 = Vec3::new(0.22, 0.21, 0.19);
/// Background sky, linear RGB.
const ZENITH: Vec3 = Vec3::new(0.30, 0.42, 0.62);
const HORIZON: Vec3 = Vec3::new(0.72, 0.75, 0.79);
/// The domain box's edges.
const EDGE: Vec3 = Vec3::new(0.16, 0.17, 0.19);
/// Occupancy that counts as packed: random close packing of spheres fills about 0.6 of
/// space, the particles' stratified sampling about 0.52.
const PACKED: f32 = 0.52;
/// How dark packed material around a point makes its ambient light.
const AO_STRENGTH: f32 = 2.2;

/// A particle as drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sphere {
    pub center: Vec3,
    pub radius: f32,
    pub kind: Kind,
    /// Stable across frames; picks the particle's slight tint.
    pub id: u32,
}

/// What one frame shows: particles and, where the run wrote it, smog density (kg/m^3) on
/// the domain's grid.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Frame {
    pub spheres: Vec<Sphere>,
    pub smog: Option<Volume<f32>>,
    /// Time of the frame, s: where moving colliders are.
    pub time: f32,
}

impl Frame {
    pub fn from_ply(ply: &PlyFrame) -> Frame {
        let p = &ply.particles;
        Frame {
            spheres: (0..p.len())
                .map(|i| Sphere {
                    center: p.x[i],
                    radius: ply.radius[i],
                    kind: p.kind[i],
                    id: p.id[i],
                })
                .collect(),
            smog: None,
            time: 0.0,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Surface {
    None,
    Floor,
    Collider,
}

/// The nearest static surface along a pixel's ray.
#[derive(Clone, Copy, Debug)]
struct StaticHit {
    /// View depth; infinity where the ray meets nothing.
    z: f32,
    n: Vec3,
    surface: Surface,
}

/// An orthographic map from the sun, covering the domain's bounding sphere.
#[derive(Clone, Debug)]
struct Light {
    lx: Vec3,
    ly: Vec3,
    /// Away from the sun: depth grows along it.
    lz: Vec3,
    centre: Vec3,
    half: f32,
    n: usize,
    texel: f32,
}

impl Light {
    fn new(size: Vec3, n: usize) -> Self {
        let lz = -SUN_DIR.normalize();
        let lx = lz.cross(Vec3::Y).normalize();
        let ly = lx.cross(lz);
        let half = 0.5 * size.length() * 1.02;
        Self {
            lx,
            ly,
            lz,
            centre: 0.5 * size,
            half,
            n,
            texel: 2.0 * half / n as f32,
        }
    }

    /// Map coordinates (texels) and depth of `p`.
    #[inline]
    fn to_map(&self, p: Vec3) -> (f32, f32, f32) {
        let d = p - self.centre;
        (
            (d.dot(self.lx) + self.half) / self.texel,
            (d.dot(self.ly) + self.half) / self.texel,
            d.dot(self.lz),
        )
    }

    fn point_at(&self, u: f32, v: f32) -> Vec3 {
        self.centre
            + self.lx * (u * self.texel - self.half)
            + self.ly * (v * self.texel - self.half)
    }

    /// As `lit`, one bilinear comparison (2x2 texels): enough for a grain a few texels
    /// across.
    #[inline]
    fn lit_sharp(&self, map: &[f32], p: Vec3, bias: f32) -> f32 {
        let (u, v, d) = self.to_map(p);
        let d = d - bias;
        let (x, y) = (u - 0.5, v - 0.5);
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let n = self.n as i64;
        let (x0, y0) = (x0 as i64, y0 as i64);
        let open = |tx: i64, ty: i64| {
            let o = tx < 0 || ty < 0 || tx >= n || ty >= n || map[(ty * n + tx) as usize] >= d;
            o as u8 as f32
        };
        (open(x0, y0) * (1.0 - fx) + open(x0 + 1, y0) * fx) * (1.0 - fy)
            + (open(x0, y0 + 1) * (1.0 - fx) + open(x0 + 1, y0 + 1) * fx) * fy
    }

    /// Share of the sun that reaches `p` past the depths in `map`: 3x3 bilinear
    /// comparisons (a 4x4 texel block with tent weights), so shadow edges are soft.
    #[inline]
    fn lit(&self, map: &[f32], p: Vec3, bias: f32) -> f32 {
        let (u, v, d) = self.to_map(p);
        let d = d - bias;
        let (x, y) = (u - 0.5, v - 0.5);
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let wx = [1.0 - fx, 1.0, 1.0, fx];
        let wy = [1.0 - fy, 1.0, 1.0, fy];
        let n = self.n as i64;
        let (x0, y0) = (x0 as i64 - 1, y0 as i64 - 1);
        let mut sum = 0.0;
        for (j, wj) in wy.iter().enumerate() {
            let ty = y0 + j as i64;
            for (i, wi) in wx.iter().enumerate() {
                let tx = x0 + i as i64;
                let open =
                    tx < 0 || ty < 0 || tx >= n || ty >= n || map[(ty * n + tx) as usize] >= d;
                if open {
                    sum += wi * wj;
                }
            }
        }
        sum / 9.0
    }
}

/// A frame's buffers, as the shading pass reads them.
struct Pass<'a> {
    /// Moving colliders' view depth and normal per pixel, where they are nearer than the
    /// static surfaces.
    moved: Option<&'a [Option<(f32, Vec3)>]>,
    spheres: &'a [Sphere],
    zbuf: &'a DepthBuffer,
    shadow: &'a [f32],
    occ: &'a Volume<f32>,
    smog: Option<&'a SmogField>,
}

/// A visible surface point.
struct Hit {
    p: Vec3,
    n: Vec3,
    albedo: Vec3,
    /// 1, or less for the floor far out, which fades into the horizon.
    fade: f32,
    particle: bool,
}

/// Milliseconds per pass of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timings {
    /// Particles into the light's depth map.
    pub shadow: f64,
    /// Particle occupancy for ambient occlusion.
    pub occupancy: f64,
    /// Smog extinction, its light sweep and empty bricks.
    pub smog_light: f64,
    /// Particles into the z-buffer.
    pub splat: f64,
    /// Shading and the smog march.
    pub shade: f64,
}

impl Timings {
    pub fn total(&self) -> f64 {
        self.shadow + self.occupancy + self.smog_light + self.splat + self.shade
    }
}

/// Colliders at one time, for sphere tracing: their union's SDF and bounds.
struct Solids<'a> {
    /// Placed at the frame's time once: a moving collider's pose is not worked out again
    /// at every step of every ray.
    colliders: Vec<Placed<'a>>,
    lo: Vec3,
    hi: Vec3,
}

impl<'a> Solids<'a> {
    fn new(colliders: impl Iterator<Item = &'a Collider>, t: f32) -> Self {
        let colliders: Vec<&Collider> = colliders.collect();
        let (mut lo, mut hi) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
        for c in &colliders {
            // The rest bounds' corners carried by the pose bound the moved shape.
            let (a, b) = c.shape.bounds();
            let (offset, rot) = c.motion.pose(t);
            for k in 0..8 {
                let corner = Vec3::new(
                    if k & 1 == 1 { b.x } else { a.x },
                    if k & 2 == 2 { b.y } else { a.y },
                    if k & 4 == 4 { b.z } else { a.z },
                );
                let q = offset + rot * corner;
                lo = lo.min(q);
                hi = hi.max(q);
            }
        }
        Self {
            colliders: colliders.iter().map(|c| c.at(t)).collect(),
            lo,
            hi,
        }
    }

    fn is_empty(&self) -> bool {
        self.colliders.is_empty()
    }

    fn sdf(&self, p: Vec3) -> f32 {
        self.colliders
            .iter()
            .map(|c| c.sdf(p))
            .fold(f32::INFINITY, f32::min)
    }

    /// Sphere tracing from `o` along unit `u` up to `t_max`; `eps` is the hit distance.
    fn trace(&self, o: Vec3, u: Vec3, t_max: f32, eps: f32) -> Option<f32> {
        if self.colliders.is_empty() {
            return None;
        }
        let pad = Vec3::splat(1e-3);
        let (t0, t1) = slab(o, u, self.lo - pad, self.hi + pad);
        let (mut t, t1) = (t0.max(0.0), t1.min(t_max));
        for _ in 0..400 {
            if t > t1 {
                return None;
            }
            let d = self.sdf(o + u * t);
            if d < eps {
                return Some(t);
            }
            t += d.max(eps * 0.5);
        }
        None
    }

    fn normal(&self, p: Vec3, h: f32) -> Vec3 {
        Vec3::new(
            self.sdf(p + Vec3::X * h) - self.sdf(p - Vec3::X * h),
            self.sdf(p + Vec3::Y * h) - self.sdf(p - Vec3::Y * h),
            self.sdf(p + Vec3::Z * h) - self.sdf(p - Vec3::Z * h),
        )
        .normalize_or(Vec3::Y)
    }
}

/// Fixed per run: camera, the static surfaces per pixel, the colliders' shadow.
pub struct Stage {
    opts: Options,
    view: View,
    n: [usize; 3],
    dx: f32,
    size: Vec3,
    /// All colliders; the static ones are drawn once into `statics` and
    /// `collider_depth`, the moving ones every frame at the frame's time.
    colliders: Vec<Collider>,
    light: Light,
    statics: Vec<StaticHit>,
    /// Coverage and view depth of the domain box's edges per pixel.
    edges: Vec<[f32; 2]>,
    /// Unit ray direction of each pixel and its forward component (view depth per
    /// unit of distance along the ray).
    rays: Vec<[f32; 4]>,
    collider_depth: Vec<f32>,
    lut: Vec<u8>,
    albedo: [Vec3; 4],
}

/// Ray parameters where `o + t d` is inside the box `[lo, hi]`.
#[inline]
fn slab(o: Vec3, d: Vec3, lo: Vec3, hi: Vec3) -> (f32, f32) {
    let inv = d.recip();
    let a = (lo - o) * inv;
    let b = (hi - o) * inv;
    let (near, far) = (a.min(b), a.max(b));
    (near.max_element(), far.min_element())
}

fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn rgb(c: [u8; 3]) -> Vec3 {
    Vec3::new(linear(c[0]), linear(c[1]), linear(c[2]))
}

/// A brightness factor in [0.86, 1.14] from a particle's id, so a heap of identical
/// spheres reads as grains.
#[inline]
fn tint(id: u32) -> f32 {
    let mut h = id.wrapping_mul(0x9e37_79b9);
    h ^= h >> 15;
    h = h.wrapping_mul(0x85eb_ca6b);
    h ^= h >> 13;
    0.86 + 0.28 * (h & 0xffff) as f32 / 65535.0
}

impl Stage {
    /// A stage for a scene's domain and colliders, seen by its `[camera]` or, without one,
    /// by a camera that frames the domain.
    pub fn from_scene(scene: &powder_scene::Scene, opts: Options) -> Stage {
        let d = &scene.params.domain;
        let camera = scene.camera.map(|c| (c.position, c.target, c.fov));
        Stage::new(d.resolution, d.cell_size, &scene.colliders, camera, opts)
    }

    /// `camera` is `(position, target, fov in degrees)`.
    pub fn new(
        n: [usize; 3],
        dx: f32,
        colliders: &[Collider],
        camera: Option<(Vec3, Vec3, f32)>,
        opts: Options,
    ) -> Stage {
        let size = Vec3::new(n[0] as f32, n[1] as f32, n[2] as f32) * dx;
        let (w, h) = (opts.width, opts.height);
        let view = match camera {
            Some((p, t, fov)) => View::look_at(p, t, fov, w, h),
            None => View::framing(size, DEFAULT_FOV, w, h),
        };
        let light = Light::new(size, opts.shadow_map.max(16));
        let lut = (0..=65535u32)
            .map(|i| (srgb(i as f32 / 65535.0) * 255.0 + 0.5) as u8)
            .collect();
        let mut stage = Stage {
            albedo: [rgb(SAND), rgb(DUST), rgb(FLOOR), rgb(COLLIDER)],
            opts,
            view,
            n,
            dx,
            size,
            colliders: colliders.to_vec(),
            light,
            statics: Vec::new(),
            rays: Vec::new(),
            edges: Vec::new(),
            collider_depth: Vec::new(),
            lut,
        };
        stage.edges = stage.trace_edges();
        stage.rays = (0..w * h)
            .into_par_iter()
            .map(|i| {
                let u = view
                    .ray((i % w) as f32 + 0.5, (i / w) as f32 + 0.5)
                    .normalize();
                [u.x, u.y, u.z, u.dot(view.forward)]
            })
            .collect();
        let fixed = Solids::new(stage.colliders.iter().filter(|c| c.motion.is_static()), 0.0);
        stage.statics = stage.trace_statics(&fixed);
        stage.collider_depth = stage.collider_shadow(&fixed);
        stage
    }

    pub fn view(&self) -> &View {
        &self.view
    }

    pub fn options(&self) -> &Options {
        &self.opts
    }

    /// Distance at which sphere tracing counts a hit.
    fn hit_eps(&self) -> f32 {
        1e-4 * self.size.max_element().max(1e-3)
    }

    /// Floor and static colliders along every pixel's ray.
    fn trace_statics(&self, solids: &Solids) -> Vec<StaticHit> {
        let (w, h) = (self.opts.width, self.opts.height);
        let v = &self.view;
        (0..w * h)
            .into_par_iter()
            .map(|i| {
                let d = v.ray((i % w) as f32 + 0.5, (i / w) as f32 + 0.5);
                let dn = d.length();
                let u = d / dn;
                let mut best = StaticHit {
                    z: f32::INFINITY,
                    n: Vec3::Y,
                    surface: Surface::None,
                };
                if self.opts.floor && u.y < 0.0 && v.position.y > 0.0 {
                    best.z = -v.position.y / u.y / dn;
                    best.surface = Surface::Floor;
                }
                if let Some(t) = solids.trace(v.position, u, best.z * dn, self.hit_eps()) {
                    best = StaticHit {
                        z: t / dn,
                        n: solids.normal(v.position + u * t, 0.05 * self.dx),
                        surface: Surface::Collider,
                    };
                }
                best
            })
            .collect()
    }

    /// The domain box's edges above the floor (the floor draws its own border): thin
    /// lines that show where the walls are. Nothing without the floor.
    fn trace_edges(&self) -> Vec<[f32; 2]> {
        let (w, h) = (self.opts.width, self.opts.height);
        if !self.opts.floor {
            return vec![[0.0, f32::INFINITY]; w * h];
        }
        let v = &self.view;
        let c = |x: f32, y: f32, z: f32| self.size * Vec3::new(x, y, z);
        let segments = [
            (c(0.0, 0.0, 0.0), c(0.0, 1.0, 0.0)),
            (c(1.0, 0.0, 0.0), c(1.0, 1.0, 0.0)),
            (c(0.0, 0.0, 1.0), c(0.0, 1.0, 1.0)),
            (c(1.0, 0.0, 1.0), c(1.0, 1.0, 1.0)),
            (c(0.0, 1.0, 0.0), c(1.0, 1.0, 0.0)),
            (c(0.0, 1.0, 1.0), c(1.0, 1.0, 1.0)),
            (c(0.0, 1.0, 0.0), c(0.0, 1.0, 1.0)),
            (c(1.0, 1.0, 0.0), c(1.0, 1.0, 1.0)),
        ];
        // Screen end points and depths, clipped to a near plane.
        let near = 1e-3 * self.size.max_element();
        let lines: Vec<([f32; 2], f32, [f32; 2], f32)> = segments
            .iter()
            .filter_map(|&(a, b)| {
                let (za, zb) = (
                    (a - v.position).dot(v.forward),
                    (b - v.position).dot(v.forward),
                );
                if za < near && zb < near {
                    return None;
                }
                let cut = |p: Vec3, zp: f32, q: Vec3, zq: f32| {
                    if zp < near {
                        p + (q - p) * ((near - zp) / (zq - zp))
                    } else {
                        p
                    }
                };
                let (a, b) = (cut(a, za, b, zb), cut(b, zb, a, za));
                let (ax, ay, az) = v.project(a)?;
                let (bx, by, bz) = v.project(b)?;
                Some(([ax, ay], az, [bx, by], bz))
            })
            .collect();
        (0..w * h)
            .into_par_iter()
            .map(|i| {
                let (px, py) = ((i % w) as f32 + 0.5, (i / w) as f32 + 0.5);
                let mut best = [0.0f32, f32::INFINITY];
                for &(a, za, b, zb) in &lines {
                    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
                    let len2 = (ex * ex + ey * ey).max(1e-12);
                    let t = (((px - a[0]) * ex + (py - a[1]) * ey) / len2).clamp(0.0, 1.0);
                    let (dx, dy) = (px - a[0] - t * ex, py - a[1] - t * ey);
                    let cover = (1.1 - (dx * dx + dy * dy).sqrt()).clamp(0.0, 1.0);
                    if cover > best[0] {
                        // Perspective-correct depth: 1/z is linear on the screen.
                        best = [cover, 1.0 / ((1.0 - t) / za + t / zb)];
                    }
                }
                best
            })
            .collect()
    }

    /// The depth of `solids` in the light's map.
    fn collider_shadow(&self, solids: &Solids) -> Vec<f32> {
        let l = &self.light;
        let n = l.n;
        if solids.is_empty() {
            return vec![f32::INFINITY; n * n];
        }
        (0..n * n)
            .into_par_iter()
            .map(|i| {
                let start =
                    l.point_at((i % n) as f32 + 0.5, (i / n) as f32 + 0.5) - l.lz * 2.0 * l.half;
                match solids.trace(start, l.lz, 4.0 * l.half, self.hit_eps()) {
                    Some(t) => t - 2.0 * l.half,
                    None => f32::INFINITY,
                }
            })
            .collect()
    }

    /// The particles' depth in the light's map, over the colliders' (`init`).
    fn shadow_map(&self, spheres: &[Sphere], init: &[f32]) -> DepthBuffer {
        let l = &self.light;
        // Map position, depth and radius in texels of each sphere, computed once.
        let (feet, at): (Vec<Footprint>, Vec<[f32; 4]>) = spheres
            .par_iter()
            .map(|s| {
                let (u, v, d) = l.to_map(s.center);
                let r = s.radius / l.texel;
                (Footprint::around(u, v, r, l.n, l.n), [u, v, d, r])
            })
            .unzip();
        let texel = l.texel;
        rasterise(l.n, l.n, &feet, Some(init), |p, x, y| {
            let [u, v, d, r] = at[p as usize];
            let (du, dv) = (x as f32 + 0.5 - u, y as f32 + 0.5 - v);
            let h2 = r * r - du * du - dv * dv;
            (h2 >= 0.0).then(|| d - h2.sqrt() * texel)
        })
    }

    /// Packed share of each cell (1 = packed), from the particles' volumes splatted
    /// trilinearly: for ambient occlusion.
    fn occupancy(&self, spheres: &[Sphere]) -> Volume<f32> {
        let mut occ = Volume::<f32>::new(self.n, self.dx);
        let cell = self.dx * self.dx * self.dx * PACKED;
        let [nx, ny, nz] = self.n;
        let top = Vec3::new((nx - 1) as f32, (ny - 1) as f32, (nz - 1) as f32);
        for s in spheres {
            // Particles outside the domain (through an open side) occlude nothing on it.
            if !(s.center.cmpge(Vec3::ZERO).all() && s.center.cmplt(self.size).all()) {
                continue;
            }
            let g = (s.center / self.dx - Vec3::splat(0.5)).clamp(Vec3::ZERO, top);
            let (i, j, k) = (
                (g.x as usize).min(nx.saturating_sub(2)),
                (g.y as usize).min(ny.saturating_sub(2)),
                (g.z as usize).min(nz.saturating_sub(2)),
            );
            let f = g - Vec3::new(i as f32, j as f32, k as f32);
            let v = 4.0 / 3.0 * std::f32::consts::PI * s.radius.powi(3) / cell;
            for c in 0..8 {
                let (a, b, e) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
                let (ii, jj, kk) = (
                    (i + a).min(nx - 1),
                    (j + b).min(ny - 1),
                    (k + e).min(nz - 1),
                );
                let w = (if a == 1 { f.x } else { 1.0 - f.x })
                    * (if b == 1 { f.y } else { 1.0 - f.y })
                    * (if e == 1 { f.z } else { 1.0 - f.z });
                let at = occ.index(ii, jj, kk);
                occ.data[at] += w * v;
            }
        }
        occ
    }

    fn sky(&self, u: Vec3) -> Vec3 {
        match self.opts.background {
            Some(c) => Vec3::from_array(c),
            None => HORIZON.lerp(ZENITH, smoothstep(0.0, 0.7, u.y)),
        }
    }

    /// Ambient occlusion from the packed share of cells out along the normal and up.
    #[inline]
    fn occlusion(&self, occ: &Volume<f32>, p: Vec3, n: Vec3) -> f32 {
        let dx = self.dx;
        let up = (n + Vec3::Y).normalize_or(Vec3::Y);
        let s = 0.45 * occ.sample(p + n * (1.2 * dx))
            + 0.35 * occ.sample(p + n * (2.5 * dx))
            + 0.2 * occ.sample(p + up * (5.0 * dx));
        (-AO_STRENGTH * s.min(1.5)).exp()
    }

    /// Floor colour: lines every 10 cm inside the domain's footprint, darker outside.
    fn floor_albedo(&self, p: Vec3, pixel: f32) -> Vec3 {
        let base = self.albedo[2];
        let inside = p.x >= 0.0 && p.z >= 0.0 && p.x <= self.size.x && p.z <= self.size.z;
        if !inside {
            return base * 0.82;
        }
        let line = |c: f32| {
            let dist = (c - (c / 0.1).round() * 0.1).abs();
            let half = 0.0006 + 0.5 * pixel;
            ((half - dist) / pixel.max(1e-6) + 0.5).clamp(0.0, 1.0) * (0.0012 / (0.0012 + pixel))
        };
        let edge = |c: f32, n: f32| {
            let dist = c.min(n - c);
            ((0.0015 + 0.5 * pixel - dist) / pixel.max(1e-6) + 0.5).clamp(0.0, 1.0)
        };
        let l = line(p.x).max(line(p.z)) * 0.35;
        let e = edge(p.x, self.size.x).max(edge(p.z, self.size.z)) * 0.5;
        base * (1.0 - l.max(e))
    }

    /// The nearest surface along pixel `i`'s ray `d`, if any, and its view depth.
    fn surface(&self, pass: &Pass, i: usize, d: Vec3) -> (Option<Hit>, f32) {
        let o = self.view.position;
        let mut st = self.statics[i];
        if let Some(Some((z, n))) = pass.moved.map(|m| m[i]) {
            st = StaticHit {
                z,
                n,
                surface: Surface::Collider,
            };
        }
        let zp = pass.zbuf.depth[i];
        let id = pass.zbuf.id[i];
        if id != NONE && zp <= st.z {
            let s = &pass.spheres[id as usize];
            let p = o + d * zp;
            let hit = Hit {
                p,
                n: ((p - s.center) / s.radius).normalize_or(Vec3::Y),
                albedo: self.albedo[(s.kind == Kind::Dust) as usize] * tint(s.id),
                fade: 1.0,
                particle: true,
            };
            return (Some(hit), zp);
        }
        let p = o + d * st.z;
        let (albedo, fade) = match st.surface {
            Surface::None => return (None, f32::INFINITY),
            Surface::Collider => (self.albedo[3], 1.0),
            Surface::Floor => {
                // World size of a pixel there, to filter the floor's lines.
                let pixel = st.z * d.length() / self.view.focal;
                let centre = Vec3::new(self.size.x, 0.0, self.size.z) * 0.5;
                let r = (Vec3::new(p.x, 0.0, p.z) - centre).length();
                let span = self.size.max_element();
                (
                    self.floor_albedo(p, pixel),
                    1.0 - smoothstep(1.5 * span, 5.0 * span, r),
                )
            }
        };
        let hit = Hit {
            p,
            n: st.n,
            albedo,
            fade,
            particle: false,
        };
        (Some(hit), st.z)
    }

    /// Linear colour of pixel (x, y).
    fn pixel(&self, pass: &Pass, x: usize, y: usize) -> Vec3 {
        let w = self.opts.width;
        let d = self.view.ray(x as f32 + 0.5, y as f32 + 0.5);
        let u = d.normalize();
        let (hit, z_end) = self.surface(pass, y * w + x, d);
        let mut c = match hit {
            None => self.sky(u),
            Some(hit) => {
                let (p, n) = (hit.p, hit.n);
                let ndl = n.dot(SUN_DIR.normalize());
                let mut direct = 0.0;
                if ndl > 0.0 {
                    // Slope-scaled bias against self-shadowing.
                    let tan = (1.0 - ndl * ndl).max(0.0).sqrt() / ndl;
                    let bias = self.light.texel * (1.5 + 2.0 * tan.min(3.0));
                    direct = ndl
                        * if hit.particle {
                            self.light.lit_sharp(pass.shadow, p, bias)
                        } else {
                            self.light.lit(pass.shadow, p, bias)
                        };
                    if let Some(f) = pass.smog {
                        direct *= 1.0 - f.opacity.sample(p + n * 1e-4);
                    }
                }
                let ambient = GROUND_AMBIENT.lerp(SKY_AMBIENT, 0.5 + 0.5 * n.y)
                    * self.occlusion(pass.occ, p, n);
                let lit = hit.albedo * (SUN * direct + ambient);
                if hit.fade < 1.0 {
                    // The floor far out fades into the horizon.
                    self.sky(Vec3::new(u.x, 0.0, u.z).normalize_or(Vec3::X))
                        .lerp(lit, hit.fade)
                } else {
                    lit
                }
            }
        };
        let [cover, z_edge] = self.edges[y * w + x];
        if cover > 0.0 && z_edge <= z_end * 1.0001 {
            c = c.lerp(EDGE, cover * 0.6);
        }
        if let Some(f) = pass.smog {
            let (t, s) = self.march(f, self.view.position, d, z_end);
            c = c * t + s;
        }
        c
    }

    /// Draws one frame.
    pub fn render(&self, frame: &Frame) -> Image {
        self.render_timed(frame).0
    }

    /// Draws one frame and says how long each pass took.
    pub fn render_timed(&self, frame: &Frame) -> (Image, Timings) {
        let mut times = Timings::default();
        let mut clock = Instant::now();
        let mut lap = |slot: &mut f64| {
            *slot = clock.elapsed().as_secs_f64() * 1e3;
            clock = Instant::now();
        };
        let spheres = &frame.spheres;
        let (w, h) = (self.opts.width, self.opts.height);
        let v = &self.view;
        // Moving colliders where they are at the frame's time, over the static ones.
        let moving = Solids::new(
            self.colliders.iter().filter(|c| !c.motion.is_static()),
            frame.time,
        );
        let (moved, moved_depth) = if moving.is_empty() {
            (None, None)
        } else {
            let hits: Vec<Option<(f32, Vec3)>> = (0..w * h)
                .into_par_iter()
                .map(|i| {
                    let [x, y, z, cos] = self.rays[i];
                    let u = Vec3::new(x, y, z);
                    let t_max = self.statics[i].z / cos;
                    moving
                        .trace(v.position, u, t_max, self.hit_eps())
                        .map(|t| (t * cos, moving.normal(v.position + u * t, 0.05 * self.dx)))
                })
                .collect();
            let depth: Vec<f32> = self
                .collider_shadow(&moving)
                .into_iter()
                .zip(&self.collider_depth)
                .map(|(a, b)| a.min(*b))
                .collect();
            (Some(hits), Some(depth))
        };
        let shadow = self.shadow_map(
            spheres,
            moved_depth.as_deref().unwrap_or(&self.collider_depth),
        );
        lap(&mut times.shadow);
        let occ = self.occupancy(spheres);
        lap(&mut times.occupancy);
        let smog = frame
            .smog
            .as_ref()
            .and_then(|rho| self.smog_field(rho, &shadow.depth));
        lap(&mut times.smog_light);

        let feet: Vec<Footprint> = spheres.par_iter().map(|s| view_footprint(v, s)).collect();
        let o = v.position;
        let oc: Vec<[f32; 4]> = spheres
            .par_iter()
            .map(|s| {
                let c = s.center - o;
                [c.x, c.y, c.z, s.radius * s.radius]
            })
            .collect();
        let zbuf = rasterise(w, h, &feet, None, |p, x, y| {
            let [cx, cy, cz, r2] = oc[p as usize];
            let [ux, uy, uz, cos] = self.rays[y * w + x];
            // Distance of the centre from the ray as a vector difference, without the
            // cancellation of the quadratic's b^2 - ac for small far spheres.
            let tc = cx * ux + cy * uy + cz * uz;
            let (qx, qy, qz) = (cx - ux * tc, cy - uy * tc, cz - uz * tc);
            let h2 = r2 - (qx * qx + qy * qy + qz * qz);
            if h2 < 0.0 {
                return None;
            }
            let t = tc - h2.sqrt();
            (t > 0.0).then_some(t * cos)
        });
        lap(&mut times.splat);

        let mut img = Image::new(w, h);
        let pass = Pass {
            moved: moved.as_deref(),
            spheres,
            zbuf: &zbuf,
            shadow: &shadow.depth,
            occ: &occ,
            smog: smog.as_ref(),
        };
        img.rgb
            .par_chunks_mut(w * 3)
            .enumerate()
            .for_each(|(y, row)| {
                for (x, px) in row.chunks_exact_mut(3).enumerate() {
                    let c = self.pixel(&pass, x, y);
                    for (k, ch) in c.to_array().into_iter().enumerate() {
                        px[k] = self.lut[(ch.clamp(0.0, 1.0) * 65535.0 + 0.5) as usize];
                    }
                }
            });
        lap(&mut times.shade);
        (img, times)
    }
}

/// The pixels a sphere may cover. Its silhouette is a cone of half angle `a` around a
/// direction `t` off the axis; on the image the far edge is at `f tan(t + a)` from the
/// centre, so the footprint is `f (tan(t + a) - tan t)` around the projected centre, which
/// grows off axis (where the sphere projects to a stretched ellipse).
fn view_footprint(v: &View, s: &Sphere) -> Footprint {
    let (w, h) = (v.width, v.height);
    let d2 = (s.center - v.position).length_squared();
    let r2 = s.radius * s.radius;
    let Some((px, py, _)) = v.project(s.center) else {
        return Footprint::EMPTY;
    };
    if d2 <= r2 * 1.0001 {
        return Footprint::EMPTY;
    }
    let sx = (px - 0.5 * w as f32) / v.focal;
    let sy = (py - 0.5 * h as f32) / v.focal;
    let tan_t = (sx * sx + sy * sy).sqrt();
    let tan_a = (r2 / (d2 - r2)).sqrt();
    let radial = if tan_t * tan_a < 0.999 {
        (tan_t + tan_a) / (1.0 - tan_t * tan_a) - tan_t
    } else {
        // The cone reaches 90 degrees off axis: unbounded on the image.
        f32::INFINITY
    };
    let across = tan_a * (1.0 + tan_t * tan_t).sqrt();
    let r = v.focal * radial.max(across);
    Footprint::around(px, py, r * 1.01 + 0.01, w, h)
}

/// A frame's smog (solver layout, x fastest), which must be on the scene's grid.
pub fn smog_volume(
    shape: [usize; 3],
    data: Vec<f32>,
    n: [usize; 3],
    dx: f32,
) -> Result<Volume<f32>, String> {
    if shape != n {
        return Err(format!(
            "smog grid is {shape:?}, the scene's domain is {n:?} cells"
        ));
    }
    Ok(Volume { n, dx, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn footprints_hold_every_pixel_a_sphere_covers() {
        let v = View::look_at(Vec3::new(0.0, 0.0, 1.0), Vec3::ZERO, 70.0, 120, 80);
        let mut seed = 12345u32;
        let mut rnd = || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed as f32 / u32::MAX as f32
        };
        for _ in 0..300 {
            // Near the image corners and close to the camera too.
            let z = 0.1 + 1.5 * rnd();
            let c = Vec3::new((rnd() - 0.5) * 1.6 * z, (rnd() - 0.5) * 1.1 * z, 1.0 - z);
            let s = Sphere {
                center: c,
                radius: 0.005 + 0.08 * rnd() * z,
                kind: Kind::Grain,
                id: 0,
            };
            let f = view_footprint(&v, &s);
            for y in 0..80 {
                for x in 0..120 {
                    let u = v.ray(x as f32 + 0.5, y as f32 + 0.5).normalize();
                    let oc = c - v.position;
                    let q = oc - u * oc.dot(u);
                    let hit = q.length_squared() <= s.radius * s.radius && oc.dot(u) > 0.0;
                    let inside =
                        (f.x0..f.x1).contains(&(x as u32)) && (f.y0..f.y1).contains(&(y as u32));
                    assert!(!hit || inside, "{s:?}: pixel ({x}, {y}) outside {f:?}");
                }
            }
        }
    }
}
