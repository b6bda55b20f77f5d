//! One row of `metrics.csv` and of the TensorBoard log per PPO iteration (rollout + update).

use geometry::cells::PolicyBatch;
use geometry::margin::RangeMargin;
use serde::{Deserialize, Serialize};

use crate::head::ActionHead;

/// The geometry of a rollout's states that every iteration records: E|mu| over the states and
/// dimensions, and the same-state four cells at the paper's 5% margin in the head's convention
/// (`HeadKind::margin`). NaN for heads without a latent Gaussian. The trainer computes its metrics
/// with it, and `bppo.sb3.GeometryCallback` and `bppo.cleanrl_ppo` theirs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RolloutGeometry {
    pub mean_abs_mu: f64,
    pub p11: f64,
    pub p10: f64,
    pub p01: f64,
}

impl RolloutGeometry {
    /// The geometry of `n` actor output rows of `head` (`log_std`: the shared vector, empty for a
    /// per-state log sigma).
    pub fn compute(head: &ActionHead, actor_out: &[f64], log_std: &[f64], n: usize) -> RolloutGeometry {
        let mut g = RolloutGeometry { mean_abs_mu: f64::NAN, p11: f64::NAN, p10: f64::NAN, p01: f64::NAN };
        if !head.has_latent_gaussian() {
            return g;
        }
        let ad = head.action_dim();
        let (mu, _) = head.gaussian_rows(actor_out, log_std, n);
        g.mean_abs_mu = mu.iter().map(|x| x.abs()).sum::<f64>() / (n * ad) as f64;
        let margin = head.kind.margin(RangeMargin::paper_default().fraction());
        let cells = (|| {
            let boundary = head.boundary().ok()??;
            let (mu, log_std) = head.geometry_rows(actor_out, log_std, n);
            let batch = PolicyBatch::new(&mu, &log_std, n, ad).ok()?;
            boundary.cells(&batch, &margin.ok()?).ok()
        })();
        if let Some(c) = cells {
            (g.p11, g.p10, g.p01) = (c.cells.p11, c.cells.p10, c.cells.p01);
        }
        g
    }
}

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
