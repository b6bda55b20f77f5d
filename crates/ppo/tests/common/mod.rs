//! What the tests against Python references share: the interpreter, one run of a reference script
//! over many inputs, and the comparisons. Each test uses part of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// `BPPO_PYTHON`, else the checkout's `.venv`.
pub fn python() -> PathBuf {
    std::env::var_os("BPPO_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python"))
}

/// Runs `tools/SCRIPT [MODE..] IN OUT [IN OUT ..]` once for every input (one Python start for all
/// cases) and returns the outputs in order.
pub fn run_reference(script: &str, mode: &[&str], inputs: &[(String, &Value)], dir: &Path) -> Vec<Value> {
    let mut args = Vec::new();
    for (name, input) in inputs {
        let name = format!("{name}{}", mode.join(""));
        let (i, o) = (dir.join(format!("{name}-in.json")), dir.join(format!("{name}-out.json")));
        std::fs::write(&i, serde_json::to_string(input).unwrap()).unwrap();
        args.extend([i, o]);
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools").join(script);
    let out = Command::new(python())
        .arg(&path)
        .args(mode)
        .args(&args)
        .env("OMP_NUM_THREADS", "1")
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", python().display()));
    assert!(out.status.success(), "{script} failed: {}", String::from_utf8_lossy(&out.stderr));
    args.chunks(2).map(|p| serde_json::from_str(&std::fs::read_to_string(&p[1]).unwrap()).unwrap()).collect()
}

pub fn floats(v: &Value) -> Vec<f64> {
    v.as_array().unwrap_or_else(|| panic!("not an array: {v}")).iter().map(|x| x.as_f64().unwrap()).collect()
}

/// Largest difference relative to the largest reference magnitude of the group.
pub fn rel(got: &[f64], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-300);
    got.iter().zip(want).fold(0.0f64, |m, (a, b)| m.max((a - b).abs())) / scale
}
