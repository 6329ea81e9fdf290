//! Filling shapes with particles: stratified, jittered from the scene's seed (DESIGN §3).

use crate::particles::{Kind, Particles};
use crate::solids::Shape;
use glam::Vec3;

/// SplitMix64: small, fast, and the same on every machine.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x9E37_79B9_7F4A_7C15)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// What fills a body.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyFill {
    pub shape: Shape,
    pub kind: Kind,
    /// Initial velocity of the centroid, m/s.
    pub velocity: Vec3,
    /// Initial angular velocity about the body's centroid, rad/s.
    pub angular_velocity: Vec3,
}

/// Samples `body` with `particles_per_cell` particles per `dx` cell (rounded to a cube
/// `s^3` of sub-cells, one jittered sample each, as `Material::samples_per_axis`), inside `[0, domain_size]`. Particles get
/// `mass` each and ids from `first_id`. The rigid motion is `v + omega x (x - centroid)`.
pub fn fill_body(
    body: &BodyFill,
    dx: f32,
    particles_per_cell: u32,
    mass: f32,
    domain_size: Vec3,
    rng: &mut Rng,
    first_id: u32,
) -> Particles {
    let s = (particles_per_cell as f32).cbrt().round().max(1.0) as usize;
    let h = dx / s as f32;
    let (lo, hi) = body.shape.bounds();
    let lo = lo.max(Vec3::ZERO);
    let hi = hi.min(domain_size);
    let mut out = Particles::default();
    if !(hi.cmpgt(lo).all()) {
        return out;
    }
    let n0 = ((lo / h).floor()).as_ivec3();
    let n1 = ((hi / h).ceil()).as_ivec3();
    let mut id = first_id;
    for k in n0.z..n1.z {
        for j in n0.y..n1.y {
            for i in n0.x..n1.x {
                let jitter = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
                // Jitter within the middle 80% of each sub-cell so neighbours never coincide.
                let p =
                    (Vec3::new(i as f32, j as f32, k as f32) + Vec3::splat(0.1) + jitter * 0.8) * h;
                if body.shape.sdf(p) < 0.0
                    && p.cmpgt(Vec3::ZERO).all()
                    && p.cmplt(domain_size).all()
                {
                    out.push(p, Vec3::ZERO, mass, body.kind, id);
                    id += 1;
                }
            }
        }
    }
    let n = out.len().max(1) as f32;
    let centroid = out.x.iter().fold(Vec3::ZERO, |a, &b| a + b) / n;
    for (x, v) in out.x.iter().zip(out.v.iter_mut()) {
        *v = body.velocity + body.angular_velocity.cross(*x - centroid);
    }
    out
}
