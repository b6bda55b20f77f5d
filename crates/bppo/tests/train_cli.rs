//! `bppo train` end to end: SIGKILL at random moments + `--resume` gives a final checkpoint
//! bit-identical to an uninterrupted run; bad input is refused with exit status 2 and nothing is
//! overwritten.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};

const BIN: &str = env!("CARGO_BIN_EXE_bppo");

/// A run of ~40 short iterations on bounded-reach (a few seconds).
fn train_args(out: &Path) -> Vec<String> {
    [
        "train",
        "--quiet",
        "--condition",
        "executed",
        "--seed",
        "3",
        "--steps",
        "61440",
        "--set",
        "num_envs=2",
        "--set",
        "num_steps=256",
        "--set",
        "minibatch_size=128",
        "--set",
        "update_epochs=4",
        "--set",
        "checkpoint_every=4096",
        "--out",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([out.display().to_string(), "--action-dim".into(), "6".into()])
    .collect()
}

fn final_checkpoint(run: &Path) -> Vec<u8> {
    std::fs::read(run.join("checkpoints/step-000000061440.safetensors")).expect("final checkpoint")
}

fn metrics_without_sps(run: &Path) -> Vec<String> {
    std::fs::read_to_string(run.join("metrics.csv"))
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').unwrap().0.to_string())
        .collect()
}

#[test]
fn sigkill_and_resume_is_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let reference = dir.path().join("reference");
    let start = Instant::now();
    let st =
        Command::new(BIN).args(train_args(&reference)).stdout(Stdio::null()).stderr(Stdio::null()).status().unwrap();
    assert!(st.success());
    // Kill points are drawn relative to how long an uninterrupted run takes on this machine.
    let full_ms = start.elapsed().as_millis() as u64;
    let uninterrupted = final_checkpoint(&reference);

    let killed = dir.path().join("killed");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xbead);
    let mut kills = 0;
    // First launch fresh, then resume; kill each launch after a random delay until one completes.
    let mut first = true;
    loop {
        let args: Vec<String> = if first {
            train_args(&killed)
        } else {
            vec!["train".into(), "--quiet".into(), "--resume".into(), killed.display().to_string()]
        };
        first = false;
        let mut child = Command::new(BIN).args(&args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
        let delay = Duration::from_millis(rng.random_range(full_ms / 20..full_ms / 2 + 2));
        let t0 = Instant::now();
        let mut finished = None;
        while t0.elapsed() < delay {
            if let Some(s) = child.try_wait().unwrap() {
                finished = Some(s);
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        match finished {
            Some(s) => {
                assert!(s.success(), "a launch failed: {s:?}");
                break;
            }
            None if kills < 6 => {
                child.kill().unwrap(); // SIGKILL on Unix
                child.wait().unwrap();
                kills += 1;
            }
            None => {
                assert!(child.wait().unwrap().success());
                break;
            }
        }
    }
    eprintln!("SIGKILLed {kills} times");
    assert!(kills >= 1, "the run finished before it could be killed; lengthen it");
    assert!(final_checkpoint(&killed) == uninterrupted, "final checkpoint differs after {kills} SIGKILLs");
    assert_eq!(metrics_without_sps(&killed), metrics_without_sps(&reference));
    let manifest = std::fs::read_to_string(killed.join("checkpoints.sha256")).unwrap();
    assert_eq!(manifest, std::fs::read_to_string(reference.join("checkpoints.sha256")).unwrap());
}

fn run_err(args: &[&str]) -> String {
    let o = Command::new(BIN).args(args).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{args:?}: {o:?}");
    let e = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(e.trim().lines().count(), 1, "one-line error expected: {e}");
    e
}

#[test]
fn bad_input_is_refused_and_nothing_is_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = out.to_str().unwrap();
    let e = run_err(&["train", "--condition", "entropic", "--out", o]);
    assert!(e.contains("'entropic'") && e.contains("possible values: latent, none, executed"), "{e}");
    let e = run_err(&["train", "--preset", "cleanrl-cat", "--out", o]);
    assert!(e.contains("'cleanrl-cat'") && e.contains("cleanrl-dog, sb3-myoleg, quick"), "{e}");
    let e = run_err(&["train", "--head", "gamma", "--out", o]);
    assert!(e.contains("'gamma'") && e.contains("tanh, clip, beta"), "{e}");
    assert!(run_err(&["train", "--set", "minibatch_size=99999", "--out", o]).contains("minibatch_size = 99999"));
    assert!(run_err(&["train", "--head", "clip", "--condition", "executed", "--out", o]).contains("not invertible"));
    assert!(run_err(&["train", "--task", "no-such-task", "--out", o]).contains("no-such-task"));
    assert!(!out.exists(), "nothing may be created for bad input");
    // Non-empty output directory without --resume.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("precious.txt"), b"keep me").unwrap();
    assert!(run_err(&["train", "--steps", "2048", "--out", o]).contains("not empty"));
    assert_eq!(std::fs::read(out.join("precious.txt")).unwrap(), b"keep me");
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 1);
    // Unwritable output: its parent is a regular file.
    let blocked = out.join("precious.txt").join("sub");
    assert!(
        run_err(&["train", "--steps", "2048", "--out", blocked.to_str().unwrap()])
            .contains("cannot create output directory")
    );
    // --resume of something that is not a run.
    assert!(run_err(&["train", "--resume", dir.path().to_str().unwrap()]).contains("not a bppo run directory"));
}

