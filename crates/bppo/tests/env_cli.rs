//! `bppo env replay` end to end: a state captured from dm_control (through the project's Python
//! environment) replayed by the CLI gives dm_control's observations and rewards; bad input exits 2
//! without touching existing files.

use std::path::{Path, PathBuf};
use std::process::Command;

use ndarray::{Array1, Array2};
use ndarray_npy::read_npy;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

fn python() -> PathBuf {
    let python =
        std::env::var_os("BPPO_PYTHON").map(PathBuf::from).unwrap_or_else(|| repo_root().join(".venv/bin/python"));
    assert!(
        python.exists(),
        "this test needs the project's Python environment: {} does not exist; run `cargo xtask setup` or set BPPO_PYTHON",
        python.display()
    );
    python
}

fn bppo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_bppo")).args(args).output().unwrap()
}

#[test]
fn replay_from_a_dm_control_state_reproduces_dm_control() {
    let dir = tempfile::tempdir().unwrap();
    let reference = dir.path().join("dm_control");
    let status = Command::new(python())
        .arg(repo_root().join("crates/bench/python/dm_control_dump.py"))
        .args(["trajectory", "--seed", "5", "--steps", "300", "--action-seed", "11", "--out"])
        .arg(&reference)
        .env("MUJOCO_GL", "disable")
        .status()
        .unwrap();
    assert!(status.success(), "dm_control_dump.py failed");
    let out = dir.path().join("bppo");
    let result = bppo(&[
        "env",
        "replay",
        "--task",
        "dog-stand",
        "--init",
        reference.join("init_state.npz").to_str().unwrap(),
        "--actions",
        reference.join("actions.npy").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    for name in ["obs", "qpos", "qvel", "act"] {
        let ours: Array2<f64> = read_npy(out.join(format!("{name}.npy"))).unwrap();
        let theirs: Array2<f64> = read_npy(reference.join(format!("{name}.npy"))).unwrap();
        assert_eq!(ours.shape(), theirs.shape(), "{name}");
        let max = ours.iter().zip(theirs.iter()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(max <= 1e-9, "{name} differs from dm_control by {max:e}");
    }
    let ours: Array1<f64> = read_npy(out.join("reward.npy")).unwrap();
    let theirs: Array1<f64> = read_npy(reference.join("reward.npy")).unwrap();
    assert_eq!(ours.len(), 300);
    let max = ours.iter().zip(theirs.iter()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(max <= 1e-9, "reward differs from dm_control by {max:e}");
}

#[test]
fn replay_refuses_a_non_empty_output_directory_and_bad_actions() {
    let dir = tempfile::tempdir().unwrap();
    let actions = dir.path().join("actions.npy");
    ndarray_npy::write_npy(&actions, &Array2::<f64>::zeros((5, 38))).unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("keep.txt"), "precious").unwrap();
    let r = bppo(&[
        "env",
        "replay",
        "--task",
        "dog-stand",
        "--seed",
        "0",
        "--actions",
        actions.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(r.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(stderr.contains("not empty") && stderr.lines().count() == 1, "{stderr}");
    assert_eq!(std::fs::read_to_string(out.join("keep.txt")).unwrap(), "precious");
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 1);

    let wrong = dir.path().join("wrong.npy");
    ndarray_npy::write_npy(&wrong, &Array2::<f64>::zeros((5, 37))).unwrap();
    let fresh = dir.path().join("fresh");
    let r = bppo(&[
        "env",
        "replay",
        "--task",
        "dog-stand",
        "--seed",
        "0",
        "--actions",
        wrong.to_str().unwrap(),
        "--out",
        fresh.to_str().unwrap(),
    ]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("[5, 37]"));
    assert!(!fresh.exists(), "nothing is created for bad input");

    let r = bppo(&["env", "info", "--task", "dog-stand", "--actuation", "motor"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("actuation"));

    // A seed replay writes all five arrays with consistent shapes.
    let r = bppo(&[
        "env",
        "replay",
        "--task",
        "dog-stand",
        "--seed",
        "3",
        "--actions",
        actions.to_str().unwrap(),
        "--out",
        fresh.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let obs: Array2<f64> = read_npy(fresh.join("obs.npy")).unwrap();
    let reward: Array1<f64> = read_npy(fresh.join("reward.npy")).unwrap();
    let qpos: Array2<f64> = read_npy(fresh.join("qpos.npy")).unwrap();
    assert_eq!((obs.shape(), reward.len(), qpos.shape()), (&[6, 223][..], 5, &[6, 80][..]));
    let names: Vec<_> =
        std::fs::read_dir(&fresh).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
}

#[test]
fn env_list_names_every_task() {
    let r = bppo(&["env", "list"]);
    assert!(r.status.success());
    let text = String::from_utf8_lossy(&r.stdout);
    assert!(text.contains("dog-stand") && text.contains("bounded-reach"), "{text}");
}

/// A task whose model package is missing from the Python environment is one line naming the
/// wheel's extra that installs it.
#[test]
fn a_missing_task_package_names_the_extra_to_install() {
    let empty = tempfile::tempdir().unwrap();
    for (task, extra) in [("dog-stand", "bppo[dog]"), ("myoleg-walk", "bppo[myoleg]")] {
        let r = Command::new(env!("CARGO_BIN_EXE_bppo"))
            .args(["env", "info", "--task", task])
            .env("BPPO_SITE_PACKAGES", empty.path())
            .env("BPPO_MODEL_CACHE", "")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{task}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{task}: one line: {stderr}");
        assert!(stderr.contains(&format!("pip install \"{extra}\"")), "{task}: {stderr}");
    }
}
