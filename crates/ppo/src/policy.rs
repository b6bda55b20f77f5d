//! The actor-critic policy: separate actor and critic MLPs, a state-independent log-std vector
//! (Gaussian heads), the action head, and the observation normaliser it was trained with.
//!
//! [`Policy`] is generic over the network precision; [`PolicyEval`] is the precision-erased f64 view
//! that the evaluator and the gradient audits use (see [`crate::checkpoint::load_policy`]).

use crate::error::Result;
use envs::EnvSpec;
use rand::Rng;

use crate::config::{InitScheme, TrainConfig};
use crate::head::{ActionHead, ClipCounts, HeadKind};
use crate::normalize::ObsNormalizer;
use nn::adam::Adam;
use nn::mlp::{FEW_ROWS, Mlp, MlpTape, PackedMlp};
use nn::real::Real;
use nn::threads::UpdateThreads;

#[derive(Clone, Debug, PartialEq)]
pub struct Policy<T: Real> {
    pub actor: Mlp<T>,
    pub critic: Mlp<T>,
    /// Learned state-independent log sigma (Gaussian heads; empty for Beta and per-state heads).
    pub log_std: Vec<f64>,
    pub head: ActionHead,
    /// Observation statistics (updated while training, frozen in a loaded checkpoint).
    pub obs_normalizer: Option<ObsNormalizer>,
}

/// Snapshots of a policy's actor and critic with packed weights ([`Policy::rollout_nets`]).
#[derive(Clone, Debug)]
pub struct RolloutNets<T: Real> {
    actor: PackedMlp<T>,
    critic: PackedMlp<T>,
}

/// Reusable buffers for forward passes.
#[derive(Clone, Debug, Default)]
pub struct PolicyWorkspace<T: Real> {
    pub obs: Vec<T>,
    pub actor_tape: MlpTape<T>,
    pub critic_tape: MlpTape<T>,
}

/// The action head `cfg` gives a task with `spec`: an error (naming the dimension) when the task's
/// action box does not suit the head, e.g. infinite bounds. Checked before a run directory is made.
pub fn head_for(cfg: &TrainConfig, spec: &EnvSpec) -> Result<ActionHead> {
    let squash = cfg.squash_for(&spec.action_low, &spec.action_high);
    ActionHead::new(cfg.head, squash, spec.action_low.clone(), spec.action_high.clone(), cfg.latent_box)?
        .with_state_log_std(cfg.network.state_log_std()?)?
        .with_gsde(cfg.gsde_head(spec.action_dim))
}

impl<T: Real> Policy<T> {
    /// Adam with zero moments for this policy's parameters: actor, critic, log sigma.
    pub fn new_adam(&self, eps: f64) -> Adam<T> {
        Adam::new(self.actor.num_params() + self.critic.num_params(), self.log_std.len(), eps)
    }

    /// A freshly initialised policy for a task (initialisation of `cfg.network.init`).
    pub fn new<R: Rng + ?Sized>(cfg: &TrainConfig, spec: &EnvSpec, rng: &mut R) -> Result<Self> {
        let head = head_for(cfg, spec)?;
        let mut sizes = vec![spec.obs_dim];
        sizes.extend(&cfg.network.actor_hidden);
        sizes.push(head.network_outputs());
        let mut actor = Mlp::new(&sizes, cfg.network.activation);
        let mut sizes = vec![spec.obs_dim];
        sizes.extend(&cfg.network.critic_hidden);
        sizes.push(1);
        let mut critic = Mlp::new(&sizes, cfg.network.activation);
        match cfg.network.init {
            // Same gains in both libraries (see InitScheme); the actor is drawn first, then the critic.
            InitScheme::Cleanrl | InitScheme::Sb3 => {
                actor.init_orthogonal(rng, std::f64::consts::SQRT_2, 0.01);
                critic.init_orthogonal(rng, std::f64::consts::SQRT_2, 1.0);
            }
        }
        // A per-state head's log sigma outputs start at log_std_init: their weights are drawn with
        // the means' (gain 0.01), their biases set so that zero weights give log_std_init.
        if let Some(state) = &head.state_log_std {
            let d = spec.action_dim;
            actor.set_output_bias(d..2 * d, state.output_for(cfg.network.log_std_init)?);
        }
        // The shared vector, or gSDE's P matrix (SB3 fills it with log_std_init too).
        let log_std = match (&head.gsde, head.has_log_std_parameter()) {
            (Some(g), _) => vec![cfg.network.log_std_init; g.num_params()],
            (None, true) => vec![cfg.network.log_std_init; spec.action_dim],
            (None, false) => Vec::new(),
        };
        let obs_normalizer = cfg.normalize_obs.then(|| ObsNormalizer::new(spec.obs_dim, cfg.obs_clip));
        Ok(Self { actor, critic, log_std, head, obs_normalizer })
    }

