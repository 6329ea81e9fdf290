//! Every physical and numerical setting of a run, filled from the scene file.

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// Sides of the domain box, in the order `-x, +x, -y, +y, -z, +z`.
pub const SIDE_NAMES: [&str; 6] = ["-x", "+x", "-y", "+y", "-z", "+z"];

#[derive(Clone, Debug, PartialEq)]
pub struct Domain {
    /// Cells along x, y, z.
    pub resolution: [usize; 3],
    /// Cell side `dx`, m. The domain spans `[0, resolution * dx]`.
    pub cell_size: f32,
    /// Per side (`SIDE_NAMES` order): open (material that crosses it leaves) instead of a wall.
    pub open: [bool; 6],
}

impl Domain {
    pub fn size(&self) -> Vec3 {
        Vec3::new(
            self.resolution[0] as f32,
            self.resolution[1] as f32,
            self.resolution[2] as f32,
        ) * self.cell_size
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Time {
    /// Output frames per second.
    pub fps: f32,
    /// CFL number: no particle moves more than `cfl * dx` in one substep.
    pub cfl: f32,
    /// Most substeps in one frame; the step grows past the CFL limit rather than exceed it.
    pub max_substeps: u32,
}

/// How particles and grid exchange velocity (Eq. 3-6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TransferKind {
    Apic,
    Flip,
    Pic,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Solver {
    pub transfer: TransferKind,
    /// FLIP share of the FLIP/PIC blend (only for `Flip`), in [0, 1].
    pub flip_ratio: f32,
    /// Relative residual `|r| / |b|` the pressure solve stops at.
    pub pressure_tolerance: f64,
    /// Iteration cap of the pressure solve.
    pub pressure_max_iterations: u32,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    /// Bulk density of the granular continuum, kg/m^3.
    pub density: f32,
    /// Internal friction angle `phi`, degrees (Eq. 8).
    pub friction_angle: f32,
    /// Cohesion `c`, Pa (Eq. 10).
    pub cohesion: f32,
    /// Coulomb coefficient against the domain walls (Eq. 18).
    pub wall_friction: f32,
    /// Particles sampled per cell for bodies.
    pub particles_per_cell: u32,
}

impl Material {
    /// Samples per cell per axis: bodies are sampled on a cube of sub-cells, so
    /// `particles_per_cell` rounds to the nearest cube (8 gives 2).
    pub fn samples_per_axis(&self) -> u32 {
        (self.particles_per_cell as f32).cbrt().round().max(1.0) as u32
    }

    /// Mass of one grain, kg: `density * dx^3` over the samples per cell (DESIGN §3).
    pub fn grain_mass(&self, dx: f32) -> f32 {
        self.density * dx * dx * dx / self.samples_per_axis().pow(3) as f32
    }

    /// Drawn radius of a grain, m: half the particle spacing (DESIGN §3).
    pub fn grain_radius(&self, dx: f32) -> f32 {
        dx / (2.0 * self.samples_per_axis() as f32)
    }
}

/// Dust smog (Eq. 13-14, DESIGN §2.11-12).
#[derive(Clone, Debug, PartialEq)]
pub struct Smog {
    pub enabled: bool,
    /// Diffusion coefficient `mu` of Eq. 14, m^2/s.
    pub diffusion: f32,
    /// Dissipation rate `d` of Eq. 14, 1/s (what it removes goes to the ledger).
    pub dissipation: f32,
    /// Rate at which smog relaxes to the wind velocity, 1/s.
    pub air_drag: f32,
    /// Rate at which a particle and the smog around it relax to a common velocity, 1/s.
    pub particle_drag: f32,
    /// Terminal fall speed of dust in air, m/s (DESIGN §5).
    pub settling_speed: f32,
    /// The smog steps (Alg. 1 lines 10-15) once every this many substeps of the grains, and
    /// at each frame's last, over the time since it last did: 1, the default, is DESIGN §2.
    /// Its advection is stable at any step, and it is a third of a substep's cost.
    pub step_every: u32,
}

/// The transitions between grains, dust and smog (Sec. 5, DESIGN §2.9 and §2.13).
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    /// All transitions (off: one scale of grains, Fig. 4c).
    pub enabled: bool,
    /// Particles may become smog (off: grains and dust only, Fig. 4b).
    pub smog: bool,
    /// Interior grains may split into dust.
    pub split: bool,
    /// Relative speed threshold `u_rel` of Eq. 15, m/s.
    pub u_rel: f32,
    /// Absolute speed threshold `u_max`, m/s.
    pub u_max: f32,
    /// Smog faster than this never condenses, m/s.
    pub u_min: f32,
    /// Smog slower than this is still (settles or dissipates), m/s.
    pub u_stop: f32,
    /// `alpha` of Eq. 17.
    pub alpha: f32,
    /// Density below which still smog dissipates, kg/m^3.
    pub rho_dis: f32,
    /// `k` of DESIGN §3: `1/a = clamp(round(|v| / u_max * k), 2, split_max)`.
    pub split_gain: f32,
    pub split_max: u32,
    /// Mass of dust made from smog, as a fraction of a grain's mass.
    pub dust_mass: f32,
    /// `beta`: thresholds scale by `(r / r_grain)^beta` (size-dependent thresholds).
    pub size_exponent: f32,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    pub seed: u64,
    pub domain: Domain,
    pub time: Time,
    /// m/s^2.
    pub gravity: Vec3,
    pub solver: Solver,
    pub material: Material,
    pub smog: Smog,
    pub transition: Transition,
    pub winds: Vec<crate::forces::Wind>,
    pub explosions: Vec<crate::forces::Explosion>,
    pub emitters: Vec<crate::forces::Emitter>,
}

impl Default for Params {
    /// The defaults of the scene file (a 64^3 box of 1 cm cells, dry sand).
    fn default() -> Self {
        Self {
            seed: 1,
            domain: Domain {
                resolution: [64, 64, 64],
                cell_size: 0.01,
                open: [false; 6],
            },
            time: Time {
                fps: 30.0,
                cfl: 1.0,
                max_substeps: 64,
            },
            gravity: Vec3::new(0.0, -9.81, 0.0),
            solver: Solver {
                transfer: TransferKind::Apic,
                flip_ratio: 0.97,
                pressure_tolerance: 1e-6,
                pressure_max_iterations: 500,
            },
            material: Material {
                density: 1600.0,
                friction_angle: 30.0,
                cohesion: 0.0,
                wall_friction: 0.6,
                particles_per_cell: 8,
            },
            smog: Smog {
                enabled: true,
                diffusion: 1e-5,
                dissipation: 0.0,
                air_drag: 2.0,
                particle_drag: 5.0,
                settling_speed: 0.04,
                step_every: 1,
            },
            transition: Transition {
                enabled: true,
                smog: true,
                split: true,
                u_rel: 0.5,
                u_max: 3.5,
                u_min: 10.0,
                u_stop: 0.01,
                alpha: 1.0,
                rho_dis: 1e-3,
                split_gain: 2.0,
                split_max: 8,
                dust_mass: 0.25,
                size_exponent: 0.0,
            },
            winds: Vec::new(),
            explosions: Vec::new(),
            emitters: Vec::new(),
        }
    }
}
