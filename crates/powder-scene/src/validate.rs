//! From the file tables to a `Scene`, checking every value against the range the method
//! needs. Each check names its key path; `Ctx::error` turns that into a line and column.

use crate::error::one_line;
use crate::error::{did_you_mean, excerpt, Invalid, SceneError};
use crate::locate::{line_col, span_of, KeyPath};
use crate::schema::{
    wide, wide3, BodyTable, CameraTable, ColliderTable, EmitterTable, ExplosionTable, KindName,
    MotionTable, SceneFile, ShapeTable, WindTable, DEFAULT_HAND_CURL, DEFAULT_HAND_SCALE,
    DEFAULT_MESH_SCALE, MOTION_KEYS, SHAPE_KEYS, WIND_KEYS,
};
use crate::{
    emitter_grains, memory_bytes, Camera, Scene, BYTES_PER_CELL, BYTES_PER_MESH_SAMPLE,
    BYTES_PER_SMOG_CELL,
};
use powder::forces::{Emitter, Explosion, Wind, WindField};
use powder::mesh::{MeshError, MeshSdf, SdfOptions, TriangleMesh};
use powder::solids::Motion;
use powder::{
    BodyFill, Collider, Domain, Kind, Material, Params, Particles, Shape, Solver, Time, Vec3,
    SIDE_NAMES,
};
use std::path::Path;
use std::sync::Arc;
use toml_edit::TableLike;

pub(crate) type Result<T> = std::result::Result<T, SceneError>;

/// Longest side of the domain, m.
const MAX_DOMAIN_SIDE: f64 = 1e6;
/// A grain's mass, kg: well inside f32's normal range, dust a 64th of it included.
const MIN_GRAIN_MASS: f64 = 1e-30;
const MAX_GRAIN_MASS: f64 = 1e30;
/// Largest OBJ file read, bytes.
const MAX_OBJ_BYTES: u64 = 1 << 30;
/// Smallest `transition.dust_mass`, as many dust per grain as `split_max` allows.
const MIN_DUST_MASS: f64 = 1.0 / 64.0;

/// What an error needs to point into the text.
pub(crate) struct Ctx<'a> {
    pub file: &'a str,
    pub src: &'a str,
    pub root: &'a dyn TableLike,
    /// Scenes whose memory estimate exceeds this are refused, bytes.
    pub max_memory: u64,
}

impl Ctx<'_> {
    /// An error at `path`. `found` is the value as resolved; where the key is written in
    /// the file its own text is shown instead, and where it is not, the value is marked
    /// as the default.
    pub fn error(&self, path: &KeyPath, found: Option<String>, message: String) -> SceneError {
        let (span, exact) = span_of(self.root, path);
        let (line, column) = span
            .as_ref()
            .map_or((1, 1), |s| line_col(self.src, s.start));
        let found = found.map(
            |f| match span.as_ref().and_then(|s| self.src.get(s.clone())) {
                Some(text) if exact => excerpt(text),
                _ => format!("{f} (default)"),
            },
        );
        SceneError::Invalid(Box::new(Invalid {
            file: self.file.to_owned(),
            line,
            column,
            key: path.to_string(),
            found,
            message,
        }))
    }
}

/// Bounds of an allowed range; `what` says what the quantity is.
#[derive(Clone, Copy)]
enum Lim {
    Any,
    Above(f64),
    AtLeast(f64),
    Below(f64),
    AtMost(f64),
}

impl Lim {
    fn ok(self, v: f64) -> bool {
        match self {
            Lim::Any => true,
            Lim::Above(l) => v > l,
            Lim::AtLeast(l) => v >= l,
            Lim::Below(h) => v < h,
            Lim::AtMost(h) => v <= h,
        }
    }
}

fn range_text(lo: Lim, hi: Lim) -> String {
    match (lo, hi) {
        (Lim::Above(l), Lim::Any) => format!("must be > {l}"),
        (Lim::AtLeast(l), Lim::Any) => format!("must be >= {l}"),
        (l, h) => {
            let a = match l {
                Lim::Above(l) => format!("({l}"),
                Lim::AtLeast(l) => format!("[{l}"),
                _ => "(-inf".into(),
            };
            let b = match h {
                Lim::Below(h) => format!("{h})"),
                Lim::AtMost(h) => format!("{h}]"),
                _ => "inf)".into(),
            };
            format!("must be in {a}, {b}")
        }
    }
}

/// A number as a person writes it: `0.01`, `1600`, `1e-12`.
fn short(x: f64) -> String {
    if x == 0.0 || (1e-4..1e6).contains(&x.abs()) {
        x.to_string()
    } else {
        format!("{x:e}")
    }
}

fn fmt3(v: [f64; 3]) -> String {
    format!("[{}, {}, {}]", v[0], v[1], v[2])
}

fn v3(v: [f64; 3]) -> Vec3 {
    Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32)
}

/// Human-readable bytes.
pub fn bytes(b: f64) -> String {
    const U: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = b;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < U.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{v:.0} {}", U[u])
    } else {
        format!("{v:.1} {}", U[u])
    }
}

impl Ctx<'_> {
    /// A finite number within `lo`/`hi`, as the library's f32.
    fn num(&self, path: &KeyPath, v: f64, lo: Lim, hi: Lim, what: &str) -> Result<f32> {
        let shown = Some(v.to_string());
        let narrow = v as f32;
        if !v.is_finite() {
            return Err(self.error(path, shown, format!("must be a finite number ({what})")));
        }
        if !narrow.is_finite() {
            return Err(self.error(
                path,
                shown,
                format!("is too large: at most {:e} in magnitude ({what})", f32::MAX),
            ));
        }
        if !(lo.ok(v) && hi.ok(v)) {
            return Err(self.error(path, shown, format!("{} ({what})", range_text(lo, hi))));
        }
        // A positive value too small for f32 would become 0.
        if matches!(lo, Lim::Above(l) if l == 0.0) && narrow <= 0.0 {
            return Err(self.error(path, shown, format!("is too small to represent ({what})")));
        }
        Ok(narrow)
    }

    fn int(&self, path: &KeyPath, v: u64, lo: u64, hi: Option<u64>, what: &str) -> Result<u64> {
        let ok = v >= lo && !matches!(hi, Some(h) if v > h);
        if !ok {
            let range = match hi {
                Some(h) => format!("must be in {lo}..={h}"),
                None => format!("must be >= {lo}"),
            };
            return Err(self.error(path, Some(v.to_string()), format!("{range} ({what})")));
        }
        Ok(v)
    }

    fn vec3(&self, path: &KeyPath, v: [f64; 3], what: &str) -> Result<Vec3> {
        for (i, c) in v.iter().enumerate() {
            self.num(&path.index(i), *c, Lim::Any, Lim::Any, what)?;
        }
        Ok(v3(v))
    }
}

