//! A checkpoint holds the whole dynamic state: a fresh `Simulation` restored from one
//! steps on to the same bits as the run it was taken from, mid-frame too.
mod common;
use common::*;
use powder::checkpoint::hash64;
use powder::forces::{Emitter, Wind, WindField};
use powder::solids::Motion;
use powder::{step, CheckpointError, Collider, Particles, Shape, Simulation, Vec3};

/// 16^3 cells: a ball thrown at a wall (smog and dust come off it), a wind blowing, an
/// emitter running and (`paddle`) a collider moving, so that every saved field matters (each one left out of the restore
/// fails the first test).
fn scene() -> (powder::Params, Particles) {
    let mut p = params([16, 16, 16], 0.02);
    p.seed = 5;
    // Loose enough that a solve's warm start shows in the f32 pressure it leaves.
    p.solver.pressure_tolerance = 1e-4;
    p.transition.u_max = 1.0;
    p.transition.u_rel = 0.2;
    p.winds.push(Wind {
        field: WindField::Uniform {
            velocity: Vec3::new(0.0, 0.0, 0.5),
        },
        start: 0.0,
        end: 10.0,
        drag: 2.0,
    });
    p.emitters.push(Emitter {
        shape: Shape::Box {
            min: Vec3::new(0.04, 0.24, 0.04),
            max: Vec3::new(0.08, 0.28, 0.08),
        },
        velocity: Vec3::new(0.0, -0.5, 0.0),
        rate: 0.5,
        start: 0.0,
        end: 10.0,
    });
    let ball = Shape::Sphere {
        center: Vec3::new(0.14, 0.2, 0.16),
        radius: 0.07,
    };
    let parts = grains(&p, ball, Vec3::new(3.0, 1.0, 0.0), Vec3::ZERO, 5);
    (p, parts)
}

/// A paddle moving through the floor of the box: solids are rasterised again each substep.
fn paddle() -> Vec<Collider> {
    vec![Collider {
        shape: Shape::Box {
            min: Vec3::new(0.2, 0.0, 0.04),
            max: Vec3::new(0.24, 0.06, 0.28),
        },
        friction: 0.5,
        motion: Motion::Oscillating {
            axis: Vec3::X,
            amplitude: 0.04,
            period: 0.2,
            start: 0.0,
        },
    }]
}

fn fresh() -> Simulation {
    let (p, parts) = scene();
    sim(p, paddle(), parts)
}

/// The state's bits, including what a checkpoint leaves out and the next step rebuilds.
fn bits(s: &Simulation) -> Vec<u8> {
    let mut b = s.checkpoint(0);
    for f in s.grid.vel.iter().chain(&s.grid.mass) {
        b.extend(f.data.iter().flat_map(|x| x.to_bits().to_le_bytes()));
    }
    b
}

#[test]
fn restored_state_steps_to_the_same_bits() {
    let hash = hash64(b"the scene");
    let mut a = fresh();
    for _ in 0..3 {
        a.step_frame();
    }
    // Three substeps into frame 4, so the clock is mid-frame.
    let dt = 1.0 / (8.0 * a.params.time.fps as f64);
    for _ in 0..3 {
        step::substep(&mut a, dt as f32);
        a.time += dt;
    }
    assert!(a.ledger.smog > 0.0, "the test needs smog at the checkpoint");
    assert!(!a.emitter_credit.is_empty());
    let saved = a.checkpoint(hash);

    for _ in 0..3 {
        a.step_frame();
    }
    // A fresh run with other particles: all of them are replaced.
    let (p, _) = scene();
    let mut b = sim(p, paddle(), Particles::default());
    let header = b.restore_checkpoint(&saved, hash).expect("restores");
    assert_eq!(header.frame, 3);
    let mut reports = Vec::new();
    for _ in 0..3 {
        reports.push(b.step_frame());
    }
    assert!(
        reports
            .iter()
            .any(|r| r.to_smog + r.condensed + r.splits > 0),
        "the frames after the checkpoint must have transitions"
    );
    assert_eq!(b.frame, a.frame);
    assert_eq!(b.ledger, a.ledger);
    assert!(
        bits(&a) == bits(&b),
        "restored run differs from the original"
    );
}

#[test]
fn bad_checkpoints_are_refused_and_change_nothing() {
    let hash = hash64(b"the scene");
    let mut a = fresh();
    a.step_frame();
    let good = a.checkpoint(hash);
    let mut b = fresh();
    let before = bits(&b);

    let refuse = |b: &mut Simulation, bytes: &[u8], h: u64| {
        let e = b.restore_checkpoint(bytes, h).expect_err("must be refused");
        assert!(bits(b) == before, "a refused checkpoint changed the state");
        e
    };
    assert!(matches!(
        refuse(&mut b, &good, hash ^ 1),
        CheckpointError::SceneChanged { .. }
    ));
    assert!(matches!(
        refuse(&mut b, b"hello", hash),
        CheckpointError::NotACheckpoint
    ));
    let mut flipped = good.clone();
    flipped[good.len() / 2] ^= 0x10;
    assert!(matches!(
        refuse(&mut b, &flipped, hash),
        CheckpointError::Corrupt
    ));
    let cut = &good[..good.len() - 100];
    assert!(matches!(
        refuse(&mut b, cut, hash),
        CheckpointError::Corrupt | CheckpointError::Truncated { .. }
    ));
    let mut newer = good.clone();
    newer[8] = 99;
    assert!(matches!(
        refuse(&mut b, &newer, hash),
        CheckpointError::Version { found: 99 }
    ));
    // Another grid size.
    let (mut p, parts) = scene();
    p.domain.resolution = [16, 16, 12];
    let mut other = sim(p, Vec::new(), parts);
    let e = other
        .restore_checkpoint(&good, hash)
        .expect_err("other grid");
    assert!(e.to_string().contains("[16, 16, 16]"), "{e}");

    b.restore_checkpoint(&good, hash)
        .expect("the good one restores");
    assert!(b.checkpoint(hash) == good);
}

/// Streamed both ways through a source and a sink that move a few bytes per call, the
/// checkpoint is the same bytes and restores to the same state.
#[test]
fn checkpoint_streams_in_small_pieces() {
    struct Trickle<T>(T, usize);
    impl<T: std::io::Write> std::io::Write for Trickle<T> {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.write(&b[..b.len().min(self.1)])
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    impl<T: std::io::Read> std::io::Read for Trickle<T> {
        fn read(&mut self, b: &mut [u8]) -> std::io::Result<usize> {
            let n = b.len().min(self.1);
            self.0.read(&mut b[..n])
        }
    }
    let hash = hash64(b"the scene");
    let mut a = fresh();
    a.step_frame();
    let good = a.checkpoint(hash);
    assert_eq!(good.len(), a.checkpoint_len());
    let mut sink = Trickle(Vec::new(), 7);
    a.write_checkpoint(hash, &mut sink).unwrap();
    assert!(sink.0 == good);
    let mut b = fresh();
    let len = good.len() as u64;
    b.restore_checkpoint_from(&mut Trickle(&good[..], 5), len, hash)
        .expect("restores");
    assert!(b.checkpoint(hash) == good);
    // A source shorter than its stated length is cut short, not read past.
    let e = fresh()
        .restore_checkpoint_from(&mut &good[..good.len() - 3], len, hash)
        .expect_err("short source");
    assert!(matches!(e, CheckpointError::Truncated { .. }), "{e}");
}
