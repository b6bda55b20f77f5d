//! `myoleg-walk`: spec, reset purity, the variants doing exactly what they claim, reward
//! `eq:myo_reward` against the observation, termination and instability.

use std::collections::BTreeMap;

use envs::{Env, EnvFactory, TaskSpec};
use mujoco_rs::prelude::*;
use mujoco_tasks::TaskRegistry;
use mujoco_tasks::myoleg::{
    Actuation, MOTOR_GEAR, MuscleDynamics, MyoLegOptions, MyoLegWalk, NUM_MUSCLES, OBS_DIM, SYMMETRIC_TAU,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn env(actuation: &str, dynamics: &str) -> MyoLegWalk {
    let mut o = BTreeMap::new();
    o.insert("actuation".to_string(), actuation.to_string());
    o.insert("muscle-dynamics".to_string(), dynamics.to_string());
    MyoLegWalk::from_options(&o).unwrap()
}

fn random_action(env: &MyoLegWalk, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let s = env.spec();
    (0..s.action_dim).map(|i| rng.random_range(s.action_low[i]..s.action_high[i])).collect()
}

#[test]
fn every_variant_has_the_paper_sizes() {
    for actuation in ["muscle", "motor"] {
        for dynamics in ["filter", "override", "symmetric-tau"] {
            let task = TaskSpec::new("myoleg-walk").with("actuation", actuation).with("muscle-dynamics", dynamics);
            let mut e = TaskRegistry.make(&task).unwrap();
            let s = e.spec().clone();
            assert_eq!(s.name, "myoleg-walk");
            assert_eq!(s.obs_dim, 101);
            assert_eq!(s.control_dt, 0.004);
            assert_eq!(s.max_episode_steps, 1000);
            let (dim, lo, hi) = if actuation == "muscle" { (80, 0.0, 1.0) } else { (14, -1.0, 1.0) };
            assert_eq!(s.action_dim, dim);
            assert!(s.action_low.iter().all(|&x| x == lo) && s.action_high.iter().all(|&x| x == hi));
            let mut obs = vec![0.0; 101];
            e.reset(3, &mut obs).unwrap();
            let out = e.step(&vec![0.5 * (lo + hi); dim], &mut obs).unwrap();
            assert!(obs.iter().all(|x| x.is_finite()));
            assert!(!out.unstable);
        }
    }
}

#[test]
fn bad_options_are_named_errors() {
    for (k, v, needle) in [
        ("actuation", "muscles", "\"muscles\""),
        ("muscle-dynamics", "fast", "\"fast\""),
        ("velocity-reward", "maybe", "\"maybe\""),
        ("cycle-period", "-1", "\"-1\""),
        ("gear", "3", "\"gear\""),
    ] {
        let mut o = BTreeMap::new();
        o.insert(k.to_string(), v.to_string());
        let err = MyoLegOptions::from_options(&o).unwrap_err().to_string();
        assert!(err.contains(needle), "{err}");
    }
}

#[test]
fn reset_is_a_pure_function_of_the_seed() {
    let mut a = env("muscle", "filter");
    let mut b = env("muscle", "filter");
    let (mut oa, mut ob) = (vec![0.0; OBS_DIM], vec![0.0; OBS_DIM]);
    a.reset(7, &mut oa);
    // Disturb b's history first.
    b.reset(1, &mut ob);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for _ in 0..20 {
        let act = random_action(&b, &mut rng);
        b.step(&act, &mut ob);
    }
    b.reset(7, &mut ob);
    assert_eq!(oa.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), ob.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
    assert_eq!(a.data().qpos(), b.data().qpos());
    assert_eq!(a.data().qvel(), b.data().qvel());
    assert_eq!(a.data().act(), b.data().act());
    // Same actions from the same reset give the same trajectory.
    let mut rng_a = ChaCha8Rng::seed_from_u64(5);
    let mut rng_b = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..25 {
        let (x, y) = (random_action(&a, &mut rng_a), random_action(&b, &mut rng_b));
        let (ra, rb) = (a.step(&x, &mut oa), b.step(&y, &mut ob));
        assert_eq!(ra, rb);
        assert_eq!(oa, ob);
    }
    // Another seed gives another state.
    let mut oc = vec![0.0; OBS_DIM];
    a.reset(8, &mut oc);
    let phase8 = a.initial_phase();
    a.reset(7, &mut oa);
    assert_ne!(phase8, a.initial_phase());
    let diff = oa.iter().zip(&oc).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    assert!(diff > 1e-4, "seed 7 vs 8 differ by {diff}");
}

#[test]
fn reference_reset_starts_on_the_reference_with_feet_on_the_floor() {
    let mut e = env("muscle", "filter");
    let mut obs = vec![0.0; OBS_DIM];
    for seed in 0..5 {
        e.reset(seed, &mut obs);
        let frame = e.reference().at_phase(e.initial_phase());
        assert_eq!(&obs[85..99], &frame.q[..], "q* in the observation is the reset phase's");
        let q = e.tracked_q();
        for j in 0..14 {
            assert!((q[j] - frame.q[j]).abs() <= 0.02 + 1e-12, "joint {j}: {} vs {}", q[j], frame.q[j]);
        }
        // The lowest collision geom is 1 mm above the floor (contacts start within the margin).
        let model = e.model().clone();
        let floor = model.name_to_id(MjtObjBase::mjOBJ_GEOM, "floor").unwrap();
        let mut data = MjData::new(&model);
        data.qpos_mut().copy_from_slice(e.data().qpos());
        data.forward();
        let lowest = (0..model.ffi().ngeom as usize)
            .filter(|&g| model.geom_contype()[g] != 0 && model.geom_bodyid()[g] != 0)
            .map(|g| data.geom_distance(floor, g, 2.0, None))
            .fold(f64::INFINITY, f64::min);
        assert!((lowest - 0.001).abs() < 1e-9, "seed {seed}: lowest geom {lowest} m above the floor");
        // Close to the reference: the first step earns most of the ceiling of 17.
        let out = e.step(&[0.0; 80], &mut obs);
        assert!(out.reward > 10.0 && out.reward <= 17.0, "seed {seed}: first reward {}", out.reward);
    }
}

#[test]
fn standing_reset_is_the_keyframe_at_phase_zero() {
    let mut o = BTreeMap::new();
    o.insert("reset-pose".to_string(), "standing".to_string());
    let mut e = MyoLegWalk::from_options(&o).unwrap();
    let mut obs = vec![0.0; OBS_DIM];
    e.reset(3, &mut obs);
    assert_eq!(e.initial_phase(), 0.0);
    let key0 = e.model().key_qpos()[0..35].to_vec();
    let qpos = e.data().qpos();
    assert_eq!(&qpos[0..7], &key0[0..7], "root as in keyframe 0");
    let max_dev = (7..35).map(|i| (qpos[i] - key0[i]).abs()).fold(0.0, f64::max);
    assert!(max_dev > 0.0 && max_dev < 0.05, "joint noise {max_dev}");
    assert!(e.data().qvel().iter().all(|&v| v == 0.0));
    assert_eq!(&obs[99..101], &[0.0, 1.0]);
}

#[test]
fn symmetric_tau_sets_deactivation_equal_to_activation() {
    let filter = env("muscle", "filter");
    let sym = env("muscle", "symmetric-tau");
    for i in 0..NUM_MUSCLES {
        assert_eq!(filter.model().actuator_dynprm()[i][..3], [0.01, 0.04, 0.0]);
        let p = sym.model().actuator_dynprm()[i];
        assert_eq!(p[0], SYMMETRIC_TAU);
        assert_eq!(p[1], p[0], "muscle {i}: tau_deact {} != tau_act {}", p[1], p[0]);
        assert_eq!(p[2], 0.0);
        // Nothing else about the muscle changes.
        assert_eq!(filter.model().actuator_gainprm()[i], sym.model().actuator_gainprm()[i]);
        assert_eq!(filter.model().actuator_biasprm()[i], sym.model().actuator_biasprm()[i]);
    }
    // Deactivation is now faster: after a step of full command and a step of zero command the
    // symmetric model has decayed further.
    let mut decayed = [0.0; 2];
    for (k, mut e) in [filter, sym].into_iter().enumerate() {
        let mut obs = vec![0.0; OBS_DIM];
        e.reset(0, &mut obs);
        for _ in 0..10 {
            e.step(&[1.0; 80], &mut obs);
        }
        let peak = e.data().act()[0];
        e.step(&[0.0; 80], &mut obs);
        decayed[k] = peak - e.data().act()[0];
    }
    assert!(decayed[1] > 1.5 * decayed[0], "decay filter {} vs symmetric {}", decayed[0], decayed[1]);
}

#[test]
fn instances_of_a_variant_share_one_compiled_model_and_nothing_else() {
    let (a, b) = (env("muscle", "filter"), env("motor", "override"));
    // Actuation and the activation override act on the data, not the model: one copy serves both.
    assert!(std::ptr::eq(a.model(), b.model()));
    assert!(!std::ptr::eq(a.model(), env("muscle", "symmetric-tau").model()));
    // An instance stepped alone and one stepped in turn with another on the same model agree bit for bit.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let actions: Vec<Vec<f64>> = (0..40).map(|_| random_action(&a, &mut rng)).collect();
    let run = |interleave: bool| -> Vec<u64> {
        let (mut e, mut other) = (env("muscle", "filter"), env("muscle", "filter"));
        let (mut obs, mut other_obs) = (vec![0.0; OBS_DIM], vec![0.0; OBS_DIM]);
        e.reset(5, &mut obs);
        other.reset(6, &mut other_obs);
        let mut bits = Vec::new();
        for (t, action) in actions.iter().enumerate() {
            if interleave {
                other.step(&actions[actions.len() - 1 - t], &mut other_obs);
            }
            e.step(action, &mut obs);
            bits.extend(obs.iter().map(|x| x.to_bits()));
        }
        bits
    };
    assert_eq!(run(false), run(true));
}

#[test]
fn override_sets_activation_to_the_command_after_one_step() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut over = env("muscle", "override");
    let mut filt = env("muscle", "filter");
    let mut obs = vec![0.0; OBS_DIM];
    over.reset(0, &mut obs);
    filt.reset(0, &mut obs);
    assert_eq!(over.model().actuator_dynprm()[0][..2], [0.01, 0.04], "override keeps the model");
    for _ in 0..5 {
        let a = random_action(&over, &mut rng);
        over.step(&a, &mut obs);
        filt.step(&a, &mut obs);
        for i in 0..NUM_MUSCLES {
            assert_eq!(over.data().act()[i].to_bits(), a[i].to_bits(), "muscle {i}");
        }
        let lag = (0..NUM_MUSCLES).map(|i| (filt.data().act()[i] - a[i]).abs()).fold(0.0, f64::max);
        assert!(lag > 0.05, "the native filter lags the command (max lag {lag})");
    }
}

