//! dog-stand's own contract: reset is a pure function of the seed, the spec is what dm_control
//! declares, and physics instability ends the episode with a flag instead of a panic.

use envs::Env;
use mujoco_tasks::{DogStand, TaskRegistry};

#[test]
fn reset_is_a_pure_function_of_the_seed() {
    let mut a = DogStand::new().unwrap();
    let mut b = DogStand::new().unwrap();
    let (mut oa, mut ob) = (vec![0.0; 223], vec![0.0; 223]);
    a.reset(42, &mut oa);
    // b has a history: another seed and some steps first.
    b.reset(7, &mut ob);
    for _ in 0..20 {
        b.step(&[0.3; 38], &mut ob);
    }
    b.reset(42, &mut ob);
    assert_eq!(oa, ob);
    assert_eq!(a.qpos(), b.qpos());
    assert_eq!(a.qvel(), b.qvel());
    assert_eq!(a.act(), b.act());
    // And the trajectories from there are identical.
    for t in 0..50 {
        let action: Vec<f64> = (0..38).map(|i| ((t * 38 + i) as f64 * 0.37).sin()).collect();
        let ra = a.step(&action, &mut oa);
        let rb = b.step(&action, &mut ob);
        assert_eq!(ra, rb);
        assert_eq!(oa, ob);
    }
    b.reset(43, &mut ob);
    a.reset(42, &mut oa);
    assert_ne!(oa, ob, "different seeds give different reset states");
}

#[test]
fn spec_matches_dm_control() {
    let env = DogStand::new().unwrap();
    let spec = env.spec();
    assert_eq!((spec.obs_dim, spec.action_dim, spec.max_episode_steps), (223, 38, 1000));
    assert_eq!(spec.control_dt, 0.015);
    assert!(spec.action_low.iter().all(|&v| v == -1.0) && spec.action_high.iter().all(|&v| v == 1.0));
    let m = env.model().ffi();
    assert_eq!((m.nq, m.nv, m.nu, m.na, m.nbody, m.njnt, m.ngeom), (80, 79, 38, 38, 62, 74, 290));
    assert_eq!(m.opt.timestep, 0.005);
}

#[test]
fn episode_is_truncated_after_1000_steps_without_termination() {
    let mut env = DogStand::new().unwrap();
    let mut obs = vec![0.0; 223];
    env.reset(3, &mut obs);
    for t in 0..1000 {
        let out = env.step(&[0.0; 38], &mut obs);
        assert!(!out.terminated && !out.unstable);
        assert_eq!(out.truncated, t == 999, "step {t}");
        assert!((0.0..=1.0).contains(&out.reward));
    }
}

#[test]
fn physics_instability_ends_the_episode_with_a_flag() {
    let mut env = DogStand::new().unwrap();
    let mut obs = vec![0.0; 223];
    env.reset(0, &mut obs);
    let (qpos, mut qvel, act) = (env.qpos().to_vec(), env.qvel().to_vec(), env.act().to_vec());
    // A velocity beyond MuJoCo's mjMAXVAL (1e10) triggers its bad-qvel warning and data reset.
    qvel[10] = 1e12;
    env.reset_to_state(&qpos, &qvel, &act, &mut obs).unwrap();
    let out = env.step(&[0.0; 38], &mut obs);
    assert!(out.unstable && out.terminated, "{out:?}");
    assert_eq!(out.reward, 0.0);
    assert!(obs.iter().all(|v| v.is_finite()));
    assert_eq!(env.unstable_episodes(), 1);
    // The instance recovers after a reset.
    env.reset(1, &mut obs);
    let out = env.step(&[0.0; 38], &mut obs);
    assert!(!out.unstable, "{out:?}");
    assert_eq!(env.unstable_episodes(), 1);
}

