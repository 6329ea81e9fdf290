//! The scene file as written: one struct per TOML table, every field defaulted from
//! `powder::Params::default()`. Numbers are f64 here (TOML's float) and become the
//! library's f32 after validation, so that range checks see what the user wrote.
//!
//! A new table (`[smog]`, `[[emitter]]`, ...) is a new struct with
//! `#[serde(deny_unknown_fields, default)]`, a field on `SceneFile`, and its checks in
//! `validate.rs`.

use powder::{Params, TransferKind};
use serde::{Deserialize, Serialize};

/// Frames a scene runs for when `time.frames` is not given.
pub const DEFAULT_FRAMES: u32 = 60;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneFile {
    /// Used for the default output folder `out/<name>`; defaults to the file's stem.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    pub seed: u64,
    pub domain: DomainTable,
    pub time: TimeTable,
    pub physics: PhysicsTable,
    pub solver: SolverTable,
    pub material: MaterialTable,
    pub smog: SmogTable,
    pub transition: TransitionTable,
    #[serde(rename = "body", skip_serializing_if = "Vec::is_empty")]
    pub bodies: Vec<BodyTable>,
    #[serde(rename = "collider", skip_serializing_if = "Vec::is_empty")]
    pub colliders: Vec<ColliderTable>,
    #[serde(rename = "emitter", skip_serializing_if = "Vec::is_empty")]
    pub emitters: Vec<EmitterTable>,
    #[serde(rename = "wind", skip_serializing_if = "Vec::is_empty")]
    pub winds: Vec<WindTable>,
    #[serde(rename = "explosion", skip_serializing_if = "Vec::is_empty")]
    pub explosions: Vec<ExplosionTable>,
    /// Preview camera; without it the renderer frames the domain itself.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraTable>,
}

impl Default for SceneFile {
    fn default() -> Self {
        let p = Params::default();
        Self {
            name: None,
            seed: p.seed,
            domain: DomainTable::default(),
            time: TimeTable::default(),
            physics: PhysicsTable::default(),
            solver: SolverTable::default(),
            material: MaterialTable::default(),
            smog: SmogTable::default(),
            transition: TransitionTable::default(),
            bodies: Vec::new(),
            colliders: Vec::new(),
            emitters: Vec::new(),
            winds: Vec::new(),
            explosions: Vec::new(),
            camera: None,
        }
    }
}

/// Shortest decimal that reads back as the same f32, so that `0.01f32` is written `0.01`
/// rather than `0.009999999776482582`.
pub fn wide(x: f32) -> f64 {
    x.to_string().parse().unwrap_or(x as f64)
}

