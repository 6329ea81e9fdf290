//! Soak: a small closed scene (16^3 cells of 2.5 cm) kept busy (a paddle, a vortex, an explosion every few
//! seconds) with splits and smog on, for 2,000 frames. Every 50 frames: the mass ledger is
//! exact, every particle is inside the domain, and resident memory does not grow beyond
//! what the particle count explains.
//!
//! Ignored (minutes): `cargo test --release -p powder --test soak -- --ignored --nocapture`.
//! `SOAK_FRAMES=N` runs N frames instead.
mod common;
use common::*;
use powder::forces::{Explosion, Wind, WindField};
use powder::solids::Motion;
use powder::{Collider, Shape, Vec3};

/// Resident memory of this process, KiB (Linux's VmRSS).
fn rss_kib() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        .unwrap_or(0)
}

#[test]
#[ignore = "minutes: run by hand or with --ignored"]
fn two_thousand_busy_frames_keep_mass_memory_and_particles() {
    let frames: u32 = std::env::var("SOAK_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2000);
    let dx = 0.025;
    let mut p = params([16, 16, 16], dx);
    let size = p.domain.size();
    assert!(p.smog.enabled && p.transition.enabled && p.transition.split);
    // A vortex that keeps stirring, and an explosion every 4 s from the floor's centre.
    p.winds.push(Wind {
        field: WindField::Vortex {
            centre: size * 0.5,
            axis: Vec3::Y,
            radius: 0.1,
            tangential: 2.0,
            inward: 0.5,
            upward: 1.0,
        },
        start: 0.0,
        end: f32::INFINITY,
        drag: 2.0,
    });
    let seconds = frames as f32 / p.time.fps;
    let mut t = 1.0;
    while t < seconds {
        p.explosions.push(Explosion {
            centre: Vec3::new(size.x * 0.5, 0.02, size.z * 0.5),
            time: t,
            strength: 5.0,
            radius: 0.2,
        });
        t += 4.0;
    }
    let sand = grains(
        &p,
        Shape::Box {
            min: Vec3::new(0.04, 0.02, 0.04),
            max: Vec3::new(0.36, 0.14, 0.36),
        },
        // Below u_max: the grains split where the paddle and the explosions hit them.
        Vec3::new(2.0, 0.0, 0.5),
        Vec3::ZERO,
        7,
    );
    // A paddle that sweeps through the pile, and a fixed post.
    let paddle = Collider {
        shape: Shape::Box {
            min: Vec3::new(0.17, 0.0, 0.05),
            max: Vec3::new(0.23, 0.12, 0.35),
        },
        friction: 0.5,
        motion: Motion::Oscillating {
            axis: Vec3::X,
            amplitude: 0.1,
            period: 2.0,
            start: 0.0,
        },
    };
    let post = Collider::fixed(
        Shape::Cylinder {
            base: Vec3::new(0.3, 0.0, 0.3),
            radius: 0.03,
            height: 0.3,
        },
        0.5,
    );
    let mut s = sim(p, vec![paddle, post], sand);
    let n0 = s.particles.len();
    println!("soak: {frames} frames, 16^3 cells, {n0} grains at the start");
    println!(" frame  particles (dust)   smog kg     ledger err  RSS MiB  escapes  s");
    let start = std::time::Instant::now();
    let mut rss = Vec::new();
    let mut worst_error = 0.0f64;
    let mut most = n0;
    for f in 1..=frames {
        let r = s.step_frame();
        assert!(r.failure.is_none(), "frame {f}: {:?}", r.failure);
        most = most.max(s.particles.len());
        if f % 50 == 0 || f == frames {
            let err = s.ledger.relative_error();
            worst_error = worst_error.max(err);
            let escapes = s
                .particles
                .x
                .iter()
                .filter(|x| !(x.cmpge(Vec3::ZERO).all() && x.cmple(size).all()))
                .count();
            let dust = s
                .particles
                .kind
                .iter()
                .filter(|k| **k == powder::Kind::Dust)
                .count();
            let kib = rss_kib();
            println!(
                "{f:6}  {:9} ({dust:6})  {:10.3e}  {err:10.2e}  {:7.1}  {escapes:7}  {:.0}",
                s.particles.len(),
                s.smog.mass(),
                kib as f64 / 1024.0,
                start.elapsed().as_secs_f64()
            );
            assert!(err < 1e-9, "frame {f}: ledger error {err:e}");
            assert_eq!(escapes, 0, "frame {f}: particles outside the domain");
            assert!(s.is_finite(), "frame {f}: NaN or inf in the state");
            rss.push((f, kib, most));
        }
    }
    // Memory: after the first quarter (allocations settle), RSS may grow only with the
    // most particles held so far (about 240 B each, twice for vectors that doubled) plus
    // slack for the allocator.
    let settled = rss.len() / 4;
    let (f0, base, n_base) = rss[settled];
    let last = rss.last().copied().unwrap();
    let allowed =
        |most: usize| base + (most.saturating_sub(n_base) as u64 * 480) / 1024 + 16 * 1024;
    println!(
        "soak: worst ledger error {worst_error:.2e}; RSS {:.1} MiB at frame {f0}, {:.1} MiB at frame {} (allowed {:.1}); most particles {most}",
        base as f64 / 1024.0,
        last.1 as f64 / 1024.0,
        last.0,
        allowed(last.2) as f64 / 1024.0
    );
    for &(f, kib, most) in &rss[settled..] {
        let limit = allowed(most);
        assert!(kib <= limit, "frame {f}: RSS {kib} KiB, above {limit} KiB");
    }
}
