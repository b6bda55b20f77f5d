//! `bppo eval`: the canonical evaluator (protocol `canonical-v1`).
//!
//! For one frozen checkpoint: `episodes` stochastic and `episodes` deterministic episodes, episode i
//! of both modes starting from the same reset (the paired convention of [`crate::protocol`]).
//! Returns are raw task returns (no reward normalisation). On the states visited by the stochastic
//! policy: the four cells (`eq:p11`; clip heads also the exact atom masses), mean statistics, the
//! realized closed-loop near-boundary occupancy (which estimates P11 by sampling), clip incidence
//! of the latent interface box, and temporal metrics of the executed actions in both modes.
//!
//! Margins: tanh heads use a fraction of the range m (near-bound iff |y| >= 1 - 2m); clip heads an
//! absolute distance d from either bound of their own box (the isolation battery's convention).
//! Both default to 0.05. Temporal flips are always the paper's |y| >= 0.9 boundary sets.

use anyhow::{Result, bail};
use envs::EnvFactory;
use geometry::cells::{FourCells, MeanStatistics, PolicyBatch};
use geometry::maps::ActionBox;
use geometry::margin::{AbsoluteMargin, RangeMargin};
use geometry::temporal::TemporalCounts;
use ppo::head::HeadKind;
use ppo::policy::{PolicyEval, mean_log_dispersion};
use serde_json::{Value, json};

use crate::collect::{Collected, Mode, collect};
use crate::protocol::Stream;
use crate::run::{FrozenRun, header};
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

/// The single box all action dimensions share (every bppo task has one).
pub fn uniform_box(policy: &dyn PolicyEval) -> Result<ActionBox> {
    let h = policy.head();
    let (lo, hi) = (h.low[0], h.high[0]);
    if h.low.iter().any(|&l| l != lo) || h.high.iter().any(|&x| x != hi) {
        bail!("the action box differs across dimensions; the four-cell geometry needs one box for all dimensions");
    }
    Ok(ActionBox::new(lo, hi)?)
}

/// How near-boundary is judged for a head at margin `m`.
#[derive(Clone, Copy, Debug)]
pub enum Margin {
    Range(RangeMargin),
    Absolute(AbsoluteMargin, ActionBox),
}

impl Margin {
    pub fn for_head(policy: &dyn PolicyEval, m: f64) -> Result<Margin> {
        Ok(match policy.head().kind {
            HeadKind::Clip => {
                let bx = uniform_box(policy)?;
                let a = AbsoluteMargin::new(m)?;
                a.check_fits(&bx)?;
                Margin::Absolute(a, bx)
            }
            _ => Margin::Range(RangeMargin::new(m)?),
        })
    }

    /// Threshold on |y| in the normalized coordinate.
    pub fn y_threshold(&self) -> Result<f64> {
        Ok(match self {
            Margin::Range(r) => r.normalized_threshold(),
            Margin::Absolute(a, bx) => a.to_range(bx)?.normalized_threshold(),
        })
    }

    pub fn json_key(&self) -> (&'static str, f64) {
        match self {
            Margin::Range(r) => ("margin", r.fraction()),
            Margin::Absolute(a, _) => ("absolute_margin", a.distance()),
        }
    }
}

/// Four cells (and atoms for clip heads) of Gaussian actor outputs `mu` [n x d].
pub fn cells(policy: &dyn PolicyEval, mu: &[f64], n: usize, margin: Margin) -> Result<(FourCells, Option<FourCells>)> {
    let batch = PolicyBatch::new(mu, policy.log_std(), n, policy.action_dim())?;
    Ok(match margin {
        Margin::Range(r) => (FourCells::tanh(&batch, r), None),
        Margin::Absolute(a, bx) => (FourCells::clip(&batch, bx, a)?, Some(FourCells::clip_atoms(&batch, bx))),
    })
}

fn cells_json(c: &FourCells) -> serde_json::Map<String, Value> {
    let mut m = serde_json::Map::new();
    m.insert("p11".into(), json!(c.p11));
    m.insert("p10".into(), json!(c.p10));
    m.insert("p01".into(), json!(c.p01));
    m.insert("p00".into(), json!(c.p00));
    m.insert("interaction".into(), json!(c.interaction));
    m
}

/// The `geometry` object of `bppo.eval/1` for Gaussian heads (`None` for Beta heads).
pub fn geometry_json(policy: &dyn PolicyEval, mu: &[f64], n: usize, margin: Margin) -> Result<Option<Value>> {
    if !policy.head().is_gaussian() {
        return Ok(None);
    }
    let (c, atoms) = cells(policy, mu, n, margin)?;
    let batch = PolicyBatch::new(mu, policy.log_std(), n, policy.action_dim())?;
    let outside = match policy.head().kind {
        HeadKind::Clip => uniform_box(policy)?,
        _ => ActionBox::SYMMETRIC,
    };
    let s = MeanStatistics::compute(&batch, outside);
    let mut g = cells_json(&c);
    let (k, v) = margin.json_key();
    g.insert(k.into(), json!(v));
    g.insert("n_states".into(), json!(n));
    g.insert("action_dim".into(), json!(policy.action_dim()));
    g.insert("atoms".into(), atoms.map(|a| json!({ "p11": a.p11, "p10": a.p10, "p01": a.p01 })).unwrap_or(Value::Null));
    g.insert("mean_abs_mu".into(), json!(s.mean_abs_mu));
    g.insert("abs_mu_quantiles".into(), json!({ "p90": s.abs_mu_p90, "p95": s.abs_mu_p95, "p99": s.abs_mu_p99 }));
    g.insert("frac_mu_outside".into(), json!(s.frac_mu_outside));
    g.insert("outside_box".into(), json!([s.outside_box.lo, s.outside_box.hi]));
    g.insert("mean_log_std".into(), json!(s.mean_log_std));
    Ok(Some(Value::Object(g)))
}

