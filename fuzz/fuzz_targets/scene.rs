//! Arbitrary bytes as a scene file: parsing and checking must never panic, and a scene
//! that passes must fill its bodies and give an estimate within the memory limit it was
//! read under. The file is named as if in scenes/, so the seeds' mesh paths resolve.
#![no_main]

use libfuzzer_sys::fuzz_target;
use powder_scene::Scene;

/// Memory limit for fuzzed scenes: the checks must refuse what exceeds it before
/// allocating, so the fuzzer's own RSS limit catches an estimate that lies.
const LIMIT: u64 = 64 << 20;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let scene = match Scene::from_str_within(text, "scenes/fuzz.toml", LIMIT) {
        Ok(s) => s,
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.starts_with("scenes/fuzz.toml:"), "{msg}");
            assert!(!msg.contains('\n'), "{msg}");
            return;
        }
    };
    let particles = scene.particles();
    let e = scene.estimate(particles.len());
    assert!(e.memory_bytes <= LIMIT, "{e:?}");
    assert!(particles.x.iter().all(|x| x.is_finite()));
    assert!(particles.v.iter().all(|v| v.is_finite()), "velocities not finite");
    assert!(particles.m.iter().all(|&m| m > 0.0 && m.is_finite()));
    // The resolved scene reads back as itself.
    let back = Scene::from_str_within(&scene.resolved_toml(), "scenes/fuzz.toml", LIMIT)
        .unwrap_or_else(|e| panic!("resolved scene does not read back: {e}"));
    assert_eq!(back, scene);
});
