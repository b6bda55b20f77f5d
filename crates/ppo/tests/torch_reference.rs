//! The trainer's minibatch step against a PyTorch reference (`tools/torch_reference.py`): CleanRL's
//! loss with autograd in float64 and the paper's appendix estimator of H(a) written as in the
//! paper, fed the same weights, minibatches and estimator noise. Three consecutive steps of the
//! Dog-size `cleanrl-dog` network (223-64-64-38 tanh actor, 223-64-64-1 critic, minibatches of 64)
//! for H(u), no entropy and H(a), with means near zero and with means deep in the tanh tail
//! (|mu| ~ 3), and H(a) once more on the [0, 1] map. Compared: the loss terms, the pre-clip gradient
//! of every parameter, the global gradient norm, and the parameters after the three Adam steps.
//! The f64 path must agree to 1e-9 of each group's largest value; the f32 fast-math training path
//! (same weights, rounded to f32) to 1e-4 for gradients and to 1e-3 of the learning rate for the
//! parameter changes.
//!
//! The f64 runs are compared a second time with bppo's CleanRL-style script (`python -m
//! bppo.cleanrl_ppo`): its `Agent`, its `ppo_loss` and its optimiser on the same inputs, to the
//! same 1e-9.

mod common;

use common::{floats, rel, run_reference};

use envs::EnvSpec;
use nn::real::Real;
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

const OBS: usize = 223;
const ACT: usize = 38;
const N: usize = 64;
const STEPS: usize = 3;

struct Case {
    condition: Condition,
    tail: bool,
    unit_box: bool,
}

/// A minibatch drawn the way a rollout would give it: latent samples from the current policy, old
/// log-probabilities and values near the current ones (so that some ratios and values clip).
struct Batch {
    obs: Vec<f64>,
    samples: Vec<f64>,
    old_logp: Vec<f64>,
    adv: Vec<f64>,
    ret: Vec<f64>,
    old_v: Vec<f64>,
    eps: Vec<f64>,
}

fn n01(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

fn batches<T: Real>(p: &Policy<T>, noise: usize, rng: &mut ChaCha8Rng) -> Vec<Batch> {
    (0..STEPS)
        .map(|_| {
            // Observations in the network precision, so that both sides see the same numbers.
            let obs: Vec<f64> = (0..N * OBS).map(|_| T::from_f64(n01(rng)).to_f64()).collect();
            let mu = p.actor_outputs_normalized(&obs, N);
            let v = p.values_normalized(&obs, N);
            let samples: Vec<f64> = (0..N * ACT).map(|k| mu[k] + p.log_std[k % ACT].exp() * n01(rng)).collect();
            let old_logp = (0..N)
                .map(|s| {
                    p.head.log_prob(&mu[s * ACT..(s + 1) * ACT], &p.log_std, &samples[s * ACT..(s + 1) * ACT]).unwrap()
                        + 0.3 * n01(rng)
                })
                .collect();
            Batch {
                obs,
                samples,
                old_logp,
                adv: (0..N).map(|_| n01(rng)).collect(),
                ret: v.iter().map(|x| x + n01(rng)).collect(),
                old_v: v.iter().map(|x| x + 0.3 * n01(rng)).collect(),
                eps: (0..N * noise).map(|_| n01(rng)).collect(),
            }
        })
        .collect()
}

struct RustRun {
    stats: Vec<(f64, f64, f64, f64, f64)>,
    grads: Vec<(Vec<f64>, Vec<f64>, Vec<f64>)>,
    before: (Vec<f64>, Vec<f64>, Vec<f64>),
    after: (Vec<f64>, Vec<f64>, Vec<f64>),
    input: Value,
}

fn params<T: Real>(p: &Policy<T>) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    (
        p.actor.params.iter().map(|x| x.to_f64()).collect(),
        p.critic.params.iter().map(|x| x.to_f64()).collect(),
        p.log_std.clone(),
    )
}

