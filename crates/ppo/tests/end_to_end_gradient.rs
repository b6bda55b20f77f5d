//! The full chain used by the update (actor/critic forward, minibatch loss, backward) against f64
//! central differences of the loss in the network parameters and log sigma, for every condition.

use envs::EnvSpec;
use geometry::penalty::MeanPenalty;
use nn::threads::UpdateThreads;
use ppo::config::TrainConfig;
use ppo::head::HeadKind;
use ppo::loss::RolloutRows;
use ppo::objective::Condition;
use ppo::policy::Policy;
use ppo::step::{MinibatchInput, StepWorkspace, minibatch_step};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

struct Data {
    obs: Vec<f64>,
    samples: Vec<f64>,
    old_logp: Vec<f64>,
    adv: Vec<f64>,
    ret: Vec<f64>,
    old_v: Vec<f64>,
    eps: Vec<f64>,
}

/// The loss and its gradient in the actor, the critic and log sigma (the shared vector, or gSDE's
/// matrix), as the update computes them: one `minibatch_step` on a copy of the policy, read before
/// its clip and Adam step.
fn loss_and_grads(p: &Policy<f64>, cfg: &TrainConfig, d: &Data, n: usize) -> (f64, Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut policy = p.clone();
    let mut adam = policy.new_adam(1e-8);
    let mut ws = StepWorkspace::default();
    let mb = MinibatchInput {
        n,
        obs: &d.obs,
        rollout: RolloutRows {
            samples: &d.samples,
            old_logp: &d.old_logp,
            advantages: &d.adv,
            returns: &d.ret,
            old_values: &d.old_v,
            entropy_eps: &d.eps,
        },
    };
    let settings = cfg.loss_settings().unwrap();
    let threads = UpdateThreads::new(1).unwrap();
    let report = minibatch_step(&mut policy, &settings, &mut adam, &threads, 0.0, 1e9, &mb, &mut ws).unwrap().unwrap();
    let log_std_grad = if p.head.gsde.is_some() {
        ws.gsde_grad.clone()
    } else if p.head.has_log_std_parameter() {
        ws.loss_grads.d_log_std.clone()
    } else {
        Vec::new()
    };
    (report.stats.total, ws.grad_actor.clone(), ws.grad_critic.clone(), log_std_grad)
}

