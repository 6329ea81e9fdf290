//! Times the preview renderer at the Throwing size: 240k particles and 64^3 smog in a
//! 64^3 domain of 1 cm cells, 960x540. Writes the picture to `bench_render.png` (or the
//! path given) so that the timed frame can be looked at.
//!
//! `cargo run --release -p powder-render --example bench_render [-- OUT.png [REPEATS]]`

use glam::Vec3;
use powder::{Collider, Kind, Shape};
use powder_render::{Frame, Options, Sphere, Stage, Volume};
use std::time::Instant;

/// A small deterministic generator (xorshift*), so that the frame is the same every run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40) as f32) / (1u64 << 24) as f32
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let out = args
        .get(1)
        .cloned()
        .unwrap_or_else(|| "bench_render.png".into());
    let repeats: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(7);
    let (n, dx) = ([64, 64, 64], 0.01f32);
    let r = dx / 4.0;
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut spheres = Vec::new();
    // The thrown block (30 x 25 x 40 cells at 8 a cell is 240k grains), here after it hit
    // the +x wall: half of it heaped against the wall, half still in flight, sheared.
    while spheres.len() < 240_000 {
        let id = spheres.len() as u32;
        let mut p = Vec3::new(rng.next(), rng.next(), rng.next());
        let center = if id & 1 == 0 {
            // A heap against the wall x = 0.64: height falls off away from it.
            p = Vec3::new(0.34 + 0.3 * p.x, p.y, 0.12 + 0.4 * p.z);
            let h = 0.26 * (1.0 - (0.64 - p.x) / 0.3).powf(0.8);
            if p.y > h {
                continue;
            }
            Vec3::new(p.x, p.y.max(r), p.z)
        } else {
            let q = Vec3::new(0.22 + 0.3 * p.x, 0.24 + 0.2 * p.y, 0.12 + 0.4 * p.z);
            q + Vec3::new(0.15 * (q.y - 0.34), 0.0, 0.0)
        };
        let kind = if rng.next() < 0.04 {
            Kind::Dust
        } else {
            Kind::Grain
        };
        let radius = if kind == Kind::Dust { r * 0.63 } else { r };
        spheres.push(Sphere {
            center,
            radius,
            kind,
            id,
        });
    }
    // A plume of smog rising from the impact, a sum of blobs.
    let mut smog = Volume::<f32>::new(n, dx);
    let blobs: Vec<(Vec3, f32, f32)> = (0..40)
        .map(|_| {
            let c = Vec3::new(
                0.35 + 0.27 * rng.next(),
                0.05 + 0.45 * rng.next(),
                0.1 + 0.45 * rng.next(),
            );
            (c, 0.03 + 0.06 * rng.next(), 0.01 + 0.05 * rng.next())
        })
        .collect();
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let p = (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * dx;
                let rho: f32 = blobs
                    .iter()
                    .map(|(c, s, a)| a * (-(p - *c).length_squared() / (s * s)).exp())
                    .sum();
                let at = smog.index(i, j, k);
                smog.data[at] = rho;
            }
        }
    }
    let frame = Frame {
        spheres,
        smog: Some(smog),
        time: 0.0,
    };
    let collider = Shape::Box {
        min: Vec3::new(0.02, 0.0, 0.44),
        max: Vec3::new(0.14, 0.1, 0.6),
    };
    let t = Instant::now();
    let stage = Stage::new(
        n,
        dx,
        &[Collider::fixed(collider, 0.5)],
        None,
        Options::default(),
    );
    let setup = t.elapsed().as_secs_f64() * 1e3;
    let mut times = Vec::new();
    let mut img = None;
    for _ in 0..repeats {
        let t = Instant::now();
        let (picture, passes) = stage.render_timed(&frame);
        times.push(t.elapsed().as_secs_f64() * 1e3);
        println!("{passes:.1?}");
        img = Some(picture);
    }
    times.sort_by(f64::total_cmp);
    let without = {
        let bare = Frame {
            smog: None,
            ..frame.clone()
        };
        let mut v: Vec<f64> = (0..repeats)
            .map(|_| {
                let t = Instant::now();
                let img = stage.render(&bare);
                let ms = t.elapsed().as_secs_f64() * 1e3;
                let _ = img.write_png(&std::path::Path::new(&out).with_extension("nosmog.png"));
                ms
            })
            .collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!(
        "{} particles, 64^3 smog, 960x540, {} threads: median {:.0} ms a frame (min {:.0}, max {:.0}); without smog {:.0} ms; stage set-up {:.0} ms once",
        frame.spheres.len(),
        rayon::current_num_threads(),
        times[times.len() / 2],
        times[0],
        times[times.len() - 1],
        without,
        setup
    );
    if let Some(img) = img {
        img.write_png(std::path::Path::new(&out))
            .expect("write the picture");
    }
}