/// Checks `file` and builds the scene. `default_name` is used when the file has no `name`.
pub(crate) fn build(ctx: &Ctx, file: &SceneFile, default_name: &str) -> Result<Scene> {
    let root = KeyPath::root();
    let name = match &file.name {
        Some(n) => {
            let ok = !n.is_empty()
                && !n.starts_with('.')
                && n.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
            if !ok {
                return Err(ctx.error(
                    &root.key("name"),
                    Some(format!("{n:?}")),
                    "must be a plain folder name: letters, digits, `-`, `_`, `.`, not starting with `.` (it names the output folder out/<name>)".into(),
                ));
            }
            n.clone()
        }
        None => default_name.to_owned(),
    };

    let mut params = params(ctx, file)?;
    let frames = ctx.int(
        &root.key("time").key("frames"),
        file.time.frames as u64,
        1,
        None,
        "output frames to run",
    )? as u32;

    // Shapes that cannot be written back from the library's form (meshes, hands), with
    // the tables that do write them.
    let mut written = Shapes {
        dx: params.domain.cell_size,
        size: params.domain.size(),
        grid_bytes: memory_bytes(
            params.domain.resolution.iter().map(|&n| n as f64).product(),
            params.smog.enabled && params.transition.enabled && params.transition.smog,
            0.0,
            0.0,
        ),
        mesh_samples: 0.0,
        written: Vec::new(),
    };
    let bodies = file
        .bodies
        .iter()
        .enumerate()
        .map(|(i, b)| body(ctx, &root.key("body").index(i), b, &mut written))
        .collect::<Result<Vec<_>>>()?;
    let colliders = file
        .colliders
        .iter()
        .enumerate()
        .map(|(i, c)| {
            collider(
                ctx,
                &root.key("collider").index(i),
                c,
                &params,
                &mut written,
            )
        })
        .collect::<Result<Vec<_>>>()?;
    params.emitters = file
        .emitters
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let path = root.key("emitter").index(i);
            emitter(ctx, &path, e, &params, &colliders, &mut written)
        })
        .collect::<Result<Vec<_>>>()?;
    params.winds = file
        .winds
        .iter()
        .enumerate()
        .map(|(i, w)| wind(ctx, &root.key("wind").index(i), w))
        .collect::<Result<Vec<_>>>()?;
    params.explosions = file
        .explosions
        .iter()
        .enumerate()
        .map(|(i, e)| explosion(ctx, &root.key("explosion").index(i), e))
        .collect::<Result<Vec<_>>>()?;

    let camera = file
        .camera
        .as_ref()
        .map(|c| camera(ctx, &root.key("camera"), c))
        .transpose()?;

    let scene = Scene {
        name,
        params,
        frames,
        bodies,
        colliders,
        camera,
        written_shapes: written.written,
    };
    check_colliders(ctx, &scene)?;
    check_bodies(ctx, &scene)?;
    check_emitters(ctx, &scene)?;
    Ok(scene)
}

