//! One row of `metrics.csv` and of the TensorBoard log per PPO iteration (rollout + update).

use serde::{Deserialize, Serialize};

/// One row of `metrics.csv` (one rollout + update).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationMetrics {
    pub iteration: u64,
    pub global_step: u64,
    pub learning_rate: f64,
    /// Episodes that ended during the rollout, and their mean raw return and length (NaN if none).
    pub episodes: u64,
    pub episode_return: f64,
    pub episode_length: f64,
    /// Mean log sigma (Beta: mean log of the Beta std over the rollout).
    pub mean_log_std: f64,
    /// Mean over minibatches of the entropy in the loss (latent H(u) when the condition has none).
    pub entropy: f64,
    pub approx_kl: f64,
    pub old_approx_kl: f64,
    pub clip_frac: f64,
    pub pg_loss: f64,
    pub value_loss: f64,
    pub entropy_loss: f64,
    pub penalty_loss: f64,
    /// Mean pre-clipping global gradient norm.
    pub grad_norm: f64,
    pub explained_variance: f64,
    /// Mean |mu| over the rollout's states and dimensions (NaN for Beta).
    pub mean_abs_mu: f64,
    /// Same-state four cells of the rollout at the 5% margin (NaN for Beta).
    pub p11: f64,
    pub p10: f64,
    pub p01: f64,
    /// Latent-interface clip incidence: fraction of components, and of steps with any component.
    pub latent_clip_components: f64,
    pub latent_clip_steps: f64,
    pub beta_edge_clamps: u64,
    /// Environment steps per second of this iteration (wall clock; the only nondeterministic column).
    pub sps: f64,
    /// Wall-clock seconds of the iteration's phases, for `bppo bench train` (not a column).
    #[serde(skip)]
    pub phases: PhaseSeconds,
}

/// Where an iteration's wall-clock time went.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PhaseSeconds {
    /// The rollout: policy forward passes, environment steps, GAE and the rollout's geometry.
    pub rollout: f64,
    /// The epochs of minibatch updates.
    pub update: f64,
}

impl IterationMetrics {
    pub const COLUMNS: [&'static str; 27] = [
        "iteration",
        "global_step",
        "learning_rate",
        "episodes",
        "episode_return",
        "episode_length",
        "mean_log_std",
        "entropy",
        "approx_kl",
        "old_approx_kl",
        "clip_frac",
        "pg_loss",
        "value_loss",
        "entropy_loss",
        "penalty_loss",
        "grad_norm",
        "explained_variance",
        "mean_abs_mu",
        "p11",
        "p10",
        "p01",
        "latent_clip_components",
        "latent_clip_steps",
        "beta_edge_clamps",
        "sps",
        "",
        "",
    ];

    pub fn header() -> String {
        Self::COLUMNS.iter().filter(|c| !c.is_empty()).copied().collect::<Vec<_>>().join(",")
    }

    pub fn csv_row(&self) -> String {
        let f = |x: f64| format!("{x}");
        [
            self.iteration.to_string(),
            self.global_step.to_string(),
            f(self.learning_rate),
            self.episodes.to_string(),
            f(self.episode_return),
            f(self.episode_length),
            f(self.mean_log_std),
            f(self.entropy),
            f(self.approx_kl),
            f(self.old_approx_kl),
            f(self.clip_frac),
            f(self.pg_loss),
            f(self.value_loss),
            f(self.entropy_loss),
            f(self.penalty_loss),
            f(self.grad_norm),
            f(self.explained_variance),
            f(self.mean_abs_mu),
            f(self.p11),
            f(self.p10),
            f(self.p01),
            f(self.latent_clip_components),
            f(self.latent_clip_steps),
            self.beta_edge_clamps.to_string(),
            format!("{:.1}", self.sps),
        ]
        .join(",")
    }

    /// Scalars for TensorBoard (tag, value).
    pub fn scalars(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("charts/learning_rate", self.learning_rate),
            ("charts/episode_return", self.episode_return),
            ("charts/episode_length", self.episode_length),
            ("charts/sps", self.sps),
            ("policy/mean_log_std", self.mean_log_std),
            ("policy/mean_abs_mu", self.mean_abs_mu),
            ("policy/p11", self.p11),
            ("policy/p10", self.p10),
            ("policy/p01", self.p01),
            ("losses/entropy", self.entropy),
            ("losses/approx_kl", self.approx_kl),
            ("losses/old_approx_kl", self.old_approx_kl),
            ("losses/clip_frac", self.clip_frac),
            ("losses/policy_loss", self.pg_loss),
            ("losses/value_loss", self.value_loss),
            ("losses/entropy_loss", self.entropy_loss),
            ("losses/penalty_loss", self.penalty_loss),
            ("losses/grad_norm", self.grad_norm),
            ("losses/explained_variance", self.explained_variance),
            ("interface/latent_clip_components", self.latent_clip_components),
            ("interface/latent_clip_steps", self.latent_clip_steps),
            ("interface/beta_edge_clamps", self.beta_edge_clamps as f64),
        ]
    }
}
