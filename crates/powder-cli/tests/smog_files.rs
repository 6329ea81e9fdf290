//! The mass ledger checked against the files a run writes: particle masses in the PLY,
//! density times cell volume in the NPY, and what `stats.jsonl` says was dissipated or
//! left, add up to the initial mass every frame.

use std::path::PathBuf;
use std::process::Command;

const SCENE: &str = r#"
seed = 3
[domain]
resolution = [16, 16, 16]
cell_size = 0.02
[time]
frames = 6
[transition]
u_max = 1.0
u_rel = 0.2
[[body]]
kind = "grain"
shape = { type = "sphere", center = [0.16, 0.2, 0.16], radius = 0.06 }
velocity = [3.0, 1.0, 0.0]
"#;

#[test]
fn ledger_matches_the_written_files() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("smog_files");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let scene = dir.join("throw.toml");
    std::fs::write(&scene, SCENE).unwrap();
    let out = dir.join("out");
    let status = Command::new(env!("CARGO_BIN_EXE_powder"))
        .args([
            "run",
            scene.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ])
        .status()
        .unwrap();
    assert!(status.success());
    let stats = std::fs::read_to_string(out.join("stats.jsonl")).unwrap();
    let dx3 = 0.02f64.powi(3);
    let mut smog_seen = false;
    for (f, line) in stats.lines().enumerate() {
        let frame = f as u32 + 1;
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let ply = powder_io::read_ply(&out.join(format!("particles/{frame:04}.ply"))).unwrap();
        let particles: f64 = ply.particles.m.iter().map(|&m| m as f64).sum();
        let (dims, rho) =
            powder_io::read_npy_f32(&out.join(format!("smog/{frame:04}.npy"))).unwrap();
        assert_eq!(dims, [16, 16, 16]);
        assert!(out.join(format!("smog/{frame:04}.vdb")).is_file());
        assert!(
            rho.iter().all(|&r| r >= 0.0),
            "negative density in frame {frame}"
        );
        let smog: f64 = rho.iter().map(|&r| r as f64).sum::<f64>() * dx3;
        smog_seen |= smog > 0.0;
        let mass = &v["mass"];
        let total = particles
            + smog
            + mass["dissipated"].as_f64().unwrap()
            + mass["outflow"].as_f64().unwrap();
        let initial = mass["initial"].as_f64().unwrap();
        println!("frame {frame}: particles {particles:.6} + smog {smog:.6} + gone = {total:.9} of {initial:.9}");
        // The files hold f32: agreement to f32 rounding.
        assert!(
            (total - initial).abs() < 1e-6 * initial,
            "frame {frame}: {total} vs {initial}"
        );
    }
    assert!(smog_seen, "the scene must make smog");
}
