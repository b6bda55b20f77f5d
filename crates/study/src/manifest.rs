//! `manifest.json`: for every table and figure, the evaluator revision, protocol, seed convention
//! and SHA-256 of every checkpoint it used; the resolved training configurations; system versions.

use std::collections::BTreeMap;

use crate::error::Result;
use serde_json::{Value, json};

use crate::exec::StudyDir;
use crate::fsutil::{atomic_write, sha256_file};
use crate::report::Report;

/// The workspace lock file at build time: exact versions of every crate in the binary.
const CARGO_LOCK: &str = include_str!("../../../Cargo.lock");

fn crate_versions() -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut name = None;
    for line in CARGO_LOCK.lines() {
        if let Some(n) = line.strip_prefix("name = ") {
            name = Some(n.trim_matches('"').to_string());
        } else if let Some(v) = line.strip_prefix("version = ")
            && let Some(n) = name.take()
        {
            out.insert(n, v.trim_matches('"').to_string());
        }
    }
    out
}

fn read_trim(path: &str) -> Option<String> {
    std::fs::read_to_string(path).ok().map(|s| s.trim().to_string())
}

fn os_release() -> String {
    read_trim("/etc/os-release")
        .and_then(|t| t.lines().find_map(|l| l.strip_prefix("PRETTY_NAME=").map(|v| v.trim_matches('"').to_string())))
        .unwrap_or_else(|| std::env::consts::OS.to_string())
}

fn cpu() -> Value {
    let info = read_trim("/proc/cpuinfo").unwrap_or_default();
    let model = info
        .lines()
        .find_map(|l| l.strip_prefix("model name").map(|v| v.trim_start_matches([' ', '\t', ':']).to_string()));
    json!({
        "model": model,
        "logical_cpus": std::thread::available_parallelism().map(|n| n.get()).ok(),
        "arch": std::env::consts::ARCH,
    })
}

/// The Python environment: `pip freeze` of the interpreter bppo works with
/// (`gym_bridge::python`), plus the committed lock file when this bppo runs from a checkout.
fn python_env() -> Value {
    let root = gym_bridge::python::checkout_of_executable();
    let lock = root.and_then(|root| {
        std::fs::read_dir(root.join("python")).ok().and_then(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.path())
                .find(|p| p.file_name().is_some_and(|n| n == "requirements.lock"))
        })
    });
    let lock_text = lock.as_ref().and_then(|p| std::fs::read_to_string(p).ok());
    let py = gym_bridge::python::interpreter();
    let freeze = std::process::Command::new(&py)
        .args(["-m", "pip", "freeze", "--local"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).lines().map(String::from).collect::<Vec<_>>());
    json!({
        "lock_file": lock.map(|p| p.display().to_string()),
        "lock": lock_text.map(|t| t.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()).map(String::from).collect::<Vec<_>>()),
        "pip_freeze": freeze,
    })
}

/// Provenance fields every result file carries (docs/eval-schema.md).
fn provenance(dir: &StudyDir, rel: &str) -> Value {
    let path = dir.root.join(rel);
    let Ok(text) = std::fs::read_to_string(&path) else {
        return json!({ "file": rel, "error": "unreadable" });
    };
    let Ok(v) = serde_json::from_str::<Value>(&text) else {
        return json!({ "file": rel, "sha256": sha256_file(&path).ok(), "note": "not JSON" });
    };
    let mut checkpoints = Vec::new();
    if let Some(c) = v.get("checkpoint") {
        checkpoints.push(c.clone());
    }
    if let Some(cs) = v.get("checkpoints").and_then(Value::as_array) {
        checkpoints.extend(cs.iter().cloned());
    }
    json!({
        "file": rel,
        "sha256": sha256_file(&path).ok(),
        "schema": v.get("schema"),
        "protocol": v.get("protocol"),
        "seed_convention": v.get("seed_convention"),
        "evaluator_revision": v.get("evaluator_revision"),
        "checkpoints": checkpoints.iter().map(|c| json!({"step": c.get("step"), "path": c.get("path"), "sha256": c.get("sha256")})).collect::<Vec<_>>(),
    })
}

pub fn write_manifest(dir: &StudyDir, report: &Report) -> Result<std::path::PathBuf> {
    let artifacts: Vec<Value> = report
        .artifacts
        .iter()
        .map(|a| {
            let mut sources = a.sources.clone();
            sources.sort();
            sources.dedup();
            json!({ "name": a.name, "files": a.files, "sources": sources.iter().map(|s| provenance(dir, s)).collect::<Vec<_>>() })
        })
        .collect();
    let mut configs = BTreeMap::new();
    for c in &dir.plan.conditions {
        for &seed in &dir.spec.seeds {
            let run = crate::plan::run_dir_name(&c.label, seed);
            let cfg = ["config.json", "config.toml"].iter().find_map(|f| {
                let p = dir.root.join(&run).join(f);
                let text = std::fs::read_to_string(&p).ok()?;
                Some(if f.ends_with(".json") {
                    serde_json::from_str(&text).unwrap_or(Value::String(text))
                } else {
                    Value::String(text)
                })
            });
            configs.insert(run, cfg.unwrap_or(Value::Null));
        }
    }
    let versions = crate_versions();
    let manifest = json!({
        "schema": "bppo.manifest/1",
        "study": dir.spec.name,
        "spec": dir.spec,
        "artifacts": artifacts,
        "resolved_configs": configs,
        "problems": report.problems,
        "system": {
            "bppo": env!("CARGO_PKG_VERSION"),
            "rustc": env!("BPPO_RUSTC_VERSION"),
            "crates": versions,
            "mujoco_rs": versions.get("mujoco-rs"),
            "python": python_env(),
            "os": os_release(),
            "kernel": read_trim("/proc/sys/kernel/osrelease"),
            "cpu": cpu(),
        },
    });
    let path = dir.root.join("manifest.json");
    atomic_write(&path, serde_json::to_string_pretty(&manifest)?.as_bytes())?;
    Ok(path)
}
