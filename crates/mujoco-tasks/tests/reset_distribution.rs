//! The reset distribution of dog-stand matches dm_control's. The random streams differ (ChaCha8 vs
//! numpy's RandomState), so the check is statistical: two-sample Kolmogorov-Smirnov tests of the
//! azimuth, the three randomised root velocities and the actuator states, over 2000 resets each,
//! plus exact equality of every coordinate dm_control does not randomise.

mod common;

use common::*;
use mujoco_tasks::DogStand;

const EPISODES: usize = 2000;

/// Two-sample KS statistic sup |F_a - F_b|.
fn ks_statistic(a: &[f64], b: &[f64]) -> f64 {
    let mut a = a.to_vec();
    let mut b = b.to_vec();
    a.sort_by(f64::total_cmp);
    b.sort_by(f64::total_cmp);
    let (mut i, mut j, mut d) = (0, 0, 0.0f64);
    while i < a.len() && j < b.len() {
        let x = a[i].min(b[j]);
        while i < a.len() && a[i] <= x {
            i += 1;
        }
        while j < b.len() && b[j] <= x {
            j += 1;
        }
        d = d.max((i as f64 / a.len() as f64 - j as f64 / b.len() as f64).abs());
    }
    d
}

/// Rejects equality of distributions at level 1e-3 (asymptotic critical value c = 1.949).
fn assert_same_distribution(what: &str, ours: &[f64], theirs: &[f64]) {
    let (n, m) = (ours.len() as f64, theirs.len() as f64);
    let d = ks_statistic(ours, theirs);
    let critical = 1.949 * ((n + m) / (n * m)).sqrt();
    eprintln!("{what}: KS D = {d:.4} (critical {critical:.4} at alpha 1e-3)");
    assert!(d < critical, "{what}: reset distribution differs from dm_control's (KS D = {d:.4} >= {critical:.4})");
}

fn azimuth(qpos: &[f64]) -> f64 {
    // qpos[3..7] = (cos(a/2), 0, 0, sin(a/2)), a in [0, 2 pi).
    (2.0 * qpos[6].atan2(qpos[3])).rem_euclid(2.0 * std::f64::consts::PI)
}

#[test]
fn reset_distribution_matches_dm_control() {
    let dir = tempfile::tempdir().unwrap();
    dm_control_dump(&["reset-samples", "--episodes", &EPISODES.to_string(), "--out", dir.path().to_str().unwrap()]);
    let (qpos_ref, qvel_ref, act_ref) =
        (npy2(dir.path(), "reset_qpos"), npy2(dir.path(), "reset_qvel"), npy2(dir.path(), "reset_act"));
    assert_eq!(qpos_ref.nrows(), EPISODES);

    let mut env = DogStand::new().unwrap();
    let mut obs = vec![0.0; DogStand::OBS_DIM];
    let (mut qpos, mut qvel, mut act) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 0..EPISODES as u64 {
        env.reset(seed, &mut obs);
        qpos.push(env.qpos().to_vec());
        qvel.push(env.qvel().to_vec());
        act.push(env.act().to_vec());
    }

    // Deterministic coordinates: everything but the root quaternion's w, z and qvel 0, 1, 5.
    let reference_qpos = qpos_ref.row(0);
    for (e, q) in qpos.iter().enumerate() {
        for (i, (&a, &b)) in q.iter().zip(reference_qpos.iter()).enumerate() {
            if i != 3 && i != 6 {
                assert_eq!(a, b, "reset {e}: qpos[{i}] is not dm_control's default pose");
            }
        }
        for (i, &v) in qvel[e].iter().enumerate() {
            if ![0, 1, 5].contains(&i) {
                assert_eq!(v, 0.0, "reset {e}: qvel[{i}] should be 0");
            }
        }
    }

    let column = |rows: &[Vec<f64>], i: usize| rows.iter().map(|r| r[i]).collect::<Vec<_>>();
    let ref_column = |m: &ndarray::Array2<f64>, i: usize| m.column(i).to_vec();
    let az: Vec<f64> = qpos.iter().map(|q| azimuth(q)).collect();
    let az_ref: Vec<f64> = qpos_ref.rows().into_iter().map(|q| azimuth(q.as_slice().unwrap())).collect();
    assert_same_distribution("azimuth", &az, &az_ref);
    for dof in [0, 1, 5] {
        assert_same_distribution(&format!("qvel[{dof}]"), &column(&qvel, dof), &ref_column(&qvel_ref, dof));
    }
    // Every actuator's state is U(-1, 1) in dm_control; test a few individually and all pooled.
    for a in [0, 17, 37] {
        assert_same_distribution(&format!("act[{a}]"), &column(&act, a), &ref_column(&act_ref, a));
    }
    let pooled: Vec<f64> = act.iter().flatten().copied().collect();
    let pooled_ref: Vec<f64> = act_ref.iter().copied().collect();
    assert_same_distribution("act (all 38 pooled)", &pooled, &pooled_ref);
}

#[test]
fn ks_statistic_detects_a_wrong_scale() {
    // The test above must be able to fail: N(0, 1) against 2 N(0, 1) is rejected at this size.
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let a: Vec<f64> = (0..EPISODES).map(|_| StandardNormal.sample(&mut rng)).collect();
    let b: Vec<f64> =
        (0..EPISODES).map(|_| 2.0 * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng)).collect();
    let d = ks_statistic(&a, &b);
    assert!(d > 1.949 * (2.0 / EPISODES as f64).sqrt(), "D = {d}");
}