fn params(ctx: &Ctx, f: &SceneFile) -> Result<Params> {
    let root = KeyPath::root();
    let d = root.key("domain");
    let res = f.domain.resolution;
    for (i, &n) in res.iter().enumerate() {
        ctx.int(
            &d.key("resolution").index(i),
            n as u64,
            2,
            None,
            "cells along this axis",
        )?;
    }
    // In f64: three usize entries can overflow any integer product.
    let cells: f64 = res.iter().map(|&n| n as f64).product();
    let smog_on = f.smog.enabled && f.transition.enabled && f.transition.smog;
    let grid_bytes = memory_bytes(cells, smog_on, 0.0, 0.0);
    if grid_bytes > ctx.max_memory as f64 {
        let per_cell = BYTES_PER_CELL + if smog_on { BYTES_PER_SMOG_CELL } else { 0 };
        return Err(ctx.error(
            &d.key("resolution"),
            Some(format!("{res:?}")),
            format!(
                "{cells:.3e} cells need about {} for the grid alone ({per_cell} B a cell{}); the limit is {} (about {:.3e} cells)",
                bytes(grid_bytes),
                if smog_on { " with smog" } else { "" },
                bytes(ctx.max_memory as f64),
                (ctx.max_memory.saturating_sub(crate::BASE_BYTES) / per_cell) as f64
            ),
        ));
    }
    let cell_size = ctx.num(
        &d.key("cell_size"),
        f.domain.cell_size,
        Lim::Above(0.0),
        Lim::Any,
        "a cell side in metres",
    )?;
    // Positions, distances and their squares are f32 in the solver.
    let longest = res.iter().map(|&n| n as f64).fold(0.0, f64::max) * cell_size as f64;
    if longest > MAX_DOMAIN_SIDE {
        return Err(ctx.error(
            &d.key("cell_size"),
            Some(f.domain.cell_size.to_string()),
            format!(
                "makes the domain {longest:e} m long; at most {MAX_DOMAIN_SIDE:e} m (positions and their squares are f32)"
            ),
        ));
    }
    let mut open = [false; 6];
    for (i, side) in f.domain.open.iter().enumerate() {
        let path = d.key("open").index(i);
        match SIDE_NAMES.iter().position(|s| s == side) {
            Some(s) if open[s] => {
                return Err(ctx.error(
                    &path,
                    Some(format!("{side:?}")),
                    "this side is listed twice".into(),
                ))
            }
            Some(s) => open[s] = true,
            None => {
                let names: Vec<String> = SIDE_NAMES.iter().map(|s| format!("\"{s}\"")).collect();
                return Err(ctx.error(
                    &path,
                    Some(format!("{side:?}")),
                    format!(
                        "unknown side{} (sides: {})",
                        did_you_mean(side, &SIDE_NAMES, "\""),
                        names.join(", ")
                    ),
                ));
            }
        }
    }

    let t = root.key("time");
    let fps = ctx.num(
        &t.key("fps"),
        f.time.fps,
        Lim::Above(0.0),
        Lim::Any,
        "output frames per second",
    )?;
    let cfl = ctx.num(
        &t.key("cfl"),
        f.time.cfl,
        Lim::Above(0.0),
        Lim::AtMost(10.0),
        "cells a particle may cross in one substep",
    )?;
    let max_substeps = ctx.int(
        &t.key("max_substeps"),
        f.time.max_substeps as u64,
        1,
        None,
        "substeps allowed in one frame",
    )? as u32;

    let gravity = ctx.vec3(
        &root.key("physics").key("gravity"),
        f.physics.gravity,
        "m/s^2",
    )?;

    let s = root.key("solver");
    let flip_ratio = ctx.num(
        &s.key("flip_ratio"),
        f.solver.flip_ratio,
        Lim::AtLeast(0.0),
        Lim::AtMost(1.0),
        "FLIP share of the FLIP/PIC blend",
    )?;
    let tol = f.solver.pressure_tolerance;
    ctx.num(
        &s.key("pressure_tolerance"),
        tol,
        Lim::Above(0.0),
        Lim::Below(1.0),
        "relative residual the pressure solve stops at",
    )?;
    let pressure_max_iterations = ctx.int(
        &s.key("pressure_max_iterations"),
        f.solver.pressure_max_iterations as u64,
        1,
        None,
        "iteration cap of the pressure solve",
    )? as u32;

    let m = root.key("material");
    let density = ctx.num(
        &m.key("density"),
        f.material.density,
        Lim::Above(0.0),
        Lim::Any,
        "bulk density in kg/m^3",
    )?;
    let friction_angle = ctx.num(
        &m.key("friction_angle"),
        f.material.friction_angle,
        Lim::AtLeast(0.0),
        Lim::Below(90.0),
        "internal friction angle in degrees",
    )?;
    let cohesion = ctx.num(
        &m.key("cohesion"),
        f.material.cohesion,
        Lim::AtLeast(0.0),
        Lim::Any,
        "cohesion in Pa",
    )?;
    let wall_friction = ctx.num(
        &m.key("wall_friction"),
        f.material.wall_friction,
        Lim::AtLeast(0.0),
        Lim::Any,
        "Coulomb coefficient against the domain walls",
    )?;
    let ppc_path = m.key("particles_per_cell");
    let ppc = ctx.int(
        &ppc_path,
        f.material.particles_per_cell as u64,
        1,
        Some(64),
        "particles sampled per cell",
    )? as u32;
    // Bodies are sampled on an s x s x s sub-grid per cell (powder::fill_body), while a
    // grain's mass divides by particles_per_cell: anything but a cube would change the
    // body's mass.
    if ![1, 8, 27, 64].contains(&ppc) {
        return Err(ctx.error(
            &ppc_path,
            Some(ppc.to_string()),
            "must be 1, 8, 27 or 64 (bodies are sampled on an s x s x s sub-grid of each cell, so other counts would change the body's mass)".into(),
        ));
    }
    // Masses are f32: a grain too light or too heavy for it turns into 0 or inf.
    let grain = density as f64 * (cell_size as f64).powi(3) / ppc as f64;
    if !(MIN_GRAIN_MASS..=MAX_GRAIN_MASS).contains(&grain) {
        // Point at the density if the file sets it, else at the cell size.
        let (path, other) = if crate::locate::span_of(ctx.root, &m.key("density")).1 {
            (
                m.key("density"),
                format!("cell_size = {}", short(f.domain.cell_size)),
            )
        } else {
            (
                d.key("cell_size"),
                format!("density = {}", short(f.material.density)),
            )
        };
        let value = if path == d.key("cell_size") {
            f.domain.cell_size
        } else {
            f.material.density
        };
        return Err(ctx.error(
            &path,
            Some(short(value)),
            format!(
                "with {other} and {ppc} particles per cell a grain would weigh {grain:.3e} kg; it must be in [{MIN_GRAIN_MASS:e}, {MAX_GRAIN_MASS:e}] kg (masses are f32)",
            ),
        ));
    }

    let sm = root.key("smog");
    let smog = powder::params::Smog {
        enabled: f.smog.enabled,
        diffusion: ctx.num(
            &sm.key("diffusion"),
            f.smog.diffusion,
            Lim::AtLeast(0.0),
            Lim::Any,
            "diffusion coefficient in m^2/s",
        )?,
        dissipation: ctx.num(
            &sm.key("dissipation"),
            f.smog.dissipation,
            Lim::AtLeast(0.0),
            Lim::Any,
            "dissipation rate in 1/s",
        )?,
        air_drag: ctx.num(
            &sm.key("air_drag"),
            f.smog.air_drag,
            Lim::AtLeast(0.0),
            Lim::Any,
            "relaxation rate towards the wind in 1/s",
        )?,
        particle_drag: ctx.num(
            &sm.key("particle_drag"),
            f.smog.particle_drag,
            Lim::AtLeast(0.0),
            Lim::Any,
            "particle-smog drag rate in 1/s",
        )?,
        settling_speed: ctx.num(
            &sm.key("settling_speed"),
            f.smog.settling_speed,
            Lim::AtLeast(0.0),
            Lim::Any,
            "terminal fall speed of dust in m/s",
        )?,
        step_every: ctx.int(
            &sm.key("step_every"),
            f.smog.step_every.unwrap_or(1),
            1,
            Some(64),
            "substeps of the grains per step of the smog",
        )? as u32,
    };
    let tr = root.key("transition");
    let t = &f.transition;
    let speed =
        |key: &str, v: f64, what: &str| ctx.num(&tr.key(key), v, Lim::Above(0.0), Lim::Any, what);
    let transition = powder::params::Transition {
        enabled: t.enabled,
        smog: t.smog,
        split: t.split,
        u_rel: speed("u_rel", t.u_rel, "relative speed threshold in m/s")?,
        u_max: speed("u_max", t.u_max, "absolute speed threshold in m/s")?,
        u_min: speed(
            "u_min",
            t.u_min,
            "speed above which smog never condenses, m/s",
        )?,
        u_stop: speed("u_stop", t.u_stop, "speed below which smog is still, m/s")?,
        alpha: ctx.num(
            &tr.key("alpha"),
            t.alpha,
            Lim::Above(0.125),
            Lim::Any,
            "alpha of Eq. 17 (above 1/N = 1/8, or smog and dust would swap back and forth)",
        )?,
        rho_dis: ctx.num(
            &tr.key("rho_dis"),
            t.rho_dis,
            Lim::AtLeast(0.0),
            Lim::Any,
            "density below which still smog dissipates, kg/m^3",
        )?,
        split_gain: speed(
            "split_gain",
            t.split_gain,
            "k of 1/a = round(|v| / u_max * k)",
        )?,
        split_max: ctx.int(
            &tr.key("split_max"),
            t.split_max as u64,
            2,
            Some(64),
            "most dust particles one grain splits into",
        )? as u32,
        // A cell condenses whole dust masses at a time: a tiny dust mass would turn a
        // puff of smog into billions of particles.
        dust_mass: ctx.num(
            &tr.key("dust_mass"),
            t.dust_mass,
            Lim::AtLeast(MIN_DUST_MASS),
            Lim::AtMost(1.0),
            "mass of dust made from smog, as a fraction of a grain's: at most 64 dust per grain",
        )?,
        size_exponent: ctx.num(
            &tr.key("size_exponent"),
            t.size_exponent,
            Lim::Any,
            Lim::Any,
            "beta of the size-dependent thresholds",
        )?,
    };
    if transition.u_stop > transition.u_min {
        return Err(ctx.error(
            &tr.key("u_stop"),
            Some(t.u_stop.to_string()),
            format!("must not exceed transition.u_min = {} (still smog is slower than the condensing limit)", t.u_min),
        ));
    }

    Ok(Params {
        seed: f.seed,
        domain: Domain {
            resolution: res,
            cell_size,
            open,
        },
        time: Time {
            fps,
            cfl,
            max_substeps,
        },
        gravity,
        solver: Solver {
            transfer: f.solver.transfer,
            flip_ratio,
            pressure_tolerance: tol,
            pressure_max_iterations,
        },
        material: Material {
            density,
            friction_angle,
            cohesion,
            wall_friction,
            particles_per_cell: ppc,
        },
        smog,
        transition,
        winds: Vec::new(),
        explosions: Vec::new(),
        emitters: Vec::new(),
    })
}

