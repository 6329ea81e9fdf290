//! `stats.jsonl`: one JSON object per frame (DESIGN §6).

use crate::IoError;
use powder::{FrameReport, Kind, Ledger, Particles, StageTimes};
use serde::Serialize;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The mass ledger, kg, with its total.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MassStats {
    pub grains: f64,
    pub dust: f64,
    pub smog: f64,
    pub dissipated: f64,
    pub outflow: f64,
    pub total: f64,
    pub initial: f64,
}

/// What the transitions of Sec. 5 did in the frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TransitionStats {
    /// Particles that became smog.
    pub to_smog: u32,
    /// Grains that split into dust.
    pub splits: u32,
    /// Dust particles condensed from smog.
    pub condensed: u32,
    /// Momentum moved from particles into smog and from smog into dust, kg m/s.
    pub momentum_to_smog: [f64; 3],
    pub momentum_from_smog: [f64; 3],
    /// Iterations of the smog's projection, summed over the substeps.
    pub smog_pressure_iterations: u32,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PressureStats {
    /// Summed over the frame's substeps.
    pub iterations: u32,
    /// Most in one substep.
    pub iterations_max: u32,
    /// Largest final relative residual.
    pub residual: f64,
    /// Substeps whose solve hit the iteration cap.
    pub unconverged: u32,
}

/// `-0.0` as `0.0`: an empty f64 sum is `-0.0`, which reads oddly in a mass column.
fn z(x: f64) -> f64 {
    x + 0.0
}

/// One line of `stats.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FrameStats {
    pub frame: u32,
    /// Simulated time at the end of the frame, s.
    pub time: f64,
    pub substeps: u32,
    /// Particle counts.
    pub grains: usize,
    pub dust: usize,
    pub particles: usize,
    pub mass: MassStats,
    /// Total linear momentum of the particles, kg m/s.
    pub momentum: [f64; 3],
    /// Momentum of the smog (`sum rho_f dx^3 u_f`), kg m/s.
    pub smog_momentum: [f64; 3],
    pub transitions: TransitionStats,
    pub pressure: PressureStats,
    pub rigid_groups: u32,
    pub cfl_violations: u32,
    /// Wall-clock ms of each stage, summed over the frame's substeps.
    pub ms: StageTimes,
    /// The same divided by the substeps.
    pub ms_per_substep: StageTimes,
}

impl FrameStats {
    pub fn new(report: &FrameReport, particles: &Particles, ledger: &Ledger) -> Self {
        let per = if report.substeps > 0 {
            1.0 / report.substeps as f64
        } else {
            0.0
        };
        Self {
            frame: report.frame,
            time: report.time,
            substeps: report.substeps,
            grains: particles.count_of(Kind::Grain),
            dust: particles.count_of(Kind::Dust),
            particles: particles.len(),
            mass: MassStats {
                grains: z(ledger.grains),
                dust: z(ledger.dust),
                smog: z(ledger.smog),
                dissipated: z(ledger.dissipated),
                outflow: z(ledger.outflow),
                total: z(ledger.total()),
                initial: z(ledger.initial),
            },
            momentum: particles.momentum(),
            smog_momentum: [0.0; 3],
            transitions: TransitionStats {
                to_smog: report.to_smog,
                splits: report.splits,
                condensed: report.condensed,
                momentum_to_smog: report.momentum_to_smog,
                momentum_from_smog: report.momentum_from_smog,
                smog_pressure_iterations: report.smog_pressure_iterations,
            },
            pressure: PressureStats {
                iterations: report.pressure_iterations,
                iterations_max: report.pressure_iterations_max,
                residual: report.pressure_residual,
                unconverged: report.pressure_unconverged,
            },
            rigid_groups: report.rigid_groups,
            cfl_violations: report.cfl_violations,
            ms: report.stage_ms,
            ms_per_substep: report.stage_ms.scaled(per),
        }
    }

    /// The JSON line, newline included.
    pub fn to_line(&self) -> String {
        // Plain structs of numbers cannot fail to serialize (NaN becomes null).
        let mut s = serde_json::to_string(self).unwrap_or_else(|_| "{}".into());
        s.push('\n');
        s
    }
}

/// Appends lines to `stats.jsonl`, each in one write and synced, so that a crash leaves
/// whole lines only (up to the last one written); a write that fails part way (a full
/// disk) is cut off again.
pub struct StatsWriter {
    file: File,
    path: PathBuf,
    /// Bytes of whole lines in the file.
    len: u64,
}

impl StatsWriter {
    /// Starts `path` empty.
    pub fn create(path: &Path) -> Result<Self, IoError> {
        let file = OpenOptions::new()
            .create(true)
            .write(true)
            .truncate(true)
            .open(path)
            .map_err(|e| IoError::new("create", path, e))?;
        Ok(Self {
            file,
            path: path.to_owned(),
            len: 0,
        })
    }

    /// Continues `path` where it ends.
    pub fn append_to(path: &Path) -> Result<Self, IoError> {
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| IoError::new("open", path, e))?;
        let len = file
            .metadata()
            .map_err(|e| IoError::new("open", path, e))?
            .len();
        Ok(Self {
            file,
            path: path.to_owned(),
            len,
        })
    }

    /// Continues `path` after its first `frames` lines, dropping any after them (frames a
    /// stopped run wrote after its last checkpoint). The shortened file replaces the old
    /// one atomically. Fails when the file has fewer whole lines than that.
    pub fn resume(path: &Path, frames: u32) -> Result<Self, IoError> {
        let text = std::fs::read(path).map_err(|e| IoError::new("read", path, e))?;
        let ends: Vec<usize> = text
            .iter()
            .enumerate()
            .filter(|(_, &b)| b == b'\n')
            .map(|(i, _)| i + 1)
            .take(frames as usize)
            .collect();
        if ends.len() < frames as usize {
            let why = format!(
                "it has {} whole lines, the checkpoint is at frame {frames}",
                ends.len()
            );
            return Err(IoError::new("resume", path, std::io::Error::other(why)));
        }
        let keep = ends.last().copied().unwrap_or(0);
        if keep < text.len() {
            crate::write_atomic(path, &text[..keep])?;
        }
        Self::append_to(path)
    }

    pub fn append(&mut self, stats: &FrameStats) -> Result<(), IoError> {
        let line = stats.to_line();
        let result = self
            .file
            .write_all(line.as_bytes())
            .and_then(|_| self.file.sync_data());
        match result {
            Ok(()) => {
                self.len += line.len() as u64;
                Ok(())
            }
            Err(e) => {
                // Best effort: leave whole lines only.
                let _ = self.file.set_len(self.len);
                Err(IoError::new("append to", &self.path, e))
            }
        }
    }
}
