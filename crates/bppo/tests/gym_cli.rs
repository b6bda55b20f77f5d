//! `gym:ENV_ID` tasks end to end: the bridge's numbers equal Gymnasium's own, training, evaluation
//! and the margins audit run on Pendulum, Hopper and a dm_control task through Shimmy, a Python exception is a one-line error, and a
//! killed worker ends the run with its checkpoints intact so that `--resume` finishes it
//! bit-identically.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_bppo");

fn python() -> PathBuf {
    gym_bridge::python::interpreter()
}

fn bppo(args: &[&str], pythonpath: Option<&Path>) -> Output {
    let mut cmd = Command::new(BIN);
    cmd.args(args);
    if let Some(p) = pythonpath {
        cmd.env("PYTHONPATH", p);
    }
    cmd.output().unwrap()
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout {}\nstderr {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A deterministic pure-Python environment that can raise or kill its own worker on request.
const DRIFT: &str = r#"
import os, signal
import numpy as np
import gymnasium as gym

class Drift(gym.Env):
    def __init__(self, raise_at=None, kill_file=None, unbounded=False):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
        high = np.array([1.0, np.inf if unbounded else 1.0], np.float32)
        self.action_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.raise_at, self.kill_file, self.total = raise_at, kill_file, 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.uniform(-1, 1)), 0
        return np.array([self.x, 0.0]), {}

    def step(self, a):
        self.t += 1
        self.total += 1
        if self.raise_at is not None and self.total >= self.raise_at:
            raise ValueError(f"boom at step {self.total}")
        if self.kill_file and self.total >= 300:
            # Both workers get here on the same step; only the one whose
            # remove succeeds dies, so exactly one worker is killed.
            try:
                os.remove(self.kill_file)
            except FileNotFoundError:
                pass
            else:
                os.kill(os.getpid(), signal.SIGKILL)
        self.x = 0.9 * self.x + 0.1 * float(a[0]) + 0.01 * float(a[1])
        return np.array([self.x, self.t / 50.0]), -self.x * self.x, False, self.t >= 50, {}

gym.register("bppo_test/Drift-v0", entry_point=__name__ + ":Drift")
"#;

#[test]
fn a_gym_task_equals_the_environment_stepped_in_python() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Hopper-v5 float64 actions; the bridge casts them to the action space's float32, as here.
    let script = format!(
        r#"
import numpy as np, gymnasium as gym
a = np.random.default_rng(2).uniform(-1, 1, size=(300, 3))
np.save("{d}/a.npy", a)
env = gym.make("Hopper-v5")
obs, _ = env.reset(seed=3)
rows, rew = [obs], []
for x in a:
    obs, r, te, tr, _ = env.step(x.astype(np.float32))
    rows.append(obs); rew.append(r)
    if te or tr:
        break
np.save("{d}/obs.npy", np.asarray(rows, np.float64)); np.save("{d}/reward.npy", np.asarray(rew, np.float64))
"#,
        d = d.display()
    );
    let st = Command::new(python()).args(["-c", &script]).status().unwrap();
    assert!(st.success());
    let out_dir = d.join("replay");
    ok(&bppo(
        &[
            "env",
            "replay",
            "--task",
            "gym:Hopper-v5",
            "--seed",
            "3",
            "--actions",
            d.join("a.npy").to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ],
        None,
    ));
    for name in ["obs", "reward"] {
        let py = std::fs::read(d.join(format!("{name}.npy"))).unwrap();
        let ours = std::fs::read(out_dir.join(format!("{name}.npy"))).unwrap();
        // Same values, bit for bit: compare the data after the .npy headers.
        let data = |b: &[u8]| {
            let header = u16::from_le_bytes([b[8], b[9]]) as usize + 10;
            b[header..].to_vec()
        };
        assert_eq!(data(&py), data(&ours), "{name} differs from Gymnasium's");
    }
}

