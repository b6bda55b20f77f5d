//! Running dm_control through the project's Python environment for the parity tests.
//!
//! The interpreter is `BPPO_PYTHON` (set by `cargo xtask test`) or, failing that, the checkout's
//! `.venv/bin/python`. A missing interpreter is a test **failure** with instructions, never a skip.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use ndarray::{Array1, Array2};
use ndarray_npy::read_npy;

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

pub fn python() -> PathBuf {
    let python =
        std::env::var_os("BPPO_PYTHON").map(PathBuf::from).unwrap_or_else(|| repo_root().join(".venv/bin/python"));
    assert!(
        python.exists(),
        "the dm_control parity tests need the project's Python environment: {} does not exist; \
         run `cargo xtask setup` (or `cargo xtask test`), or set BPPO_PYTHON",
        python.display()
    );
    python
}

/// Runs `crates/bench/python/dm_control_dump.py ARGS...`, panicking with its stderr on failure.
pub fn dm_control_dump(args: &[&str]) {
    let script = repo_root().join("crates/bench/python/dm_control_dump.py");
    let out = Command::new(python())
        .arg(&script)
        .args(args)
        .env("MUJOCO_GL", "disable")
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", script.display()));
    assert!(
        out.status.success(),
        "{} {:?} failed ({}):\n{}",
        script.display(),
        args,
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

pub fn npy1(dir: &Path, name: &str) -> Array1<f64> {
    read_npy(dir.join(format!("{name}.npy"))).unwrap_or_else(|e| panic!("{name}.npy: {e}"))
}

pub fn npy2(dir: &Path, name: &str) -> Array2<f64> {
    read_npy(dir.join(format!("{name}.npy"))).unwrap_or_else(|e| panic!("{name}.npy: {e}"))
}
