//! Physics parity: the unmodified 80-muscle MyoLeg model in bppo (loaded by
//! `myoleg::load_myosuite_model`) against Python MuJoCo 3.17.0 with the model loaded by myosuite's
//! own code path (`tools/myoleg_parity.py`), under the same random muscle commands.
//!
//! The interpreter is `BPPO_PYTHON` or the checkout's `.venv/bin/python`; a missing interpreter is
//! a test failure with instructions, never a skip.

use std::path::{Path, PathBuf};
use std::process::Command;

use mujoco_rs::prelude::*;
use mujoco_tasks::myoleg::{MyoSuiteAssets, load_myosuite_model};
use ndarray::Array2;
use ndarray_npy::{read_npy, write_npy};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const CONTROL_STEPS: usize = 600;
const SUBSTEPS: usize = 4;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

fn python() -> PathBuf {
    let python =
        std::env::var_os("BPPO_PYTHON").map(PathBuf::from).unwrap_or_else(|| repo_root().join(".venv/bin/python"));
    assert!(
        python.exists(),
        "the MyoLeg parity test needs the project's Python environment (mujoco 3.17.0, myosuite 3.0.0): \
         {} does not exist; run `cargo xtask setup`, or set BPPO_PYTHON",
        python.display()
    );
    python
}

#[test]
fn unmodified_myoleg_matches_python_mujoco_loaded_by_myosuite() {
    let assets = MyoSuiteAssets::locate().expect("myosuite assets");
    let model = load_myosuite_model(&assets).expect("MyoLeg model");
    let m = model.ffi();
    assert_eq!((m.nq, m.nv, m.nu, m.na), (35, 34, 80, 80));
    for i in 0..80 {
        assert_eq!(model.actuator_dyntype()[i], MjtDyn::mjDYN_MUSCLE);
        assert_eq!(model.actuator_ctrlrange()[i], [0.0, 1.0]);
        assert_eq!(model.actuator_dynprm()[i][..3], [0.01, 0.04, 0.0]);
    }
    assert_eq!(m.opt.timestep, 0.001);

    let mut rng = ChaCha8Rng::seed_from_u64(20261215);
    let ctrl = Array2::from_shape_fn((CONTROL_STEPS, 80), |_| rng.random::<f64>());
    let dir = tempfile::tempdir().unwrap();
    let ctrl_path = dir.path().join("ctrl.npy");
    write_npy(&ctrl_path, &ctrl).unwrap();
    let py_dir = dir.path().join("python");

    let script = repo_root().join("tools/myoleg_parity.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(&ctrl_path)
        .arg(SUBSTEPS.to_string())
        .arg(&py_dir)
        .env("MUJOCO_GL", "disable")
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", script.display()));
    assert!(
        out.status.success(),
        "{} failed ({}):\n{}",
        script.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = std::fs::read_to_string(py_dir.join("model.txt")).unwrap();
    assert!(
        summary.starts_with(&format!(
            "nq 35 nv 34 nu 80 na 80 nbody {} ngeom {} neq {} timestep 0.001",
            m.nbody, m.ngeom, m.neq
        )),
        "model sizes differ: python {summary}"
    );
    assert!(summary.contains("dynprm [(np.float64(0.01), np.float64(0.04), np.float64(0.0))]"), "{summary}");

    let py_qpos: Array2<f64> = read_npy(py_dir.join("qpos.npy")).unwrap();
    let py_qvel: Array2<f64> = read_npy(py_dir.join("qvel.npy")).unwrap();
    let py_act: Array2<f64> = read_npy(py_dir.join("act.npy")).unwrap();
    assert_eq!(py_qpos.nrows(), CONTROL_STEPS * SUBSTEPS);

    let mut data = MjData::new(&model);
    data.reset_keyframe(0).unwrap();
    let mut worst = 0.0f64;
    let mut not_bitwise = 0usize;
    let mut k = 0;
    for t in 0..CONTROL_STEPS {
        data.ctrl_mut().copy_from_slice(ctrl.row(t).as_slice().unwrap());
        for _ in 0..SUBSTEPS {
            data.step();
            for (rust, py) in
                [(data.qpos(), py_qpos.row(k)), (data.qvel(), py_qvel.row(k)), (data.act(), py_act.row(k))]
            {
                assert_eq!(rust.len(), py.len());
                for (a, b) in rust.iter().zip(py.iter()) {
                    if a.to_bits() != b.to_bits() {
                        not_bitwise += 1;
                        worst = worst.max((a - b).abs());
                    }
                }
            }
            k += 1;
        }
    }
    // The trajectory must actually exercise the model: the walker collapses under random commands.
    let moved = (0..35).map(|i| (py_qpos[[0, i]] - py_qpos[[k - 1, i]]).abs()).fold(0.0, f64::max);
    assert!(moved > 0.05, "the trajectory barely moves (max |qpos change| {moved})");
    println!("{k} physics steps compared: {not_bitwise} values not bitwise equal, max |diff| {worst:e}");
    assert!(worst <= 1e-9, "max |rust - python| = {worst:e} over qpos/qvel/act ({not_bitwise} values differ)");
}