fn run<T: Real>(case: &Case, precision: Precision) -> RustRun {
    let mut cfg = TrainConfig::cleanrl_dog();
    cfg.condition = case.condition;
    cfg.precision = precision;
    let (lo, hi) = if case.unit_box { (0.0, 1.0) } else { (-1.0, 1.0) };
    let spec = EnvSpec {
        name: "reference".into(),
        obs_dim: OBS,
        action_dim: ACT,
        action_low: vec![lo; ACT],
        action_high: vec![hi; ACT],
        control_dt: 0.025,
        max_episode_steps: 1000,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(2024 + case.tail as u64);
    let mut p = Policy::<T>::new(&cfg, &spec, &mut rng).unwrap();
    for l in p.log_std.iter_mut() {
        *l = -0.5 + 0.3 * n01(&mut rng);
    }
    if case.tail {
        // The output bias puts the means near +-3; the 0.01-scale output weights keep them there.
        let n = p.actor.params.len();
        for i in 0..ACT {
            p.actor.params[n - ACT + i] = T::from_f64(if i % 2 == 0 { 3.0 } else { -3.0 });
        }
    }
    let settings = cfg.loss_settings().unwrap();
    let noise = settings.objective.entropy_noise_per_state(ACT);
    let data = batches(&p, noise, &mut rng);
    let before = params(&p);
    let mut adam = p.new_adam(cfg.adam_eps);
    let threads = UpdateThreads::new(1).unwrap();
    let mut ws = StepWorkspace::<T>::default();
    let lr = cfg.learning_rate;
    let (mut stats, mut grads) = (Vec::new(), Vec::new());
    for b in &data {
        let obs_t: Vec<T> = b.obs.iter().map(|&x| T::from_f64(x)).collect();
        let mb = MinibatchInput {
            n: N,
            obs: &obs_t,
            rollout: RolloutRows {
                samples: &b.samples,
                old_logp: &b.old_logp,
                advantages: &b.adv,
                returns: &b.ret,
                old_values: &b.old_v,
                entropy_eps: &b.eps,
            },
        };
        let r = minibatch_step(&mut p, &settings, &mut adam, &threads, lr, cfg.max_grad_norm, &mb, &mut ws)
            .unwrap()
            .unwrap();
        stats.push((r.stats.total, r.stats.pg_loss, r.stats.v_loss, r.stats.entropy, r.grad_norm));
        grads.push((
            ws.grad_actor.iter().map(|x| x.to_f64()).collect(),
            ws.grad_critic.iter().map(|x| x.to_f64()).collect(),
            ws.loss_grads.d_log_std.clone(),
        ));
    }
    let entropy = match (settings.objective.entropy_bonus, settings.objective.entropy) {
        (false, _) => "none",
        (true, EntropyTerm::Latent) => "latent",
        (true, EntropyTerm::Executed { .. }) => "executed",
        (true, EntropyTerm::Beta) => unreachable!("tanh heads"),
    };
    let input = json!({
        "activation": match cfg.network.activation { nn::mlp::Activation::Tanh => "tanh", nn::mlp::Activation::Relu => "relu" },
        "actor_sizes": p.actor.sizes(),
        "critic_sizes": p.critic.sizes(),
        "actor": before.0,
        "critic": before.1,
        "log_std": before.2,
        "squash": p.head.squash.to_string(),
        "entropy": entropy,
        "settings": {
            "clip_coef": settings.clip_coef,
            "clip_vloss": settings.clip_vloss,
            "vf_clip_coef": settings.vf_clip_coef,
            "vf_coef": settings.vf_coef,
            "value_loss_scale": settings.value_loss_scale,
            "norm_adv": settings.norm_adv,
            "ent_coef": settings.objective.ent_coef,
            "max_grad_norm": cfg.max_grad_norm,
            "lr": lr,
            "adam_eps": cfg.adam_eps,
        },
        "minibatches": data.iter().map(|b| json!({
            "n": N,
            "obs": b.obs,
            "samples": b.samples,
            "old_logp": b.old_logp,
            "advantages": b.adv,
            "returns": b.ret,
            "old_values": b.old_v,
            "entropy_eps": b.eps,
        })).collect::<Vec<_>>(),
    });
    RustRun { stats, grads, before, after: params(&p), input }
}

fn compare(name: &str, r: &RustRun, reference: &Value, grad_tol: f64, step_tol: f64, lr: f64) -> f64 {
    let mut worst = 0.0f64;
    for (k, step) in reference["steps"].as_array().unwrap().iter().enumerate() {
        let (total, pg, v, h, norm) = r.stats[k];
        for (what, got, want) in [
            ("loss", total, &step["loss"]),
            ("policy loss", pg, &step["pg_loss"]),
            ("value loss", v, &step["v_loss"]),
            ("entropy", h, &step["entropy"]),
            ("gradient norm", norm, &step["grad_norm"]),
        ] {
            let want = want.as_f64().unwrap();
            let e = (got - want).abs() / want.abs().max(1e-12);
            worst = worst.max(e);
            assert!(e <= grad_tol, "{name} step {k} {what}: bppo {got} vs torch {want} (relative {e:.2e})");
        }
        let (ga, gc, gl) = &r.grads[k];
        for (what, got, want) in [
            ("actor gradient", ga, &step["grad_actor"]),
            ("critic gradient", gc, &step["grad_critic"]),
            ("log sigma gradient", gl, &step["grad_log_std"]),
        ] {
            let e = rel(got, &floats(want));
            worst = worst.max(e);
            assert!(e <= grad_tol, "{name} step {k} {what}: relative difference {e:.2e} > {grad_tol:.0e}");
        }
    }
    // Parameter changes over the three Adam steps, relative to the learning rate.
    for (what, before, after, want) in [
        ("actor", &r.before.0, &r.after.0, &reference["actor"]),
        ("critic", &r.before.1, &r.after.1, &reference["critic"]),
        ("log sigma", &r.before.2, &r.after.2, &reference["log_std"]),
    ] {
        let want = floats(want);
        let e = before
            .iter()
            .zip(after)
            .zip(&want)
            .map(|((b, a), w)| ((a - b) - (w - b)).abs() / lr)
            .fold(0.0f64, f64::max);
        assert!(e <= step_tol, "{name} {what}: parameter change differs from torch's by {e:.2e} of lr");
    }
    worst
}

#[test]
fn minibatch_steps_match_pytorch_autograd_and_adam() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        Case { condition: Condition::Latent, tail: false, unit_box: false },
        Case { condition: Condition::None, tail: false, unit_box: false },
        Case { condition: Condition::Executed, tail: false, unit_box: false },
        Case { condition: Condition::Latent, tail: true, unit_box: false },
        Case { condition: Condition::None, tail: true, unit_box: false },
        Case { condition: Condition::Executed, tail: true, unit_box: false },
        Case { condition: Condition::Executed, tail: true, unit_box: true },
    ];
    let lr = TrainConfig::cleanrl_dog().learning_rate;
    let mut runs = Vec::new();
    for c in &cases {
        let name =
            format!("{}{}{}", c.condition, if c.tail { "-tail" } else { "" }, if c.unit_box { "-unit" } else { "" });
        runs.push((format!("{name} f64"), run::<f64>(c, Precision::F64), 1e-9, 1e-9));
        runs.push((format!("{name} f32"), run::<f32>(c, Precision::F32), 1e-4, 1e-3));
    }
    let inputs: Vec<(String, &Value)> = runs.iter().map(|r| (r.0.replace(' ', "-"), &r.1.input)).collect();
    let wants = run_reference("torch_reference.py", &[], &inputs, dir.path());
    let mut report = String::new();
    for ((name, r, grad_tol, step_tol), want) in runs.iter().zip(&wants) {
        let worst = compare(name, r, want, *grad_tol, *step_tol, lr);
        report += &format!("{name}: largest relative difference {worst:.1e}\n");
    }
    let f64_runs: Vec<_> = runs.iter().filter(|r| r.0.ends_with("f64")).collect();
    let f64_inputs: Vec<(String, &Value)> = f64_runs.iter().map(|r| (r.0.replace(' ', "-"), &r.1.input)).collect();
    let script = run_reference("torch_reference.py", &["--cleanrl-script"], &f64_inputs, dir.path());
    for ((name, r, grad_tol, step_tol), want) in f64_runs.into_iter().zip(&script) {
        let worst = compare(&format!("{name} (bppo.cleanrl_ppo)"), r, want, *grad_tol, *step_tol, lr);
        report += &format!("{name} against bppo.cleanrl_ppo: largest relative difference {worst:.1e}\n");
    }
    // The largest relative differences, for the record (`cargo test -- --nocapture`).
    println!("{report}");
}
