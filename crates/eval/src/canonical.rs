//! `bppo eval`: the canonical evaluator (protocol `canonical-v1`).
//!
//! For one frozen checkpoint: `episodes` stochastic and `episodes` deterministic episodes, episode i
//! of both modes starting from the same reset (the paired convention of [`crate::protocol`]).
//! Returns are raw task returns (no reward normalisation). On the states visited by the stochastic
//! policy: the four cells (`eq:p11`; clip heads also the exact atom masses), mean statistics, the
//! realized closed-loop near-boundary occupancy (which estimates P11 by sampling), clip incidence
//! of the latent interface box, and temporal metrics of the executed actions in both modes.
//!
//! Margins (the head's convention, `HeadKind::margin`): tanh heads use a fraction of the range m (near-bound iff |y| >= 1 - 2m); clip heads an
//! absolute distance d from either bound of their own box (the isolation battery's convention).
//! Both default to 0.05. Temporal flips are always the paper's |y| >= 0.9 boundary sets.

use crate::error::Result;
use envs::{EnvFactory, TaskSpec};
use geometry::cells::PolicyBatch;
use geometry::maps::ActionBox;
use geometry::margin::RangeMargin;
use geometry::report::{GeometryReport, Margin};
use geometry::temporal::TemporalCounts;
use ppo::policy::{PolicyEval, mean_log_dispersion};
use serde_json::{Value, json};

use crate::collect::{Collected, Episode, Mode, Record, collect_folding};
use crate::protocol::Stream;
use crate::results::{
    ActionTrace, Deterministic, EVAL_SCHEMA, EvalResult, LatentClip, Returns, Stochastic, TRACE_STEPS, Temporal,
};
use crate::run::FrozenRun;
use crate::stats::mean_sd;

#[derive(Clone, Debug, PartialEq)]
pub struct EvalSettings {
    pub episodes: usize,
    pub eval_seed: u64,
    /// Margin for the four cells and occupancy: fraction of the range (tanh) or absolute distance
    /// (clip heads).
    pub margin: f64,
}

impl Default for EvalSettings {
    fn default() -> Self {
        Self { episodes: 30, eval_seed: 0, margin: 0.05 }
    }
}

impl EvalSettings {
    pub fn to_json(&self) -> Value {
        json!({ "episodes": self.episodes, "eval_seed": self.eval_seed, "margin": self.margin })
    }
}

/// The geometry report of a policy's actor outputs (`n` rows) at margins `margins` (each read in
/// the head's convention, [`ppo::head::HeadKind::margin`]); `None` for Beta heads.
pub fn geometry_report(
    policy: &dyn PolicyEval,
    actor_out: &[f64],
    n: usize,
    margins: &[f64],
) -> Result<Option<GeometryReport>> {
    let head = policy.head();
    let Some(boundary) = head.boundary()? else { return Ok(None) };
    let margins = margins.iter().map(|&m| head.kind.margin(m)).collect::<Result<Vec<_>, _>>()?;
    let (mu, log_std) = head.geometry_rows(actor_out, policy.log_std(), n);
    let batch = PolicyBatch::new(&mu, &log_std, n, policy.action_dim())?;
    Ok(Some(GeometryReport::compute(boundary, &batch, &margins)?))
}

/// The mean over `n` states and the dimensions of P(|u| > b) under each state's latent Gaussian:
/// the clipping-atom mass of the latent box [-b, b] (`None` for heads without a latent Gaussian).
fn latent_tail(policy: &dyn PolicyEval, actor_out: &[f64], n: usize, b: f64) -> Result<Option<f64>> {
    let head = policy.head();
    if !head.has_latent_gaussian() {
        return Ok(None);
    }
    let (mu, log_std) = head.gaussian_rows(actor_out, policy.log_std(), n);
    let batch = PolicyBatch::new(&mu, &log_std, n, policy.action_dim())?;
    Ok(Some(geometry::cells::FourCells::clip_atoms(&batch, ActionBox::new(-b, b)?).p11))
}

/// The |y| threshold of margin `m` in the head's convention, in the normalized coordinate.
pub fn occupancy_threshold(policy: &dyn PolicyEval, m: f64) -> Result<f64> {
    head_occupancy_threshold(policy.head(), m)
}

/// [`occupancy_threshold`] of a head.
pub fn head_occupancy_threshold(head: &ppo::head::ActionHead, m: f64) -> Result<f64> {
    let margin: Margin = head.kind.margin(m)?;
    let bx = match head.boundary()? {
        Some(b) => b.executed_box(),
        None => ActionBox::SYMMETRIC,
    };
    Ok(margin.normalized_threshold(&bx)?)
}

