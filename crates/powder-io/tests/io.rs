use powder::{FrameReport, Kind, Ledger, Particles, StageTimes, Vec3};
use powder_io::{read_ply, write_atomic, write_ply, FrameStats, OutputDir, StatsWriter};
use std::path::{Path, PathBuf};

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("powder-io-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn sample() -> Particles {
    let mut p = Particles::default();
    p.push(
        Vec3::new(0.1, 0.2, 0.3),
        Vec3::new(-1.0, 0.5, 2.25),
        2e-6,
        Kind::Grain,
        0,
    );
    p.push(
        Vec3::new(0.4, 1e-7, 0.6),
        Vec3::new(0.0, -9.81, 0.0),
        1e-6,
        Kind::Dust,
        7,
    );
    p.push(
        Vec3::new(f32::MAX, -0.0, 3.5),
        Vec3::ZERO,
        16e-6,
        Kind::Grain,
        u32::MAX,
    );
    p
}

#[test]
fn ply_header_is_exact() {
    let dir = scratch("header");
    let path = dir.join("0001.ply");
    write_ply(&path, &sample(), 2e-6, 0.0025).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let header = "ply\n\
        format binary_little_endian 1.0\n\
        comment powder particles: kind 0 grain, 1 dust; SI units, y up\n\
        element vertex 3\n\
        property float x\n\
        property float y\n\
        property float z\n\
        property float vx\n\
        property float vy\n\
        property float vz\n\
        property float mass\n\
        property float radius\n\
        property uchar kind\n\
        property uint id\n\
        end_header\n";
    assert_eq!(&bytes[..header.len()], header.as_bytes());
    assert_eq!(bytes.len(), header.len() + 3 * 37);
    // The first record, byte by byte: x is 0.1f32 little-endian.
    assert_eq!(
        &bytes[header.len()..header.len() + 4],
        &0.1f32.to_le_bytes()
    );
    assert_eq!(bytes[header.len() + 32], 0);
}

#[test]
fn ply_round_trip_is_exact() {
    let dir = scratch("round-trip");
    let path = dir.join("0001.ply");
    let p = sample();
    let (gm, gr) = (2e-6f32, 0.0025f32);
    write_ply(&path, &p, gm, gr).unwrap();
    let back = read_ply(&path).unwrap();
    assert_eq!(back.particles.x, p.x);
    assert_eq!(back.particles.v, p.v);
    assert_eq!(back.particles.m, p.m);
    assert_eq!(back.particles.kind, p.kind);
    assert_eq!(back.particles.id, p.id);
    let want: Vec<f32> = p.m.iter().map(|m| gr * (m / gm).cbrt()).collect();
    assert_eq!(back.radius, want);
    assert_eq!(back.radius[0], gr);
    assert!((back.radius[2] - 2.0 * gr).abs() < 1e-9);
    // An empty frame is a valid file too.
    write_ply(&path, &Particles::default(), gm, gr).unwrap();
    assert!(read_ply(&path).unwrap().particles.is_empty());
}

#[test]
fn atomic_write_leaves_no_temporaries() {
    let dir = scratch("no-temps");
    let path = dir.join("a.bin");
    write_atomic(&path, b"first").unwrap();
    write_atomic(&path, b"second").unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), b"second");
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["a.bin".to_string()]);
    // A failing writer leaves the old file and no temporary.
    let err = powder_io::write_atomic_with(&path, |w| {
        w.write_all(b"partial")?;
        Err(std::io::Error::other("disk full"))
    })
    .unwrap_err();
    assert!(err.to_string().contains("a.bin"), "{err}");
    assert_eq!(std::fs::read(&path).unwrap(), b"second");
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
    // A folder that does not exist is a clear error naming the path.
    let err = write_atomic(&dir.join("missing/x.bin"), b"x").unwrap_err();
    assert!(err.to_string().contains("missing"), "{err}");
}

#[test]
fn a_reader_never_sees_a_partial_file() {
    let dir = scratch("no-partial");
    let path = dir.join("big.bin");
    let size = 1 << 20;
    write_atomic(&path, &vec![b'a'; size]).unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let reader = {
        let (path, stop) = (path.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut reads = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let b = std::fs::read(&path).unwrap();
                assert_eq!(b.len(), size, "partial file seen");
                assert!(b.iter().all(|&c| c == b[0]), "mixed file seen");
                reads += 1;
            }
            reads
        })
    };
    for i in 0..40 {
        let c = if i % 2 == 0 { b'b' } else { b'a' };
        write_atomic(&path, &vec![c; size]).unwrap();
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    assert!(reader.join().unwrap() > 0);
}

