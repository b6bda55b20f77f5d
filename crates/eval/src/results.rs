//! The result files, as typed structs shared by their writer (this crate) and their readers (the
//! study report, tests). Schemas and field meanings: `docs/eval-schema.md`. Every result starts
//! with a [`Header`]; numbers are fractions in [0, 1] unless a name says otherwise.

use envs::TaskSpec;
use geometry::report::GeometryReport;
use ppo::config::Preset;
use ppo::head::HeadKind;
use ppo::objective::Condition;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::stats::MeanCi;

pub const EVAL_SCHEMA: &str = "bppo.eval/2";
pub const MARGINS_SCHEMA: &str = "bppo.margins/2";
pub const COMMON_STATES_SCHEMA: &str = "bppo.common_states/1";
pub const GRADIENTS_SCHEMA: &str = "bppo.gradients/2";

/// What produced a result: the evaluator's code revision and a hash of the settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Revision {
    pub code: String,
    pub settings_hash: String,
}

/// The first fields of every result file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub schema: String,
    pub protocol: String,
    pub seed_convention: String,
    pub evaluator_revision: Revision,
    /// Everything besides the checkpoint that determines the numbers.
    pub settings: Value,
}

/// The frozen checkpoint a result is about.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointRef {
    pub run_dir: String,
    pub step: u64,
    pub path: String,
    pub sha256: String,
}

/// The run a checkpoint belongs to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRef {
    pub condition: Condition,
    pub head: HeadKind,
    pub seed: u64,
    pub task: TaskSpec,
    pub preset: Preset,
}

/// Temporal metrics of executed actions at the paper's |y| >= 0.9 boundary sets.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Temporal {
    pub flip_rate_hz: f64,
    pub mean_dwell_s: Option<f64>,
    pub mean_abs_diff: f64,
    pub flips: u64,
    pub transitions: u64,
}

/// Returns of one mode's episodes (raw task returns).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Returns {
    pub return_mean: f64,
    pub return_sd: f64,
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
    pub unstable_episodes: usize,
}

/// Latent interface clipping (SB3's latent box) on the stochastic episodes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LatentClip {
    #[serde(rename = "box")]
    pub half_width: f64,
    pub component_rate: f64,
    pub step_rate: f64,
    pub components: u64,
    pub steps: u64,
    /// The analytic counterpart of `component_rate`: the mean over the visited states and
    /// dimensions of P(|u| > box) under each state's latent Gaussian.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub analytic_component_rate: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stochastic {
    #[serde(flatten)]
    pub returns: Returns,
    /// Fraction of executed components within the margin.
    pub near_boundary_realized: f64,
    /// Realized occupancy minus P11, and its binomial standard error (Gaussian heads).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub realized_minus_p11: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub realized_se: Option<f64>,
    pub temporal: Temporal,
    pub latent_clip: Option<LatentClip>,
    pub beta_edge_clamps: u64,
    /// Clip heads, whose margin is a distance from the bounds: the realized occupancy at the same
    /// margin read as a fraction of the range (|y| >= 1 - 2m in the normalized coordinate; for the
    /// motor box [-1, 1] at 0.05, |a| >= 0.90), the like-for-like comparison with tanh heads.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub near_boundary_realized_range: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Deterministic {
    #[serde(flatten)]
    pub returns: Returns,
    pub near_boundary: f64,
    pub temporal: Temporal,
}

/// The executed actions of the first stochastic evaluation episode over its first steps
/// (fig:phenomenon A): a fixed-reset-seed trace, not selected after inspection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionTrace {
    /// Steps kept: the episode's first `TRACE_STEPS`, or all of a shorter episode.
    pub steps: usize,
    pub action_dim: usize,
    /// Executed actions in the normalized coordinate y in [-1, 1], `steps x action_dim`.
    pub y: Vec<f64>,
    /// Share of the trace's components within the evaluation margin (this trace only, not the
    /// canonical aggregate).
    pub near_boundary: f64,
}

/// Steps of the trace kept in an evaluation result (the paper's figure shows 300).
pub const TRACE_STEPS: usize = 300;

/// `bppo eval` (schema [`EVAL_SCHEMA`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    #[serde(flatten)]
    pub header: Header,
    pub checkpoint: CheckpointRef,
    pub run: RunRef,
    pub episodes: usize,
    pub control_dt: f64,
    pub stochastic: Stochastic,
    pub deterministic: Deterministic,
    /// The four cells at the evaluation margin and the mean statistics (Gaussian heads).
    pub geometry: Option<GeometryReport>,
    /// Beta heads: the state- and dimension-averaged log of the Beta standard deviation.
    pub beta_log_dispersion: Option<f64>,
    /// The first stochastic episode's executed actions over its first steps.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trace: Option<ActionTrace>,
}

