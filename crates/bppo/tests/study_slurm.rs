//! The Slurm executor against a real single-node Slurm (Debian's slurm-wlm and munge), started by
//! this test through `tools/slurm-single-node.sh` (which installs the packages when missing). A tiny
//! study goes from `sbatch` submission (training array, dependent analysis array, report job) to
//! its report, then a study of a `gym:` task (Pendulum, one Python worker per environment, started
//! by the Slurm job) does the same. A third study's training task is sent, mid-run, the signal its
//! `--signal` directive asks Slurm to send before the time limit: the run stops with its resume
//! state written, the task requeues itself and resumes, the analyses wait for the last attempt, and
//! the checkpoints and results equal those of the same study run locally without interruption. If
//! Slurm cannot be started the test fails; it never skips.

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

/// A private single-node Slurm, stopped (slurmctld, slurmd, munged) when dropped: also when the
/// test fails, because a panic unwinds through the guard.
struct Slurm {
    state: PathBuf,
    conf: PathBuf,
}

impl Drop for Slurm {
    fn drop(&mut self) {
        let _ = Command::new(repo_root().join("tools/slurm-single-node.sh")).arg("stop").arg(&self.state).status();
    }
}

fn start_slurm() -> Slurm {
    let state = Path::new(env!("CARGO_TARGET_TMPDIR")).join("slurm");
    let out = Command::new(repo_root().join("tools/slurm-single-node.sh"))
        .arg("start")
        .arg(&state)
        .output()
        .expect("running tools/slurm-single-node.sh");
    // Whatever did start is stopped even when the start failed half way.
    let conf = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim().to_string());
    let slurm = Slurm { state, conf };
    assert!(
        out.status.success(),
        "could not start a single-node Slurm: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    slurm
}

/// Polls `done` every `every` until it holds; fails after `limit` with `what` (which names where
/// the logs are).
fn wait_until(limit: Duration, every: Duration, what: &str, mut done: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !done() {
        assert!(t0.elapsed() < limit, "{what} after {} s", limit.as_secs());
        std::thread::sleep(every);
    }
}

