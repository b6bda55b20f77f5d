//! dog-stand equals dm_control 1.0.50 (through Gymnasium + Shimmy + FlattenObservation) number for
//! number: for several seeds, dm_control resets and its post-reset state (qpos, qvel, act) is
//! replayed here with the same 1000 random actions; observations and rewards must agree to 1e-9
//! (in practice bitwise: the same libmujoco does the physics).

mod common;

use common::*;
use mujoco_tasks::DogStand;

const STEPS: usize = 1000;
const TOLERANCE: f64 = 1e-9;

#[derive(Default)]
struct Diff {
    max_abs: f64,
    unequal: usize,
    total: usize,
}

impl Diff {
    fn add(&mut self, ours: &[f64], theirs: &[f64]) {
        assert_eq!(ours.len(), theirs.len());
        for (a, b) in ours.iter().zip(theirs) {
            self.total += 1;
            if a.to_bits() != b.to_bits() {
                self.unequal += 1;
                self.max_abs = self.max_abs.max((a - b).abs());
            }
        }
    }
}

fn replay_against_dm_control(seed: u64) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let action_seed = 1000 + seed;
    dm_control_dump(&[
        "trajectory",
        "--seed",
        &seed.to_string(),
        "--steps",
        &STEPS.to_string(),
        "--action-seed",
        &action_seed.to_string(),
        "--out",
        out,
    ]);
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["mujoco"], "3.17.0");
    assert_eq!(meta["dm_control"], "1.0.50");
    let keys: Vec<&str> = meta["obs_keys"].as_array().unwrap().iter().map(|k| k.as_str().unwrap()).collect();
    let ours: Vec<&str> = mujoco_tasks::dog_stand::OBSERVATION_KEYS.iter().map(|(k, _)| *k).collect();
    assert_eq!(keys, ours, "Gymnasium's flattening order");

    let mut env = DogStand::new().unwrap();
    let model = env.model().ffi();
    for (key, value) in [
        ("nq", model.nq),
        ("nv", model.nv),
        ("nu", model.nu),
        ("na", model.na),
        ("nbody", model.nbody),
        ("ngeom", model.ngeom),
        ("njnt", model.njnt),
    ] {
        assert_eq!(meta[key].as_i64().unwrap(), value, "model size {key}");
    }
    assert_eq!(meta["timestep"].as_f64().unwrap(), DogStand::PHYSICS_TIMESTEP);
    assert_eq!(meta["control_timestep"].as_f64().unwrap(), DogStand::CONTROL_TIMESTEP);
    let p = dir.path();
    assert_eq!(env.stand_height().to_vec(), npy1(p, "stand_height").to_vec(), "stand heights");
    assert_eq!(env.body_weight(), npy1(p, "body_weight")[0], "body weight");
    let (obs_ref, reward_ref) = (npy2(p, "obs"), npy1(p, "reward"));
    let (qpos_ref, qvel_ref, act_ref) = (npy2(p, "qpos"), npy2(p, "qvel"), npy2(p, "act"));
    let (actions, truncated_ref) = (npy2(p, "actions"), npy1(p, "truncated"));
    assert_eq!(actions.nrows(), STEPS, "dm_control ended the episode early");
    assert_eq!(obs_ref.shape(), &[STEPS + 1, DogStand::OBS_DIM]);

    let mut obs = vec![0.0; DogStand::OBS_DIM];
    env.reset_to_state(
        npy1(p, "init_qpos").as_slice().unwrap(),
        npy1(p, "init_qvel").as_slice().unwrap(),
        npy1(p, "init_act").as_slice().unwrap(),
        &mut obs,
    )
    .unwrap();
    let (mut d_obs, mut d_rew, mut d_state) = (Diff::default(), Diff::default(), Diff::default());
    d_obs.add(&obs, obs_ref.row(0).as_slice().unwrap());
    for t in 0..STEPS {
        let outcome = env.step(actions.row(t).as_slice().unwrap(), &mut obs);
        assert!(!outcome.unstable && !outcome.terminated, "seed {seed}: step {t} unstable/terminated");
        assert_eq!(outcome.truncated, truncated_ref[t] == 1.0, "seed {seed}: truncation at step {t}");
        d_obs.add(&obs, obs_ref.row(t + 1).as_slice().unwrap());
        d_rew.add(&[outcome.reward], &[reward_ref[t]]);
        d_state.add(env.qpos(), qpos_ref.row(t + 1).as_slice().unwrap());
        d_state.add(env.qvel(), qvel_ref.row(t + 1).as_slice().unwrap());
        d_state.add(env.act(), act_ref.row(t + 1).as_slice().unwrap());
    }
    eprintln!(
        "seed {seed}: {STEPS} steps; obs {}/{} values not bitwise equal (max |diff| {:e}); rewards {}/{} (max {:e}); \
         qpos/qvel/act {}/{} (max {:e}); mean reward {:.6}",
        d_obs.unequal,
        d_obs.total,
        d_obs.max_abs,
        d_rew.unequal,
        d_rew.total,
        d_rew.max_abs,
        d_state.unequal,
        d_state.total,
        d_state.max_abs,
        reward_ref.mean().unwrap()
    );
    assert!(d_obs.max_abs <= TOLERANCE, "seed {seed}: observation differs from dm_control by {:e}", d_obs.max_abs);
    assert!(d_rew.max_abs <= TOLERANCE, "seed {seed}: reward differs from dm_control by {:e}", d_rew.max_abs);
    assert!(d_state.max_abs <= TOLERANCE, "seed {seed}: state differs from dm_control by {:e}", d_state.max_abs);
}

#[test]
fn dog_stand_replays_dm_control_seed_0() {
    replay_against_dm_control(0);
}

#[test]
fn dog_stand_replays_dm_control_seed_1() {
    replay_against_dm_control(1);
}

#[test]
fn dog_stand_replays_dm_control_seed_7() {
    replay_against_dm_control(7);
}

#[test]
fn dog_stand_replays_dm_control_seed_12345() {
    replay_against_dm_control(12345);
}
