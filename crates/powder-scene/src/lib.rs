//! Scene files for powder: parse a TOML scene, check it with errors that point at the
//! line and key, and build the initial state.
//!
//! ```
//! let scene = powder_scene::Scene::from_str(powder_scene::DEFAULT_SCENE, "default.toml").unwrap();
//! assert_eq!(scene.name, "default");
//! let particles = scene.particles();
//! assert!(particles.len() > 10_000);
//! ```

pub mod error;
pub mod locate;
pub mod schema;
mod validate;

pub use error::{Invalid, SceneError};
pub use validate::bytes;

use locate::{line_col, path_at, KeyPath};
use powder::{fill_body, BodyFill, Collider, Kind, Params, Particles, Rng};
use schema::{
    open_names, wide, wide3, BodyTable, CameraTable, ColliderTable, DomainTable, EmitterTable,
    ExplosionTable, KindName, MaterialTable, MotionTable, PhysicsTable, SceneFile, ShapeTable,
    SmogTable, SolverTable, TimeTable, TransitionTable, WindTable,
};
use std::path::Path;
use toml_edit::{ImDocument, Item, Value};
use validate::Ctx;

/// The built-in scene that `powder run` runs without a file (also `scenes/default.toml`):
/// the Throwing scene of Fig. 6 at 32^3 cells and 30k grains.
pub const DEFAULT_SCENE: &str = r#"# The built-in default scene: `powder run` with no scene runs this (it is
# `powder_scene::DEFAULT_SCENE`) and writes it to out/default.
#
# What it shows: the Throwing scene of the paper's Fig. 6 (scenes/throwing.toml) with an
# eighth of its cells, so that it runs in about a minute on two cores: a ball of dry sand
# 60 cm across (30k grains, 8 per cell of 1/32 m) thrown from the centre of a closed 1 m
# box towards the +x +z corner, a little upwards, at 3.2 m/s, with the default thresholds.
# It hits the walls, smog and dust come off at the impact, and the sand slides into a
# heap.
#
# What to look at: the impact in frames 5-30 and the heap in the corner at frame 60. Every
# key not written here takes its default; the run writes the scene with all of them filled
# in to out/default/scene.toml.
name = "default"
seed = 1

[domain]
resolution = [32, 32, 32]
cell_size = 0.03125

[time]
fps = 30
frames = 60

[material]
density = 1600.0
friction_angle = 30.0
wall_friction = 0.6
particles_per_cell = 8

[[body]]
kind = "grain"
shape = { type = "sphere", center = [0.5, 0.5, 0.5], radius = 0.30125 }
velocity = [2.2, 0.8, 2.2]
"#;

// Memory of a run, measured as peak RSS on two threads: an empty 128^3 grid, and Table 1's
// Throwing (64^3, 246k particles) and Explosion (128^3 / 2, 1.54M). Base + cells * (solver
// + smog) + particles + mesh samples lands within 8% of these; scenes whose grains and
// smog fill less of the grid take less (Interaction 2 and 3: 22-24% less than it says).
/// Memory a run takes besides its grid and particles (code, threads, buffers), bytes.
pub const BASE_BYTES: u64 = 16 << 20;
/// Memory of one grid cell for the particle solver (face velocities, masses and old
/// velocities, labels, pressure and the solver's vectors), bytes.
pub const BYTES_PER_CELL: u64 = 150;
/// Extra memory of one cell once smog exists (density, its MAC velocity and projection)
/// and grains fill the grid (the solvers' vectors where they act), bytes: counted
/// whenever the scene can make smog.
pub const BYTES_PER_SMOG_CELL: u64 = 340;
/// Memory of one particle (SoA attributes, sorting and transfer scratch), bytes.
pub const BYTES_PER_PARTICLE: u64 = 100;
/// Memory of one sample of a mesh collider's distance field (an f32), bytes.
pub const BYTES_PER_MESH_SAMPLE: u64 = 4;
/// Scenes whose estimate exceeds this are refused before anything is allocated.
pub const MAX_MEMORY_BYTES: u64 = 16 << 30;
/// PLY bytes per particle: 8 floats, a uchar and a uint.
pub const PLY_BYTES_PER_PARTICLE: u64 = 37;