fn body(ctx: &Ctx, path: &KeyPath, b: &BodyTable, shapes: &mut Shapes) -> Result<BodyFill> {
    Ok(BodyFill {
        shape: shapes.read(ctx, &path.key("shape"), &b.shape)?,
        kind: match b.kind {
            KindName::Grain => Kind::Grain,
            KindName::Dust => Kind::Dust,
        },
        velocity: ctx.vec3(&path.key("velocity"), b.velocity, "m/s")?,
        angular_velocity: ctx.vec3(
            &path.key("angular_velocity"),
            b.angular_velocity,
            "rad/s about the body's centroid",
        )?,
    })
}

fn collider(
    ctx: &Ctx,
    path: &KeyPath,
    c: &ColliderTable,
    p: &Params,
    shapes: &mut Shapes,
) -> Result<Collider> {
    let friction = match c.friction {
        Some(f) => ctx.num(
            &path.key("friction"),
            f,
            Lim::AtLeast(0.0),
            Lim::Any,
            "Coulomb coefficient against this collider",
        )?,
        None => p.material.wall_friction,
    };
    Ok(Collider {
        shape: shapes.read(ctx, &path.key("shape"), &c.shape)?,
        friction,
        motion: motion(ctx, &path.key("motion"), &c.motion)?,
    })
}

/// Checks that `table` has a known `type` and only that type's keys; returns the type.
fn typed<'k>(
    ctx: &Ctx,
    path: &KeyPath,
    what: &str,
    kind: &str,
    present: &[&str],
    table: &[(&'k str, &'k [&'k str])],
    common: &[&str],
) -> Result<&'k str> {
    let types: Vec<&str> = table.iter().map(|(t, _)| *t).collect();
    let Some((name, keys)) = table.iter().find(|(t, _)| *t == kind) else {
        let list: Vec<String> = types.iter().map(|t| format!("\"{t}\"")).collect();
        return Err(ctx.error(
            &path.key("type"),
            Some(format!("{kind:?}")),
            format!(
                "unknown {what} type{} (types: {})",
                did_you_mean(kind, &types, "\""),
                list.join(", ")
            ),
        ));
    };
    for k in present {
        if !keys.contains(k) {
            let takes: Vec<String> = keys
                .iter()
                .chain(common)
                .map(|k| format!("`{k}`"))
                .collect();
            let takes = if takes.is_empty() {
                "no other keys".to_owned()
            } else {
                takes.join(", ")
            };
            return Err(ctx.error(
                &path.key(k),
                None,
                format!(
                    "{a} {name} {what} has no key `{k}` ({a} {name} {what} takes {takes})",
                    a = article(name)
                ),
            ));
        }
    }
    Ok(name)
}

/// "1 entry", "2 entries".
fn entries(n: usize) -> String {
    if n == 1 {
        "1 entry".into()
    } else {
        format!("{n} entries")
    }
}

/// "a" or "an" before `word`.
fn article(word: &str) -> &'static str {
    // Of our type names only `u` words (uniform, union) start with a consonant sound.
    if word.starts_with(['a', 'e', 'i', 'o']) {
        "an"
    } else {
        "a"
    }
}

/// A direction: finite and not zero.
fn direction(ctx: &Ctx, path: &KeyPath, v: [f64; 3], what: &str) -> Result<Vec3> {
    let d = ctx.vec3(path, v, what)?;
    if d.length() <= 0.0 {
        return Err(ctx.error(path, Some(fmt3(v)), format!("must not be zero ({what})")));
    }
    Ok(d)
}

/// A time window `[start, end)`, s: `start` finite, `end` finite or `inf`, `end > start`.
fn window(ctx: &Ctx, path: &KeyPath, start: f64, end: f64) -> Result<(f32, f32)> {
    let s = ctx.num(
        &path.key("start"),
        start,
        Lim::Any,
        Lim::Any,
        "a time in seconds",
    )?;
    let e = if end == f64::INFINITY {
        f32::INFINITY
    } else {
        ctx.num(
            &path.key("end"),
            end,
            Lim::Any,
            Lim::Any,
            "a time in seconds, or inf for the whole run",
        )?
    };
    if e <= s {
        return Err(ctx.error(
            &path.key("end"),
            Some(end.to_string()),
            format!("must be later than `start` = {start} s"),
        ));
    }
    Ok((s, e))
}

