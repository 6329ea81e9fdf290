//! Solids as signed distance fields (negative inside), colliders, and pushing particles out.

use glam::{Quat, Vec3};

/// A solid region. Distances in m, negative inside.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    Box {
        min: Vec3,
        max: Vec3,
    },
    Sphere {
        center: Vec3,
        radius: f32,
    },
    /// Vertical (y) axis from `base` up by `height`.
    Cylinder {
        base: Vec3,
        radius: f32,
        height: f32,
    },
    /// Segment `a`-`b` swept by a sphere.
    Capsule {
        a: Vec3,
        b: Vec3,
        radius: f32,
    },
    Union(Vec<Shape>),
    /// A triangle mesh turned into a sampled SDF once (`mesh::MeshSdf`), shared.
    Mesh(std::sync::Arc<crate::mesh::MeshSdf>),
}

impl Shape {
    /// The built-in hand of the paper's Fig. 1 (`mesh::procedural_hand`) as a union of
    /// capsules: wrist at `wrist`, `scale` m from wrist to middle fingertip.
    pub fn hand(wrist: Vec3, scale: f32, curl: f32) -> Shape {
        Shape::Union(
            crate::mesh::procedural_hand(wrist, scale, curl)
                .into_iter()
                .map(|(a, b, radius)| Shape::Capsule { a, b, radius })
                .collect(),
        )
    }