/// A checked scene: the library's parameters and the initial bodies and colliders.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Names the default output folder `out/<name>`.
    pub name: String,
    pub params: Params,
    /// Output frames to run (`time.frames`).
    pub frames: u32,
    pub bodies: Vec<BodyFill>,
    pub colliders: Vec<Collider>,
    /// The `[camera]` table, if the scene has one.
    pub camera: Option<Camera>,
    /// Shapes whose library form cannot be written back as the file wrote them (meshes,
    /// hands, unions holding one), each with its resolved table: `resolved_toml` writes a
    /// shape equal to one of these with its table. Empty for a scene built in code.
    pub written_shapes: Vec<(powder::Shape, ShapeTable)>,
}

/// The preview camera of a scene: a pinhole at `position` looking at `target`, y up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub position: powder::Vec3,
    pub target: powder::Vec3,
    /// Vertical field of view, degrees, in (0, 180).
    pub fov: f32,
}

/// What a run of the scene will cost, roughly.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    pub cells: u64,
    /// Particles at the start.
    pub particles: u64,
    /// Grains the emitters add over the run's frames.
    pub emitted: u64,
    /// Samples of the mesh colliders' distance fields.
    pub mesh_samples: u64,
    /// Peak memory of the run with `particles + emitted` particles.
    pub memory_bytes: u64,
    /// One `particles/NNNN.ply` plus one `stats.jsonl` line, at the start.
    pub frame_bytes: u64,
}