fn motion(ctx: &Ctx, path: &KeyPath, m: &MotionTable) -> Result<Motion> {
    let kind = typed(
        ctx,
        path,
        "motion",
        &m.kind,
        &m.present(),
        &MOTION_KEYS,
        &[],
    )?;
    let need = |k: &str| {
        let needs = match kind {
            "oscillating" => "`axis`, `amplitude`, `period`",
            _ => "`times`, `positions`",
        };
        ctx.error(
            &path.key(k),
            None,
            format!(
                "missing key ({} {kind} motion needs {needs})",
                article(kind)
            ),
        )
    };
    Ok(match kind {
        "oscillating" => Motion::Oscillating {
            axis: direction(
                ctx,
                &path.key("axis"),
                m.axis.ok_or_else(|| need("axis"))?,
                "the direction of the oscillation",
            )?,
            amplitude: ctx.num(
                &path.key("amplitude"),
                m.amplitude.ok_or_else(|| need("amplitude"))?,
                Lim::Any,
                Lim::Any,
                "the largest offset from rest, m",
            )?,
            period: ctx.num(
                &path.key("period"),
                m.period.ok_or_else(|| need("period"))?,
                Lim::Above(0.0),
                Lim::Any,
                "one back-and-forth, s",
            )?,
            start: ctx.num(
                &path.key("start"),
                m.start.unwrap_or(0.0),
                Lim::Any,
                Lim::Any,
                "when the oscillation starts, s",
            )?,
        },
        "keyframed" => {
            let times = m.times.as_ref().ok_or_else(|| need("times"))?;
            let tp = path.key("times");
            if times.is_empty() {
                return Err(ctx.error(
                    &tp,
                    Some("[]".into()),
                    "needs at least one keyframe time".into(),
                ));
            }
            let mut ts = Vec::with_capacity(times.len());
            for (i, &t) in times.iter().enumerate() {
                let v = ctx.num(&tp.index(i), t, Lim::Any, Lim::Any, "a keyframe time in s")?;
                if let Some(&last) = ts.last() {
                    if v <= last {
                        return Err(ctx.error(
                            &tp.index(i),
                            Some(t.to_string()),
                            format!(
                                "keyframe times must increase strictly (the one before is {})",
                                times[i - 1]
                            ),
                        ));
                    }
                }
                ts.push(v);
            }
            let list = |key: &str, v: Option<&Vec<[f64; 3]>>, what: &str| -> Result<Vec<Vec3>> {
                let p = path.key(key);
                let Some(v) = v else {
                    return Ok(vec![Vec3::ZERO; ts.len()]);
                };
                if v.len() != ts.len() {
                    return Err(ctx.error(
                        &p,
                        None,
                        format!(
                            "has {} but `times` has {}: one per keyframe",
                            entries(v.len()),
                            ts.len()
                        ),
                    ));
                }
                v.iter()
                    .enumerate()
                    .map(|(i, &x)| ctx.vec3(&p.index(i), x, what))
                    .collect()
            };
            let positions = list(
                "positions",
                Some(m.positions.as_ref().ok_or_else(|| need("positions"))?),
                "an offset from the rest pose, m",
            )?;
            let rotations = list("rotations", m.rotations.as_ref(), "degrees about x, y, z")?;
            Motion::Keyframed {
                times: ts,
                positions,
                rotations,
            }
        }
        _ => Motion::Static,
    })
}

fn emitter(
    ctx: &Ctx,
    path: &KeyPath,
    e: &EmitterTable,
    p: &Params,
    colliders: &[Collider],
    shapes: &mut Shapes,
) -> Result<Emitter> {
    let sp = path.key("shape");
    let shape = shapes.read(ctx, &sp, &e.shape)?;
    let size = p.domain.size();
    let (lo, hi) = shape.bounds();
    let (clo, chi) = (lo.max(Vec3::ZERO), hi.min(size));
    let n = 24;
    let probe = |i: usize| {
        let f = Vec3::new(
            (i % n) as f32 + 0.5,
            ((i / n) % n) as f32 + 0.5,
            (i / (n * n)) as f32 + 0.5,
        ) / n as f32;
        clo + (chi - clo) * f
    };
    // Some point of the shape must lie in the domain, or it could never emit.
    let inside = chi.cmpgt(clo).all() && (0..n * n * n).any(|i| shape.sdf(probe(i)) < 0.0);
    if inside {
        let start = (e.start as f32).max(0.0);
        let free = (0..n * n * n).any(|i| {
            let x = probe(i);
            shape.sdf(x) < 0.0 && colliders.iter().all(|c| c.sdf(x, start) >= 0.0)
        });
        if !free {
            return Err(ctx.error(
                &sp,
                None,
                "emitter shape lies inside the colliders wherever it is in the domain: its grains would start inside a solid".into(),
            ));
        }
    }
    if !inside {
        let span = |a: usize| format!("[0, {}]", size[a]);
        return Err(ctx.error(
            &sp,
            None,
            format!(
                "emitter shape is outside the domain {} x {} x {} (its bounds are [{}, {}] x [{}, {}] x [{}, {}])",
                span(0),
                span(1),
                span(2),
                lo.x,
                hi.x,
                lo.y,
                hi.y,
                lo.z,
                hi.z
            ),
        ));
    }
    let velocity = ctx.vec3(&path.key("velocity"), e.velocity, "m/s")?;
    let rate = ctx.num(
        &path.key("rate"),
        e.rate,
        Lim::Above(0.0),
        Lim::Any,
        "mass emitted per second, kg/s",
    )?;
    let (start, end) = window(ctx, path, e.start, e.end)?;
    Ok(Emitter {
        shape,
        velocity,
        rate,
        start,
        end,
    })
}

fn wind(ctx: &Ctx, path: &KeyPath, w: &WindTable) -> Result<Wind> {
    let kind = typed(
        ctx,
        path,
        "wind",
        &w.kind,
        &w.present(),
        &WIND_KEYS,
        &["start", "end", "drag"],
    )?;
    let speed = |k: &str, v: Option<f64>, what: &str| {
        ctx.num(&path.key(k), v.unwrap_or(0.0), Lim::Any, Lim::Any, what)
    };
    let need = |k: &str, what: &str| {
        ctx.error(
            &path.key(k),
            None,
            format!("missing key (a {kind} wind needs {what})"),
        )
    };
    let field = match kind {
        "uniform" => WindField::Uniform {
            velocity: ctx.vec3(
                &path.key("velocity"),
                w.velocity.ok_or_else(|| need("velocity", "`velocity`"))?,
                "air velocity in m/s",
            )?,
        },
        _ => WindField::Vortex {
            centre: ctx.vec3(
                &path.key("centre"),
                w.centre
                    .ok_or_else(|| need("centre", "`centre` and `radius`"))?,
                "a point on the axis, m",
            )?,
            axis: direction(
                ctx,
                &path.key("axis"),
                w.axis.unwrap_or([0.0, 1.0, 0.0]),
                "the vortex axis",
            )?,
            radius: ctx.num(
                &path.key("radius"),
                w.radius
                    .ok_or_else(|| need("radius", "`centre` and `radius`"))?,
                Lim::Above(0.0),
                Lim::Any,
                "core radius in m",
            )?,
            tangential: speed(
                "tangential",
                w.tangential,
                "swirl speed at the core radius, m/s",
            )?,
            inward: speed("inward", w.inward, "inflow speed at the core radius, m/s")?,
            upward: speed("upward", w.upward, "speed along the axis on the axis, m/s")?,
        },
    };
    let (start, end) = window(ctx, path, w.start, w.end)?;
    let drag = ctx.num(
        &path.key("drag"),
        w.drag,
        Lim::AtLeast(0.0),
        Lim::Any,
        "rate at which particles take the wind's velocity, 1/s",
    )?;
    Ok(Wind {
        field,
        start,
        end,
        drag,
    })
}

