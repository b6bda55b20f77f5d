//! `bppo audit margins`: P11 / P10 / P01 at margins 1%, 2.5%, 5% and 10% (`app:margin`), evaluated
//! analytically on one canonical 30-episode stochastic state set — the same states `bppo eval`
//! analyses, by construction (same seeds, same streams). The 5% row must reproduce the canonical
//! evaluation; given its result, the audit checks this with a 0.05-percentage-point tolerance and
//! reports failure loudly (the CLI exits 1).

use std::collections::BTreeMap;

use crate::error::{EvalError, Result};
use envs::EnvFactory;

use crate::canonical::{ActionStats, EvalSettings, canonical_states, geometry_report, occupancy_threshold};
use crate::results::{CellCheck, EvalResult, MARGINS_SCHEMA, MarginsResult, Regression};
use crate::run::FrozenRun;

pub const MARGINS: [f64; 4] = [0.01, 0.025, 0.05, 0.10];
/// 0.05 percentage points, as a fraction.
pub const TOLERANCE: f64 = 0.0005;
/// The margin of the regression check: the canonical evaluation's.
pub const CHECKED_MARGIN: f64 = 0.05;

pub fn audit(
    run: &FrozenRun,
    factory: &dyn EnvFactory,
    s: &EvalSettings,
    eval: Option<&EvalResult>,
) -> Result<MarginsResult> {
    if let Some(e) = eval {
        let setting = |k: &str| e.header.settings.get(k).cloned().unwrap_or_default();
        let same_settings = setting("episodes").as_u64() == Some(s.episodes as u64)
            && setting("eval_seed").as_u64() == Some(s.eval_seed)
            // The 5% row is compared with eval's cells, so eval must have used the 5% margin.
            && setting("margin").as_f64() == Some(CHECKED_MARGIN);
        if e.checkpoint.sha256 != run.sha256 {
            return Err(EvalError::Input(format!(
                "the eval result given for the regression check is of another checkpoint (its sha256 differs from {})",
                run.sha256
            )));
        }
        if !same_settings {
            return Err(EvalError::Input(format!(
                "the eval result given for the regression check used other settings ({}); rerun eval with matching --episodes/--eval-seed and --margin 0.05",
                e.header.settings
            )));
        }
    }
    let policy = run.policy();
    let thresholds = MARGINS.iter().map(|&m| occupancy_threshold(policy, m)).collect::<Result<Vec<_>>>()?;
    let mut actions = ActionStats::new(policy.action_dim(), thresholds)?;
    let mut states = canonical_states(run, factory, s, &mut actions)?;
    let n = states.n_states();
    let geometry = geometry_report(policy, &states.take_actor_out(), n, &MARGINS)?;
    let realized = (0..MARGINS.len()).map(|k| actions.occupancy(k)).collect();
    let regression = eval.map(|e| {
        let checked = MARGINS.iter().position(|&m| m == CHECKED_MARGIN).expect("the sweep includes 5%");
        let mut ok = true;
        let mut cells = BTreeMap::new();
        match (e.cells(), geometry.as_ref().map(|g| g.margins[checked].cells)) {
            (Some(want), Some(got)) => {
                for (key, w, g) in [("p11", want.p11, got.p11), ("p10", want.p10, got.p10), ("p01", want.p01, got.p01)]
                {
                    let diff = g - w;
                    ok &= diff.abs() <= TOLERANCE;
                    cells.insert(key.to_string(), CellCheck { eval: w, margins: g, diff_pp: 100.0 * diff });
                }
            }
            (None, None) => {}
            _ => ok = false,
        }
        Regression { tolerance_pp: 100.0 * TOLERANCE, ok, cells }
    });
    Ok(MarginsResult {
        header: run.header(MARGINS_SCHEMA, &s.to_json()),
        checkpoint: run.checkpoint_ref(),
        run: run.run_ref(),
        episodes: s.episodes,
        n_states: n,
        margins: MARGINS.to_vec(),
        realized,
        geometry,
        regression,
    })
}

pub fn summary(v: &MarginsResult) -> String {
    let mut s = format!("margin sweep on {} states (P11 / P10 / P01, percent)\n", v.n_states);
    let pct = |x: Option<f64>| x.map(|x| format!("{:7.3}", 100.0 * x)).unwrap_or_else(|| "    n/a".into());
    for (i, (m, c)) in v.rows().into_iter().enumerate() {
        s += &format!(
            "  {:>5.1}%  {} {} {}   realized {}\n",
            100.0 * m,
            pct(c.map(|c| c.p11)),
            pct(c.map(|c| c.p10)),
            pct(c.map(|c| c.p01)),
            pct(Some(v.realized[i]))
        );
    }
    match &v.regression {
        None => s += "  regression check: not run (no --eval-json given)\n",
        Some(r) => {
            s += &format!(
                "  regression check against eval (tolerance {} pp): {}\n",
                r.tolerance_pp,
                if r.ok { "ok" } else { "FAILED" }
            )
        }
    }
    s
}
