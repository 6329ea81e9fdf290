//! External forces (Alg. 1 line 2, DESIGN §5): gravity, wind fields that act on particles
//! and smog by drag, and explosions.

use crate::grid::{face_dims, face_offset, FaceField};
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
        self.field.velocity_about(self.unit_axis(), x)
    }

    /// A vortex's axis as a unit vector (zero for a uniform wind).
    fn unit_axis(&self) -> Vec3 {
        match &self.field {
            WindField::Uniform { .. } => Vec3::ZERO,
            WindField::Vortex { axis, .. } => axis.normalize_or_zero(),
        }
    }
}

impl WindField {
    /// The air velocity at `x` with the vortex's unit axis `axis` given: loops over many
    /// points normalise it once.
    #[inline]
    fn velocity_about(&self, axis: Vec3, x: Vec3) -> Vec3 {
        match self {
            WindField::Uniform { velocity } => *velocity,
            WindField::Vortex {
                centre,
                radius,
                tangential,
                inward,
                upward,
                ..
            } => {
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

/// `air_velocity` on every face of the MAC lattices, component `a` on lattice `a`, kept
/// while the same winds blow: a wind's field does not change while it is active, and a
/// vortex's normalize, sqrt and exp at every face of the smog's band each substep cost a
/// fifth of Sandstorm's smog velocity stage.
#[derive(Clone, Debug, Default)]
pub struct FaceWinds {
    /// Which winds the faces hold (`None` until the first `update`).
    active: Option<Vec<bool>>,
    /// Empty while no wind blows.
    faces: [FaceField; 3],
}

impl FaceWinds {
    /// Brings the faces up to the winds active at time `t` on the grid of `n` cells of `dx`.
    pub fn update(&mut self, winds: &[Wind], n: [usize; 3], dx: f32, t: f32) {
        let active: Vec<bool> = winds.iter().map(|w| w.active(t)).collect();
        let calm = !active.contains(&true);
        if self.active.as_ref() == Some(&active) && (calm || self.faces[0].dims == face_dims(n, 0))
        {
            return;
        }
        for a in 0..3 {
            let face = &mut self.faces[a];
            if calm {
                *face = FaceField::default();
                continue;
            }
            let dims = face_dims(n, a);
            face.dims = dims;
            face.data.resize(dims.iter().product(), 0.0);
            let off = face_offset(a);
            face.data
                .par_chunks_mut(dims[0] * dims[1])
                .enumerate()
                .for_each(|(k, slab)| {
                    for (l, w) in slab.iter_mut().enumerate() {
                        let (i, j) = (l % dims[0], l / dims[0]);
                        let x = (Vec3::new(i as f32, j as f32, k as f32) + off) * dx;
                        *w = air_velocity(winds, x, t)[a];
                    }
                });
        }
        self.active = Some(active);
    }

    /// No wind blows (as of the last `update`): the air is still everywhere.
    pub fn calm(&self) -> bool {
        self.faces[0].data.is_empty()
    }

    /// Component `a` of the air velocity at entry `idx` of lattice `a`.
    #[inline(always)]
    pub fn at(&self, a: usize, idx: usize) -> f32 {
        // No wind: `air_velocity` sums nothing, which is +0.
        self.faces[a].data.get(idx).copied().unwrap_or(0.0)
    }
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
    // Per wind: its field, unit axis and drag factor, worked out once.
    let active: Vec<(&WindField, Vec3, f32)> = winds
        .iter()
        .filter(|w| w.active(t))
        .map(|w| (&w.field, w.unit_axis(), 1.0 - (-w.drag * dt).exp()))
        .collect();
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
            for &(field, axis, s) in &active {
                *v += (field.velocity_about(axis, *x) - *v) * s;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The faces hold `air_velocity` at each face, to the bit, for the winds blowing now:
    /// a second wind starting, and every wind stopping, are both seen.
    #[test]
    fn face_winds_follow_the_winds_that_blow() {
        let vortex = Wind {
            field: WindField::Vortex {
                centre: Vec3::new(0.3, 0.0, 0.2),
                axis: Vec3::new(0.1, 1.0, 0.0),
                radius: 0.15,
                tangential: 8.0,
                inward: 0.5,
                upward: 5.0,
            },
            start: 0.0,
            end: 2.0,
            drag: 1.0,
        };
        let gust = Wind {
            field: WindField::Uniform {
                velocity: Vec3::new(-1.0, 0.0, 2.5),
            },
            start: 1.0,
            end: 3.0,
            drag: 1.0,
        };
        let winds = [vortex, gust];
        let (n, dx) = ([9, 7, 5], 0.05);
        let mut cache = FaceWinds::default();
        for t in [0.5, 0.7, 1.5, 2.5, 3.5] {
            cache.update(&winds, n, dx, t);
            for a in 0..3 {
                let d = face_dims(n, a);
                for idx in 0..d.iter().product() {
                    let f = [idx % d[0], (idx / d[0]) % d[1], idx / (d[0] * d[1])];
                    let x =
                        (Vec3::new(f[0] as f32, f[1] as f32, f[2] as f32) + face_offset(a)) * dx;
                    let want = air_velocity(&winds, x, t)[a];
                    assert_eq!(
                        cache.at(a, idx).to_bits(),
                        want.to_bits(),
                        "t {t}, lattice {a}, face {f:?}"
                    );
                }
            }
        }
    }
}
