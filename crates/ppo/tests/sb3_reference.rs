//! The trainer's minibatch step against Stable-Baselines3's own PPO update (`tools/sb3_reference.py`
//! runs `bppo.sb3.PPO.train` on one epoch of one minibatch, in float64): the `sb3-myoleg` network
//! (101-512-512-80 ReLU actor and critic, the [0, 1] box through the tanh map) on a rollout of 128
//! states, for every condition: H(u), no entropy, H(a) (the same estimator normals: the ones SB3's
//! policy drew), and both mean penalties with their matched lambda. SB3 permutes the buffer; bppo's
//! step gets the same minibatch in SB3's order. Compared: SB3's logged policy, value and total
//! losses and its regulariser (`train/entropy_loss`, which `bppo.sb3` makes `-c_ent H + lambda P`),
//! the gradient of every parameter before the norm clip, the norm, and the parameters after Adam,
//! to 1e-9 of each group's largest value.

mod common;

use common::{floats, rel, run_reference};

use envs::EnvSpec;
use nn::threads::UpdateThreads;
use ppo::config::{Precision, TrainConfig};
use ppo::loss::RolloutRows;
use ppo::objective::{Condition, EntropyTerm};
use ppo::policy::{Policy, PolicyEval};
use ppo::step::{MinibatchInput, StepWorkspace, minibatch_step};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::{Value, json};

const OBS: usize = 101;
const ACT: usize = 80;
const N: usize = 128;

