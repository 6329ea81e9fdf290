//! Output files of a powder run: atomic writes, PLY particle frames, `stats.jsonl`.
//!
//! Layout of an output folder (DESIGN §6):
//! ```text
//! DIR/scene.toml            the scene as resolved
//! DIR/particles/0001.ply    one file per frame, numbered from 1
//! DIR/stats.jsonl           one JSON object per frame
//! DIR/checkpoint.bin        the state after the last saved frame (`powder::checkpoint`)
//! ```

pub mod atomic;
pub mod npy;
pub mod ply;
pub mod publish;
pub mod stats;
pub mod vdb;

pub use atomic::{write_atomic, write_atomic_with, write_temporary, Temporary};
pub use npy::{read_npy_f32, write_npy_f32};
pub use ply::{read_ply, write_ply, write_ply_temporary, PlyFrame};
pub use publish::{FrameOutput, PublishFailure, Published, Publisher};
pub use stats::{FrameStats, StatsWriter};
pub use vdb::{write_vdb, SmogVdb};

use std::path::{Path, PathBuf};

/// An I/O failure, naming what was being done and to which path.
#[derive(Debug, thiserror::Error)]
#[error("cannot {action} `{}`: {source}", path.display())]
pub struct IoError {
    pub action: &'static str,
    pub path: PathBuf,
    #[source]
    pub source: std::io::Error,
}

impl IoError {
    pub fn new(action: &'static str, path: &Path, source: std::io::Error) -> Self {
        Self {
            action,
            path: path.to_owned(),
            source,
        }
    }
}

/// A frame's file stem: four digits from 1 (`0001`), as Blender's sequence import expects.
pub fn frame_name(frame: u32) -> String {
    format!("{frame:04}")
}

/// The paths of an output folder.
#[derive(Clone, Debug)]
pub struct OutputDir {
    pub root: PathBuf,
}

impl OutputDir {
    /// Creates `root` and `root/particles` if they are missing.
    pub fn create(root: &Path) -> Result<Self, IoError> {
        let dir = Self {
            root: root.to_owned(),
        };
        let particles = dir.particles_dir();
        std::fs::create_dir_all(&particles)
            .map_err(|e| IoError::new("create the output folder", &particles, e))?;
        Ok(dir)
    }

    pub fn scene_path(&self) -> PathBuf {
        self.root.join("scene.toml")
    }

    pub fn stats_path(&self) -> PathBuf {
        self.root.join("stats.jsonl")
    }

    pub fn checkpoint_path(&self) -> PathBuf {
        self.root.join("checkpoint.bin")
    }

    pub fn particles_dir(&self) -> PathBuf {
        self.root.join("particles")
    }

    pub fn particles_path(&self, frame: u32) -> PathBuf {
        self.particles_dir()
            .join(format!("{}.ply", frame_name(frame)))
    }

    pub fn smog_dir(&self) -> PathBuf {
        self.root.join("smog")
    }

    /// `smog/NNNN.npy`, or `smog/NNNN.vdb` with `ext = "vdb"`.
    pub fn smog_path(&self, frame: u32, ext: &str) -> PathBuf {
        self.smog_dir().join(format!("{}.{ext}", frame_name(frame)))
    }

    /// Writes the smog of one frame as `smog/NNNN.npy` (dense float32, C order `[nx, ny,
    /// nz]`) and `smog/NNNN.vdb` (sparse, grids `density` and `velocity`).
    pub fn write_smog(&self, frame: u32, smog: &powder::smog::SmogField) -> Result<(), IoError> {
        self.smog_temporaries(frame, smog)?
            .into_iter()
            .try_for_each(Temporary::publish)
    }

    /// `write_smog`'s files, written but not yet in place (see `Temporary`).
    pub fn smog_temporaries(
        &self,
        frame: u32,
        smog: &powder::smog::SmogField,
    ) -> Result<Vec<Temporary>, IoError> {
        let dir = self.smog_dir();
        std::fs::create_dir_all(&dir)
            .map_err(|e| IoError::new("create the smog folder", &dir, e))?;
        let density: Vec<f32> = smog.rho.iter().map(|&r| r as f32).collect();
        let npy = npy::npy_temporary(&self.smog_path(frame, "npy"), smog.n, &density)?;
        let velocity = |c: usize| smog.cell_velocity(c).to_array();
        let vdb = vdb::vdb_temporary(
            &self.smog_path(frame, "vdb"),
            &SmogVdb {
                dims: smog.n,
                cell_size: smog.dx as f64,
                density: &density,
                velocity: Some(&velocity),
                half: false,
            },
        )?;
        Ok(vec![npy, vdb])
    }

    /// Removes `particles/NNNN.ply` and `smog/NNNN.{npy,vdb}` files numbered above
    /// `frames`, left by an earlier, longer run, so that a sequence import does not pick
    /// them up. Touches nothing else.
    pub fn remove_frames_after(&self, frames: u32) -> Result<(), IoError> {
        remove_numbered_after(&self.particles_dir(), &["ply"], frames)?;
        let smog = self.smog_dir();
        if smog.is_dir() {
            remove_numbered_after(&smog, &["npy", "vdb"], frames)?;
        }
        Ok(())
    }

    /// Removes the temporaries of atomic writes that a killed run left behind (in the
    /// folder, `particles` and `smog`).
    pub fn remove_temporaries(&self) -> Result<(), IoError> {
        for dir in [self.root.clone(), self.particles_dir(), self.smog_dir()] {
            if !dir.is_dir() {
                continue;
            }
            let entries =
                std::fs::read_dir(&dir).map_err(|e| IoError::new("list the folder", &dir, e))?;
            for entry in entries.flatten() {
                if entry.file_name().to_str().is_some_and(atomic::is_temporary) {
                    let path = entry.path();
                    std::fs::remove_file(&path)
                        .map_err(|e| IoError::new("remove the temporary file", &path, e))?;
                }
            }
        }
        Ok(())
    }
}

fn remove_numbered_after(dir: &Path, exts: &[&str], frames: u32) -> Result<(), IoError> {
    let entries = std::fs::read_dir(dir).map_err(|e| IoError::new("list the folder", dir, e))?;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(stem) = name
            .to_str()
            .and_then(|n| exts.iter().find_map(|e| n.strip_suffix(&format!(".{e}"))))
        else {
            continue;
        };
        let numbered = stem.len() >= 4 && stem.bytes().all(|b| b.is_ascii_digit());
        if numbered && stem.parse::<u64>().is_ok_and(|n| n > frames as u64) {
            let path = entry.path();
            std::fs::remove_file(&path)
                .map_err(|e| IoError::new("remove the old frame", &path, e))?;
        }
    }
    Ok(())
}