/// The executed-action statistics of one mode's episodes, folded in episode order as they are
/// collected ([`collect_folding`]) so that no episode's actions stay in memory: near-boundary
/// counts at each threshold, the temporal sums (added in the order one pass over every episode
/// takes, so the same bits), and the first episode's opening steps for the action trace.
pub struct ActionStats {
    action_dim: usize,
    thresholds: Vec<f64>,
    near: Vec<usize>,
    components: usize,
    temporal: TemporalCounts,
    trace: Option<Vec<f64>>,
}

impl ActionStats {
    pub fn new(action_dim: usize, thresholds: Vec<f64>) -> Result<Self> {
        Ok(Self {
            action_dim,
            near: vec![0; thresholds.len()],
            thresholds,
            components: 0,
            temporal: TemporalCounts::new(action_dim)?,
            trace: None,
        })
    }

    /// Adds an episode's executed actions and frees them.
    pub fn add(&mut self, e: &mut Episode) -> Result<()> {
        let y = std::mem::take(&mut e.y);
        for (near, &t) in self.near.iter_mut().zip(&self.thresholds) {
            *near += y.iter().filter(|v| v.abs() >= t).count();
        }
        self.components += y.len();
        self.temporal.add_episode(&y, RangeMargin::paper_default())?;
        if self.trace.is_none() {
            self.trace = Some(y[..e.len.min(TRACE_STEPS) * self.action_dim].to_vec());
        }
        Ok(())
    }

    /// Fraction of executed components within the margin of threshold `k` (|y| >= threshold).
    pub fn occupancy(&self, k: usize) -> f64 {
        self.near[k] as f64 / self.components.max(1) as f64
    }

    fn temporal(&self, control_dt: f64) -> Result<Temporal> {
        let m = self.temporal.finish(control_dt)?;
        Ok(Temporal {
            flip_rate_hz: m.flip_rate_hz,
            mean_dwell_s: m.mean_dwell_s,
            mean_abs_diff: m.mean_abs_first_difference,
            flips: m.flips,
            transitions: m.transitions,
        })
    }

    /// The first episode's opening steps, with their near-boundary fraction at `threshold`.
    fn trace(&self, threshold: f64) -> Option<ActionTrace> {
        let y = self.trace.clone()?;
        let d = self.action_dim;
        let near = y.iter().filter(|v| v.abs() >= threshold).count() as f64 / y.len().max(1) as f64;
        Some(ActionTrace { steps: y.len() / d, action_dim: d, y, near_boundary: near })
    }
}

fn returns(c: &Collected) -> Returns {
    let r = c.returns();
    let (mean, sd) = mean_sd(&r);
    Returns {
        return_mean: mean,
        return_sd: sd,
        returns: r,
        lengths: c.episodes.iter().map(|e| e.len).collect(),
        unstable_episodes: c.episodes.iter().filter(|e| e.unstable).count(),
    }
}

/// The canonical stochastic state set: what `bppo eval` and `bppo audit margins` both analyse.
/// Its executed actions go into `actions` as the episodes are collected and are not kept.
pub fn canonical_states(
    run: &FrozenRun,
    factory: &dyn EnvFactory,
    s: &EvalSettings,
    actions: &mut ActionStats,
) -> Result<Collected> {
    policy_states(run.policy(), factory, run.task(), s, actions)
}

/// [`canonical_states`] of any policy on the tasks `factory` makes for `task`.
pub fn policy_states(
    policy: &dyn PolicyEval,
    factory: &dyn EnvFactory,
    task: &TaskSpec,
    s: &EvalSettings,
    actions: &mut ActionStats,
) -> Result<Collected> {
    collect_folding(
        policy,
        factory,
        task,
        s.eval_seed,
        Stream::Canonical,
        s.episodes,
        Mode::Stochastic,
        Record::CANONICAL_STOCHASTIC,
        &mut |e| actions.add(e),
    )
}

/// What the canonical evaluation measures of a policy on a task, without the checkpoint it came
/// from: the body of an [`EvalResult`], and optionally the geometry report of the same states at a
/// sweep of margins (`bppo.diagnose` reports both from one set of episodes).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PolicyEvaluation {
    pub episodes: usize,
    pub control_dt: f64,
    pub stochastic: Stochastic,
    pub deterministic: Deterministic,
    pub geometry: Option<GeometryReport>,
    pub beta_log_dispersion: Option<f64>,
    pub trace: Option<ActionTrace>,
    /// States the stochastic episodes visited (the rows of `geometry`).
    pub n_states: usize,
    /// The geometry report at each margin of the sweep asked for (each read in the head's
    /// convention); `None` when no sweep was asked or the head has no latent Gaussian.
    pub sweep: Option<GeometryReport>,
    /// Each dimension's cells at the evaluation margin and the |mu| histogram, when asked for.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub per_dimension: Option<PerDimension>,
}