fn n01(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// A policy at a point away from its initialisation, and a rollout drawn from it.
struct Case {
    condition: Condition,
    cfg: TrainConfig,
    policy: Policy<f64>,
    /// Per state: observation, latent sample, old log-probability, advantage, return, old value.
    rollout: [Vec<f64>; 6],
    input: Value,
}

fn case(condition: Condition, seed: u64) -> Case {
    let mut cfg = TrainConfig::sb3_myoleg();
    cfg.condition = condition;
    cfg.precision = Precision::F64;
    let spec = EnvSpec {
        name: "reference".into(),
        obs_dim: OBS,
        action_dim: ACT,
        action_low: vec![0.0; ACT],
        action_high: vec![1.0; ACT],
        control_dt: 0.004,
        max_episode_steps: 1000,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut p = Policy::<f64>::new(&cfg, &spec, &mut rng).unwrap();
    for l in p.log_std.iter_mut() {
        *l = -0.5 + 0.3 * n01(&mut rng);
    }
    // Means spread over the tanh's linear part and its tail (the output bias), so that the
    // executed entropy and the penalties have gradients of every size.
    let n = p.actor.params.len();
    for i in 0..ACT {
        p.actor.params[n - ACT + i] = 2.5 * n01(&mut rng);
    }
    // Observations that are float32 values, which SB3 hands its features extractor as float32.
    let obs: Vec<f64> = (0..N * OBS).map(|_| n01(&mut rng) as f32 as f64).collect();
    let mu = p.actor_outputs_normalized(&obs, N);
    let v = p.values_normalized(&obs, N);
    // Latent samples as SB3's rollout buffer hands them to the loss: float32 values.
    let samples: Vec<f64> =
        (0..N * ACT).map(|k| (mu[k] + p.log_std[k % ACT].exp() * n01(&mut rng)) as f32 as f64).collect();
    let old_logp: Vec<f64> = (0..N)
        .map(|s| {
            p.head.log_prob(&mu[s * ACT..(s + 1) * ACT], &p.log_std, &samples[s * ACT..(s + 1) * ACT]).unwrap()
                + 0.3 * n01(&mut rng)
        })
        .collect();
    let adv: Vec<f64> = (0..N).map(|_| n01(&mut rng)).collect();
    let ret: Vec<f64> = v.iter().map(|x| x + n01(&mut rng)).collect();
    let old_v: Vec<f64> = v.iter().map(|x| x + 0.3 * n01(&mut rng)).collect();
    let settings = cfg.loss_settings().unwrap();
    let obj = settings.objective;
    let (entropy, mean_penalty, penalty_coef) = match (obj.entropy_bonus, obj.entropy, obj.penalty) {
        (_, _, Some((kind, lambda))) => ("none", Some(kind.to_string()), lambda),
        (false, _, None) => ("none", None, 0.0),
        (true, EntropyTerm::Latent, None) => ("latent", None, 0.0),
        (true, EntropyTerm::Executed { .. }, None) => ("executed", None, 0.0),
        (true, EntropyTerm::Beta, None) => unreachable!("a tanh head"),
    };
    let input = json!({
        "n": N,
        "obs_dim": OBS,
        "action_dim": ACT,
        "low": 0.0,
        "high": 1.0,
        "activation": cfg.network.activation,
        "actor_sizes": p.actor.sizes(),
        "critic_sizes": p.critic.sizes(),
        "actor": p.actor.params,
        "critic": p.critic.params,
        "log_std": p.log_std,
        "entropy": entropy,
        "mean_penalty": mean_penalty,
        "penalty_coef": penalty_coef,
        "noise_seed": seed,
        "permutation_seed": seed + 1,
        "settings": {
            "clip_coef": settings.clip_coef,
            "clip_vloss": settings.clip_vloss,
            "vf_coef": settings.vf_coef,
            "value_loss_scale": settings.value_loss_scale,
            "norm_adv": settings.norm_adv,
            "ent_coef": obj.ent_coef,
            "ent_samples": cfg.executed_samples,
            "max_grad_norm": cfg.max_grad_norm,
            "lr": cfg.learning_rate,
            "adam_eps": cfg.adam_eps,
            "latent_box": cfg.latent_box,
        },
        "rollout": {
            "obs": obs, "samples": samples, "old_logp": old_logp,
            "advantages": adv, "returns": ret, "old_values": old_v,
        },
    });
    let rollout = [obs, samples, old_logp, adv, ret, old_v];
    Case { condition, cfg, policy: p, rollout, input }
}

/// bppo's step on the minibatch SB3 trained on, compared with SB3's numbers.
fn compare(mut c: Case, want: &Value) -> f64 {
    let perm: Vec<usize> =
        want["permutation"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as usize).collect();
    assert_eq!(perm.len(), N);
    let widths = [OBS, ACT, 1, 1, 1, 1];
    let rows: Vec<Vec<f64>> = c
        .rollout
        .iter()
        .zip(widths)
        .map(|(col, w)| perm.iter().flat_map(|&i| col[i * w..(i + 1) * w].iter().copied()).collect())
        .collect();
    let eps = floats(&want["entropy_eps"]);
    let settings = c.cfg.loss_settings().unwrap();
    assert_eq!(eps.len(), N * settings.objective.entropy_noise_per_state(ACT), "{}: estimator normals", c.condition);
    let before = (c.policy.actor.params.clone(), c.policy.critic.params.clone(), c.policy.log_std.clone());
    let mut adam = c.policy.new_adam(c.cfg.adam_eps);
    let threads = UpdateThreads::new(1).unwrap();
    let mut ws = StepWorkspace::<f64>::default();
    let mb = MinibatchInput {
        n: N,
        obs: &rows[0],
        rollout: RolloutRows {
            samples: &rows[1],
            old_logp: &rows[2],
            advantages: &rows[3],
            returns: &rows[4],
            old_values: &rows[5],
            entropy_eps: &eps,
        },
    };
    let lr = c.cfg.learning_rate;
    let r = minibatch_step(&mut c.policy, &settings, &mut adam, &threads, lr, c.cfg.max_grad_norm, &mb, &mut ws)
        .unwrap()
        .unwrap();
    let name = c.condition;
    let mut worst = 0.0f64;
    for (what, got, key) in [
        ("policy loss", r.stats.pg_loss, "pg_loss"),
        ("value loss", r.stats.v_loss, "v_loss"),
        ("regulariser", r.stats.entropy_loss + r.stats.penalty_loss, "regulariser"),
        ("loss", r.stats.total, "loss"),
        ("gradient norm", r.grad_norm, "grad_norm"),
    ] {
        let w = want[key].as_f64().unwrap();
        // Relative to the loss's own scale: the regulariser of "none" is exactly 0 on both sides.
        let e = (got - w).abs() / w.abs().max(r.stats.total.abs()).max(1e-12);
        worst = worst.max(e);
        assert!(e <= 1e-9, "{name} {what}: bppo {got} vs SB3 {w} (relative {e:.2e})");
    }
    for (what, got, key) in [
        ("actor gradient", &ws.grad_actor, "grad_actor"),
        ("critic gradient", &ws.grad_critic, "grad_critic"),
        ("log sigma gradient", &ws.loss_grads.d_log_std, "grad_log_std"),
    ] {
        let e = rel(got, &floats(&want[key]));
        worst = worst.max(e);
        assert!(e <= 1e-9, "{name} {what}: relative difference {e:.2e}");
    }
    for (what, before, after, key) in [
        ("actor", &before.0, &c.policy.actor.params, "actor"),
        ("critic", &before.1, &c.policy.critic.params, "critic"),
        ("log sigma", &before.2, &c.policy.log_std, "log_std"),
    ] {
        let w = floats(&want[key]);
        let e =
            before.iter().zip(after).zip(&w).map(|((b, a), w)| ((a - b) - (w - b)).abs() / lr).fold(0.0f64, f64::max);
        assert!(e <= 1e-9, "{name} {what}: the Adam step differs from SB3's by {e:.2e} of lr");
    }
    worst
}

#[test]
fn a_minibatch_step_matches_stable_baselines3_ppo_for_every_condition() {
    let dir = tempfile::tempdir().unwrap();
    let conditions =
        [Condition::Latent, Condition::None, Condition::Executed, Condition::Tanh2Penalty, Condition::L2Penalty];
    let cases: Vec<Case> = conditions.iter().enumerate().map(|(i, &c)| case(c, 40 + i as u64)).collect();
    let inputs: Vec<(String, &Value)> = cases.iter().map(|c| (c.condition.to_string(), &c.input)).collect();
    let wants = run_reference("sb3_reference.py", &[], &inputs, dir.path());
    let mut report = String::new();
    for (c, want) in cases.into_iter().zip(&wants) {
        let name = c.condition;
        let worst = compare(c, want);
        report += &format!("{name}: largest relative difference {worst:.1e}\n");
    }
    // The largest relative differences, for the record (`cargo test -- --nocapture`).
    println!("{report}");
}