#[test]
fn a_stats_line_is_json_with_every_key() {
    let dir = scratch("stats");
    let path = dir.join("stats.jsonl");
    let p = sample();
    let ledger = Ledger::new(&p);
    let report = FrameReport {
        frame: 1,
        time: 1.0 / 30.0,
        substeps: 4,
        pressure_iterations: 40,
        pressure_iterations_max: 12,
        pressure_residual: 1e-7,
        pressure_unconverged: 0,
        rigid_groups: 2,
        cfl_violations: 0,
        stage_ms: StageTimes {
            p2g: 8.0,
            total: 20.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let mut w = StatsWriter::create(&path).unwrap();
    w.append(&FrameStats::new(&report, &p, &ledger)).unwrap();
    w.append(&FrameStats::new(
        &FrameReport {
            frame: 2,
            ..report.clone()
        },
        &p,
        &ledger,
    ))
    .unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 2);
    let v: serde_json::Value = serde_json::from_str(lines[0]).unwrap();
    for key in [
        "frame",
        "time",
        "substeps",
        "grains",
        "dust",
        "particles",
        "mass",
        "momentum",
        "pressure",
        "rigid_groups",
        "cfl_violations",
        "ms",
        "ms_per_substep",
    ] {
        assert!(v.get(key).is_some(), "`{key}` missing: {v}");
    }
    for key in [
        "grains",
        "dust",
        "smog",
        "dissipated",
        "outflow",
        "total",
        "initial",
    ] {
        assert!(v["mass"][key].is_f64(), "mass.{key} missing: {v}");
    }
    for key in ["iterations", "iterations_max", "residual", "unconverged"] {
        assert!(
            v["pressure"].get(key).is_some(),
            "pressure.{key} missing: {v}"
        );
    }
    for key in [
        "advect", "forces", "sort", "p2g", "label", "pressure", "granular", "g2p", "total",
    ] {
        assert!(v["ms"][key].is_f64(), "ms.{key} missing: {v}");
        assert!(
            v["ms_per_substep"][key].is_f64(),
            "ms_per_substep.{key} missing: {v}"
        );
    }
    assert_eq!(v["frame"], 1);
    assert_eq!(v["grains"], 2);
    assert_eq!(v["dust"], 1);
    assert_eq!(v["particles"], 3);
    assert_eq!(v["momentum"].as_array().unwrap().len(), 3);
    assert_eq!(v["ms_per_substep"]["p2g"], 2.0);
    assert_eq!(v["mass"]["total"], v["mass"]["initial"]);
    let v2: serde_json::Value = serde_json::from_str(lines[1]).unwrap();
    assert_eq!(v2["frame"], 2);
}

#[test]
fn output_dir_names_frames_from_one_and_clears_stale_ones() {
    let dir = scratch("layout");
    let out = OutputDir::create(&dir.join("run")).unwrap();
    assert_eq!(out.particles_path(1), dir.join("run/particles/0001.ply"));
    assert_eq!(powder_io::frame_name(12345), "12345");
    for f in 1..=5 {
        write_ply(&out.particles_path(f), &sample(), 1.0, 1.0).unwrap();
    }
    std::fs::write(out.particles_dir().join("notes.ply"), b"mine").unwrap();
    out.remove_frames_after(3).unwrap();
    let mut names: Vec<String> = std::fs::read_dir(out.particles_dir())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["0001.ply", "0002.ply", "0003.ply", "notes.ply"]);
    // A path below a regular file cannot be created, and the error names it.
    std::fs::write(dir.join("file"), b"").unwrap();
    let err = OutputDir::create(&dir.join("file/run")).unwrap_err();
    assert!(err.to_string().contains("file/run"), "{err}");
}

#[test]
fn stats_resume_keeps_the_checkpointed_lines() {
    let dir = scratch("stats-resume");
    let path = dir.join("stats.jsonl");
    let line = |f: u32| {
        let report = FrameReport {
            frame: f,
            ..Default::default()
        };
        FrameStats::new(&report, &sample(), &Ledger::new(&sample()))
    };
    let mut w = StatsWriter::create(&path).unwrap();
    for f in 1..=4 {
        w.append(&line(f)).unwrap();
    }
    drop(w);
    let full = std::fs::read_to_string(&path).unwrap();
    // A killed run may also leave part of a line.
    std::fs::write(&path, format!("{full}{{\"frame\":5,")).unwrap();
    let mut w = StatsWriter::resume(&path, 2).unwrap();
    w.append(&line(3)).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let first: String = full.lines().take(3).map(|l| format!("{l}\n")).collect();
    assert_eq!(text, first);
    // Fewer lines than the checkpoint's frames: nothing to continue from.
    let err = StatsWriter::resume(&path, 7).err().expect("refused");
    assert!(err.to_string().contains("stats.jsonl"), "{err}");
    assert!(err.to_string().contains("frame 7"), "{err}");
    assert_eq!(std::fs::read_to_string(&path).unwrap(), first);
}

