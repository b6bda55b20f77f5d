//! One PPO gradient step on one minibatch, in the order of CleanRL's inner loop: forward the actor
//! and the critic, the loss and its gradient with respect to the network outputs
//! ([`minibatch_loss`](crate::loss::minibatch_loss)), backward through both networks, the global gradient-norm clip over every
//! parameter (torch's `clip_grad_norm_`, actor + critic + log sigma together) and Adam. The trainer
//! calls it for every minibatch of every epoch; the PyTorch reference test calls it on a minibatch
//! of its own and compares every gradient and the Adam step.

use crate::error::{PpoError, Result};
use crate::loss::{LossGrads, LossSettings, LossStats, Minibatch, RolloutRows, StateTerms, minibatch_loss_with};
use crate::policy::Policy;
use nn::adam::Adam;
use nn::mlp::MlpTape;
use nn::real::Real;
use nn::threads::UpdateThreads;

/// One minibatch of a rollout: `n` normalised observations in the network precision and the
/// stored rollout quantities in f64 (row `s` of each belongs to state `s`).
pub struct MinibatchInput<'a, T> {
    pub n: usize,
    pub obs: &'a [T],
    pub rollout: RolloutRows<'a>,
}

/// Buffers of a step, reused from minibatch to minibatch. After a step, `grad_actor`,
/// `grad_critic` and `loss_grads.d_log_std` hold that step's gradient before the clip.
#[derive(Clone, Debug, Default)]
pub struct StepWorkspace<T: Real> {
    actor_tape: MlpTape<T>,
    critic_tape: MlpTape<T>,
    pub loss_grads: LossGrads,
    state_terms: StateTerms,
    d_out_t: Vec<T>,
    d_val_t: Vec<T>,
    actor_out: Vec<f64>,
    values: Vec<f64>,
    pub grad_actor: Vec<T>,
    pub grad_critic: Vec<T>,
    /// gSDE: the gradient of P, and one state's features.
    pub gsde_grad: Vec<f64>,
    phi: Vec<f64>,
}

/// What a step reports.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport {
    pub stats: LossStats,
    /// The global gradient norm before the clip.
    pub grad_norm: f64,
}

/// The loss of a minibatch is not a finite number (the parameters were left unchanged).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NonFiniteLoss(pub LossStats);

impl std::fmt::Display for NonFiniteLoss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "non-finite loss {} (policy loss {}, value loss {})", self.0.total, self.0.pg_loss, self.0.v_loss)
    }
}

/// One gradient step of `policy` and `adam` at learning rate `lr` on `mb` (see the module docs).
/// A non-finite loss stops before any parameter changes (`Ok(Err(..))`).
#[allow(clippy::too_many_arguments)]
pub fn minibatch_step<T: Real>(
    policy: &mut Policy<T>,
    settings: &LossSettings,
    adam: &mut Adam<T>,
    threads: &UpdateThreads,
    lr: f64,
    max_grad_norm: f64,
    mb: &MinibatchInput<'_, T>,
    ws: &mut StepWorkspace<T>,
) -> Result<Result<StepReport, NonFiniteLoss>> {
    // With or without the update's helper, as the pacer chose (the same bits either way); the
    // guard records this minibatch's time when the step returns.
    let _paced = threads.pace(mb.n);
    let n = mb.n;
    if mb.obs.len() != n * policy.actor.sizes()[0] {
        return Err(PpoError::Config(format!(
            "minibatch of {n} states has {} observation values; expected {}",
            mb.obs.len(),
            n * policy.actor.sizes()[0]
        )));
    }
    let (actor, critic) = (&policy.actor, &policy.critic);
    let (actor_tape, critic_tape) = (&mut ws.actor_tape, &mut ws.critic_tape);
    threads.join(|| actor.forward(mb.obs, n, actor_tape), || critic.forward(mb.obs, n, critic_tape));
    policy.actor_rows(&ws.actor_tape, n, &mut ws.actor_out);
    ws.values.clear();
    ws.values.extend(ws.critic_tape.output().iter().map(|x| x.to_f64()));
    let loss_mb =
        Minibatch { n, actor_out: &ws.actor_out, log_std: &policy.log_std, values: &ws.values, rollout: mb.rollout };
    let stats =
        minibatch_loss_with(&policy.head, settings, &loss_mb, &mut ws.loss_grads, None, threads, &mut ws.state_terms)?;
    if !stats.total.is_finite() {
        return Ok(Err(NonFiniteLoss(stats)));
    }
    ws.d_out_t.clear();
    match &policy.head.gsde {
        None => ws.d_out_t.extend(ws.loss_grads.d_actor_out.iter().map(|&x| T::from_f64(x))),
        // gSDE: the means' gradient goes back through the network, the log sigmas' to P.
        Some(g) => {
            let d = g.action_dim;
            ws.gsde_grad.clear();
            ws.gsde_grad.resize(policy.log_std.len(), 0.0);
            let table = g.std_table(&policy.log_std);
            for s in 0..n {
                let row = &ws.loss_grads.d_actor_out[s * 2 * d..(s + 1) * 2 * d];
                ws.d_out_t.extend(row[..d].iter().map(|&x| T::from_f64(x)));
                policy.features(&ws.actor_tape, s, &mut ws.phi);
                g.backward_with(&ws.phi, &table, &row[d..], &mut ws.gsde_grad);
            }
        }
    }
    ws.d_val_t.clear();
    ws.d_val_t.extend(ws.loss_grads.d_values.iter().map(|&x| T::from_f64(x)));
    ws.grad_actor.resize(policy.actor.num_params(), T::ZERO);
    ws.grad_critic.resize(policy.critic.num_params(), T::ZERO);
    // Each thread also takes the squared norm of its own gradient while it is in cache.
    let (ga, gc) = (&mut ws.grad_actor, &mut ws.grad_critic);
    let (actor_tape, critic_tape) = (&mut ws.actor_tape, &mut ws.critic_tape);
    let (d_out_t, d_val_t) = (&ws.d_out_t, &ws.d_val_t);
    let (mut sq_actor, mut sq_critic) = (0.0, 0.0);
    threads.join(
        || {
            actor.backward(mb.obs, actor_tape, d_out_t, ga);
            sq_actor = sum_sq(ga);
        },
        || {
            critic.backward(mb.obs, critic_tape, d_val_t, gc);
            sq_critic = sum_sq(gc);
        },
    );
    let log_std_grad: &[f64] = if policy.head.gsde.is_some() {
        &ws.gsde_grad
    } else if policy.head.has_log_std_parameter() {
        &ws.loss_grads.d_log_std
    } else {
        &[]
    };
    let grad_norm = (sq_actor + sq_critic + log_std_grad.iter().map(|x| x * x).sum::<f64>()).sqrt();
    let coef = (max_grad_norm / (grad_norm + 1e-6)).min(1.0);
    adam.step_policy(
        lr,
        coef,
        (&mut policy.actor.params, &ws.grad_actor),
        (&mut policy.critic.params, &ws.grad_critic),
        (&mut policy.log_std, log_std_grad),
        threads,
    );
    Ok(Ok(StepReport { stats, grad_norm }))
}

/// Sum of squares with four interleaved accumulators (a fixed order, so deterministic).
fn sum_sq<T: Real>(g: &[T]) -> f64 {
    let mut acc = [0.0f64; 4];
    let chunks = g.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for j in 0..4 {
            let x = c[j].to_f64();
            acc[j] += x * x;
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for x in rest {
        s += x.to_f64() * x.to_f64();
    }
    s
}