    pub fn obs_dim(&self) -> usize {
        self.actor.input_dim()
    }

    pub fn action_dim(&self) -> usize {
        self.head.action_dim()
    }

    pub fn num_params(&self) -> usize {
        self.actor.num_params() + self.critic.num_params() + self.log_std.len()
    }

    /// Forward pass on `n` *normalised* observations: actor outputs (`n x head.actor_outputs()`) and,
    /// if asked, values (`n`), both in f64.
    pub fn forward_normalized(
        &self,
        obs: &[f64],
        n: usize,
        ws: &mut PolicyWorkspace<T>,
        actor_out: &mut Vec<f64>,
        values: Option<&mut Vec<f64>>,
    ) {
        self.forward_normalized_with(None, &UpdateThreads::default(), obs, n, ws, actor_out, values)
    }

    /// Packed snapshots of the actor and critic for many forward passes on a few states each
    /// (the rollout's), while the parameters stay as they are now.
    pub fn rollout_nets(&self) -> RolloutNets<T> {
        RolloutNets { actor: PackedMlp::snapshot(&self.actor), critic: PackedMlp::snapshot(&self.critic) }
    }

    /// [`Policy::forward_normalized`], through `nets` (taken from this policy's current parameters)
    /// when there are fewer than [`FEW_ROWS`] states, and with the actor and the critic side by side
    /// on `threads` when the work is worth a hand-over. The outputs are the same bits either way.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_normalized_with(
        &self,
        nets: Option<&RolloutNets<T>>,
        threads: &UpdateThreads,
        obs: &[f64],
        n: usize,
        ws: &mut PolicyWorkspace<T>,
        actor_out: &mut Vec<f64>,
        values: Option<&mut Vec<f64>>,
    ) {
        let nets = nets.filter(|_| n < FEW_ROWS);
        ws.obs.clear();
        ws.obs.extend(obs.iter().map(|&x| T::from_f64(x)));
        let PolicyWorkspace { obs, actor_tape, critic_tape } = ws;
        let mut actor = || match nets {
            Some(nets) => nets.actor.forward(obs, n, actor_tape),
            None => self.actor.forward(obs, n, actor_tape),
        };
        match values {
            None => actor(),
            Some(v) => {
                let mut critic = || match nets {
                    Some(nets) => nets.critic.forward(obs, n, critic_tape),
                    None => self.critic.forward(obs, n, critic_tape),
                };
                if n * (self.actor.num_params() + self.critic.num_params()) >= PARALLEL_FORWARD_WORK {
                    threads.join_then_rest(actor, critic);
                } else {
                    actor();
                    critic();
                }
                v.clear();
                v.extend(critic_tape.output().iter().map(|x| x.to_f64()));
            }
        }
        self.actor_rows(actor_tape, n, actor_out);
    }
}

/// Multiply-adds of a forward pass (rows times parameters) from which the actor and the critic run
/// on two threads: the hand-over costs a few microseconds, a Dog-size pass on one state about two,
/// a MyoLeg-size pass on 12 states about 300.
const PARALLEL_FORWARD_WORK: usize = 1 << 20;