impl EvalResult {
    /// P11, P10, P01 at the evaluation margin (Gaussian heads).
    pub fn cells(&self) -> Option<&geometry::cells::FourCells> {
        self.geometry.as_ref().map(|g| g.cells())
    }

    /// Mean log sigma (Gaussian heads) or the Beta log-dispersion.
    pub fn log_dispersion(&self) -> Option<f64> {
        self.geometry.as_ref().map(|g| g.mean_log_std).or(self.beta_log_dispersion)
    }
}

/// One cell of the margins audit's regression check.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellCheck {
    pub eval: f64,
    pub margins: f64,
    pub diff_pp: f64,
}

/// The 5% row of the margins audit against `bppo eval`'s cells.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Regression {
    pub tolerance_pp: f64,
    pub ok: bool,
    /// `p11`, `p10`, `p01`.
    pub cells: std::collections::BTreeMap<String, CellCheck>,
}

/// `bppo audit margins` (schema [`MARGINS_SCHEMA`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MarginsResult {
    #[serde(flatten)]
    pub header: Header,
    pub checkpoint: CheckpointRef,
    pub run: RunRef,
    pub episodes: usize,
    pub n_states: usize,
    /// The margins swept, as fractions (read as absolute distances for clip heads).
    pub margins: Vec<f64>,
    /// Realized near-boundary occupancy at each margin.
    pub realized: Vec<f64>,
    /// The four cells at every margin (Gaussian heads).
    pub geometry: Option<GeometryReport>,
    /// Present when an eval result was given.
    pub regression: Option<Regression>,
}

impl MarginsResult {
    /// `(margin, cells at it)` for every swept margin (Gaussian heads).
    pub fn rows(&self) -> Vec<(f64, Option<geometry::cells::FourCells>)> {
        let cells = |i: usize| self.geometry.as_ref().and_then(|g| g.margins.get(i)).map(|r| r.cells);
        self.margins.iter().enumerate().map(|(i, &m)| (m, cells(i))).collect()
    }
}

/// `bppo audit common-states` (schema [`COMMON_STATES_SCHEMA`]): `p10[donor][policy]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommonStatesResult {
    #[serde(flatten)]
    pub header: Header,
    /// One per policy, in column order.
    pub checkpoints: Vec<CheckpointRef>,
    pub runs: Vec<RunRef>,
    pub episodes_per_donor: usize,
    /// Column labels.
    pub policies: Vec<String>,
    /// Row labels: every policy's own states, then `pool`.
    pub donors: Vec<String>,
    pub p10: Vec<Vec<f64>>,
    pub p11: Vec<Vec<f64>>,
    /// States per donor row.
    pub n_states: Vec<usize>,
}

/// One gradient part's statistics with respect to mu, across buffers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MuPart {
    /// `<g_mu, mu>` on the paper's per-component scale (`docs/eval-schema.md`).
    pub dot_mu: MeanCi,
    /// The plain sum over all state-action components (`d` times `dot_mu`).
    pub dot_mu_summed: MeanCi,
    /// `None`: the part's mean gradient is exactly zero (undefined, never 0).
    pub cosine: Option<MeanCi>,
    pub inward_fraction: Option<f64>,
    pub per_buffer_dot_mu: Vec<f64>,
    pub per_buffer_dot_mu_summed: Vec<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MuParts {
    pub surrogate: MuPart,
    pub entropy: MuPart,
    /// `None` for conditions without a mean penalty.
    pub penalty: Option<MuPart>,
}

/// Mean per-dimension log-sigma gradient of each part, across buffers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogStdParts {
    pub surrogate: MeanCi,
    pub entropy: MeanCi,
    pub penalty: Option<MeanCi>,
    pub net: MeanCi,
}

/// `bppo audit gradients` (schema [`GRADIENTS_SCHEMA`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GradientsResult {
    #[serde(flatten)]
    pub header: Header,
    pub checkpoint: CheckpointRef,
    pub run: RunRef,
    pub buffers: usize,
    /// SHA-256 of every buffer (unique by construction and by check).
    pub fingerprints: Vec<String>,
    pub mu: MuParts,
    pub log_std: LogStdParts,
}

/// Serialises a result as the JSON text written to disk (keys sorted, as every result file is).
pub fn to_json_value<T: Serialize>(result: &T) -> Value {
    serde_json::to_value(result).expect("results serialise")
}
