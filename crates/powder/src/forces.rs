//! External forces (Alg. 1 line 2, DESIGN §5): gravity, wind fields that act on particles
//! and smog by drag, and explosions.

use crate::particles::Particles;
use crate::solids::Shape;
use glam::Vec3;
use rayon::prelude::*;

/// A velocity field of air.
#[derive(Clone, Debug, PartialEq)]
pub enum WindField {
    /// The same air velocity everywhere, m/s.
    Uniform { velocity: Vec3 },
    /// A tornado about the line through `centre` along `axis`, with a Rankine profile of
    /// core radius `radius` (m): speeds grow as `r / R` inside the core and fall as `R / r`
    /// outside. `tangential` turns counter-clockwise seen from the tip of `axis`, `inward`
    /// points to the axis, `upward` along it (that one decays as `exp(-(r/R)^2)`), m/s.
    Vortex {
        centre: Vec3,
        axis: Vec3,
        radius: f32,
        tangential: f32,
        inward: f32,
        upward: f32,
    },
}

/// Wind during `[start, end)` s. Particles relax to it at `drag` 1/s; smog at
/// `smog.air_drag`.
#[derive(Clone, Debug, PartialEq)]
pub struct Wind {
    pub field: WindField,
    pub start: f32,
    pub end: f32,
    pub drag: f32,
}

impl Wind {
    pub fn active(&self, t: f32) -> bool {
        t >= self.start && t < self.end
    }

    /// Air velocity at `x`, m/s (whether or not the wind is blowing now).
    pub fn velocity_at(&self, x: Vec3) -> Vec3 {
        match &self.field {
            WindField::Uniform { velocity } => *velocity,
            WindField::Vortex {
                centre,
                axis,
                radius,
                tangential,
                inward,
                upward,
            } => {
                let axis = axis.normalize_or_zero();
                let d = x - *centre;
                let radial = d - axis * d.dot(axis);
                let r = radial.length();
                if r < 1e-9 || *radius <= 0.0 {
                    return axis * *upward;
                }
                let rhat = radial / r;
                let q = r / radius;
                let rankine = if q < 1.0 { q } else { 1.0 / q };
                axis.cross(rhat) * (tangential * rankine) - rhat * (inward * rankine)
                    + axis * (upward * (-q * q).exp())
            }
        }
    }
}

/// The air velocity of every wind blowing at time `t`, summed, m/s.
pub fn air_velocity(winds: &[Wind], x: Vec3, t: f32) -> Vec3 {
    winds
        .iter()
        .filter(|w| w.active(t))
        .map(|w| w.velocity_at(x))
        .sum()
}

/// A radial velocity impulse at one instant: `strength (1 - r / radius)` m/s outward,
/// zero beyond `radius` m.
#[derive(Clone, Debug, PartialEq)]
pub struct Explosion {
    pub centre: Vec3,
    pub time: f32,
    pub strength: f32,
    pub radius: f32,
}

impl Explosion {
    pub fn kick(&self, x: Vec3) -> Vec3 {
        let d = x - self.centre;
        let r = d.length();
        if r >= self.radius || r < 1e-9 {
            return Vec3::ZERO;
        }
        d / r * self.strength * (1.0 - r / self.radius)
    }
}

/// A continuous source of grains: `rate` kg/s inside `shape` at `velocity`, during
/// `[start, end)` s.
#[derive(Clone, Debug, PartialEq)]
pub struct Emitter {
    pub shape: Shape,
    pub velocity: Vec3,
    pub rate: f32,
    pub start: f32,
    pub end: f32,
}

/// `v += g dt` on every particle.
pub fn apply_gravity(particles: &mut Particles, gravity: Vec3, dt: f32) {
    let dv = gravity * dt;
    particles.v.par_iter_mut().for_each(|v| *v += dv);
}

/// Wind drag on the particles exposed to air (`exposed[p]`): `dv = (u_air - v)(1 - exp(-k dt))`.
pub fn apply_wind(particles: &mut Particles, winds: &[Wind], exposed: &[bool], t: f32, dt: f32) {
    let active: Vec<&Wind> = winds.iter().filter(|w| w.active(t)).collect();
    if active.is_empty() {
        return;
    }
    particles
        .x
        .par_iter()
        .zip(particles.v.par_iter_mut())
        .zip(exposed.par_iter())
        .for_each(|((x, v), &open)| {
            if !open {
                return;
            }
            for w in &active {
                *v += (w.velocity_at(*x) - *v) * (1.0 - (-w.drag * dt).exp());
            }
        });
}

/// Explosions whose time falls in `[t, t + dt)` kick the particles.
pub fn apply_explosions(particles: &mut Particles, explosions: &[Explosion], t: f32, dt: f32) {
    for e in explosions.iter().filter(|e| e.time >= t && e.time < t + dt) {
        particles
            .x
            .par_iter()
            .zip(particles.v.par_iter_mut())
            .for_each(|(x, v)| *v += e.kick(*x));
    }
}
