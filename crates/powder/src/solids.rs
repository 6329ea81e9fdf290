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
