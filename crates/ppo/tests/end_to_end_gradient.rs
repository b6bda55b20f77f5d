//! The full chain used by the update (actor/critic forward, minibatch loss, backward) against f64
//! central differences of the loss in the network parameters and log sigma, for every condition.

use envs::EnvSpec;
use geometry::penalty::MeanPenalty;
use ppo::config::TrainConfig;
use ppo::head::HeadKind;
use ppo::loss::{LossGrads, Minibatch, minibatch_loss};
use ppo::mlp::MlpTape;
use ppo::objective::Condition;
use ppo::policy::Policy;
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

fn loss_and_grads(p: &Policy<f64>, cfg: &TrainConfig, d: &Data, n: usize) -> (f64, Vec<f64>, Vec<f64>, Vec<f64>) {
    let (mut ta, mut tc) = (MlpTape::default(), MlpTape::default());
    p.actor.forward(&d.obs, n, &mut ta);
    p.critic.forward(&d.obs, n, &mut tc);
    let out = ta.output().to_vec();
    let v = tc.output().to_vec();
    let mb = Minibatch {
        n,
        actor_out: &out,
        log_std: &p.log_std,
        values: &v,
        samples: &d.samples,
        old_logp: &d.old_logp,
        advantages: &d.adv,
        returns: &d.ret,
        old_values: &d.old_v,
        entropy_eps: &d.eps,
    };
    let mut g = LossGrads::default();
    let st = minibatch_loss(&p.head, &cfg.loss_settings().unwrap(), &mb, &mut g, None).unwrap();
    let mut ga = vec![0.0; p.actor.num_params()];
    let mut gc = vec![0.0; p.critic.num_params()];
    p.actor.backward(&d.obs, &mut ta, &g.d_actor_out, &mut ga);
    p.critic.backward(&d.obs, &mut tc, &g.d_values, &mut gc);
    (st.total, ga, gc, g.d_log_std)
}

#[test]
fn policy_parameter_gradients_match_finite_differences() {
    for (cond, head) in [
        (Condition::Latent, HeadKind::Tanh),
        (Condition::Executed, HeadKind::Tanh),
        (Condition::Tanh2Penalty, HeadKind::Tanh),
        (Condition::L2Penalty, HeadKind::Clip),
        (Condition::Latent, HeadKind::Beta),
    ] {
        let mut cfg = TrainConfig::quick();
        cfg.condition = cond;
        cfg.head = head;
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
            assert!((fd - an).abs() < 2e-6 * (1.0 + fd.abs()), "{cond:?}/{head:?} {what}: fd {fd} vs {an}")
        };
        for k in 0..p.actor.num_params() {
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