fn explosion(ctx: &Ctx, path: &KeyPath, e: &ExplosionTable) -> Result<Explosion> {
    Ok(Explosion {
        centre: ctx.vec3(&path.key("centre"), e.centre, "a point in metres")?,
        time: ctx.num(
            &path.key("time"),
            e.time,
            Lim::AtLeast(0.0),
            Lim::Any,
            "when it goes off, s",
        )?,
        strength: ctx.num(
            &path.key("strength"),
            e.strength,
            Lim::Above(0.0),
            Lim::Any,
            "outward speed given at the centre, m/s",
        )?,
        radius: ctx.num(
            &path.key("radius"),
            e.radius,
            Lim::Above(0.0),
            Lim::Any,
            "reach in m",
        )?,
    })
}

fn camera(ctx: &Ctx, path: &KeyPath, c: &CameraTable) -> Result<Camera> {
    let position = ctx.vec3(&path.key("position"), c.position, "a point in metres")?;
    let target = ctx.vec3(&path.key("target"), c.target, "a point in metres")?;
    if position == target {
        return Err(ctx.error(
            &path.key("target"),
            Some(fmt3(c.target)),
            "must differ from `position` (the camera looks from `position` towards `target`)"
                .into(),
        ));
    }
    let fov = ctx.num(
        &path.key("fov"),
        c.fov,
        Lim::Above(0.0),
        Lim::Below(180.0),
        "vertical field of view in degrees",
    )?;
    Ok(Camera {
        position,
        target,
        fov,
    })
}

/// Reads shapes, keeping the tables of those the library form cannot write back.
struct Shapes {
    /// Cell size, m: mesh SDFs are sampled at half of it.
    dx: f32,
    /// Memory of the grid, bytes, and the mesh samples so far: meshes are weighed before
    /// they are sampled.
    size: Vec3,
    grid_bytes: f64,
    mesh_samples: f64,
    written: Vec<(Shape, ShapeTable)>,
}

impl Shapes {
    /// The shape at `path`; a mesh or hand (or a union holding one) is also kept with its
    /// resolved table, so that `Scene::resolved_toml` writes it as written.
    fn read(&mut self, ctx: &Ctx, path: &KeyPath, s: &ShapeTable) -> Result<Shape> {
        let (shape, table) = shape(ctx, path, s, self)?;
        if needs_table(&table) && !self.written.iter().any(|(sh, _)| *sh == shape) {
            self.written.push((shape.clone(), table));
        }
        Ok(shape)
    }
}

/// Whether a table names a mesh or a hand somewhere.
fn needs_table(t: &ShapeTable) -> bool {
    matches!(&*t.kind, "mesh" | "hand")
        || t.parts.as_ref().is_some_and(|p| p.iter().any(needs_table))
}

/// A mesh shape: the OBJ at `text` (relative to the scene file's folder), scaled about its
/// origin and moved, sampled every `dx / 2`.
fn mesh(
    ctx: &Ctx,
    path: &KeyPath,
    text: &str,
    scale: f32,
    translate: Vec3,
    shapes: &mut Shapes,
) -> Result<(Shape, String)> {
    let given = Path::new(text);
    let file = if given.is_absolute() {
        given.to_path_buf()
    } else {
        Path::new(ctx.file)
            .parent()
            .unwrap_or(Path::new(""))
            .join(given)
    };
    let bad = |e: &dyn std::fmt::Display| {
        ctx.error(
            &path.key("path"),
            Some(format!("{text:?}")),
            one_line(&e.to_string()),
        )
    };
    // A device or a fifo (`/dev/zero`, `/dev/stdin`) would be read forever.
    match std::fs::metadata(&file) {
        Ok(m) if !m.is_file() => {
            return Err(bad(&format!(
                "{} is not a regular file (an OBJ mesh file is needed)",
                file.display()
            )))
        }
        Ok(m) if m.len() > MAX_OBJ_BYTES => {
            return Err(bad(&format!(
                "{} is {}; OBJ files of at most {} are read",
                file.display(),
                bytes(m.len() as f64),
                bytes(MAX_OBJ_BYTES as f64)
            )))
        }
        _ => {}
    }
    let obj = TriangleMesh::from_obj_file(&file).map_err(|e| match e {
        MeshError::Parse { .. } => bad(&format!("bad OBJ: {e}")),
        e => bad(&e),
    })?;
    let placed = obj.transformed(scale, translate);
    let spacing = shapes.dx * 0.5;
    let options = SdfOptions::default();
    // Sampled over the domain only: a mesh far larger than it (an OBJ in millimetres
    // read as metres) costs no more than the domain. Weighed before it is sampled.
    let region = Some((Vec3::ZERO, shapes.size));
    let (_, dims) =
        MeshSdf::layout_within(&placed, spacing, options, region).map_err(|e| bad(&e))?;
    let samples = dims.iter().map(|&n| n as f64).product::<f64>();
    let total = shapes.grid_bytes + (shapes.mesh_samples + samples) * BYTES_PER_MESH_SAMPLE as f64;
    if total > ctx.max_memory as f64 {
        return Err(ctx.error(
            path,
            None,
            format!(
                "the mesh's distance field at dx/2 needs {samples:.3e} samples ({}), about {} with the grid and the meshes before it; the limit is {}",
                bytes(samples * BYTES_PER_MESH_SAMPLE as f64),
                bytes(total),
                bytes(ctx.max_memory as f64)
            ),
        ));
    }
    let sdf = MeshSdf::try_new_within(&placed, spacing, options, region).map_err(|e| bad(&e))?;
    shapes.mesh_samples += samples;
    let absolute = std::path::absolute(&file).unwrap_or(file);
    Ok((
        Shape::Mesh(Arc::new(sdf)),
        absolute.to_string_lossy().into_owned(),
    ))
}