/// What [`evaluate_policy`] reports beyond [`EvalResult`]'s fields.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Detail {
    /// Margins of [`PolicyEvaluation::sweep`] (empty: none).
    pub sweep: Vec<f64>,
    /// Whether to fill [`PolicyEvaluation::per_dimension`].
    pub per_dimension: bool,
}

/// Bins of [`PerDimension`]'s |mu| histogram.
pub const ABS_MU_BINS: usize = 40;

/// The four cells of each action dimension on its own, and the distribution of |mu| over every
/// state and dimension, in the coordinates the cells are computed in
/// (`ppo::head::ActionHead::geometry_rows`): the picture of where the means sit against the
/// margin's band.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PerDimension {
    /// Dimension i's cells at the evaluation margin (the head's convention).
    pub cells: Vec<geometry::cells::FourCells>,
    /// `ABS_MU_BINS + 1` equal-width bin edges from 0 to the largest |mu|.
    pub abs_mu_edges: Vec<f64>,
    /// States x dimensions with |mu| in each bin (the last bin closed).
    pub abs_mu_counts: Vec<u64>,
}

/// [`PerDimension`] of `n` actor output rows at margin `m`; `None` for heads without a latent
/// Gaussian.
pub fn per_dimension(policy: &dyn PolicyEval, actor_out: &[f64], n: usize, m: f64) -> Result<Option<PerDimension>> {
    let head = policy.head();
    let Some(boundary) = head.boundary()? else { return Ok(None) };
    let margin = head.kind.margin(m)?;
    let d = policy.action_dim();
    let (mu, log_std) = head.geometry_rows(actor_out, policy.log_std(), n);
    let per_state = log_std.len() == n * d;
    let mut cells = Vec::with_capacity(d);
    for i in 0..d {
        let column: Vec<f64> = (0..n).map(|k| mu[k * d + i]).collect();
        let sigmas: Vec<f64> = if per_state { (0..n).map(|k| log_std[k * d + i]).collect() } else { vec![log_std[i]] };
        let batch = PolicyBatch::new(&column, &sigmas, n, 1)?;
        cells.push(boundary.cells(&batch, &margin)?.cells);
    }
    let largest = mu.iter().fold(0.0_f64, |a, x| a.max(x.abs()));
    let top = if largest > 0.0 { largest } else { 1.0 };
    let abs_mu_edges = (0..=ABS_MU_BINS).map(|b| top * b as f64 / ABS_MU_BINS as f64).collect();
    let mut abs_mu_counts = vec![0_u64; ABS_MU_BINS];
    for x in mu.iter() {
        let bin = (x.abs() / top * ABS_MU_BINS as f64) as usize;
        abs_mu_counts[bin.min(ABS_MU_BINS - 1)] += 1;
    }
    Ok(Some(PerDimension { cells, abs_mu_edges, abs_mu_counts }))
}

/// Runs the canonical evaluation of a checkpoint.
pub fn evaluate(run: &FrozenRun, factory: &dyn EnvFactory, s: &EvalSettings) -> Result<EvalResult> {
    let e = evaluate_policy(run.policy(), factory, run.task(), s, &Detail::default())?;
    Ok(EvalResult {
        header: run.header(EVAL_SCHEMA, &s.to_json()),
        checkpoint: run.checkpoint_ref(),
        run: run.run_ref(),
        episodes: e.episodes,
        control_dt: e.control_dt,
        stochastic: e.stochastic,
        deterministic: e.deterministic,
        beta_log_dispersion: e.beta_log_dispersion,
        geometry: e.geometry,
        trace: e.trace,
    })
}

/// The canonical evaluation of any policy on the tasks `factory` makes for `task` (the protocol
/// of [`evaluate`]), with the [`Detail`] asked for.
pub fn evaluate_policy(
    policy: &dyn PolicyEval,
    factory: &dyn EnvFactory,
    task: &TaskSpec,
    s: &EvalSettings,
    detail: &Detail,
) -> Result<PolicyEvaluation> {
    let (mut stoch_actions, mut det_actions) = mode_stats(policy, s)?;
    let stoch = policy_states(policy, factory, task, s, &mut stoch_actions)?;
    let det = collect_folding(
        policy,
        factory,
        task,
        s.eval_seed,
        Stream::Canonical,
        s.episodes,
        Mode::Deterministic,
        Record::ACTIONS,
        &mut |e| det_actions.add(e),
    )?;
    summarise(policy, factory, task, s, detail, (stoch, stoch_actions), (det, det_actions))
}