#[test]
fn motor_actuation_leaves_muscles_unactivated_and_muscle_actuation_leaves_motors_idle() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut motor = env("motor", "filter");
    let mut obs = vec![0.0; OBS_DIM];
    motor.reset(0, &mut obs);
    assert_eq!(motor.model().actuator_gear()[NUM_MUSCLES][0], MOTOR_GEAR);
    for _ in 0..50 {
        let a = random_action(&motor, &mut rng);
        let out = motor.step(&a, &mut obs);
        let d = motor.data();
        assert!(d.act().iter().all(|&x| x == 0.0), "muscle activation left zero");
        assert!(d.ctrl()[..NUM_MUSCLES].iter().all(|&x| x == 0.0));
        assert_eq!(&d.ctrl()[NUM_MUSCLES..], &a[..]);
        // Motor force in actuation space is the command (gain 1); the joint torque is gear x that.
        for j in 0..14 {
            assert_eq!(d.actuator_force()[NUM_MUSCLES + j], a[j]);
        }
        if out.done() {
            motor.reset(1, &mut obs);
        }
    }
    let mut muscle = env("muscle", "filter");
    muscle.reset(0, &mut obs);
    for _ in 0..20 {
        let a = random_action(&muscle, &mut rng);
        muscle.step(&a, &mut obs);
        let d = muscle.data();
        assert!(d.ctrl()[NUM_MUSCLES..].iter().all(|&x| x == 0.0));
        assert!(d.actuator_force()[NUM_MUSCLES..].iter().all(|&x| x == 0.0));
        assert!(d.act().iter().any(|&x| x > 0.0));
    }
}

