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

/// Partial sums of a long f64 sum, taken side by side: a single running sum waits on each
/// add (4 cycles an element; the ledger's recount took 0.4 ms a Throwing substep).
pub(crate) const SUM_LANES: usize = 8;

/// The lanes' total, pairwise in a fixed order.
#[inline]
pub(crate) fn fold_lanes(l: &[f64; SUM_LANES]) -> f64 {
    ((l[0] + l[1]) + (l[2] + l[3])) + ((l[4] + l[5]) + (l[6] + l[7]))
}

/// `sum xs`, in `SUM_LANES` lanes, then the tail in order.
pub(crate) fn lane_sum(xs: &[f64]) -> f64 {
    let mut lanes = [0.0; SUM_LANES];
    let x8 = xs.chunks_exact(SUM_LANES);
    let rest = x8.remainder();
    for x in x8 {
        for l in 0..SUM_LANES {
            lanes[l] += x[l];
        }
    }
    rest.iter().fold(fold_lanes(&lanes), |s, x| s + x)
}
