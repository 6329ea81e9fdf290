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
    /// Mass of one grain, kg: `density * dx^3 / particles_per_cell` (DESIGN §3).
    pub fn grain_mass(&self, dx: f32) -> f32 {
        self.density * dx * dx * dx / self.particles_per_cell as f32
    }

    /// Drawn radius of a grain, m: half the particle spacing (DESIGN §3).
    pub fn grain_radius(&self, dx: f32) -> f32 {
        dx / (2.0 * (self.particles_per_cell as f32).cbrt())
    }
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
        }
    }
}