/// Recomputes `eq:myo_reward` from the observation alone (q and q* from their slices, e and e*
/// likewise), which checks the reward and the observation layout together.
#[test]
fn reward_is_eq_myo_reward_of_the_observed_tracking_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut e = env("muscle", "filter");
    let mut obs = vec![0.0; OBS_DIM];
    e.reset(0, &mut obs);
    let tracked_qpos: Vec<usize> = mujoco_tasks::myoleg::TRACKED_JOINTS
        .iter()
        .map(|j| {
            let id = e.model().name_to_id(MjtObjBase::mjOBJ_JOINT, j).unwrap();
            e.model().jnt_qposadr()[id] as usize
        })
        .collect();
    let mut checked = 0;
    for _ in 0..40 {
        let a = random_action(&e, &mut rng);
        let out = e.step(&a, &mut obs);
        // obs[0..33] is qpos[2..35].
        let sq_q: f64 = (0..14).map(|j| (obs[85 + j] - obs[tracked_qpos[j] - 2]).powi(2)).sum();
        let sq_e: f64 = (0..6).map(|i| (obs[79 + i] - obs[73 + i]).powi(2)).sum();
        let expect = 20.0 * (-40.0 * sq_e).exp() * (0.75 * (-0.857 * sq_q).exp() + 0.10);
        assert!((out.reward - expect).abs() <= 1e-12 * expect.max(1.0), "{} vs {expect}", out.reward);
        assert!(out.reward > 0.0 && out.reward <= 17.0);
        checked += 1;
        if out.done() {
            break;
        }
    }
    assert!(checked > 10);
    // The phase features follow the stated period.
    let period = e.reference().period;
    let t = e.initial_phase() * period + e.steps() as f64 * 0.004;
    let phase = (t / period).rem_euclid(1.0);
    assert!((obs[99] - (2.0 * std::f64::consts::PI * phase).sin()).abs() < 1e-12);
    assert!((obs[100] - (2.0 * std::f64::consts::PI * phase).cos()).abs() < 1e-12);
}