#[test]
fn slurm_executor_runs_a_study_from_submission_to_report() {
    let slurm = start_slurm();
    let conf = slurm.conf.clone();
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
    let what = format!("no report; logs in {}", dir.join("logs").display());
    wait_until(Duration::from_secs(600), Duration::from_millis(500), &what, || manifest.exists());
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

    // A gym: task under Slurm: every job starts its own Python workers on the node.
    let gym_spec = tmp.path().join("tiny-gym.toml");
    // The same plan on a Gymnasium task through the gym: bridge.
    let gym_text = SPEC
        .replace("name = \"tiny-slurm\"", "name = \"tiny-slurm-gym\"")
        .replace("task = { name = \"bounded-reach\" }", "task = { name = \"gym:Pendulum-v1\" }");
    std::fs::write(&gym_spec, gym_text).unwrap();
    let gym_dir = tmp.path().join("study-gym");
    let out =
        run(&["study", "run", gym_spec.to_str().unwrap(), "--executor", "slurm", "--dir", gym_dir.to_str().unwrap()]);
    assert!(out.status.success(), "submission failed: {}", String::from_utf8_lossy(&out.stderr));
    let what = format!("no report of the gym: study; logs in {}", gym_dir.join("logs").display());
    wait_until(Duration::from_secs(600), Duration::from_millis(500), &what, || gym_dir.join("manifest.json").exists());
    let md = std::fs::read_to_string(gym_dir.join("report/report.md")).unwrap();
    assert!(md.contains("gym:Pendulum-v1"), "{md}");
    let ha = md.lines().find(|l| l.starts_with("| H(a) |")).unwrap();
    assert!(!ha.contains("missing"), "{ha}");

    // Stopped mid-run by the signal `--signal=B:USR1@45` asks for. The test sends it itself, to the
    // batch shell as Slurm does, once the first checkpoint is written: when Slurm delivers it
    // depends on its periodic time-limit check (measured 9 to 27 s into a one-minute limit), so a
    // run short enough for a test could finish first and leave nothing tested.
    let long_spec = tmp.path().join("tiny-long.toml");
    std::fs::write(&long_spec, LONG_SPEC).unwrap();
    let reference = tmp.path().join("long-local");
    let out = Command::new(BPPO)
        .args(["study", "run", long_spec.to_str().unwrap(), "--dir", reference.to_str().unwrap(), "--jobs", "1"])
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    assert!(out.status.success(), "local reference study failed: {}", String::from_utf8_lossy(&out.stderr));
    let long_dir = tmp.path().join("long-slurm");
    let out = run(&[
        "study",
        "run",
        long_spec.to_str().unwrap(),
        "--executor",
        "slurm",
        "--dir",
        long_dir.to_str().unwrap(),
        "--sbatch=--time=10",
        "--stop-grace",
        "45",
    ]);
    assert!(out.status.success(), "submission failed: {}", String::from_utf8_lossy(&out.stderr));
    let said = String::from_utf8_lossy(&out.stdout).to_string();
    let train_job = said
        .lines()
        .find_map(|line| line.strip_prefix("submitted: train "))
        .and_then(|rest| rest.split_whitespace().next())
        .unwrap_or_else(|| panic!("no training job id in: {said}"))
        .to_string();
    let script = std::fs::read_to_string(long_dir.join("slurm/train.sbatch")).unwrap();
    assert!(
        script.contains("#SBATCH --signal=B:USR1@45")
            && script.contains("#SBATCH --requeue")
            && script.contains("#SBATCH --time=10"),
        "{script}"
    );
    let checkpoints = long_dir.join("runs/latent-s0/checkpoints");
    let first_checkpoint_written = || {
        std::fs::read_dir(&checkpoints).is_ok_and(|entries| {
            entries.filter_map(Result::ok).any(|e| e.path().extension().is_some_and(|x| x == "safetensors"))
        })
    };
    let what = format!("no checkpoint of the time-limited study; logs in {}", long_dir.join("logs").display());
    wait_until(Duration::from_secs(600), Duration::from_millis(100), &what, first_checkpoint_written);
    let signalled = Command::new("scancel")
        .args(["--batch", "--signal=USR1", &train_job])
        .env("SLURM_CONF", &conf)
        .output()
        .expect("running scancel");
    assert!(
        signalled.status.success(),
        "scancel --batch --signal=USR1 {train_job}: {}",
        String::from_utf8_lossy(&signalled.stderr)
    );
    let what = format!("no report of the time-limited study; logs in {}", long_dir.join("logs").display());
    wait_until(Duration::from_secs(900), Duration::from_secs(1), &what, || long_dir.join("manifest.json").exists());
    let train_log: String = std::fs::read_dir(long_dir.join("logs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("slurm-train-"))
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect();
    let attempts = 1 + train_log.matches("requeueing it to resume").count();
    assert!(attempts >= 2, "the run finished in one attempt, so nothing was tested: {train_log}");
    assert_eq!(
        std::fs::read_to_string(reference.join("runs/latent-s0/checkpoints.sha256")).unwrap(),
        std::fs::read_to_string(long_dir.join("runs/latent-s0/checkpoints.sha256")).unwrap(),
        "checkpoints after {attempts} attempts differ from an uninterrupted run's"
    );
    let numbers = |dir: &Path| -> serde_json::Value {
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("results/eval/latent-s0-1024000.json")).unwrap())
                .unwrap();
        for k in ["checkpoint", "run"] {
            v.as_object_mut().unwrap().remove(k);
        }
        v
    };
    assert_eq!(numbers(&reference), numbers(&long_dir), "evaluation after {attempts} attempts differs");
}

const LONG_SPEC: &str = r#"
name = "tiny-long"
task = { name = "bounded-reach" }
preset = "quick"
seeds = [0]
steps = 1024000
checkpoints = [512000, 1024000]
evaluate_at = [1024000]
[[conditions]]
label = "latent"
condition = "latent"
[analyses]
episodes = 2
margins = false
common_states = false
gradient_buffers = 0
"#;
