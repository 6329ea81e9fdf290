//! Solids as signed distance fields (negative inside), colliders, and pushing particles out.

use glam::Vec3;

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
}

impl Shape {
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
        }
    }
}

/// A solid obstacle: an SDF, its velocity and its friction (Jet's collider, DESIGN §1).
#[derive(Clone, Debug, PartialEq)]
pub struct Collider {
    pub shape: Shape,
    /// Coulomb coefficient `mu` of Eq. 18 against this solid.
    pub friction: f32,
}

impl Collider {
    /// Velocity of the solid's surface at `p`, m/s (static colliders: zero).
    pub fn velocity_at(&self, _p: Vec3) -> Vec3 {
        Vec3::ZERO
    }
}