impl Scene {
    /// Reads and checks the scene at `path`; errors name the path as given.
    pub fn from_file(path: &Path) -> Result<Scene, SceneError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| SceneError::Read {
            file: file.clone(),
            source,
        })?;
        let text = match String::from_utf8(bytes) {
            Ok(t) => t,
            Err(e) => {
                let at = e.utf8_error().valid_up_to();
                let src = String::from_utf8_lossy(e.as_bytes());
                let (line, column) = line_col(&src, at);
                return Err(SceneError::Invalid(Box::new(Invalid {
                    file,
                    line,
                    column,
                    key: String::new(),
                    found: None,
                    message: "the file is not UTF-8 text".into(),
                })));
            }
        };
        Self::from_str(&text, &file)
    }

    /// Parses and checks scene text. `file` names it in errors, and its stem is the
    /// scene's name unless the text sets `name`.
    #[allow(clippy::should_implement_trait)] // needs the file name, so not `FromStr`
    pub fn from_str(src: &str, file: &str) -> Result<Scene, SceneError> {
        Self::from_str_within(src, file, MAX_MEMORY_BYTES)
    }

    /// `from_str` with another memory limit than `MAX_MEMORY_BYTES`: a scene whose
    /// estimate (grid, mesh fields, particles, emitted grains) exceeds `max_memory` bytes
    /// is refused before those are allocated.
    pub fn from_str_within(src: &str, file: &str, max_memory: u64) -> Result<Scene, SceneError> {
        let doc = ImDocument::parse(src.to_owned()).map_err(|e| {
            let (line, column) = e.span().map_or((1, 1), |s| line_col(src, s.start));
            let message = e
                .message()
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .collect::<Vec<_>>()
                .join("; ");
            SceneError::Invalid(Box::new(Invalid {
                file: file.to_owned(),
                line,
                column,
                key: String::new(),
                found: None,
                message: format!("invalid TOML: {message}"),
            }))
        })?;
        let root = doc.as_table();
        let ctx = Ctx {
            file,
            src,
            root: root as &dyn toml_edit::TableLike,
            max_memory,
        };
        let parsed: SceneFile = toml_edit::de::from_document(doc.clone()).map_err(|e| {
            let span = e.span();
            let path = span
                .as_ref()
                .map_or_else(KeyPath::root, |s| path_at(root, s.start));
            let mut t = error::translate(e.message(), path.last_key());
            if t.extra_key.as_deref() == Some("type") {
                let (what, keys): (&str, &[(&str, &[&str])]) = match path.0.first() {
                    Some(locate::Seg::Key(k)) if k == "wind" => ("wind", &schema::WIND_KEYS),
                    _ if path
                        .0
                        .iter()
                        .any(|s| *s == locate::Seg::Key("motion".into())) =>
                    {
                        ("motion", &schema::MOTION_KEYS)
                    }
                    _ => ("shape", &schema::SHAPE_KEYS),
                };
                let types: Vec<&str> = keys.iter().map(|(t, _)| *t).collect();
                t.message = format!(
                    "missing key: every {what} needs a type ({})",
                    types.join(", ")
                );
            }
            let (line, column) = span.as_ref().map_or((1, 1), |s| line_col(src, s.start));
            let key = match &t.extra_key {
                Some(k) => path.key(k),
                None => path.clone(),
            };
            // Show the value for type and range errors, not for a key that is unknown or absent.
            let found = match (&t.extra_key, &span) {
                (None, Some(s)) if !t.message.starts_with("unknown key") => {
                    src.get(s.clone()).map(error::excerpt)
                }
                _ => None,
            };
            SceneError::Invalid(Box::new(Invalid {
                file: file.to_owned(),
                line,
                column,
                key: if key.is_root() {
                    String::new()
                } else {
                    key.to_string()
                },
                found,
                message: t.message,
            }))
        })?;
        validate::build(&ctx, &parsed, &default_name(file))
    }

    /// The built-in default scene.
    pub fn default_scene() -> Scene {
        // DEFAULT_SCENE is tested to parse; a failure here is a bug in this crate.
        Self::from_str(DEFAULT_SCENE, "default.toml").expect("the built-in scene is valid")
    }

    /// Every body filled with particles, in order: grain masses from the material (dust
    /// bodies too, for now), one random stream from `seed`, ids consecutive from 0.
    pub fn particles(&self) -> Particles {
        let mut all = Particles::default();
        self.fill(|p| all.append(p));
        all
    }

    /// Particles each body samples, without keeping them.
    pub fn body_counts(&self) -> Vec<usize> {
        let mut counts = Vec::with_capacity(self.bodies.len());
        self.fill(|p| counts.push(p.len()));
        counts
    }

    fn fill(&self, mut each: impl FnMut(&mut Particles)) {
        let d = &self.params.domain;
        let m = &self.params.material;
        let mass = m.grain_mass(d.cell_size);
        let mut rng = Rng::new(self.params.seed);
        let mut next_id = 0u32;
        for body in &self.bodies {
            let mut p = fill_body(
                body,
                d.cell_size,
                m.particles_per_cell,
                mass,
                d.size(),
                &mut rng,
                next_id,
            );
            next_id += p.len() as u32;
            each(&mut p);
        }
    }

    /// Cost of a run that starts with `particles` particles.
    pub fn estimate(&self, particles: usize) -> Estimate {
        // Saturating: a scene built in code skips the checks of a file.
        let p = &self.params;
        let cells = p
            .domain
            .resolution
            .iter()
            .fold(1u64, |a, &n| a.saturating_mul(n as u64));
        let particles = particles as u64;
        let emitted = self.emitted_grains() as u64;
        let mut mesh_samples = 0u64;
        let mut count = |s: &powder::Shape| mesh_samples += shape_samples(s);
        self.bodies.iter().for_each(|b| count(&b.shape));
        self.colliders.iter().for_each(|c| count(&c.shape));
        p.emitters.iter().for_each(|e| count(&e.shape));
        Estimate {
            cells,
            particles,
            emitted,
            mesh_samples,
            memory_bytes: memory_bytes(
                cells as f64,
                self.makes_smog(),
                (particles + emitted) as f64,
                mesh_samples as f64,
            ) as u64,
            frame_bytes: particles.saturating_mul(PLY_BYTES_PER_PARTICLE) + 1400,
        }
    }

    /// Whether smog can appear, and so its fields be allocated.
    pub fn makes_smog(&self) -> bool {
        let p = &self.params;
        p.smog.enabled && p.transition.enabled && p.transition.smog
    }

    /// Grains all emitters add over `frames` (f64: a bad scene may ask for 1e30).
    pub fn emitted_grains(&self) -> f64 {
        let p = &self.params;
        let m = p.material.grain_mass(p.domain.cell_size) as f64;
        let end = self.frames as f64 / p.time.fps as f64;
        p.emitters.iter().map(|e| emitter_grains(e, end, m)).sum()
    }

    /// The scene in file form with every default filled in; it parses back to `self`.
    pub fn resolved_toml(&self) -> String {
        self.toml_of(&self.to_file())
    }

    /// `file` as TOML, under the resolved scene's header.
    fn toml_of(&self, file: &SceneFile) -> String {
        let header = format!(
            "# Scene `{}` as resolved by powder: every default filled in.\n",
            self.name
        );
        match toml_edit::ser::to_document(file) {
            Ok(mut doc) => {
                expand_tables(doc.as_table_mut());
                format!("{header}{doc}")
            }
            // Only a seed beyond TOML's i64 (a scene built in code) gets here.
            Err(e) => format!("{header}# cannot be written as TOML: {e}\n"),
        }
    }

    /// The resolved scene as a checkpoint is tied to it: `resolved_toml`, but with each
    /// mesh's path replaced by its file name and a digest of its bytes, and without
    /// `smog.step_every` where it is 1. The resolved scene writes paths absolute; a run
    /// folder moved with its meshes must still resume, and a mesh edited in place must not.
    pub fn identity_toml(&self) -> String {
        fn by_content(t: &mut ShapeTable) {
            if let Some(path) = &t.path {
                let p = Path::new(path);
                if let Ok(bytes) = std::fs::read(p) {
                    let name = p
                        .file_name()
                        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
                    let digest = powder::checkpoint::hash64(&bytes);
                    t.path = Some(format!("{name}#{digest:016x}"));
                }
            }
            t.parts.iter_mut().flatten().for_each(by_content);
        }
        let mut s = self.clone();
        s.written_shapes.iter_mut().for_each(|(_, t)| by_content(t));
        let mut file = s.to_file();
        // Keys added since keep their default out, so that the scenes written before them
        // keep their identity and their checkpoints resume.
        if file.smog.step_every == Some(1) {
            file.smog.step_every = None;
        }
        s.toml_of(&file)
    }

    /// The file form of `shape`: as written, where the scene was read from a file.
    fn shape_table(&self, shape: &powder::Shape) -> ShapeTable {
        self.written_shapes
            .iter()
            .find(|(s, _)| s == shape)
            .map_or_else(|| ShapeTable::from_shape(shape), |(_, t)| t.clone())
    }

    fn to_file(&self) -> SceneFile {
        let p = &self.params;
        SceneFile {
            name: Some(self.name.clone()),
            seed: p.seed,
            domain: DomainTable {
                resolution: p.domain.resolution,
                cell_size: wide(p.domain.cell_size),
                open: open_names(&p.domain.open),
            },
            time: TimeTable {
                fps: wide(p.time.fps),
                frames: self.frames,
                cfl: wide(p.time.cfl),
                max_substeps: p.time.max_substeps,
            },
            physics: PhysicsTable {
                gravity: wide3(p.gravity),
            },
            solver: SolverTable {
                transfer: p.solver.transfer,
                flip_ratio: wide(p.solver.flip_ratio),
                pressure_tolerance: p.solver.pressure_tolerance,
                pressure_max_iterations: p.solver.pressure_max_iterations,
            },
            material: MaterialTable {
                density: wide(p.material.density),
                friction_angle: wide(p.material.friction_angle),
                cohesion: wide(p.material.cohesion),
                wall_friction: wide(p.material.wall_friction),
                particles_per_cell: p.material.particles_per_cell,
            },
            smog: SmogTable::from_params(&p.smog),
            transition: TransitionTable::from_params(&p.transition),
            bodies: self
                .bodies
                .iter()
                .map(|b| BodyTable {
                    kind: match b.kind {
                        Kind::Grain => KindName::Grain,
                        Kind::Dust => KindName::Dust,
                    },
                    shape: self.shape_table(&b.shape),
                    velocity: wide3(b.velocity),
                    angular_velocity: wide3(b.angular_velocity),
                })
                .collect(),
            colliders: self
                .colliders
                .iter()
                .map(|c| ColliderTable {
                    shape: self.shape_table(&c.shape),
                    friction: Some(wide(c.friction)),
                    motion: MotionTable::from_motion(&c.motion),
                })
                .collect(),
            emitters: p
                .emitters
                .iter()
                .map(|e| EmitterTable {
                    shape: self.shape_table(&e.shape),
                    velocity: wide3(e.velocity),
                    rate: wide(e.rate),
                    start: wide(e.start),
                    end: wide(e.end),
                })
                .collect(),
            winds: p.winds.iter().map(WindTable::from_wind).collect(),
            explosions: p
                .explosions
                .iter()
                .map(ExplosionTable::from_explosion)
                .collect(),
            camera: self.camera.map(|c| CameraTable {
                position: wide3(c.position),
                target: wide3(c.target),
                fov: wide(c.fov),
            }),
        }
    }
}

