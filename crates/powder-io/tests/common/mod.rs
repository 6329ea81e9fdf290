//! Shared by the smog file tests: scratch folders and finding a Python that has a module.

#![allow(dead_code)] // each test binary uses part of this

use std::path::{Path, PathBuf};
use std::process::Command;

pub fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("powder-io-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A Python interpreter that can `import` one of `modules` (Debian's own first: its
/// packages install there, not into a pyenv or venv Python on PATH), with the module found.
pub fn python_with(modules: &[&str]) -> Option<(String, String)> {
    for py in ["/usr/bin/python3", "python3"] {
        for m in modules {
            let ok = Command::new(py)
                .args(["-c", &format!("import {m}")])
                .output()
                .is_ok_and(|o| o.status.success());
            if ok {
                return Some((py.to_string(), m.to_string()));
            }
        }
    }
    None
}

/// A reader the test needs is missing: fail in CI (which installs it), else say so loudly.
pub fn missing(what: &str) {
    let msg = format!("{what} is not installed; .ci/run installs it (see there)");
    if std::env::var_os("CI").is_some() {
        panic!("{msg}");
    }
    eprintln!("\n********\nSKIPPED: {msg}\n********\n");
}

/// Runs `py` on `script` with `args`; panics with its output when it fails.
pub fn run_python(py: &str, script: &str, args: &[String], env: &[(&str, &str)]) -> String {
    let out = Command::new(py)
        .arg("-c")
        .arg(script)
        .args(args)
        .envs(env.iter().copied())
        .output()
        .unwrap_or_else(|e| panic!("cannot run {py}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{py} failed ({}):\n{stderr}\n{stdout}",
        out.status
    );
    stdout
}

/// A deterministic value in [0, 1) from a voxel index and a seed.
pub fn hash01(n: u64, seed: u64) -> f32 {
    let mut h = n.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ seed;
    h ^= h >> 31;
    h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h ^= h >> 29;
    (h >> 40) as f32 / (1u64 << 24) as f32
}