/// A run directory has one writer: a second `train --resume` while the first trains is refused
/// with the first one's pid, and the first run is not disturbed.
#[test]
fn a_second_writer_of_a_run_directory_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let r = run.to_str().unwrap();
    let mut first = Command::new(BIN)
        .args(["train", "--quiet", "--steps", "40000000", "--out", r])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Wait until the first writer holds the lock (it writes its pid into the lock file).
    let lock = run.join(".lock");
    let t0 = Instant::now();
    while !(run.join("config.toml").exists() && std::fs::read_to_string(&lock).is_ok_and(|t| t.contains("pid"))) {
        assert!(t0.elapsed() < Duration::from_secs(60), "the first trainer never took the lock");
        std::thread::sleep(Duration::from_millis(20));
    }
    let second = Command::new(BIN).args(["train", "--quiet", "--resume", r]).output().unwrap();
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(&format!("pid {}", first.id())) && stderr.contains("in use"), "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(first.try_wait().unwrap().is_none(), "the first writer keeps running");
    first.kill().unwrap();
    first.wait().unwrap();
    // Once the holder is gone (even killed), the lock is free again.
    assert_eq!(artifacts::DirLock::holder(&run), None);
}

/// SIGTERM (what a scheduler sends before a time limit) stops the run after its current
/// iteration with exit status 75 and the resume state written; `--resume` finishes it bit for bit.
#[test]
fn sigterm_stops_after_an_iteration_and_resume_finishes_identically() {
    let dir = tempfile::tempdir().unwrap();
    let reference = dir.path().join("reference");
    let st =
        Command::new(BIN).args(train_args(&reference)).stdout(Stdio::null()).stderr(Stdio::null()).status().unwrap();
    assert!(st.success());
    let run = dir.path().join("stopped");
    let child = Command::new(BIN).args(train_args(&run)).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    // Wait for the first iteration's metrics row, then ask the run to stop.
    let t0 = Instant::now();
    while std::fs::read_to_string(run.join("metrics.csv")).map(|t| t.lines().count()).unwrap_or(0) < 2 {
        assert!(t0.elapsed() < Duration::from_secs(60), "no iteration after 60 s");
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(75), "{stderr}");
    assert!(stderr.contains("with the resume state written") && stderr.contains("--resume"), "{stderr}");
    assert!(!run.join("checkpoints/step-000000061440.safetensors").exists(), "stopped before the end");
    let st = Command::new(BIN)
        .args(["train", "--quiet", "--resume", run.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
    assert!(final_checkpoint(&run) == final_checkpoint(&reference), "final checkpoint differs after the stop");
    assert_eq!(metrics_without_sps(&run), metrics_without_sps(&reference));
}

#[test]
fn bench_train_refuses_bad_input() {
    let e = run_err(&["bench", "train", "--ceiling-steps", "5"]);
    assert!(e.contains("'5'") && e.contains("--ceiling-steps") && e.contains("100.."), "{e}");
    assert!(run_err(&["bench", "train", "--set", "minibatch_size=99999"]).contains("minibatch_size = 99999"));
}

/// A tiny dog-stand benchmark reports training next to both ceilings: uniform random actions and
/// the replay of the run's own steps.
#[test]
fn bench_train_reports_both_ceilings() {
    let o = Command::new(BIN)
        .args(["bench", "train", "--steps", "384", "--ceiling-steps", "100", "--json"])
        .args(["--set", "num_steps=128", "--set", "minibatch_size=64", "--set", "update_epochs=1"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{o:?}");
    let row: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(row["task"], "dog-stand");
    assert_eq!(row["steps"], 384);
    for key in [
        "ceiling_steps_per_s",
        "own_trajectories_ceiling_steps_per_s",
        "median_iteration_over_ceiling",
        "median_iteration_over_own_trajectories",
    ] {
        let v = row[key].as_f64().unwrap_or_else(|| panic!("{key} missing: {row}"));
        assert!(v.is_finite() && v > 0.0, "{key} = {v}");
    }
    let (setup, train) = (row["setup_s"].as_f64().unwrap(), row["train_s"].as_f64().unwrap());
    assert!(setup > 0.0 && setup < train, "setup {setup} s of {train} s");
    assert!(row["after_setup_steps_per_s"].as_f64().unwrap() > row["train_steps_per_s"].as_f64().unwrap());
    let share = row["median_share_outside_rollout_and_update"].as_f64().unwrap();
    assert!((0.0..1.0).contains(&share), "{share}");
}

/// MyoLeg's rollout is compared with the replay of its own steps on the rollout's threads, not
/// with the one-thread random-action slice.
#[test]
fn bench_train_replays_myoleg_on_the_rollouts_threads() {
    let o = Command::new(BIN)
        .args(["bench", "train", "--preset", "sb3-myoleg", "--num-envs", "2", "--steps", "256"])
        .args(["--ceiling-steps", "100", "--json", "--set", "num_steps=64", "--set", "minibatch_size=64"])
        .args(["--set", "update_epochs=1", "--set", "env_threads=2"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{o:?}");
    let row: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(row["task"], "myoleg-walk");
    let phases = &row["phases"];
    assert_eq!(phases["rollout_limit"], "replay of its own steps", "{row}");
    assert_eq!(phases["rollout_limit_threads"], 2, "{row}");
    let v = phases["rollout_limit_s"].as_f64().unwrap_or_else(|| panic!("no rollout limit: {row}"));
    assert!(v.is_finite() && v > 0.0, "{v}");
}

#[test]
fn bench_update_refuses_a_third_thread() {
    let e = run_err(&["bench", "update", "--threads", "3"]);
    assert!(e.contains("'3'") && e.contains("--threads") && e.contains("1..=2"), "{e}");
}

/// The documented flags work in any order: after task options, `--quiet` and `--out DIR` are
/// read as flags (they used to be taken for a task option and its value).
#[test]
fn flags_after_task_options_are_read_as_flags() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = Command::new(BIN)
        .args(["train", "--task", "bounded-reach", "--action-dim", "3", "--steps", "2048", "--out"])
        .arg(&out)
        .arg("--quiet")
        .args(["--set", "num_steps=256"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let config = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(config.contains("action-dim = \"3\""), "the task option reached the task: {config}");
    assert!(config.contains("num_steps = 256"), "--set after a task option applies: {config}");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("iter "), "--quiet prints one summary line per iteration: {stderr}");
}
