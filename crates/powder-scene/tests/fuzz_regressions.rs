//! Inputs the fuzzer (fuzz/, `cargo +nightly fuzz run scene`) found, read as it reads
//! them: as `scenes/fuzz.toml` (so mesh paths resolve in scenes/) under a 256 MiB limit.

use powder_scene::Scene;
use std::path::Path;

const LIMIT: u64 = 256 << 20;

fn read(name: &str) -> Result<Scene, powder_scene::SceneError> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(dir.join("tests/fuzz").join(name)).unwrap();
    let file = dir.join("../../scenes/fuzz.toml");
    Scene::from_str_within(&text, &file.display().to_string(), LIMIT)
}

/// interaction2 at 32 x 32 x 16 cells with its torus scaled by 1.12 instead of 0.12: a
/// mesh 2.7 m across in a 1 m box. Its distance field had 1.8M samples (over a minute in
/// the fuzzer, 5 s in release); now it is sampled over the domain only.
#[test]
fn a_torus_scaled_far_past_the_domain_is_sampled_over_the_domain_only() {
    let s = read("slow-torus-scaled-up.toml").unwrap_or_else(|e| panic!("{e}"));
    let e = s.estimate(0);
    // (1 m / 1.5625 cm + 7)^2 x (0.5 m / 1.5625 cm + 7) samples at most.
    assert!(e.mesh_samples <= 71 * 71 * 39, "{}", e.mesh_samples);
    assert!(e.mesh_samples > 0);
}

/// interaction2's torus scaled by 5.12 around the default 64 cm domain: the domain lies
/// in the torus's hole, metres from every triangle. The 2.5M samples over the domain each
/// search most of the 512 triangles for the nearest one: 15 s in release (35 s in the
/// fuzzer). Correct but slow; ignored until `MeshSdf` samples far from the surface more
/// cheaply (a narrow band).
#[test]
#[ignore = "15 s: a mesh far from the domain is sampled at full cost"]
fn a_torus_around_the_domain_is_read() {
    let t = std::time::Instant::now();
    let err = read("slow-torus-far-from-domain.toml").unwrap_err();
    assert!(
        err.to_string()
            .contains("emitter shape is outside the domain"),
        "{err}"
    );
    println!("{:.1} s", t.elapsed().as_secs_f64());
}