#[test]
fn bad_initial_state_and_options_are_errors() {
    let mut env = DogStand::new().unwrap();
    let mut obs = vec![0.0; 223];
    let err = env.reset_to_state(&[0.0; 3], &[0.0; 79], &[0.0; 38], &mut obs).unwrap_err();
    assert!(err.to_string().contains("qpos 3"), "{err}");
    let mut qvel = vec![0.0; 79];
    qvel[0] = f64::NAN;
    let qpos = env.qpos().to_vec();
    assert!(env.reset_to_state(&qpos, &qvel, &[0.0; 38], &mut obs).is_err());
    let spec = envs::TaskSpec::new("dog-stand").with("actuation", "motor");
    let err = envs::EnvFactory::make(&TaskRegistry, &spec).err().unwrap();
    assert!(err.to_string().contains("actuation"), "{err}");
    let err = envs::EnvFactory::make(&TaskRegistry, &envs::TaskSpec::new("dog-sit")).err().unwrap();
    assert!(err.to_string().contains("dog-sit") && err.to_string().contains("dog-stand"), "{err}");
}

#[test]
fn registry_makes_every_listed_task() {
    for task in mujoco_tasks::task_list() {
        let env = envs::EnvFactory::make(&TaskRegistry, &envs::TaskSpec::new(task.name)).unwrap();
        assert_eq!(env.spec().name, task.name);
    }
}

#[test]
fn vector_of_dog_stands_is_identical_for_any_thread_count() {
    use envs::{TaskSpec, VecEnv, vec_env::VecStep};
    let task = TaskSpec::new("dog-stand");
    let mut serial = VecEnv::new(&TaskRegistry, &task, 2, 9, 1).unwrap();
    let mut threaded = VecEnv::new(&TaskRegistry, &task, 2, 9, 2).unwrap();
    assert_eq!(serial.obs(), threaded.obs());
    let (mut a, mut b) = (VecStep::default(), VecStep::default());
    for t in 0..40 {
        let actions: Vec<f64> = (0..76).map(|i| ((t * 76 + i) as f64 * 0.61).cos()).collect();
        serial.step(&actions, &mut a).unwrap();
        threaded.step(&actions, &mut b).unwrap();
        assert_eq!(a.reward, b.reward);
        assert_eq!(serial.obs(), threaded.obs());
    }
}

/// The process's model (loaded from the model cache when an entry exists) serialises to the same
/// bytes as a model compiled from the wheel's XML right now.
#[test]
fn the_cached_model_equals_a_fresh_compile() {
    let serialised = |m: &mujoco_rs::prelude::MjModel| {
        let mut buf = vec![0u8; m.size()];
        m.save_to_buffer(&mut buf).unwrap();
        buf
    };
    let shared = mujoco_tasks::dog_stand::dog_stand_model().unwrap();
    let fresh = mujoco_tasks::dog_stand::build_dog_stand_model().unwrap();
    assert!(serialised(shared) == serialised(&fresh), "the cached dog-stand model differs from a fresh compile");
}

/// The model without textures steps exactly as dm_control's model with them: the same states,
/// sensor readings and actuator activations, bit for bit, under the same controls.
#[test]
fn the_model_without_textures_steps_as_dm_controls() {
    use mujoco_rs::prelude::*;
    let textured = mujoco_tasks::dog_stand::dog_stand_spec().unwrap().compile().unwrap();
    let ours = mujoco_tasks::dog_stand::dog_stand_model().unwrap();
    assert!(textured.ffi().ntex > 0, "dm_control's dog has textures");
    assert_eq!(ours.ffi().ntex, 0);
    assert!(ours.size() + 15_000_000 < textured.size(), "{} vs {} bytes", ours.size(), textured.size());
    let mut a = MjData::new(Box::new(textured));
    let mut b = MjData::new(Box::new(ours.clone()));
    let nu = ours.ffi().nu as usize;
    for t in 0..600 {
        let ctrl: Vec<f64> = (0..nu).map(|i| ((t * nu + i) as f64 * 0.37).sin()).collect();
        a.ctrl_mut().copy_from_slice(&ctrl);
        b.ctrl_mut().copy_from_slice(&ctrl);
        a.step();
        b.step();
        assert_eq!(a.qpos(), b.qpos(), "qpos at step {t}");
        assert_eq!(a.qvel(), b.qvel(), "qvel at step {t}");
        assert_eq!(a.act(), b.act(), "act at step {t}");
        assert_eq!(a.sensordata(), b.sensordata(), "sensors at step {t}");
    }
}
