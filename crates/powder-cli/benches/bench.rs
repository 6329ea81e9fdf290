//! `cargo bench -p powder-cli [-- ARGS]`: runs `powder bench ARGS` (`--quick` without any).

use std::process::{exit, Command};

fn main() {
    // cargo adds `--bench`; the rest is for `powder bench`.
    let mut args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    if args.is_empty() {
        args.push("--quick".into());
    }
    let status = Command::new(env!("CARGO_BIN_EXE_powder"))
        .arg("bench")
        .args(&args)
        .status()
        .unwrap_or_else(|e| {
            eprintln!("cannot run powder: {e}");
            exit(1)
        });
    exit(status.code().unwrap_or(1));
}