#[test]
fn policy_parameter_gradients_match_finite_differences() {
    use ppo::gsde::Exploration;
    use ppo::head::LogStdKind::{self, Parameter, StateClamp, StateTanh};
    let gaussian = Exploration::Gaussian;
    let cases: [(Condition, HeadKind, LogStdKind, Exploration); 12] = [
        (Condition::Latent, HeadKind::Tanh, Parameter, gaussian),
        (Condition::Executed, HeadKind::Tanh, Parameter, gaussian),
        (Condition::Tanh2Penalty, HeadKind::Tanh, Parameter, gaussian),
        (Condition::L2Penalty, HeadKind::Clip, Parameter, gaussian),
        (Condition::Latent, HeadKind::Beta, Parameter, gaussian),
        // A per-state log sigma: its outputs' rows of the actor's last layer.
        (Condition::Latent, HeadKind::Tanh, StateTanh, gaussian),
        (Condition::Executed, HeadKind::Tanh, StateTanh, gaussian),
        (Condition::Executed, HeadKind::Tanh, StateClamp, gaussian),
        // gSDE: the parameter matrix, with the features held constant.
        (Condition::Latent, HeadKind::Tanh, Parameter, Exploration::Gsde),
        (Condition::None, HeadKind::Tanh, Parameter, Exploration::Gsde),
        (Condition::Executed, HeadKind::Tanh, Parameter, Exploration::Gsde),
        (Condition::L2Penalty, HeadKind::Clip, Parameter, Exploration::Gsde),
    ];
    for (cond, head, log_std, exploration) in cases {
        let mut cfg = TrainConfig::quick();
        cfg.condition = cond;
        cfg.head = head;
        cfg.network.log_std = log_std;
        cfg.exploration = exploration;
        if exploration == Exploration::Gsde {
            cfg.gsde.use_expln = cond == Condition::Executed;
            cfg.gsde.full_std = cond != Condition::None;
        }
        cfg.precision = ppo::config::Precision::F64;
        cfg.ent_coef = 0.05;
        cfg.penalty_coef = Some(0.3);
        cfg.network.actor_hidden = vec![5, 4];
        cfg.network.critic_hidden = vec![6];
        let (od, ad, n) = (3, 2, 6);
        let spec = EnvSpec {
            name: "t".into(),
            obs_dim: od,
            action_dim: ad,
            action_low: vec![-1.0; ad],
            action_high: vec![1.0; ad],
            control_dt: 0.1,
            max_episode_steps: 10,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut p = Policy::<f64>::new(&cfg, &spec, &mut rng).unwrap();
        let mut g = || -> f64 { StandardNormal.sample(&mut rng) };
        // Larger output weights than the 0.01 init so that every term is exercised.
        for x in p.actor.params.iter_mut().chain(p.critic.params.iter_mut()) {
            *x += 0.3 * g();
        }
        for l in p.log_std.iter_mut() {
            *l = 0.2 * g();
        }
        let obs: Vec<f64> = (0..n * od).map(|_| g()).collect();
        let samples: Vec<f64> = if head == HeadKind::Beta {
            (0..n * ad).map(|_| 0.5 + 0.4 * g().tanh()).collect()
        } else {
            (0..n * ad).map(|_| g()).collect()
        };
        let mut d = Data {
            obs,
            samples,
            old_logp: vec![0.0; n],
            adv: (0..n).map(|_| g()).collect(),
            ret: (0..n).map(|_| g()).collect(),
            old_v: vec![0.0; n],
            eps: (0..n * 2 * ad).map(|_| g()).collect(),
        };
        // Old log-probs and values near the current ones (some ratios clipped, some not).
        let out = ppo::policy::PolicyEval::actor_outputs_normalized(&p, &d.obs, n);
        let vals = ppo::policy::PolicyEval::values_normalized(&p, &d.obs, n);
        let w = p.head.actor_outputs();
        for k in 0..n {
            d.old_logp[k] =
                p.head.log_prob(&out[k * w..(k + 1) * w], &p.log_std, &d.samples[k * ad..(k + 1) * ad]).unwrap()
                    + 0.3 * g();
            d.old_v[k] = vals[k] + 0.3 * g();
        }
        let _ = MeanPenalty::Tanh2;
        let (_, ga, gc, gl) = loss_and_grads(&p, &cfg, &d, n);
        let h = 1e-6;
        let check = |fd: f64, an: f64, what: &str| {
            assert!(
                (fd - an).abs() < 2e-6 * (1.0 + fd.abs()),
                "{cond:?}/{head:?}/{log_std}/{exploration} {what}: fd {fd} vs {an}"
            )
        };
        // gSDE holds the features constant (SB3's learn_features = False), so only the output
        // layer's parameters, which do not move the features, have the loss's full derivative.
        let (sizes, na) = (p.actor.sizes().to_vec(), p.actor.num_params());
        let (last_in, last_out) = (sizes[sizes.len() - 2], sizes[sizes.len() - 1]);
        let first = if exploration == Exploration::Gsde { na - last_out * (last_in + 1) } else { 0 };
        for k in first..na {
            let x = p.actor.params[k];
            p.actor.params[k] = x + h;
            let lp = loss_and_grads(&p, &cfg, &d, n).0;
            p.actor.params[k] = x - h;
            let lm = loss_and_grads(&p, &cfg, &d, n).0;
            p.actor.params[k] = x;
            check((lp - lm) / (2.0 * h), ga[k], &format!("actor param {k}"));
        }
        for k in 0..p.critic.num_params() {
            let x = p.critic.params[k];
            p.critic.params[k] = x + h;
            let lp = loss_and_grads(&p, &cfg, &d, n).0;
            p.critic.params[k] = x - h;
            let lm = loss_and_grads(&p, &cfg, &d, n).0;
            p.critic.params[k] = x;
            check((lp - lm) / (2.0 * h), gc[k], &format!("critic param {k}"));
        }
        for k in 0..p.log_std.len() {
            let x = p.log_std[k];
            p.log_std[k] = x + h;
            let lp = loss_and_grads(&p, &cfg, &d, n).0;
            p.log_std[k] = x - h;
            let lm = loss_and_grads(&p, &cfg, &d, n).0;
            p.log_std[k] = x;
            check((lp - lm) / (2.0 * h), gl[k], &format!("log_std {k}"));
        }
    }
}