/// The library shape at `path` and its resolved table (defaults filled in, mesh paths
/// absolute).
fn shape(
    ctx: &Ctx,
    path: &KeyPath,
    s: &ShapeTable,
    shapes: &mut Shapes,
) -> Result<(Shape, ShapeTable)> {
    let types: Vec<&str> = SHAPE_KEYS.iter().map(|(t, _)| *t).collect();
    let Some((kind, keys)) = SHAPE_KEYS.iter().find(|(t, _)| *t == s.kind) else {
        let list: Vec<String> = types.iter().map(|t| format!("\"{t}\"")).collect();
        return Err(ctx.error(
            &path.key("type"),
            Some(format!("{:?}", s.kind)),
            format!(
                "unknown shape type{} (types: {})",
                did_you_mean(&s.kind, &types, "\""),
                list.join(", ")
            ),
        ));
    };
    let takes = keys
        .iter()
        .map(|k| format!("`{k}`"))
        .collect::<Vec<_>>()
        .join(", ");
    for k in s.present() {
        if !keys.contains(&k) {
            return Err(ctx.error(
                &path.key(k),
                None,
                format!("a {kind} has no key `{k}` (a {kind} takes {takes})"),
            ));
        }
    }
    // Keys with a default are not needed.
    let needs = keys
        .iter()
        .filter(|k| {
            !matches!(
                (*kind, **k),
                ("mesh" | "hand", "scale" | "translate" | "curl")
            )
        })
        .map(|k| format!("`{k}`"))
        .collect::<Vec<_>>()
        .join(", ");
    let need = |k: &str| {
        ctx.error(
            &path.key(k),
            None,
            format!("missing key (a {kind} needs {needs})"),
        )
    };
    let point = |k: &str, v: Option<[f64; 3]>| -> Result<Vec3> {
        let v = v.ok_or_else(|| need(k))?;
        ctx.vec3(&path.key(k), v, "a point in metres")
    };
    let length = |k: &str, v: Option<f64>| -> Result<f32> {
        let v = v.ok_or_else(|| need(k))?;
        ctx.num(
            &path.key(k),
            v,
            Lim::Above(0.0),
            Lim::Any,
            "a length in metres",
        )
    };
    let shape = match *kind {
        "box" => {
            let min = point("min", s.min)?;
            let max = point("max", s.max)?;
            if !max.cmpgt(min).all() {
                return Err(ctx.error(
                    &path.key("max"),
                    s.max.map(fmt3),
                    format!(
                        "must be greater than `min` = {} on every axis",
                        s.min.map(fmt3).unwrap_or_default()
                    ),
                ));
            }
            Shape::Box { min, max }
        }
        "sphere" => Shape::Sphere {
            center: point("center", s.center)?,
            radius: length("radius", s.radius)?,
        },
        "cylinder" => Shape::Cylinder {
            base: point("base", s.base)?,
            radius: length("radius", s.radius)?,
            height: length("height", s.height)?,
        },
        "capsule" => Shape::Capsule {
            a: point("a", s.a)?,
            b: point("b", s.b)?,
            radius: length("radius", s.radius)?,
        },
        "mesh" => {
            let text = s.path.as_deref().ok_or_else(|| need("path"))?;
            let scale = ctx.num(
                &path.key("scale"),
                s.scale.unwrap_or(DEFAULT_MESH_SCALE),
                Lim::Above(0.0),
                Lim::Any,
                "factor from OBJ units to metres",
            )?;
            let translate = ctx.vec3(
                &path.key("translate"),
                s.translate.unwrap_or([0.0; 3]),
                "an offset in metres, added after scaling",
            )?;
            let (shape, file) = mesh(ctx, path, text, scale, translate, shapes)?;
            let table = ShapeTable {
                kind: "mesh".into(),
                path: Some(file),
                scale: Some(wide(scale)),
                translate: Some(wide3(translate)),
                ..Default::default()
            };
            return Ok((shape, table));
        }
        "hand" => {
            let wrist = point("wrist", s.wrist)?;
            let scale = ctx.num(
                &path.key("scale"),
                s.scale.unwrap_or(DEFAULT_HAND_SCALE),
                Lim::Above(0.0),
                Lim::Any,
                "wrist to middle fingertip, m",
            )?;
            let curl = ctx.num(
                &path.key("curl"),
                s.curl.unwrap_or(DEFAULT_HAND_CURL),
                Lim::AtLeast(0.0),
                Lim::AtMost(1.0),
                "finger curl, 0 flat to 1 curled",
            )?;
            let table = ShapeTable {
                kind: "hand".into(),
                wrist: Some(wide3(wrist)),
                scale: Some(wide(scale)),
                curl: Some(wide(curl)),
                ..Default::default()
            };
            return Ok((Shape::hand(wrist, scale, curl), table));
        }
        _ => {
            let parts = s.parts.as_ref().ok_or_else(|| need("parts"))?;
            if parts.is_empty() {
                return Err(ctx.error(
                    &path.key("parts"),
                    Some("[]".into()),
                    "a union needs at least one part".into(),
                ));
            }
            let (shapes, tables): (Vec<_>, Vec<_>) = parts
                .iter()
                .enumerate()
                .map(|(i, p)| shape(ctx, &path.key("parts").index(i), p, shapes))
                .collect::<Result<Vec<_>>>()?
                .into_iter()
                .unzip();
            let table = ShapeTable {
                kind: "union".into(),
                parts: Some(tables),
                ..Default::default()
            };
            return Ok((Shape::Union(shapes), table));
        }
    };
    let table = ShapeTable::from_shape(&shape);
    Ok((shape, table))
}

/// The colliders must leave at least one cell free at the start, or nothing can move.
fn check_colliders(ctx: &Ctx, scene: &Scene) -> Result<()> {
    let d = &scene.params.domain;
    let covers = |cs: &[Collider]| !cs.is_empty() && free_cell(d, cs).is_none();
    if !covers(&scene.colliders) {
        return Ok(());
    }
    // Name the collider that completes the cover.
    let i = (0..scene.colliders.len())
        .find(|&i| covers(&scene.colliders[..=i]))
        .unwrap_or(scene.colliders.len() - 1);
    let size = d.size();
    let what = if i == 0 {
        "collider[0] fills".to_owned()
    } else if covers(&scene.colliders[i..=i]) {
        format!("collider[{i}] fills")
    } else {
        format!("collider[0] to collider[{i}] together fill")
    };
    Err(ctx.error(
        &KeyPath::root().key("collider").index(i).key("shape"),
        None,
        format!(
            "{what} every cell of the domain [0, {}] x [0, {}] x [0, {}]: no room is left for material to move",
            size.x, size.y, size.z
        ),
    ))
}

