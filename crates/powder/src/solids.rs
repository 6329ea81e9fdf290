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
        gradient_direction(|q| self.sdf(q), p, h)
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
        self.shape.sdf(to_rest(self.rest_pose(t), p))
    }

    /// Whether `p` may be inside at time `t`, given the shape's `outside_box`: false only
    /// where the SDF is positive for sure.
    #[inline]
    pub fn may_contain(&self, outside_box: Option<(Vec3, Vec3)>, p: Vec3, t: f32) -> bool {
        outside_box.is_none_or(|b| in_box(b, to_rest(self.rest_pose(t), p)))
    }

    /// Outward normal at `p` and time `t`.
    pub fn normal(&self, p: Vec3, t: f32, h: f32) -> Vec3 {
        self.at(t).normal(p, h)
    }

    /// Velocity of the solid's material at world point `p` and time `t`, m/s (zero when
    /// static), by a central difference of the pose over `VELOCITY_DT`.
    pub fn velocity_at(&self, p: Vec3, t: f32) -> Vec3 {
        self.at(t).velocity_at(p)
    }

    /// The collider at time `t`, its pose worked out once for the many points of a pass:
    /// a keyframed pose costs a dozen sines and a slerp, and worked out per cell it was a
    /// sixth of Interaction 1's substep (rasterising its moving capsule).
    pub fn at(&self, t: f32) -> Placed<'_> {
        let velocity = match &self.motion {
            Motion::Static => Velocity::Uniform(Vec3::ZERO),
            Motion::Oscillating {
                axis,
                amplitude,
                period,
                start,
            } => Velocity::Uniform(if t < *start {
                Vec3::ZERO
            } else {
                let w = std::f32::consts::TAU / period;
                axis.normalize_or_zero() * amplitude * w * (w * (t - start)).cos()
            }),
            Motion::Keyframed { .. } => Velocity::Keyframed {
                before: self.motion.pose(t - VELOCITY_DT),
                after: self.motion.pose(t + VELOCITY_DT),
            },
        };
        let placed = self.placed_pose(t);
        // The shape's rest box, and the world box around it placed at `t` (its corners, and
        // the SDFs' rounding again): most points fail the latter without a rotation.
        let cull = self.shape.outside_box().map(|(lo, hi)| {
            let Some((offset, rot)) = placed else {
                return ((lo, hi), (lo, hi));
            };
            let corners = (0..8).map(|i| {
                let pick = |a: usize| if i & (1 << a) == 0 { lo[a] } else { hi[a] };
                rot * Vec3::new(pick(0), pick(1), pick(2)) + offset
            });
            let (a, b) = corners.fold(
                (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
                |(a, b), c| (a.min(c), b.max(c)),
            );
            let eps = 1e-4 * (1.0 + a.abs().max(b.abs()).max_element());
            ((lo, hi), (a - Vec3::splat(eps), b + Vec3::splat(eps)))
        });
        Placed {
            collider: self,
            pose: placed.map(|(offset, rot)| (offset, rot.inverse())),
            cull,
            velocity,
        }
    }

    /// The offset and inverse rotation that take a world point to the shape's rest frame
    /// at time `t`; `None` when static (no transform at all).
    fn rest_pose(&self, t: f32) -> Option<(Vec3, Quat)> {
        self.placed_pose(t)
            .map(|(offset, rot)| (offset, rot.inverse()))
    }

    /// The motion's pose at `t`; `None` when static.
    fn placed_pose(&self, t: f32) -> Option<(Vec3, Quat)> {
        (!self.motion.is_static()).then(|| self.motion.pose(t))
    }
}

/// A collider at one time (`Collider::at`).
#[derive(Clone, Copy, Debug)]
pub struct Placed<'a> {
    pub collider: &'a Collider,
    /// See `Collider::rest_pose`.
    pose: Option<(Vec3, Quat)>,
    /// The shape's `outside_box` (rest frame), and a world box around it placed.
    cull: Option<((Vec3, Vec3), (Vec3, Vec3))>,
    velocity: Velocity,
}

