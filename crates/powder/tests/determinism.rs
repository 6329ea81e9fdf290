//! Same scene, same seed: the same bytes, with 1 thread or 2.
mod common;
use common::*;
use powder::{Collider, Shape, Vec3};

fn run(threads: usize) -> (Vec<[u32; 3]>, Vec<u32>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let p = params([24, 20, 24], 0.01);
        let ball = Shape::Sphere {
            center: Vec3::new(0.1, 0.12, 0.12),
            radius: 0.05,
        };
        let parts = grains(
            &p,
            ball,
            Vec3::new(1.0, -0.5, 0.3),
            Vec3::new(0.0, 5.0, 0.0),
            3,
        );
        let wall = Collider {
            shape: Shape::Box {
                min: Vec3::new(0.16, 0.0, 0.0),
                max: Vec3::new(0.2, 0.06, 0.24),
            },
            friction: 0.4,
            motion: Default::default(),
        };
        let mut s = sim(p, vec![wall], parts);
        for _ in 0..6 {
            s.step_frame();
        }
        let bits = s
            .particles
            .x
            .iter()
            .map(|x| [x.x.to_bits(), x.y.to_bits(), x.z.to_bits()])
            .collect();
        (bits, s.particles.id.clone())
    })
}

#[test]
fn one_and_two_threads_give_identical_particles() {
    let a = run(1);
    let b = run(2);
    assert_eq!(a.1, b.1, "particle order differs");
    assert!(a.0 == b.0, "positions differ between 1 and 2 threads");
}
