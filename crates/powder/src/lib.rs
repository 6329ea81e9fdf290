//! powder: the hybrid method for powdered materials of Gao et al. (VRST 2019).
//!
//! Grains and dust are particles on an APIC solver over a MAC grid with the
//! sand-as-a-fluid plasticity of Zhu and Bridson; see `step` for the step in the order of
//! the paper's Algorithm 1. The library prints nothing and touches no files.

// Loops over the axis `a` index several per-axis arrays at once; iterators would hide that.
#![allow(clippy::needless_range_loop)]

pub mod boundary;
pub mod checkpoint;
pub mod error;
pub mod forces;
pub mod granular;
pub mod grid;
pub mod ledger;
pub mod mesh;
pub mod params;
pub mod particles;
pub mod pressure;
pub mod sampling;
pub mod sim;
pub mod smog;
pub mod solids;
pub mod step;
pub mod timing;
pub mod transfer;
pub mod transition;

pub use checkpoint::CheckpointError;
pub use error::Error;
pub use glam::{Mat3, Vec3};
pub use ledger::Ledger;
pub use params::{Domain, Material, Params, Solver, Time, TransferKind, SIDE_NAMES};
pub use particles::{Kind, Particles};
pub use sampling::{fill_body, BodyFill, Rng};
pub use sim::{FrameReport, RollBack, Simulation};
pub use solids::{Collider, Placed, Shape};
pub use timing::StageTimes;