    /// Signed distance from `p` to the surface, m (exact for the primitives; a bound for
    /// unions, which is what pushing out and labelling need).
    pub fn sdf(&self, p: Vec3) -> f32 {
        match self {
            Shape::Box { min, max } => {
                let c = (*min + *max) * 0.5;
                let h = (*max - *min) * 0.5;
                let q = (p - c).abs() - h;
                q.max(Vec3::ZERO).length() + q.max_element().min(0.0)
            }
            Shape::Sphere { center, radius } => (p - *center).length() - radius,
            Shape::Cylinder {
                base,
                radius,
                height,
            } => {
                let d = p - *base;
                let radial = Vec3::new(d.x, 0.0, d.z).length() - radius;
                let half = height * 0.5;
                let axial = (d.y - half).abs() - half;
                let q = glam::Vec2::new(radial, axial);
                q.max(glam::Vec2::ZERO).length() + q.max_element().min(0.0)
            }
            Shape::Capsule { a, b, radius } => {
                let ab = *b - *a;
                let t = if ab.length_squared() > 0.0 {
                    ((p - *a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                (p - (*a + ab * t)).length() - radius
            }
            Shape::Union(parts) => parts.iter().map(|s| s.sdf(p)).fold(f32::INFINITY, f32::min),
            Shape::Mesh(m) => m.sdf(p),
        }
    }

    /// Outward unit normal at `p` by central differences of the SDF with step `h`.
    pub fn normal(&self, p: Vec3, h: f32) -> Vec3 {
        let g = Vec3::new(
            self.sdf(p + Vec3::X * h) - self.sdf(p - Vec3::X * h),
            self.sdf(p + Vec3::Y * h) - self.sdf(p - Vec3::Y * h),
            self.sdf(p + Vec3::Z * h) - self.sdf(p - Vec3::Z * h),
        );
        g.normalize_or_zero()
    }

    /// Axis-aligned bounds `(min, max)`.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        match self {
            Shape::Box { min, max } => (*min, *max),
            Shape::Sphere { center, radius } => (
                *center - Vec3::splat(*radius),
                *center + Vec3::splat(*radius),
            ),
            Shape::Cylinder {
                base,
                radius,
                height,
            } => (
                *base - Vec3::new(*radius, 0.0, *radius),
                *base + Vec3::new(*radius, *height, *radius),
            ),
            Shape::Capsule { a, b, radius } => (
                a.min(*b) - Vec3::splat(*radius),
                a.max(*b) + Vec3::splat(*radius),
            ),
            Shape::Union(parts) => parts.iter().map(|s| s.bounds()).fold(
                (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
                |(lo, hi), (a, b)| (lo.min(a), hi.max(b)),
            ),
            Shape::Mesh(m) => m.bounds(),
        }
    }

    /// A box outside which the SDF is positive for sure (`bounds` grown past rounding), so
    /// that points far from the solid skip it; `None` where no such box is known (a mesh's
    /// field is only as good as its samples).
    pub fn outside_box(&self) -> Option<(Vec3, Vec3)> {
        let (lo, hi) = match self {
            Shape::Mesh(_) => return None,
            Shape::Union(parts) => parts.iter().try_fold(
                (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
                |(lo, hi), s| s.outside_box().map(|(a, b)| (lo.min(a), hi.max(b))),
            )?,
            _ => self.bounds(),
        };
        if !(lo.is_finite() && hi.is_finite()) {
            return None;
        }
        // The SDFs' own rounding is a few ulps of the coordinates.
        let eps = 1e-4 * (1.0 + lo.abs().max(hi.abs()).max_element());
        Some((lo - Vec3::splat(eps), hi + Vec3::splat(eps)))
    }
}

/// How a collider moves: its shape is given at rest, and the motion places it at time `t`
/// by a translation and a rotation about the shape's rest origin (DESIGN §1).
#[derive(Clone, Debug, PartialEq, Default)]
pub enum Motion {
    #[default]
    Static,
    /// `offset(t) = axis * amplitude * sin(2 pi t / period)`, from `start` s on.
    Oscillating {
        axis: Vec3,
        amplitude: f32,
        period: f32,
        start: f32,
    },
    /// Positions (m) and rotations (degrees about x, y, z, applied in that order) at
    /// increasing times (s), linearly interpolated; held before the first and after the last.
    Keyframed {
        times: Vec<f32>,
        positions: Vec<Vec3>,
        rotations: Vec<Vec3>,
    },
}

impl Motion {
    /// Translation and rotation at time `t`.
    pub fn pose(&self, t: f32) -> (Vec3, Quat) {
        match self {
            Motion::Static => (Vec3::ZERO, Quat::IDENTITY),
            Motion::Oscillating {
                axis,
                amplitude,
                period,
                start,
            } => {
                let phase = ((t - start).max(0.0) / period) * std::f32::consts::TAU;
                (
                    axis.normalize_or_zero() * amplitude * phase.sin(),
                    Quat::IDENTITY,
                )
            }
            Motion::Keyframed {
                times,
                positions,
                rotations,
            } => {
                let n = times.len().min(positions.len()).min(rotations.len());
                if n == 0 {
                    return (Vec3::ZERO, Quat::IDENTITY);
                }
                let rot = |r: Vec3| {
                    let r = r * (std::f32::consts::PI / 180.0);
                    Quat::from_euler(glam::EulerRot::ZYX, r.z, r.y, r.x)
                };
                if t <= times[0] {
                    return (positions[0], rot(rotations[0]));
                }
                for i in 1..n {
                    if t <= times[i] {
                        let span = (times[i] - times[i - 1]).max(f32::EPSILON);
                        let f = (t - times[i - 1]) / span;
                        let p = positions[i - 1].lerp(positions[i], f);
                        let q = rot(rotations[i - 1]).slerp(rot(rotations[i]), f);
                        return (p, q);
                    }
                }
                (positions[n - 1], rot(rotations[n - 1]))
            }
        }
    }

    pub fn is_static(&self) -> bool {
        *self == Motion::Static
    }
}

/// A solid obstacle: an SDF, its motion and its friction (Jet's collider, DESIGN §1).
#[derive(Clone, Debug, PartialEq)]
pub struct Collider {
    pub shape: Shape,
    /// Coulomb coefficient `mu` of Eq. 18 against this solid.
    pub friction: f32,
    pub motion: Motion,
}

/// Time step of the finite difference that gives a moving collider's velocity, s.
const VELOCITY_DT: f32 = 1e-4;

impl Collider {
    pub fn fixed(shape: Shape, friction: f32) -> Self {
        Self {
            shape,
            friction,
            motion: Motion::Static,
        }
    }

    /// Signed distance at `p` and time `t`, m.
    pub fn sdf(&self, p: Vec3, t: f32) -> f32 {
        if self.motion.is_static() {
            return self.shape.sdf(p);
        }
        let (offset, rot) = self.motion.pose(t);
        self.shape.sdf(rot.inverse() * (p - offset))
    }

    /// Whether `p` may be inside at time `t`, given the shape's `outside_box`: false only
    /// where the SDF is positive for sure.
    #[inline]
    pub fn may_contain(&self, outside_box: Option<(Vec3, Vec3)>, p: Vec3, t: f32) -> bool {
        let Some((lo, hi)) = outside_box else {
            return true;
        };
        let q = if self.motion.is_static() {
            p
        } else {
            let (offset, rot) = self.motion.pose(t);
            rot.inverse() * (p - offset)
        };
        q.cmpge(lo).all() && q.cmple(hi).all()
    }

    /// Outward normal at `p` and time `t`.
    pub fn normal(&self, p: Vec3, t: f32, h: f32) -> Vec3 {
        let g = Vec3::new(
            self.sdf(p + Vec3::X * h, t) - self.sdf(p - Vec3::X * h, t),
            self.sdf(p + Vec3::Y * h, t) - self.sdf(p - Vec3::Y * h, t),
            self.sdf(p + Vec3::Z * h, t) - self.sdf(p - Vec3::Z * h, t),
        );
        g.normalize_or_zero()
    }

    /// Velocity of the solid at `p` and time `t`, m/s: that of the material point of the
    /// collider now at `p` (central difference of its pose).
    pub fn velocity_at(&self, p: Vec3, t: f32) -> Vec3 {
        match &self.motion {
            Motion::Static => return Vec3::ZERO,
            Motion::Oscillating {
                axis,
                amplitude,
                period,
                start,
            } => {
                if t < *start {
                    return Vec3::ZERO;
                }
                let w = std::f32::consts::TAU / period;
                return axis.normalize_or_zero() * amplitude * w * (w * (t - start)).cos();
            }
            Motion::Keyframed { .. } => {}
        }
        let (o0, r0) = self.motion.pose(t - VELOCITY_DT);
        let (o1, r1) = self.motion.pose(t + VELOCITY_DT);
        let (o, r) = self.motion.pose(t);
        let rest = r.inverse() * (p - o);
        ((o1 + r1 * rest) - (o0 + r0 * rest)) / (2.0 * VELOCITY_DT)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// No point the SDF puts inside (or on) a shape lies outside its `outside_box`, nor
    /// for a moving collider at any time: the cull in the advection changes nothing. The
    /// points crowd the box's faces, where a box without the radius would fail.
    #[test]
    fn points_outside_the_box_are_outside_the_solid() {
        let shapes = [
            Shape::Box {
                min: Vec3::new(0.1, 0.2, 0.3),
                max: Vec3::new(0.4, 0.3, 0.9),
            },
            Shape::Sphere {
                center: Vec3::new(0.5, 0.5, 0.5),
                radius: 0.2,
            },
            Shape::Cylinder {
                base: Vec3::new(0.3, 0.1, 0.6),
                radius: 0.15,
                height: 0.4,
            },
            Shape::Capsule {
                a: Vec3::new(0.2, 0.2, 0.2),
                b: Vec3::new(0.7, 0.5, 0.3),
                radius: 0.08,
            },
            Shape::hand(Vec3::new(0.35, 0.2, 0.25), 0.47, 0.3),
        ];
        let moving = Motion::Keyframed {
            times: vec![0.0, 1.0],
            positions: vec![Vec3::ZERO, Vec3::new(0.2, -0.1, 0.05)],
            rotations: vec![Vec3::ZERO, Vec3::new(10.0, 40.0, -20.0)],
        };
        let mut seed = 3u64;
        let mut unit = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        for shape in shapes {
            let bx = shape.outside_box().expect("primitives have a box");
            let (lo, hi) = shape.bounds();
            let mut inside = 0;
            for motion in [Motion::Static, moving.clone()] {
                let col = Collider {
                    shape: shape.clone(),
                    friction: 0.5,
                    motion,
                };
                for _ in 0..40_000 {
                    let t = unit();
                    let (offset, rot) = col.motion.pose(t);
                    // Mostly near the bounds' faces, in the shape's frame, then placed.
                    let mut q = lo + (hi - lo) * Vec3::new(unit(), unit(), unit());
                    let a = (unit() * 3.0) as usize % 3;
                    q[a] = if unit() < 0.5 { lo[a] } else { hi[a] } + (unit() - 0.5) * 0.01;
                    let p = offset + rot * q;
                    if col.sdf(p, t) <= 0.0 {
                        inside += 1;
                        assert!(col.may_contain(Some(bx), p, t), "{shape:?} at {p:?}");
                    }
                }
            }
            assert!(inside > 100, "{shape:?}: only {inside} points inside");
        }
    }
}