#[test]
fn velocity_term_is_off_by_default_and_real_when_enabled() {
    let mut o = BTreeMap::new();
    o.insert("velocity-reward".to_string(), "on".to_string());
    let mut with_v = MyoLegWalk::from_options(&o).unwrap();
    let mut without = env("muscle", "filter");
    assert!(!without.options().velocity_reward);
    let mut obs = vec![0.0; OBS_DIM];
    with_v.reset(0, &mut obs);
    without.reset(0, &mut obs);
    let a = vec![0.3; 80];
    let mut lower = false;
    for _ in 0..10 {
        let r1 = with_v.step(&a, &mut obs).reward;
        let r0 = without.step(&a, &mut obs).reward;
        assert!(r1 <= r0 + 1e-12);
        lower |= r1 < r0 - 1e-6;
    }
    assert!(lower, "r_v < 1 at some step when the velocity term is on");
}

#[test]
fn reference_follows_the_csv_at_the_stated_period() {
    let e = env("muscle", "filter");
    let r = e.reference();
    assert_eq!(r.rows(), 247);
    assert!((r.period - 133.0 / 120.0).abs() < 1e-15);
    let f0 = r.at(0.0);
    assert_eq!(f0.q, r.q_row(0));
    // hip_flexion_l, knee_angle_l and osl_ankle_angle_r of the CSV's first row; subtalar/mtp 0.
    assert_eq!(f0.q[0], 0.482554915);
    assert_eq!(f0.q[3], -0.051825632);
    assert_eq!(f0.q[11], 0.255768403);
    assert_eq!((f0.q[5], f0.q[6], f0.q[12], f0.q[13]), (0.0, 0.0, 0.0, 0.0));
    // Periodic: one period later is the same frame; half a row is the midpoint.
    let f1 = r.at(r.period);
    for j in 0..14 {
        assert!((f1.q[j] - f0.q[j]).abs() < 1e-9);
    }
    let half = r.at(0.5 * r.period / 247.0);
    assert!((half.q[0] - 0.5 * (r.q_row(0)[0] + r.q_row(1)[0])).abs() < 1e-12);
    // Feet targets: below the pelvis, left foot on the left (+y of the heading frame).
    for i in 0..247 {
        let ee = r.ee_row(i);
        assert!(ee[2] < -0.6 && ee[5] < -0.6, "row {i}: {ee:?}");
        assert!(ee[1] > ee[4], "row {i}: left foot lateral {} vs right {}", ee[1], ee[4]);
    }
}

#[test]
fn a_limp_walker_falls_and_the_episode_terminates() {
    // No muscle command: the walker collapses and the episode terminates early.
    let mut e = env("muscle", "filter");
    let mut obs = vec![0.0; OBS_DIM];
    e.reset(0, &mut obs);
    let mut steps = 0;
    loop {
        let out = e.step(&[0.0; 80], &mut obs);
        steps += 1;
        assert!(!out.unstable);
        if out.done() {
            assert!(out.terminated && !out.truncated, "fell, not truncated");
            assert!(e.fallen());
            break;
        }
        assert!(steps < 1000, "a limp walker should fall within 1000 steps");
    }
    println!("limp walker fell after {steps} control steps");
}

#[test]
fn non_finite_action_is_an_unstable_episode_end_not_a_panic() {
    for (actuation, dynamics) in [("muscle", "filter"), ("muscle", "override"), ("motor", "filter")] {
        let mut e = env(actuation, dynamics);
        let mut obs = vec![0.0; OBS_DIM];
        e.reset(0, &mut obs);
        let mut a = vec![0.0; e.spec().action_dim];
        a[3] = f64::NAN;
        let out = e.step(&a, &mut obs);
        assert!(out.unstable && out.terminated, "{actuation}/{dynamics}: {out:?}");
        assert_eq!(out.reward, 0.0);
        assert!(obs.iter().all(|x| x.is_finite()));
        // The task is usable again after a reset.
        e.reset(0, &mut obs);
        let out = e.step(&vec![0.0; e.spec().action_dim], &mut obs);
        assert!(!out.unstable);
    }
}

#[test]
fn options_round_trip_through_the_registry() {
    let o = MyoLegOptions::default();
    assert_eq!(o.actuation, Actuation::Muscle);
    assert_eq!(o.muscle_dynamics, MuscleDynamics::Filter);
    assert!(TaskRegistry.make(&TaskSpec::new("myoleg-walk").with("actuation", "legs")).is_err());
}