#[test]
fn training_evaluation_and_margins_run_on_pendulum_hopper_and_dm_control_through_shimmy() {
    let dir = tempfile::tempdir().unwrap();
    // dm_control through Shimmy refuses reset seeds of 2^32 and above: bppo's 64-bit episode seeds
    // reach it folded (`gym_bridge::gym_seed`).
    for (task, head) in
        [("gym:Pendulum-v1", "tanh"), ("gym:Hopper-v5", "clip"), ("gym:dm_control/cartpole-swingup-v0", "tanh")]
    {
        let run = dir.path().join(task.replace([':', '/'], "-"));
        let r = run.to_str().unwrap();
        ok(&bppo(
            &[
                "train",
                "--quiet",
                "--task",
                task,
                "--preset",
                "cleanrl-dog",
                "--condition",
                "none",
                "--head",
                head,
                "--seed",
                "1",
                "--steps",
                "1024",
                "--num-envs",
                "2",
                "--set",
                "num_steps=256",
                "--set",
                "checkpoint_every=512",
                "--out",
                r,
            ],
            None,
        ));
        let eval_json = dir.path().join(format!("{}-eval.json", task.replace([':', '/'], "-")));
        ok(&bppo(&["eval", r, "--episodes", "2", "--json", eval_json.to_str().unwrap()], None));
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&eval_json).unwrap()).unwrap();
        assert_eq!(v["run"]["task"]["name"], task, "{v}");
        ok(&bppo(&["audit", "margins", r, "--episodes", "1"], None));
    }
}

#[test]
fn a_python_exception_is_a_one_line_error_with_its_type_and_message() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("bppo_test_drift.py"), DRIFT).unwrap();
    let run = dir.path().join("run");
    let out = bppo(
        &[
            "train",
            "--quiet",
            "--task",
            "gym:bppo_test_drift:bppo_test/Drift-v0",
            "--steps",
            "1024",
            "--set",
            "num_envs=1",
            "--set",
            "num_steps=256",
            "--out",
            run.to_str().unwrap(),
            "--raise-at",
            "40",
        ],
        Some(dir.path()),
    );
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    let last = err.trim().lines().last().unwrap();
    assert!(last.contains("ValueError: boom at step 40") && last.contains("gym:bppo_test_drift"), "{err}");
    let unbounded = bppo(
        &[
            "train",
            "--quiet",
            "--task",
            "gym:bppo_test_drift:bppo_test/Drift-v0",
            "--steps",
            "4096",
            "--out",
            dir.path().join("unbounded").to_str().unwrap(),
            "--unbounded",
            "true",
        ],
        Some(dir.path()),
    );
    assert_eq!(unbounded.status.code(), Some(2));
    let err = String::from_utf8_lossy(&unbounded.stderr);
    assert!(err.contains("dimension 1") && err.contains("inf") && err.trim().lines().count() == 1, "{err}");
    assert!(!dir.path().join("unbounded").exists(), "nothing is written for a refused task");
    let missing = bppo(&["env", "info", "--task", "gym:NoSuchEnv-v0"], None);
    assert_eq!(missing.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("NoSuchEnv"), "{:?}", missing);
}

#[test]
fn a_killed_worker_ends_the_run_with_its_checkpoints_and_resume_finishes_it_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("bppo_test_drift.py"), DRIFT).unwrap();
    let kill_file = d.join("kill-once");
    let args = |out: &Path| -> Vec<String> {
        [
            "train",
            "--quiet",
            "--task",
            "gym:bppo_test_drift:bppo_test/Drift-v0",
            "--condition",
            "executed",
            "--seed",
            "4",
            "--steps",
            "1024",
            "--set",
            "num_envs=2",
            "--set",
            "num_steps=128",
            "--set",
            "minibatch_size=64",
            "--set",
            "checkpoint_every=256",
            "--out",
            out.to_str().unwrap(),
            "--kill-file",
            kill_file.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let run_args = |a: Vec<String>| bppo(&a.iter().map(String::as_str).collect::<Vec<_>>(), Some(d));
    let reference = d.join("reference");
    ok(&run_args(args(&reference)));

    std::fs::write(&kill_file, "").unwrap();
    let killed = d.join("killed");
    let out = run_args(args(&killed));
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("worker died"), "{out:?}");
    assert!(!kill_file.exists(), "the worker did not reach its kill step");
    let step = |n: u64| killed.join(format!("checkpoints/step-{n:012}.safetensors"));
    assert!(step(256).is_file() && !step(1024).exists());

    ok(&run_args(vec!["train".into(), "--quiet".into(), "--resume".into(), killed.display().to_string()]));
    assert_eq!(
        std::fs::read(step(1024)).unwrap(),
        std::fs::read(reference.join("checkpoints/step-000000001024.safetensors")).unwrap()
    );
}