impl<T: Real> Policy<T> {
    /// The actor output rows (`n x head.actor_outputs()`, f64) of the actor's last forward pass on
    /// `n` states: the network's outputs, followed for gSDE by each state's log sigma from the
    /// features of the last hidden layer and `P` (`self.log_std`).
    pub fn actor_rows(&self, tape: &MlpTape<T>, n: usize, actor_out: &mut Vec<f64>) {
        actor_out.clear();
        let Some(g) = &self.head.gsde else {
            actor_out.extend(tape.output().iter().map(|x| x.to_f64()));
            return;
        };
        let (d, l) = (g.action_dim, g.features);
        let (net, hidden) = (tape.output(), tape.last_hidden());
        let mut phi = vec![0.0; l];
        let mut ls = vec![0.0; d];
        let table = g.std_table(&self.log_std);
        for s in 0..n {
            actor_out.extend(net[s * d..(s + 1) * d].iter().map(|x| x.to_f64()));
            for (p, h) in phi.iter_mut().zip(&hidden[s * l..(s + 1) * l]) {
                *p = h.to_f64();
            }
            g.log_std_with(&phi, &table, &mut ls);
            actor_out.extend_from_slice(&ls);
        }
    }

    /// The features (last hidden layer, f64) of state `s` of the actor's last forward pass.
    pub fn features(&self, tape: &MlpTape<T>, s: usize, phi: &mut Vec<f64>) {
        let l = self.actor.sizes()[self.actor.sizes().len() - 2];
        phi.clear();
        phi.extend(tape.last_hidden()[s * l..(s + 1) * l].iter().map(|x| x.to_f64()));
    }
}

/// The f64 interface of a trained policy, independent of its network precision.
///
/// Observations passed to the `*_raw` methods are raw task observations; the policy applies its own
/// frozen observation normaliser (identity when the run had none).
pub trait PolicyEval: Send + Sync {
    fn head(&self) -> &ActionHead;
    /// State-independent log sigma (empty for Beta heads and per-state log sigma).
    fn log_std(&self) -> &[f64];
    fn obs_dim(&self) -> usize;
    fn action_dim(&self) -> usize;
    /// Applies the frozen observation normaliser (copy when there is none).
    fn normalize_obs(&self, raw: &[f64], out: &mut [f64]);
    /// Actor outputs for `n` normalised observations: mu (Gaussian heads) or the `2 d` pre-softplus
    /// concentrations (Beta), `n x head().actor_outputs()`.
    fn actor_outputs_normalized(&self, obs: &[f64], n: usize) -> Vec<f64>;
    /// Critic values for `n` normalised observations.
    fn values_normalized(&self, obs: &[f64], n: usize) -> Vec<f64>;

    /// Actor outputs for `n` raw observations.
    fn actor_outputs_raw(&self, raw: &[f64], n: usize) -> Vec<f64> {
        let mut z = vec![0.0; raw.len()];
        for (r, o) in raw.chunks(self.obs_dim()).zip(z.chunks_mut(self.obs_dim())) {
            self.normalize_obs(r, o);
        }
        self.actor_outputs_normalized(&z, n)
    }

    /// Samples one state's stored sample (latent `u`, or Beta `x`) from the caller's RNG and returns
    /// its log-density (Gaussian heads draw `d` standard normals in dimension order).
    fn sample(
        &self,
        actor_out: &[f64],
        rng: &mut dyn rand::Rng,
        sample: &mut [f64],
        counts: &mut ClipCounts,
    ) -> Result<f64> {
        self.head().sample(actor_out, self.log_std(), rng, sample, counts)
    }

    /// The actor's last hidden layer for `n` normalised observations (`n x width`, f64): the
    /// features that drive gSDE's noise.
    fn features_normalized(&self, obs: &[f64], n: usize) -> Vec<f64>;

