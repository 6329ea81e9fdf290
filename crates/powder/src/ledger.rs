//! Mass and momentum accounting (DESIGN §2, "mass conservation is exact").

use crate::particles::Particles;
use serde::Serialize;

/// Where the mass is, kg, in f64. `grains + dust + smog + dissipated + outflow` equals
/// `initial` to rounding after every substep.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Ledger {
    pub grains: f64,
    pub dust: f64,
    pub smog: f64,
    /// Smog too thin to keep (DESIGN §2.13), removed on purpose.
    pub dissipated: f64,
    /// Material that left through an open side of the domain.
    pub outflow: f64,
    pub initial: f64,
}

impl Ledger {
    pub fn new(particles: &Particles) -> Self {
        let [grains, dust] = particles.mass_by_kind();
        Self {
            grains,
            dust,
            initial: grains + dust,
            ..Default::default()
        }
    }

    pub fn total(&self) -> f64 {
        self.grains + self.dust + self.smog + self.dissipated + self.outflow
    }

    /// `|total - initial| / initial` (0 for an empty scene).
    pub fn relative_error(&self) -> f64 {
        if self.initial == 0.0 {
            0.0
        } else {
            (self.total() - self.initial).abs() / self.initial
        }
    }

    /// Recounts the particle masses from the store (the others are flows, kept as they are).
    pub fn recount(&mut self, particles: &Particles) {
        [self.grains, self.dust] = particles.mass_by_kind();
    }
}