#[test]
fn temporaries_of_a_killed_run_are_removed() {
    let dir = scratch("temporaries");
    let out = OutputDir::create(&dir.join("run")).unwrap();
    let left = [
        out.root.join(".checkpoint.bin.4242.0.tmp"),
        out.particles_dir().join(".0003.ply.17.5.tmp"),
    ];
    let kept = [
        out.root.join("notes.tmp"),
        out.root.join(".hidden.tmp"),
        out.particles_dir().join("0001.ply"),
    ];
    for p in left.iter().chain(&kept) {
        std::fs::write(p, b"x").unwrap();
    }
    out.remove_temporaries().unwrap();
    assert!(left.iter().all(|p| !p.exists()));
    assert!(kept.iter().all(|p| p.exists()));
    assert_eq!(out.checkpoint_path(), dir.join("run/checkpoint.bin"));
}

/// Frames sent to the publisher go in place in order, each with its stats line and then
/// its checkpoint. A frame that cannot be put in place stops it: the error says what was
/// in place before, and neither that frame's other files nor a later frame appear.
#[test]
fn the_publisher_puts_frames_in_place_in_order_and_stops_at_a_failure() {
    use powder_io::{write_temporary, FrameOutput, Published, Publisher};
    let dir = scratch("publish");
    let out = OutputDir::create(&dir).unwrap();
    let line = |f: u32| {
        let report = FrameReport {
            frame: f,
            ..Default::default()
        };
        FrameStats::new(&report, &sample(), &Ledger::new(&sample()))
    };
    let file = |path: &Path, text: String| {
        write_temporary(path, |w| w.write_all(text.as_bytes())).unwrap()
    };
    let frame = |f: u32, checkpoint: bool| FrameOutput {
        frame: f,
        files: vec![file(&out.particles_path(f), format!("frame {f}"))],
        stats: line(f),
        checkpoint: checkpoint.then(|| file(&out.checkpoint_path(), format!("at {f}"))),
    };
    let stats = StatsWriter::create(&out.stats_path()).unwrap();
    let mut p = Publisher::new(stats, Published::default(), 1).unwrap();
    for f in 1..=4 {
        p.send(frame(f, f % 2 == 0)).unwrap();
    }
    let done = p.flush().unwrap();
    assert_eq!(
        done,
        Published {
            frames: 4,
            checkpoint: Some(4)
        }
    );
    for f in 1..=4 {
        let text = std::fs::read_to_string(out.particles_path(f)).unwrap();
        assert_eq!(text, format!("frame {f}"));
    }
    assert_eq!(
        std::fs::read_to_string(out.checkpoint_path()).unwrap(),
        "at 4"
    );
    let stats = std::fs::read_to_string(out.stats_path()).unwrap();
    assert_eq!(stats.lines().count(), 4);

    // Frame 5's file cannot replace the folder in its place.
    std::fs::create_dir_all(out.particles_path(5).join("in-the-way")).unwrap();
    p.send(frame(5, true)).unwrap();
    let late = frame(6, true);
    let err = match p.send(late) {
        Err(e) => e,
        Ok(()) => p.flush().expect_err("frame 5 cannot be put in place"),
    };
    assert!(err.error.to_string().contains("0005.ply"), "{}", err.error);
    assert_eq!(
        err.published,
        Published {
            frames: 4,
            checkpoint: Some(4)
        }
    );
    drop(p);
    assert!(!out.particles_path(6).exists());
    assert_eq!(
        std::fs::read_to_string(out.checkpoint_path()).unwrap(),
        "at 4"
    );
    assert_eq!(std::fs::read_to_string(out.stats_path()).unwrap(), stats);
    let left: Vec<_> = [out.root.clone(), out.particles_dir()]
        .iter()
        .flat_map(|d| std::fs::read_dir(d).unwrap().flatten())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .map(|e| e.path())
        .collect();
    assert!(left.is_empty(), "{left:?}");
}