/// Fraction of executed components within the margin (|y| >= threshold).
pub fn occupancy(c: &Collected, threshold: f64) -> f64 {
    let (mut near, mut total) = (0usize, 0usize);
    for e in &c.episodes {
        near += e.y.iter().filter(|y| y.abs() >= threshold).count();
        total += e.y.len();
    }
    near as f64 / total.max(1) as f64
}

fn temporal_json(c: &Collected, control_dt: f64) -> Result<Value> {
    let mut t = TemporalCounts::new(c.action_dim)?;
    for e in &c.episodes {
        t.add_episode(&e.y, RangeMargin::paper_default())?;
    }
    let m = t.finish(control_dt)?;
    Ok(
        json!({ "flip_rate_hz": m.flip_rate_hz, "mean_dwell_s": m.mean_dwell_s, "mean_abs_diff": m.mean_abs_first_difference, "flips": m.flips, "transitions": m.transitions }),
    )
}

fn returns_json(c: &Collected) -> serde_json::Map<String, Value> {
    let r = c.returns();
    let (mean, sd) = mean_sd(&r);
    let mut m = serde_json::Map::new();
    m.insert("return_mean".into(), json!(mean));
    m.insert("return_sd".into(), json!(sd));
    m.insert("returns".into(), json!(r));
    m.insert("lengths".into(), json!(c.episodes.iter().map(|e| e.len).collect::<Vec<_>>()));
    m.insert("unstable_episodes".into(), json!(c.episodes.iter().filter(|e| e.unstable).count()));
    m
}

/// The canonical stochastic state set: what `bppo eval` and `bppo audit margins` both analyse.
pub fn canonical_states(run: &FrozenRun, factory: &dyn EnvFactory, s: &EvalSettings) -> Result<Collected> {
    collect(run.policy(), factory, run.task(), s.eval_seed, Stream::Canonical, s.episodes, Mode::Stochastic)
}

/// Runs the canonical evaluation and returns the `bppo.eval/1` object.
pub fn evaluate(run: &FrozenRun, factory: &dyn EnvFactory, s: &EvalSettings) -> Result<Value> {
    let policy = run.policy();
    let margin = Margin::for_head(policy, s.margin)?;
    let threshold = margin.y_threshold()?;
    let stoch = canonical_states(run, factory, s)?;
    let det = collect(policy, factory, run.task(), s.eval_seed, Stream::Canonical, s.episodes, Mode::Deterministic)?;
    let control_dt = factory.make(run.task())?.spec().control_dt;
    let n = stoch.n_states();
    let d = stoch.action_dim;
    let actor_out = stoch.actor_out();
    let geometry = geometry_json(policy, &actor_out, n, margin)?;

    let mut out = header("bppo.eval/1", &s.to_json());
    out.insert("checkpoint".into(), run.checkpoint_json());
    out.insert("run".into(), run.run_json());
    out.insert("episodes".into(), json!(s.episodes));
    out.insert("control_dt".into(), json!(control_dt));

    let mut st = returns_json(&stoch);
    let realized = occupancy(&stoch, threshold);
    st.insert("near_boundary_realized".into(), json!(realized));
    if let Some(p11) = geometry.as_ref().and_then(|g| g.get("p11")).and_then(Value::as_f64) {
        // Binomial standard error treating components as independent: a yardstick for "agrees with
        // P11 within sampling error", not an exact interval (components within a state correlate).
        let se = (p11 * (1.0 - p11) / (n * d) as f64).sqrt();
        st.insert("realized_minus_p11".into(), json!(realized - p11));
        st.insert("realized_se".into(), json!(se));
    }
    st.insert("temporal".into(), temporal_json(&stoch, control_dt)?);
    let clip = stoch.clip();
    st.insert(
        "latent_clip".into(),
        match policy.head().latent_box {
            Some(b) => json!({ "box": b, "component_rate": clip.latent_components as f64 / (n * d) as f64, "step_rate": clip.latent_steps as f64 / n as f64, "components": clip.latent_components, "steps": clip.latent_steps }),
            None => Value::Null,
        },
    );
    st.insert("beta_edge_clamps".into(), json!(clip.beta_edge_clamps));
    out.insert("stochastic".into(), Value::Object(st));

    let mut dt = returns_json(&det);
    dt.insert("near_boundary".into(), json!(occupancy(&det, threshold)));
    dt.insert("temporal".into(), temporal_json(&det, control_dt)?);
    out.insert("deterministic".into(), Value::Object(dt));

    out.insert("geometry".into(), geometry.unwrap_or(Value::Null));
    out.insert(
        "beta_log_dispersion".into(),
        if policy.head().kind == HeadKind::Beta {
            json!(mean_log_dispersion(policy.head(), policy.log_std(), &actor_out, n))
        } else {
            Value::Null
        },
    );
    Ok(Value::Object(out))
}

/// A human table of a `bppo.eval/1` object.
pub fn summary(v: &Value) -> String {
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
        pct("/geometry/p11"),
        pct("/geometry/p10"),
        pct("/geometry/p01"),
        pct("/geometry/p00"),
        pct("/geometry/interaction")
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
            "  latent-box clips: {} of components, {} of steps\n",
            pct("/stochastic/latent_clip/component_rate"),
            pct("/stochastic/latent_clip/step_rate")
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