/// How a placed collider's material moves.
#[derive(Clone, Copy, Debug)]
enum Velocity {
    /// The same at every point (static, oscillating).
    Uniform(Vec3),
    /// Keyframed: the poses `VELOCITY_DT` before and after.
    Keyframed {
        before: (Vec3, Quat),
        after: (Vec3, Quat),
    },
}

impl Placed<'_> {
    /// `Collider::sdf` at this time.
    pub fn sdf(&self, p: Vec3) -> f32 {
        self.collider.shape.sdf(to_rest(self.pose, p))
    }

    /// `Collider::may_contain` at this time, with the shape's own `outside_box`.
    #[inline]
    pub fn may_contain(&self, p: Vec3) -> bool {
        self.cull.is_none_or(|(rest, world)| {
            in_box(world, p) && (self.pose.is_none() || in_box(rest, to_rest(self.pose, p)))
        })
    }

    /// `Collider::normal` at this time.
    pub fn normal(&self, p: Vec3, h: f32) -> Vec3 {
        gradient_direction(|q| self.sdf(q), p, h)
    }

    /// `Collider::velocity_at` at this time.
    pub fn velocity_at(&self, p: Vec3) -> Vec3 {
        match self.velocity {
            Velocity::Uniform(v) => v,
            Velocity::Keyframed {
                before: (o0, r0),
                after: (o1, r1),
            } => {
                let rest = to_rest(self.pose, p);
                ((o1 + r1 * rest) - (o0 + r0 * rest)) / (2.0 * VELOCITY_DT)
            }
        }
    }
}

/// The unit gradient of `sdf` at `p`, by central differences of step `h`.
#[inline]
fn gradient_direction(sdf: impl Fn(Vec3) -> f32, p: Vec3, h: f32) -> Vec3 {
    let g = Vec3::new(
        sdf(p + Vec3::X * h) - sdf(p - Vec3::X * h),
        sdf(p + Vec3::Y * h) - sdf(p - Vec3::Y * h),
        sdf(p + Vec3::Z * h) - sdf(p - Vec3::Z * h),
    );
    g.normalize_or_zero()
}

/// `p` in the rest frame of a shape at `pose` (`Collider::rest_pose`).
#[inline]
fn to_rest(pose: Option<(Vec3, Quat)>, p: Vec3) -> Vec3 {
    match pose {
        None => p,
        Some((offset, inverse)) => inverse * (p - offset),
    }
}

#[inline]
fn in_box((lo, hi): (Vec3, Vec3), q: Vec3) -> bool {
    q.cmpge(lo).all() && q.cmple(hi).all()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// No point the SDF puts inside (or on) a shape lies outside its `outside_box`, nor
    /// for a moving collider at any time: the cull in the advection changes nothing. The
    /// points crowd the box's faces, where a box without the radius would fail. A collider
    /// placed at a time (`Collider::at`, its world box tested first) answers as the
    /// collider does, to the bit.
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
            let swinging = Motion::Oscillating {
                axis: Vec3::new(1.0, 0.5, 0.0),
                amplitude: 0.1,
                period: 0.7,
                start: 0.2,
            };
            for motion in [Motion::Static, moving.clone(), swinging] {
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
                    // Placed at `t`, with its world box first: the same answer, the same
                    // distance and velocity.
                    let placed = col.at(t);
                    assert_eq!(placed.may_contain(p), col.may_contain(Some(bx), p, t));
                    assert_eq!(placed.sdf(p).to_bits(), col.sdf(p, t).to_bits());
                    let (v, w) = (placed.velocity_at(p), col.velocity_at(p, t));
                    assert_eq!(
                        v.to_array().map(f32::to_bits),
                        w.to_array().map(f32::to_bits)
                    );
                }
            }
            assert!(inside > 100, "{shape:?}: only {inside} points inside");
        }
    }
}
