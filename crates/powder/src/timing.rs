//! Per-stage wall-clock counters (rapier's `counters.stages`), reported in `stats.jsonl`.

use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Milliseconds spent in each stage of the step, summed over the substeps of a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    /// Moving solids rasterised, particles advected and kept out of solids (Alg. 1 line 1).
    pub advect: f64,
    pub forces: f64,
    pub sort: f64,
    pub p2g: f64,
    pub label: f64,
    pub pressure: f64,
    pub granular: f64,
    pub g2p: f64,
    /// Particles to smog and dust, and smog to dust (Sec. 5).
    pub transition: f64,
    /// Smog velocity and density (Eq. 13-14), the sum of the three below.
    pub smog: f64,
    /// Of `smog`: advection of `u_d`, drag, kicks and the particles' drag (Eq. 13).
    #[serde(default)]
    pub smog_velocity: f64,
    /// Of `smog`: the projection of `u_d` (Eq. 13).
    #[serde(default)]
    pub smog_project: f64,
    /// Of `smog`: density advection, diffusion and dissipation (Eq. 14).
    #[serde(default)]
    pub smog_density: f64,
    pub total: f64,
}

impl StageTimes {
    pub fn add(&mut self, o: &StageTimes) {
        self.advect += o.advect;
        self.forces += o.forces;
        self.sort += o.sort;
        self.p2g += o.p2g;
        self.label += o.label;
        self.pressure += o.pressure;
        self.granular += o.granular;
        self.g2p += o.g2p;
        self.transition += o.transition;
        self.smog += o.smog;
        self.smog_velocity += o.smog_velocity;
        self.smog_project += o.smog_project;
        self.smog_density += o.smog_density;
        self.total += o.total;
    }

    pub fn scaled(&self, s: f64) -> StageTimes {
        StageTimes {
            advect: self.advect * s,
            forces: self.forces * s,
            sort: self.sort * s,
            p2g: self.p2g * s,
            label: self.label * s,
            pressure: self.pressure * s,
            granular: self.granular * s,
            g2p: self.g2p * s,
            transition: self.transition * s,
            smog: self.smog * s,
            smog_velocity: self.smog_velocity * s,
            smog_project: self.smog_project * s,
            smog_density: self.smog_density * s,
            total: self.total * s,
        }
    }
}

/// Runs `f` and adds its duration in ms to `slot`.
pub fn timed<T>(slot: &mut f64, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let r = f();
    *slot += t.elapsed().as_secs_f64() * 1e3;
    r
}