pub fn wide3(v: powder::Vec3) -> [f64; 3] {
    [wide(v.x), wide(v.y), wide(v.z)]
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DomainTable {
    /// Cells along x, y, z.
    pub resolution: [usize; 3],
    /// Cell side, m.
    pub cell_size: f64,
    /// Open sides, by name (`powder::SIDE_NAMES`).
    pub open: Vec<String>,
}

impl Default for DomainTable {
    fn default() -> Self {
        let d = Params::default().domain;
        Self {
            resolution: d.resolution,
            cell_size: wide(d.cell_size),
            open: open_names(&d.open),
        }
    }
}

pub fn open_names(open: &[bool; 6]) -> Vec<String> {
    powder::SIDE_NAMES
        .iter()
        .zip(open)
        .filter(|(_, o)| **o)
        .map(|(n, _)| n.to_string())
        .collect()
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimeTable {
    /// Output frames per second.
    pub fps: f64,
    /// Frames to run.
    pub frames: u32,
    pub cfl: f64,
    pub max_substeps: u32,
}

impl Default for TimeTable {
    fn default() -> Self {
        let t = Params::default().time;
        Self {
            fps: wide(t.fps),
            frames: DEFAULT_FRAMES,
            cfl: wide(t.cfl),
            max_substeps: t.max_substeps,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsTable {
    /// m/s^2; y is up.
    pub gravity: [f64; 3],
}

impl Default for PhysicsTable {
    fn default() -> Self {
        Self {
            gravity: wide3(Params::default().gravity),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverTable {
    pub transfer: TransferKind,
    pub flip_ratio: f64,
    pub pressure_tolerance: f64,
    pub pressure_max_iterations: u32,
}

impl Default for SolverTable {
    fn default() -> Self {
        let s = Params::default().solver;
        Self {
            transfer: s.transfer,
            flip_ratio: wide(s.flip_ratio),
            pressure_tolerance: s.pressure_tolerance,
            pressure_max_iterations: s.pressure_max_iterations,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaterialTable {
    /// kg/m^3.
    pub density: f64,
    /// Degrees.
    pub friction_angle: f64,
    /// Pa.
    pub cohesion: f64,
    pub wall_friction: f64,
    pub particles_per_cell: u32,
}

impl Default for MaterialTable {
    fn default() -> Self {
        let m = Params::default().material;
        Self {
            density: wide(m.density),
            friction_angle: wide(m.friction_angle),
            cohesion: wide(m.cohesion),
            wall_friction: wide(m.wall_friction),
            particles_per_cell: m.particles_per_cell,
        }
    }
}

/// `[smog]`: the dust smog of Eq. 13-14 (SI units).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SmogTable {
    pub enabled: bool,
    /// m^2/s.
    pub diffusion: f64,
    /// 1/s.
    pub dissipation: f64,
    /// 1/s.
    pub air_drag: f64,
    /// 1/s.
    pub particle_drag: f64,
    /// m/s.
    pub settling_speed: f64,
    /// Substeps of the grains per step of the smog (always set but in a scene's identity,
    /// which leaves out the default: see `Scene::identity_toml`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub step_every: Option<u64>,
}

impl SmogTable {
    pub fn from_params(s: &powder::params::Smog) -> Self {
        Self {
            enabled: s.enabled,
            diffusion: wide(s.diffusion),
            dissipation: wide(s.dissipation),
            air_drag: wide(s.air_drag),
            particle_drag: wide(s.particle_drag),
            settling_speed: wide(s.settling_speed),
            step_every: Some(s.step_every as u64),
        }
    }
}

impl Default for SmogTable {
    fn default() -> Self {
        Self::from_params(&Params::default().smog)
    }
}

/// `[transition]`: the rules of Sec. 5 (speeds in m/s, densities in kg/m^3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TransitionTable {
    pub enabled: bool,
    pub smog: bool,
    pub split: bool,
    pub u_rel: f64,
    pub u_max: f64,
    pub u_min: f64,
    pub u_stop: f64,
    pub alpha: f64,
    pub rho_dis: f64,
    pub split_gain: f64,
    pub split_max: u32,
    pub dust_mass: f64,
    pub size_exponent: f64,
}

impl TransitionTable {
    pub fn from_params(t: &powder::params::Transition) -> Self {
        Self {
            enabled: t.enabled,
            smog: t.smog,
            split: t.split,
            u_rel: wide(t.u_rel),
            u_max: wide(t.u_max),
            u_min: wide(t.u_min),
            u_stop: wide(t.u_stop),
            alpha: wide(t.alpha),
            rho_dis: wide(t.rho_dis),
            split_gain: wide(t.split_gain),
            split_max: t.split_max,
            dust_mass: wide(t.dust_mass),
            size_exponent: wide(t.size_exponent),
        }
    }
}

impl Default for TransitionTable {
    fn default() -> Self {
        Self::from_params(&Params::default().transition)
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KindName {
    #[default]
    Grain,
    Dust,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyTable {
    #[serde(default)]
    pub kind: KindName,
    pub shape: ShapeTable,
    /// m/s.
    #[serde(default)]
    pub velocity: [f64; 3],
    /// rad/s, about the body's centroid.
    #[serde(default)]
    pub angular_velocity: [f64; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColliderTable {
    pub shape: ShapeTable,
    /// Coulomb coefficient; defaults to `material.wall_friction`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub friction: Option<f64>,
    /// How the collider moves; static by default.
    #[serde(default)]
    pub motion: MotionTable,
}

/// A collider's `motion = { type = ... }`: kept flat like `ShapeTable`, checked in
/// `validate.rs`. `static` takes no keys. `oscillating` takes `axis`, `amplitude` (m),
/// `period` (s) and `start` (s, default 0): the shape is offset by
/// `axis * amplitude * sin(2 pi (t - start) / period)`. `keyframed` takes `times` (s,
/// strictly increasing), `positions` (m) and `rotations` (degrees about x, then y, then z;
/// default none), one per time: at time `t` the shape as written is turned about the world
/// origin and then moved by the position, both interpolated linearly (held before the
/// first keyframe and after the last). To turn a solid in place, write its shape about the
/// origin and put it in place with `positions`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionTable {
    #[serde(rename = "type")]
    pub kind: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub amplitude: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub period: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub times: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub positions: Option<Vec<[f64; 3]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotations: Option<Vec<[f64; 3]>>,
}

impl Default for MotionTable {
    fn default() -> Self {
        Self {
            kind: "static".into(),
            axis: None,
            amplitude: None,
            period: None,
            start: None,
            times: None,
            positions: None,
            rotations: None,
        }
    }
}

/// Motion types and the keys each one takes (besides `type`).
pub const MOTION_KEYS: [(&str, &[&str]); 3] = [
    ("static", &[]),
    ("oscillating", &["axis", "amplitude", "period", "start"]),
    ("keyframed", &["times", "positions", "rotations"]),
];

impl MotionTable {
    /// The keys present in this table, besides `type`.
    pub fn present(&self) -> Vec<&'static str> {
        let flags = [
            ("axis", self.axis.is_some()),
            ("amplitude", self.amplitude.is_some()),
            ("period", self.period.is_some()),
            ("start", self.start.is_some()),
            ("times", self.times.is_some()),
            ("positions", self.positions.is_some()),
            ("rotations", self.rotations.is_some()),
        ];
        flags.iter().filter(|(_, p)| *p).map(|(k, _)| *k).collect()
    }

    /// The file form of a library motion, every key written.
    pub fn from_motion(m: &powder::solids::Motion) -> Self {
        use powder::solids::Motion;
        match m {
            Motion::Static => Self::default(),
            Motion::Oscillating {
                axis,
                amplitude,
                period,
                start,
            } => Self {
                kind: "oscillating".into(),
                axis: Some(wide3(*axis)),
                amplitude: Some(wide(*amplitude)),
                period: Some(wide(*period)),
                start: Some(wide(*start)),
                ..Self::default()
            },
            Motion::Keyframed {
                times,
                positions,
                rotations,
            } => Self {
                kind: "keyframed".into(),
                times: Some(times.iter().map(|&t| wide(t)).collect()),
                positions: Some(positions.iter().map(|&p| wide3(p)).collect()),
                rotations: Some(rotations.iter().map(|&r| wide3(r)).collect()),
                ..Self::default()
            },
        }
    }
}

/// An end time that is never reached: the default `end` of winds and emitters (written
/// `inf` in TOML).
pub const FOREVER: f64 = f64::INFINITY;

fn forever() -> f64 {
    FOREVER
}

/// Wind drag rate on particles when `wind.drag` is not given, 1/s.
pub const DEFAULT_WIND_DRAG: f64 = 5.0;

fn default_wind_drag() -> f64 {
    DEFAULT_WIND_DRAG
}

/// `[[wind]]`: an air velocity during `[start, end)` s that acts on particles by drag
/// (`drag`, 1/s) and on smog at `smog.air_drag`. Flat like `ShapeTable`: `uniform` takes
/// `velocity` (m/s); `vortex` takes `centre` (m), `axis`, `radius` (m), `tangential`,
/// `inward`, `upward` (m/s).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindTable {
    #[serde(rename = "type")]
    pub kind: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<[f64; 3]>,
    #[serde(default, alias = "center", skip_serializing_if = "Option::is_none")]
    pub centre: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tangential: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inward: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upward: Option<f64>,
    /// s.
    #[serde(default)]
    pub start: f64,
    /// s; `inf` (the default) blows to the end of the run.
    #[serde(default = "forever")]
    pub end: f64,
    /// 1/s.
    #[serde(default = "default_wind_drag")]
    pub drag: f64,
}

/// Wind types and the keys each one takes (besides `type`, `start`, `end`, `drag`).
pub const WIND_KEYS: [(&str, &[&str]); 2] = [
    ("uniform", &["velocity"]),
    (
        "vortex",
        &["centre", "axis", "radius", "tangential", "inward", "upward"],
    ),
];

impl WindTable {
    /// The type-specific keys present in this table.
    pub fn present(&self) -> Vec<&'static str> {
        let flags = [
            ("velocity", self.velocity.is_some()),
            ("centre", self.centre.is_some()),
            ("axis", self.axis.is_some()),
            ("radius", self.radius.is_some()),
            ("tangential", self.tangential.is_some()),
            ("inward", self.inward.is_some()),
            ("upward", self.upward.is_some()),
        ];
        flags.iter().filter(|(_, p)| *p).map(|(k, _)| *k).collect()
    }

    /// The file form of a library wind, every key written.
    pub fn from_wind(w: &powder::forces::Wind) -> Self {
        use powder::forces::WindField;
        let mut t = Self {
            kind: String::new(),
            velocity: None,
            centre: None,
            axis: None,
            radius: None,
            tangential: None,
            inward: None,
            upward: None,
            start: wide(w.start),
            end: wide(w.end),
            drag: wide(w.drag),
        };
        match &w.field {
            WindField::Uniform { velocity } => {
                t.kind = "uniform".into();
                t.velocity = Some(wide3(*velocity));
            }
            WindField::Vortex {
                centre,
                axis,
                radius,
                tangential,
                inward,
                upward,
            } => {
                t.kind = "vortex".into();
                t.centre = Some(wide3(*centre));
                t.axis = Some(wide3(*axis));
                t.radius = Some(wide(*radius));
                t.tangential = Some(wide(*tangential));
                t.inward = Some(wide(*inward));
                t.upward = Some(wide(*upward));
            }
        }
        t
    }
}

/// `[[explosion]]`: at `time` s, every particle within `radius` m of `centre` gains
/// `strength (1 - r / radius)` m/s outwards.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExplosionTable {
    #[serde(alias = "center")]
    pub centre: [f64; 3],
    #[serde(default)]
    pub time: f64,
    pub strength: f64,
    pub radius: f64,
}

impl ExplosionTable {
    pub fn from_explosion(e: &powder::forces::Explosion) -> Self {
        Self {
            centre: wide3(e.centre),
            time: wide(e.time),
            strength: wide(e.strength),
            radius: wide(e.radius),
        }
    }
}

/// `[[emitter]]`: grains appear inside `shape` at `rate` kg/s with `velocity` m/s during
/// `[start, end)` s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmitterTable {
    pub shape: ShapeTable,
    #[serde(default)]
    pub velocity: [f64; 3],
    pub rate: f64,
    #[serde(default)]
    pub start: f64,
    #[serde(default = "forever")]
    pub end: f64,
}

/// Vertical field of view of the preview camera when `camera.fov` is not given, degrees.
pub const DEFAULT_FOV: f64 = 40.0;

fn default_fov() -> f64 {
    DEFAULT_FOV
}

/// `[camera]`: where the preview renderer looks from and at.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraTable {
    /// m.
    pub position: [f64; 3],
    /// m; the point at the image centre.
    pub target: [f64; 3],
    /// Vertical field of view, degrees.
    #[serde(default = "default_fov")]
    pub fov: f64,
}

/// A shape as written: `type` and the keys of that type. Kept flat (rather than a tagged
/// enum) so that serde reports each key's own span, and checked in `validate.rs`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeTable {
    #[serde(rename = "type")]
    pub kind: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub a: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub b: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parts: Option<Vec<ShapeTable>>,
    /// Mesh: the OBJ file, relative to the scene file's folder (the resolved scene writes
    /// it absolute, so that it reads back from anywhere).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
    /// Hand: the bottom of the palm, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wrist: Option<[f64; 3]>,
    /// Mesh: factor about the OBJ's origin; hand: wrist to middle fingertip, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
    /// Mesh: added after scaling, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub translate: Option<[f64; 3]>,
    /// Hand: finger curl, 0 (flat) to 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curl: Option<f64>,
}

/// Shape types and the keys each one takes (besides `type`), in the order they are written.
pub const SHAPE_KEYS: [(&str, &[&str]); 7] = [
    ("box", &["min", "max"]),
    ("sphere", &["center", "radius"]),
    ("cylinder", &["base", "radius", "height"]),
    ("capsule", &["a", "b", "radius"]),
    ("union", &["parts"]),
    ("mesh", &["path", "scale", "translate"]),
    ("hand", &["wrist", "scale", "curl"]),
];

/// `scale` of a mesh shape when not given.
pub const DEFAULT_MESH_SCALE: f64 = 1.0;
/// `scale` of a hand shape when not given, m from wrist to middle fingertip.
pub const DEFAULT_HAND_SCALE: f64 = 0.2;
/// `curl` of a hand shape when not given.
pub const DEFAULT_HAND_CURL: f64 = 0.3;

impl ShapeTable {
    /// The keys present in this table, besides `type`.
    pub fn present(&self) -> Vec<&'static str> {
        let mut v = Vec::new();
        let flags = [
            ("min", self.min.is_some()),
            ("max", self.max.is_some()),
            ("center", self.center.is_some()),
            ("base", self.base.is_some()),
            ("a", self.a.is_some()),
            ("b", self.b.is_some()),
            ("radius", self.radius.is_some()),
            ("height", self.height.is_some()),
            ("parts", self.parts.is_some()),
            ("path", self.path.is_some()),
            ("scale", self.scale.is_some()),
            ("translate", self.translate.is_some()),
            ("wrist", self.wrist.is_some()),
            ("curl", self.curl.is_some()),
        ];
        for (k, p) in flags {
            if p {
                v.push(k);
            }
        }
        v
    }

    /// The file form of a library shape. A mesh keeps no trace of its file, so a scene
    /// built in code writes it as its bounding box; scenes read from a file keep the
    /// tables they were written with (`Scene::written_shapes`).
    pub fn from_shape(s: &powder::Shape) -> Self {
        use powder::Shape;
        let t = |k: &str| Self {
            kind: k.to_owned(),
            ..Default::default()
        };
        match s {
            Shape::Box { min, max } => Self {
                min: Some(wide3(*min)),
                max: Some(wide3(*max)),
                ..t("box")
            },
            Shape::Sphere { center, radius } => Self {
                center: Some(wide3(*center)),
                radius: Some(wide(*radius)),
                ..t("sphere")
            },
            Shape::Cylinder {
                base,
                radius,
                height,
            } => Self {
                base: Some(wide3(*base)),
                radius: Some(wide(*radius)),
                height: Some(wide(*height)),
                ..t("cylinder")
            },
            Shape::Capsule { a, b, radius } => Self {
                a: Some(wide3(*a)),
                b: Some(wide3(*b)),
                radius: Some(wide(*radius)),
                ..t("capsule")
            },
            Shape::Union(parts) => Self {
                parts: Some(parts.iter().map(Self::from_shape).collect()),
                ..t("union")
            },
            // Scenes from a file write their meshes from `Scene::written_shapes` (path,
            // scale, translate); a mesh built in code has no path, so its bounding box.
            Shape::Mesh(m) => {
                let (lo, hi) = m.bounds();
                Self {
                    min: Some(wide3(lo)),
                    max: Some(wide3(hi)),
                    ..t("box")
                }
            }
        }
    }
}