/// [`evaluate_policy`] with every episode of both modes side by side
/// ([`crate::collect::collect_side_by_side`]): the policy is called once per step on a batch of
/// states, one instance per episode. The same numbers wherever the policy gives a state the same
/// outputs in a batch as alone.
pub fn evaluate_policy_side_by_side(
    policy: &dyn PolicyEval,
    factory: &dyn EnvFactory,
    task: &TaskSpec,
    s: &EvalSettings,
    detail: &Detail,
) -> Result<PolicyEvaluation> {
    let (mut stoch_actions, mut det_actions) = mode_stats(policy, s)?;
    let groups = [(Mode::Stochastic, Record::CANONICAL_STOCHASTIC), (Mode::Deterministic, Record::ACTIONS)];
    let mut collected = crate::collect::collect_side_by_side(
        policy,
        factory,
        task,
        s.eval_seed,
        Stream::Canonical,
        s.episodes,
        &groups,
    )?
    .into_iter();
    let (mut stoch, mut det) = (collected.next().unwrap_or_default(), collected.next().unwrap_or_default());
    // The same folds, in episode order, as the episodes one at a time.
    for e in &mut stoch.episodes {
        stoch_actions.add(e)?;
    }
    for e in &mut det.episodes {
        det_actions.add(e)?;
    }
    summarise(policy, factory, task, s, detail, (stoch, stoch_actions), (det, det_actions))
}

/// The executed-action statistics of the stochastic and the deterministic episodes.
fn mode_stats(policy: &dyn PolicyEval, s: &EvalSettings) -> Result<(ActionStats, ActionStats)> {
    let d = policy.action_dim();
    let threshold = occupancy_threshold(policy, s.margin)?;
    // Clip heads also report occupancy at the margin read as a fraction of the range.
    let mut thresholds = vec![threshold];
    if policy.head().kind == ppo::head::HeadKind::Clip {
        thresholds.push(RangeMargin::new(s.margin)?.normalized_threshold());
    }
    Ok((ActionStats::new(d, thresholds)?, ActionStats::new(d, vec![threshold])?))
}

/// Everything [`PolicyEvaluation`] reports, from both modes' episodes and their action statistics.
fn summarise(
    policy: &dyn PolicyEval,
    factory: &dyn EnvFactory,
    task: &TaskSpec,
    s: &EvalSettings,
    detail: &Detail,
    (mut stoch, stoch_actions): (Collected, ActionStats),
    (det, det_actions): (Collected, ActionStats),
) -> Result<PolicyEvaluation> {
    let d = policy.action_dim();
    let threshold = occupancy_threshold(policy, s.margin)?;
    let is_clip = policy.head().kind == ppo::head::HeadKind::Clip;
    let actor_out = stoch.take_actor_out();
    let control_dt = factory.make(task)?.spec().control_dt;
    let n = stoch.n_states();
    let geometry = geometry_report(policy, &actor_out, n, &[s.margin])?;
    let sweep = match detail.sweep.as_slice() {
        [] => None,
        margins => geometry_report(policy, &actor_out, n, margins)?,
    };
    let per_dimension = if detail.per_dimension { per_dimension(policy, &actor_out, n, s.margin)? } else { None };

    let realized = stoch_actions.occupancy(0);
    // Binomial standard error treating components as independent: a yardstick for "agrees with
    // P11 within sampling error", not an exact interval (components within a state correlate).
    let p11 = geometry.as_ref().map(|g| g.cells().p11);
    let clip = stoch.clip();
    let stochastic = Stochastic {
        returns: returns(&stoch),
        near_boundary_realized: realized,
        realized_minus_p11: p11.map(|p| realized - p),
        realized_se: p11.map(|p| (p * (1.0 - p) / (n * d) as f64).sqrt()),
        temporal: stoch_actions.temporal(control_dt)?,
        latent_clip: match policy.head().latent_box {
            Some(b) => Some(LatentClip {
                half_width: b,
                component_rate: clip.latent_components as f64 / (n * d) as f64,
                step_rate: clip.latent_steps as f64 / n as f64,
                components: clip.latent_components,
                steps: clip.latent_steps,
                analytic_component_rate: latent_tail(policy, &actor_out, n, b)?,
            }),
            None => None,
        },
        beta_edge_clamps: clip.beta_edge_clamps,
        near_boundary_realized_range: is_clip.then(|| stoch_actions.occupancy(1)),
    };
    let deterministic = Deterministic {
        returns: returns(&det),
        near_boundary: det_actions.occupancy(0),
        temporal: det_actions.temporal(control_dt)?,
    };
    Ok(PolicyEvaluation {
        episodes: s.episodes,
        control_dt,
        stochastic,
        deterministic,
        beta_log_dispersion: (!policy.head().has_latent_gaussian())
            .then(|| mean_log_dispersion(policy.head(), policy.log_std(), &actor_out, n)),
        geometry,
        trace: stoch_actions.trace(threshold),
        n_states: n,
        sweep,
        per_dimension,
    })
}