    /// Samples step `t` of a trajectory (counted from 0 at its start) at the normalised
    /// observation `obs` with actor output `actor_out`. Independent Gaussian noise per step is
    /// [`Self::sample`]; gSDE draws a new exploration matrix into `noise` from `rng` at `t = 0` and
    /// every `sample_freq` steps, and moves along it in between.
    #[allow(clippy::too_many_arguments)]
    fn sample_step(
        &self,
        obs: &[f64],
        actor_out: &[f64],
        t: usize,
        noise: &mut Vec<f64>,
        rng: &mut dyn rand::Rng,
        sample: &mut [f64],
        counts: &mut ClipCounts,
    ) -> Result<f64> {
        let Some(g) = self.head().gsde else { return self.sample(actor_out, rng, sample, counts) };
        if g.redraw_at(t) {
            g.draw_matrix(self.log_std(), rng, noise);
        }
        let phi = self.features_normalized(obs, 1);
        let d = g.action_dim;
        Ok(g.sample(&phi, noise, &actor_out[..d], &actor_out[d..2 * d], sample))
    }

    /// Maps a stored sample to the executed action inside the task box.
    fn execute(&self, sample: &[f64], action: &mut [f64], counts: &mut ClipCounts) {
        self.head().execute(sample, action, counts)
    }

    /// The deterministic action (`f(mu)`, or the Beta mean).
    fn deterministic_action(&self, actor_out: &[f64], action: &mut [f64]) -> Result<()> {
        self.head().deterministic_action(actor_out, action)
    }
}

impl<T: Real> PolicyEval for Policy<T> {
    fn head(&self) -> &ActionHead {
        &self.head
    }
    fn log_std(&self) -> &[f64] {
        &self.log_std
    }
    fn obs_dim(&self) -> usize {
        Policy::obs_dim(self)
    }
    fn action_dim(&self) -> usize {
        Policy::action_dim(self)
    }
    fn normalize_obs(&self, raw: &[f64], out: &mut [f64]) {
        match &self.obs_normalizer {
            Some(n) => n.apply(raw, out),
            None => out.copy_from_slice(raw),
        }
    }
    fn actor_outputs_normalized(&self, obs: &[f64], n: usize) -> Vec<f64> {
        let mut ws = PolicyWorkspace::default();
        let mut out = Vec::new();
        self.forward_normalized(obs, n, &mut ws, &mut out, None);
        out
    }
    fn features_normalized(&self, obs: &[f64], n: usize) -> Vec<f64> {
        let mut ws = PolicyWorkspace::default();
        ws.obs.extend(obs.iter().map(|&x| T::from_f64(x)));
        self.actor.forward(&ws.obs, n, &mut ws.actor_tape);
        ws.actor_tape.last_hidden().iter().map(|x| x.to_f64()).collect()
    }
    fn values_normalized(&self, obs: &[f64], n: usize) -> Vec<f64> {
        let mut ws = PolicyWorkspace::default();
        let (mut out, mut v) = (Vec::new(), Vec::new());
        self.forward_normalized(obs, n, &mut ws, &mut out, Some(&mut v));
        v
    }
}

/// Mean log-dispersion of a batch of actor outputs: the mean of log sigma for Gaussian heads, the
/// state- and dimension-averaged log of the Beta standard deviation for Beta.
pub fn mean_log_dispersion(head: &ActionHead, log_std: &[f64], actor_out: &[f64], n: usize) -> f64 {
    match head.kind {
        HeadKind::Beta => {
            let d = head.action_dim();
            let w = head.actor_outputs();
            let mut s = 0.0;
            for k in 0..n {
                for i in 0..d {
                    s += head.beta_params(&actor_out[k * w..(k + 1) * w], i).map(|b| b.log_std()).unwrap_or(f64::NAN);
                }
            }
            s / (n * d) as f64
        }
        _ if head.has_state_log_std() => {
            let (_, ls) = head.gaussian_rows(actor_out, log_std, n);
            ls.iter().sum::<f64>() / ls.len() as f64
        }
        _ => log_std.iter().sum::<f64>() / log_std.len() as f64,
    }
}