/// A cell whose centre is outside every collider at time 0, if there is one: an octree
/// descent that skips blocks a collider's SDF proves solid (SDFs are distance bounds).
fn free_cell(d: &Domain, colliders: &[Collider]) -> Option<[usize; 3]> {
    fn search(
        lo: [usize; 3],
        hi: [usize; 3],
        dx: f32,
        colliders: &[Collider],
    ) -> Option<[usize; 3]> {
        let centre = Vec3::new(
            (lo[0] + hi[0]) as f32,
            (lo[1] + hi[1]) as f32,
            (lo[2] + hi[2]) as f32,
        ) * (0.5 * dx);
        let cells = [0, 1, 2].map(|a| hi[a] - lo[a]);
        if cells == [1, 1, 1] {
            let solid = colliders.iter().any(|c| c.sdf(centre, 0.0) < 0.0);
            return (!solid).then_some(lo);
        }
        // Every cell centre of the block lies within `reach` of the block's centre.
        let half = Vec3::new(
            cells[0] as f32 - 1.0,
            cells[1] as f32 - 1.0,
            cells[2] as f32 - 1.0,
        ) * (0.5 * dx);
        let reach = half.length();
        if colliders.iter().any(|c| c.sdf(centre, 0.0) < -reach) {
            return None;
        }
        let a = (0..3).max_by_key(|&a| cells[a]).unwrap_or(0);
        let mid = lo[a] + cells[a] / 2;
        let (mut hi0, mut lo1) = (hi, lo);
        hi0[a] = mid;
        lo1[a] = mid;
        search(lo, hi0, dx, colliders).or_else(|| search(lo1, hi, dx, colliders))
    }
    search([0; 3], d.resolution, d.cell_size, colliders)
}

/// Every body must overlap the domain, sample at least one particle and not lie wholly
/// inside the colliders, and all of them together must fit the memory limit.
fn check_bodies(ctx: &Ctx, scene: &Scene) -> Result<()> {
    let d = &scene.params.domain;
    let size = d.size();
    let dx = d.cell_size;
    let span = |a: usize| format!("[0, {}]", size[a]);
    let domain = format!("{} x {} x {}", span(0), span(1), span(2));
    let cells: f64 = d.resolution.iter().map(|&n| n as f64).product();
    let smog = scene.makes_smog();
    let mesh_samples = scene.estimate(0).mesh_samples as f64;
    let s = (scene.params.material.particles_per_cell as f64)
        .cbrt()
        .round();
    let mut estimate = 0.0f64;
    for (i, b) in scene.bodies.iter().enumerate() {
        let path = KeyPath::root().key("body").index(i).key("shape");
        let (lo, hi) = b.shape.bounds();
        let (clo, chi) = (lo.max(Vec3::ZERO), hi.min(size));
        if !chi.cmpgt(clo).all() {
            return Err(ctx.error(
                &path,
                None,
                format!(
                    "body[{i}] is outside the domain {domain} (its bounds are [{}, {}] x [{}, {}] x [{}, {}])",
                    lo.x, hi.x, lo.y, hi.y, lo.z, hi.z
                ),
            ));
        }
        // Upper bound on the samples, from the clipped bounding box.
        let boxed = (chi - clo) / dx * s as f32 + Vec3::splat(1.0);
        estimate += boxed.x as f64 * boxed.y as f64 * boxed.z as f64;
        let total = memory_bytes(cells, smog, estimate, mesh_samples);
        if total > ctx.max_memory as f64 {
            return Err(ctx.error(
                &path,
                None,
                format!(
                    "the bodies up to here may sample about {estimate:.3e} particles, about {} with the grid; the limit is {}",
                    bytes(total),
                    bytes(ctx.max_memory as f64)
                ),
            ));
        }
    }
    let mut failure = None;
    let mut i = 0;
    scene.fill(|p| {
        if failure.is_none() {
            failure = body_problem(scene, i, p).map(|m| (i, m));
        }
        i += 1;
    });
    match failure {
        Some((i, message)) => Err(ctx.error(
            &KeyPath::root().key("body").index(i).key("shape"),
            None,
            message,
        )),
        None => Ok(()),
    }
}

/// What is wrong with body `i`, sampled as `p`: no particles, or all inside solids.
fn body_problem(scene: &Scene, i: usize, p: &Particles) -> Option<String> {
    let dx = scene.params.domain.cell_size;
    let s = scene.params.material.samples_per_axis();
    if p.is_empty() {
        return Some(format!(
            "body[{i}] samples no particles: inside the domain it is thinner than the particle spacing {} m",
            dx / s as f32
        ));
    }
    let solid = |x: &Vec3| scene.colliders.iter().position(|c| c.sdf(*x, 0.0) < 0.0);
    let first = solid(&p.x[0])?;
    if p.x.iter().all(|x| solid(x).is_some()) {
        return Some(format!(
            "body[{i}] lies inside the colliders (its first particle is inside collider[{first}]): every particle would start inside a solid"
        ));
    }
    None
}

/// The grains emitters add over the run must fit the memory limit with everything else.
fn check_emitters(ctx: &Ctx, scene: &Scene) -> Result<()> {
    let p = &scene.params;
    if p.emitters.is_empty() {
        return Ok(());
    }
    let start = scene.body_counts().iter().sum::<usize>();
    let base = scene.estimate(start);
    let m = p.material.grain_mass(p.domain.cell_size) as f64;
    let end = scene.frames as f64 / p.time.fps as f64;
    let mut emitted = 0.0;
    for (i, e) in p.emitters.iter().enumerate() {
        emitted += emitter_grains(e, end, m);
        let total = memory_bytes(
            base.cells as f64,
            scene.makes_smog(),
            base.particles as f64 + emitted,
            base.mesh_samples as f64,
        );
        if total > ctx.max_memory as f64 {
            return Err(ctx.error(
                &KeyPath::root().key("emitter").index(i).key("rate"),
                Some(e.rate.to_string()),
                format!(
                    "the emitters up to here add about {emitted:.3e} grains of {m:.3e} kg in the run's {end:.3} s, about {} with the rest; the limit is {}",
                    bytes(total),
                    bytes(ctx.max_memory as f64)
                ),
            ));
        }
    }
    Ok(())
}