/// Peak memory of a run, bytes, in f64 so that absurd scenes do not overflow.
pub(crate) fn memory_bytes(cells: f64, smog: bool, particles: f64, mesh_samples: f64) -> f64 {
    let per_cell = BYTES_PER_CELL + if smog { BYTES_PER_SMOG_CELL } else { 0 };
    BASE_BYTES as f64
        + cells * per_cell as f64
        + particles * BYTES_PER_PARTICLE as f64
        + mesh_samples * BYTES_PER_MESH_SAMPLE as f64
}

/// Grains `e` adds by time `end`, s, at `grain_mass` kg each.
pub(crate) fn emitter_grains(e: &powder::forces::Emitter, end: f64, grain_mass: f64) -> f64 {
    let open = (e.end as f64).min(end) - (e.start as f64).max(0.0);
    (e.rate as f64 * open.max(0.0) / grain_mass).ceil()
}

/// Distance-field samples of the meshes in `s`.
fn shape_samples(s: &powder::Shape) -> u64 {
    match s {
        powder::Shape::Mesh(m) => m.values().len() as u64,
        powder::Shape::Union(parts) => parts.iter().map(shape_samples).sum(),
        _ => 0,
    }
}

/// The serializer writes everything inline; write top-level tables as `[table]` and
/// arrays of tables as `[[body]]`, keeping shapes inline as a user writes them.
fn expand_tables(root: &mut toml_edit::Table) {
    for (_, item) in root.iter_mut() {
        let taken = std::mem::take(item);
        *item = match taken {
            Item::Value(Value::InlineTable(t)) => Item::Table(t.into_table()),
            Item::Value(Value::Array(a))
                if a.iter().all(|v| v.is_inline_table()) && !a.is_empty() =>
            {
                match Item::Value(Value::Array(a)).into_array_of_tables() {
                    Ok(aot) => Item::ArrayOfTables(aot),
                    Err(other) => other,
                }
            }
            other => other,
        };
    }
}

/// The scene name from a file name: its stem, reduced to folder-safe characters.
fn default_name(file: &str) -> String {
    let stem = Path::new(file)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name: String = stem
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    if name.is_empty() {
        "scene".into()
    } else {
        name
    }
}