/// A human table of an evaluation.
pub fn summary(r: &EvalResult) -> String {
    let v = &crate::results::to_json_value(r);
    let f = |p: &str| v.pointer(p).and_then(Value::as_f64);
    let pct = |p: &str| f(p).map(|x| format!("{:.2}%", 100.0 * x)).unwrap_or_else(|| "n/a".into());
    let num = |p: &str, d: usize| f(p).map(|x| format!("{x:.d$}")).unwrap_or_else(|| "n/a".into());
    let mut s = String::new();
    s += &format!(
        "checkpoint {} (step {}), {} episodes per mode\n",
        v.pointer("/checkpoint/path").and_then(Value::as_str).unwrap_or("?"),
        v.pointer("/checkpoint/step").and_then(Value::as_u64).unwrap_or(0),
        v.get("episodes").and_then(Value::as_u64).unwrap_or(0)
    );
    s += &format!(
        "  R_stoch {} ± {}   R_det {} ± {}\n",
        num("/stochastic/return_mean", 2),
        num("/stochastic/return_sd", 2),
        num("/deterministic/return_mean", 2),
        num("/deterministic/return_sd", 2)
    );
    s += &format!(
        "  P11 {}  P10 {}  P01 {}  P00 {}  I {}\n",
        pct("/geometry/margins/0/p11"),
        pct("/geometry/margins/0/p10"),
        pct("/geometry/margins/0/p01"),
        pct("/geometry/margins/0/p00"),
        pct("/geometry/margins/0/interaction")
    );
    if v.pointer("/geometry/atoms/p11").is_some() {
        s += &format!(
            "  atoms: P11 {}  P10 {}  P01 {}\n",
            pct("/geometry/atoms/p11"),
            pct("/geometry/atoms/p10"),
            pct("/geometry/atoms/p01")
        );
    }
    s += &format!(
        "  E|mu| {}  |mu| p90/p95/p99 {}/{}/{}  mu outside {}  mean log sigma {}\n",
        num("/geometry/mean_abs_mu", 4),
        num("/geometry/abs_mu_quantiles/p90", 3),
        num("/geometry/abs_mu_quantiles/p95", 3),
        num("/geometry/abs_mu_quantiles/p99", 3),
        pct("/geometry/frac_mu_outside"),
        num("/geometry/mean_log_std", 4)
    );
    s += &format!(
        "  realized near-bound (stochastic) {}   deterministic near-bound {}\n",
        pct("/stochastic/near_boundary_realized"),
        pct("/deterministic/near_boundary")
    );
    if v.pointer("/stochastic/latent_clip/component_rate").is_some() {
        s += &format!(
            "  latent-box clips: {} of components (analytic tail {}), {} of steps\n",
            pct("/stochastic/latent_clip/component_rate"),
            pct("/stochastic/latent_clip/analytic_component_rate"),
            pct("/stochastic/latent_clip/step_rate")
        );
    }
    if v.pointer("/stochastic/near_boundary_realized_range").is_some() {
        s += &format!(
            "  realized near-bound at the margin as a fraction of the range (|y| >= {:.2}): {}\n",
            1.0 - 2.0 * v.pointer("/settings/margin").and_then(Value::as_f64).unwrap_or(0.05),
            pct("/stochastic/near_boundary_realized_range")
        );
    }
    s += &format!(
        "  flips/s stoch {} det {}   dwell (s) stoch {}   mean |dy| stoch {} det {}\n",
        num("/stochastic/temporal/flip_rate_hz", 3),
        num("/deterministic/temporal/flip_rate_hz", 3),
        num("/stochastic/temporal/mean_dwell_s", 3),
        num("/stochastic/temporal/mean_abs_diff", 4),
        num("/deterministic/temporal/mean_abs_diff", 4)
    );
    if let Some(b) = f("/beta_log_dispersion") {
        s += &format!("  Beta effective log-dispersion {b:.4}\n");
    }
    s
}
