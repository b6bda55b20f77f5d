//! `bppo env info` and `bppo env replay` for `myoleg-walk` in both actuations and every
//! muscle-dynamics variant: the replay files equal an in-process run of the task bit for bit, the
//! observations have 101 columns, and bad input exits 2 without touching existing files.

use std::collections::BTreeMap;
use std::process::Command;

use mujoco_tasks::MyoLegWalk;
use ndarray::{Array1, Array2};
use ndarray_npy::{read_npy, write_npy};

fn bppo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_bppo")).args(args).output().unwrap()
}

const VARIANTS: [(&str, &str); 6] = [
    ("muscle", "filter"),
    ("muscle", "override"),
    ("muscle", "symmetric-tau"),
    ("motor", "filter"),
    ("motor", "override"),
    ("motor", "symmetric-tau"),
];

fn actions_for(actuation: &str, steps: usize) -> Array2<f64> {
    let dim = if actuation == "muscle" { 80 } else { 14 };
    Array2::from_shape_fn((steps, dim), |(t, i)| {
        let x = 0.5 + 0.45 * ((0.37 * t as f64 + 1.3 * i as f64).sin());
        if actuation == "muscle" { x } else { 2.0 * x - 1.0 }
    })
}

#[test]
fn info_reports_101_observations_for_every_variant() {
    for (actuation, dynamics) in VARIANTS {
        let out =
            bppo(&["env", "info", "--task", "myoleg-walk", "--actuation", actuation, "--muscle-dynamics", dynamics]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("observation        101 values"), "{text}");
        let dim = if actuation == "muscle" { "80 values in [0, 1]^80" } else { "14 values in [-1, 1]^14" };
        assert!(text.contains(dim), "{text}");
        let tau = if dynamics == "symmetric-tau" { "tau_deact 0.01 s" } else { "tau_deact 0.04 s" };
        assert!(text.contains(tau), "{text}");
        assert!(text.contains("frame skip 4 (250 Hz control)"), "{text}");
    }
}

#[test]
fn replay_writes_the_dog_stand_files_and_equals_the_task_in_process() {
    let dir = tempfile::tempdir().unwrap();
    let steps = 40;
    for (actuation, dynamics) in VARIANTS {
        let actions = actions_for(actuation, steps);
        let a_path = dir.path().join(format!("{actuation}-{dynamics}.npy"));
        write_npy(&a_path, &actions).unwrap();
        let out_dir = dir.path().join(format!("out-{actuation}-{dynamics}"));
        let out = bppo(&[
            "env",
            "replay",
            "--task",
            "myoleg-walk",
            "--actuation",
            actuation,
            "--muscle-dynamics",
            dynamics,
            "--seed",
            "9",
            "--actions",
            a_path.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{actuation}/{dynamics}: {}", String::from_utf8_lossy(&out.stderr));
        let obs: Array2<f64> = read_npy(out_dir.join("obs.npy")).unwrap();
        let reward: Array1<f64> = read_npy(out_dir.join("reward.npy")).unwrap();
        let qpos: Array2<f64> = read_npy(out_dir.join("qpos.npy")).unwrap();
        let qvel: Array2<f64> = read_npy(out_dir.join("qvel.npy")).unwrap();
        let act: Array2<f64> = read_npy(out_dir.join("act.npy")).unwrap();
        let n = reward.len();
        assert!(n >= 1 && n <= steps);
        assert_eq!(obs.shape(), &[n + 1, 101]);
        assert_eq!(qpos.shape(), &[n + 1, 35]);
        assert_eq!(qvel.shape(), &[n + 1, 34]);
        assert_eq!(act.shape(), &[n + 1, 80]);
        assert!(reward.iter().all(|&r| (0.0..=17.0).contains(&r)));

        let mut options = BTreeMap::new();
        options.insert("actuation".to_string(), actuation.to_string());
        options.insert("muscle-dynamics".to_string(), dynamics.to_string());
        let mut env = MyoLegWalk::from_options(&options).unwrap();
        let mut o = vec![0.0; 101];
        env.reset(9, &mut o);
        assert_eq!(obs.row(0).to_vec(), o);
        for t in 0..n {
            let r = env.step(&actions.row(t).to_vec(), &mut o);
            assert_eq!(obs.row(t + 1).to_vec(), o, "{actuation}/{dynamics} step {t}");
            assert_eq!(reward[t], r.reward);
            assert_eq!(qpos.row(t + 1).to_vec(), env.qpos());
            assert_eq!(act.row(t + 1).to_vec(), env.act());
        }
        if actuation == "motor" {
            assert!(act.iter().all(|&x| x == 0.0), "motor actuation leaves the muscles unactivated");
        } else if dynamics == "override" {
            for t in 0..n {
                assert_eq!(act.row(t + 1), actions.row(t), "override: activation = command");
            }
        }
    }
}

#[test]
fn bad_replay_input_exits_2_and_leaves_files_alone() {
    let dir = tempfile::tempdir().unwrap();
    let a_path = dir.path().join("a.npy");
    write_npy(&a_path, &actions_for("muscle", 5)).unwrap();
    let a = a_path.to_str().unwrap();
    let busy = dir.path().join("busy");
    std::fs::create_dir(&busy).unwrap();
    std::fs::write(busy.join("keep.txt"), "precious").unwrap();
    let fresh = dir.path().join("fresh");
    let f = fresh.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--actuation", "legs", "--seed", "0", "--actions", a, "--out", f], "\"legs\""),
        (vec!["--actuation", "motor", "--seed", "0", "--actions", a, "--out", f], "[T >= 1, 14]"),
        (vec!["--muscle-dynamics", "fast", "--seed", "0", "--actions", a, "--out", f], "\"fast\""),
        (vec!["--seed", "0", "--actions", a, "--out", busy.to_str().unwrap()], "not empty"),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["env", "replay", "--task", "myoleg-walk"];
        args.extend(extra);
        let out = bppo(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "one-line error: {err}");
    }
    assert_eq!(std::fs::read_to_string(busy.join("keep.txt")).unwrap(), "precious");
    assert!(!fresh.exists());
    // An action outside the muscle box is rejected.
    let bad = dir.path().join("bad.npy");
    let mut acts = actions_for("muscle", 3);
    acts[[1, 4]] = 1.5;
    write_npy(&bad, &acts).unwrap();
    let out = bppo(&[
        "env",
        "replay",
        "--task",
        "myoleg-walk",
        "--seed",
        "0",
        "--actions",
        bad.to_str().unwrap(),
        "--out",
        f,
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("1.5"));
}
