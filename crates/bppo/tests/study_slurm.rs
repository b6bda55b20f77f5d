//! The Slurm executor against a real single-node Slurm (Debian's slurm-wlm and munge), started by
//! this test through `tools/slurm-single-node.sh` (which installs the packages when missing). A tiny
//! study goes from `sbatch` submission (training array, dependent analysis array, report job) to
//! its report. If Slurm cannot be started the test fails; it never skips.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const BPPO: &str = env!("CARGO_BIN_EXE_bppo");

const SPEC: &str = r#"
name = "tiny-slurm"
task = { name = "bounded-reach" }
preset = "quick"
seeds = [0, 1]
steps = 4096
checkpoints = [4096]
evaluate_at = [4096]
[[conditions]]
label = "latent"
condition = "latent"
[[conditions]]
label = "executed"
condition = "executed"
[analyses]
episodes = 3
margins = true
common_states = true
common_state_episodes = 2
gradient_buffers = 2
"#;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

fn start_slurm() -> PathBuf {
    let state = Path::new(env!("CARGO_TARGET_TMPDIR")).join("slurm");
    let out = Command::new(repo_root().join("tools/slurm-single-node.sh"))
        .arg("start")
        .arg(&state)
        .output()
        .expect("running tools/slurm-single-node.sh");
    assert!(
        out.status.success(),
        "could not start a single-node Slurm: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

#[test]
fn slurm_executor_runs_a_study_from_submission_to_report() {
    let conf = start_slurm();
    let tmp = tempfile::tempdir().unwrap();
    let spec = tmp.path().join("tiny.toml");
    std::fs::write(&spec, SPEC).unwrap();
    let dir = tmp.path().join("study");
    let run = |args: &[&str]| {
        Command::new(BPPO).args(args).env("SLURM_CONF", &conf).env("RAYON_NUM_THREADS", "1").output().unwrap()
    };
    let out = run(&["study", "run", spec.to_str().unwrap(), "--executor", "slurm", "--dir", dir.to_str().unwrap()]);
    assert!(out.status.success(), "submission failed: {}", String::from_utf8_lossy(&out.stderr));
    let said = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(said.contains("submitted: train "), "{said}");
    // manifest.json is the report job's last write.
    let manifest = dir.join("manifest.json");
    let t0 = Instant::now();
    while !manifest.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(600),
            "no report after 10 minutes; logs in {}",
            dir.join("logs").display()
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    // The report job runs last (afterany on the analysis array): by now every job is done.
    let st = run(&["study", "status", dir.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&st.stdout).to_string();
    assert!(st.status.success(), "{text}");
    assert!(text.contains("0 ready, 0 waiting, 0 problem(s)"), "{text}");
    assert!(text.contains("slurm jobs:"), "status reads the scheduler: {text}");
    let md = std::fs::read_to_string(dir.join("report/report.md")).unwrap();
    let ha = md.lines().find(|l| l.starts_with("| H(a) |")).unwrap();
    assert!(!ha.contains("missing"), "{ha}");
    assert!(dir.join("report/index.html").exists());
    // A second submission finds nothing left to train or analyse and only rebuilds the report.
    let out = run(&["study", "run", spec.to_str().unwrap(), "--executor", "slurm", "--dir", dir.to_str().unwrap()]);
    assert!(out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("submitted: train - analysis - report"),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
}
