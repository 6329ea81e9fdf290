//! The pinhole camera: a scene's `[camera]`, or one that frames the domain.

use glam::Vec3;

/// A camera for an image of `width` x `height` pixels; y is up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    pub position: Vec3,
    /// Unit vectors: viewing direction, image right, image up.
    pub forward: Vec3,
    pub right: Vec3,
    pub up: Vec3,
    pub width: usize,
    pub height: usize,
    /// Pixels per unit of the image plane at depth 1: `height / (2 tan(fov / 2))`.
    pub focal: f32,
}

/// Default vertical field of view, degrees (as `powder_scene::schema::DEFAULT_FOV`).
pub const DEFAULT_FOV: f32 = 40.0;

impl View {
    /// Looks from `position` at `target` with vertical field of view `fov` in degrees.
    pub fn look_at(position: Vec3, target: Vec3, fov: f32, width: usize, height: usize) -> Self {
        let forward = (target - position).normalize_or(Vec3::NEG_Z);
        // Straight up or down, y cannot be the image's up; take -z (away from a default viewer).
        let world_up = if forward.cross(Vec3::Y).length_squared() < 1e-8 {
            Vec3::NEG_Z
        } else {
            Vec3::Y
        };
        let right = forward.cross(world_up).normalize();
        let up = right.cross(forward);
        let tan_half = (fov.to_radians() * 0.5).tan();
        Self {
            position,
            forward,
            right,
            up,
            width,
            height,
            focal: height as f32 / (2.0 * tan_half),
        }
    }

    /// The ray through image point (`px`, `py`) (pixel (i, j) spans [i, i+1] x [j, j+1]),
    /// scaled so that its forward component is 1: a distance `t` along it is view depth.
    #[inline]
    pub fn ray(&self, px: f32, py: f32) -> Vec3 {
        let sx = (px - 0.5 * self.width as f32) / self.focal;
        let sy = (0.5 * self.height as f32 - py) / self.focal;
        self.forward + self.right * sx + self.up * sy
    }

    /// Image point and view depth of `p`; `None` behind the camera.
    #[inline]
    pub fn project(&self, p: Vec3) -> Option<(f32, f32, f32)> {
        let d = p - self.position;
        let z = d.dot(self.forward);
        if z <= 1e-6 {
            return None;
        }
        Some((
            0.5 * self.width as f32 + self.focal * d.dot(self.right) / z,
            0.5 * self.height as f32 - self.focal * d.dot(self.up) / z,
            z,
        ))
    }

    /// A camera in front of the domain `[0, size]`, to the right and above, looking a
    /// little below its centre (material gathers low), as close as lets all eight corners
    /// fit inside the image with a 5% margin.
    pub fn framing(size: Vec3, fov: f32, width: usize, height: usize) -> Self {
        let target = size * Vec3::new(0.5, 0.4, 0.5);
        let dir = Vec3::new(0.55, 0.5, 1.0).normalize();
        let (w, h) = (width as f32, height as f32);
        let fits = |d: f32| {
            let v = Self::look_at(target + dir * d, target, fov, width, height);
            (0..8).all(|c| {
                let corner = Vec3::new(
                    if c & 1 == 1 { size.x } else { 0.0 },
                    if c & 2 == 2 { size.y } else { 0.0 },
                    if c & 4 == 4 { size.z } else { 0.0 },
                );
                v.project(corner).is_some_and(|(x, y, _)| {
                    x >= 0.05 * w && x <= 0.95 * w && y >= 0.05 * h && y <= 0.95 * h
                })
            })
        };
        // Bisection on the distance: closer never fits better.
        let (mut lo, mut hi) = (0.0f32, 100.0 * size.length().max(1e-6));
        for _ in 0..48 {
            let mid = 0.5 * (lo + hi);
            if fits(mid) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Self::look_at(target + dir * hi, target, fov, width, height)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_target_projects_to_the_image_centre_and_rays_hit_what_projects_there() {
        let v = View::look_at(Vec3::new(1.0, 2.0, 3.0), Vec3::ZERO, 40.0, 320, 200);
        let (x, y, z) = v.project(Vec3::ZERO).unwrap();
        assert!((x - 160.0).abs() < 1e-3 && (y - 100.0).abs() < 1e-3);
        assert!((z - 14f32.sqrt()).abs() < 1e-4);
        let p = Vec3::new(0.3, -0.2, 0.1);
        let (x, y, z) = v.project(p).unwrap();
        let q = v.position + v.ray(x, y) * z;
        assert!((q - p).length() < 1e-4, "{q} vs {p}");
        // The top of the image is fov/2 above the axis.
        let top = v.ray(160.0, 0.0);
        let angle = top.angle_between(v.forward).to_degrees();
        assert!((angle - 20.0).abs() < 1e-3, "{angle}");
    }

    #[test]
    fn framing_fits_the_domain() {
        let size = Vec3::new(0.64, 0.32, 0.64);
        let v = View::framing(size, 40.0, 960, 540);
        assert!(v.up.y > 0.0 && v.forward.y < 0.0);
        let (x, y, _) = v.project(size * 0.5).unwrap();
        assert!((0.0..960.0).contains(&x) && (0.0..540.0).contains(&y));
    }
}
