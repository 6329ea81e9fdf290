//! Preview images of powder runs without Blender: grains and dust as lit spheres, smog
//! ray-marched through its density grid, the floor and the colliders, one directional
//! light whose shadows particles, colliders and smog all cast.
//!
//! One frame is a few passes, each parallel over bands of rows (see `stage`):
//! 1. a light-space depth map of the particles (on top of the colliders' map, made once);
//! 2. the particles' occupancy on the grid, for ambient occlusion;
//! 3. with smog, its optical depth towards the light by one sweep down the grid;
//! 4. the particles splatted into a z-buffer (one exact ray-sphere test per covered pixel);
//! 5. shading per pixel, then the view ray marched through the smog in front of the surface.
//!
//! Output is deterministic: the same frame gives the same bytes at any thread count.

pub mod camera;
pub mod font;
pub mod image;
pub mod output;
pub mod raster;
pub mod stage;
pub mod volume;

pub use camera::View;
pub use image::{write_apng, Image, LABEL_BAND};
pub use output::{parse_frames, parse_size, render_runs, Preview, RenderJob, RunDir};
pub use stage::{Frame, Sphere, Stage, Timings};
pub use volume::Volume;

use std::path::PathBuf;

/// Mass extinction coefficient of smog, m^2/kg: smog of density `rho` has extinction
/// `EXTINCTION * rho` per metre, so light through a length `L` of it keeps
/// `exp(-EXTINCTION * rho * L)` (Beer-Lambert). The value is flour-like dust's,
/// `3 Q / (2 rho_p d)` with extinction efficiency `Q = 2`, grain density
/// `rho_p = 1500 kg/m^3` and diameter `d = 30 um` (DESIGN §5).
pub const EXTINCTION: f32 = 66.7;

/// Colours as sRGB bytes (converted to linear for lighting).
pub const SAND: [u8; 3] = [200, 164, 108];
pub const DUST: [u8; 3] = [238, 228, 208];
pub const SMOG: [u8; 3] = [232, 224, 208];
pub const FLOOR: [u8; 3] = [150, 152, 156];
pub const COLLIDER: [u8; 3] = [126, 140, 160];

/// What to draw and how large.
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    pub width: usize,
    pub height: usize,
    /// A flat background colour, linear RGB; `None` draws a sky.
    pub background: Option<[f32; 3]>,
    /// Draw the floor `y = 0` and the edges of the domain box.
    pub floor: bool,
    /// m^2/kg; see `EXTINCTION`.
    pub extinction: f32,
    /// Share of the light smog takes out that it scatters back (0: it only absorbs).
    pub smog_albedo: f32,
    /// Texels along each side of the light's depth map.
    pub shadow_map: usize,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            width: 960,
            height: 540,
            background: None,
            floor: true,
            extinction: EXTINCTION,
            smog_albedo: 0.9,
            shadow_map: 1024,
        }
    }
}

/// Why a preview could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error(transparent)]
    Io(#[from] powder_io::IoError),
    #[error("{0}")]
    Scene(String),
    #[error("cannot read `{}`: {}", .0.display(), .1)]
    Decode(PathBuf, String),
    #[error("cannot write `{}`: {}", .0.display(), .1)]
    Encode(PathBuf, String),
    #[error("{0}")]
    Input(String),
}

/// sRGB byte to linear.
pub fn linear(c: u8) -> f32 {
    let c = c as f32 / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear to sRGB in [0, 1].
pub fn srgb(l: f32) -> f32 {
    let l = l.clamp(0.0, 1.0);
    if l <= 0.0031308 {
        l * 12.92
    } else {
        1.055 * l.powf(1.0 / 2.4) - 0.055
    }
}
