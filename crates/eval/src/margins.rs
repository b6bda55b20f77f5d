//! `bppo audit margins`: P11 / P10 / P01 at margins 1%, 2.5%, 5% and 10% (`app:margin`), evaluated
//! analytically on one canonical 30-episode stochastic state set — the same states `bppo eval`
//! analyses, by construction (same seeds, same streams). The 5% row must reproduce the canonical
//! evaluation; given its result, the audit checks this with a 0.05-percentage-point tolerance and
//! reports failure loudly (the CLI exits 1).

use anyhow::{Result, bail};
use envs::EnvFactory;
use serde_json::{Value, json};

use crate::canonical::{EvalSettings, Margin, canonical_states, cells, occupancy};
use crate::run::{FrozenRun, header};

pub const MARGINS: [f64; 4] = [0.01, 0.025, 0.05, 0.10];
/// 0.05 percentage points, as a fraction.
pub const TOLERANCE: f64 = 0.0005;

pub fn audit(run: &FrozenRun, factory: &dyn EnvFactory, s: &EvalSettings, eval: Option<&Value>) -> Result<Value> {
    if let Some(e) = eval {
        let same_ckpt = e.pointer("/checkpoint/sha256").and_then(Value::as_str) == Some(run.sha256.as_str());
        let same_settings = e.pointer("/settings/episodes").and_then(Value::as_u64) == Some(s.episodes as u64)
            && e.pointer("/settings/eval_seed").and_then(Value::as_u64) == Some(s.eval_seed)
            // The 5% row is compared with eval's cells, so eval must have used the 5% margin.
            && e.pointer("/settings/margin").and_then(Value::as_f64) == Some(0.05);
        if !same_ckpt {
            bail!(
                "the eval result given for the regression check is of another checkpoint (its sha256 differs from {})",
                run.sha256
            );
        }
        if !same_settings {
            bail!(
                "the eval result given for the regression check used other settings ({}); rerun eval with matching --episodes/--eval-seed and --margin 0.05",
                e.get("settings").cloned().unwrap_or_default()
            );
        }
    }
    let policy = run.policy();
    let states = canonical_states(run, factory, s)?;
    let n = states.n_states();
    let mu = states.actor_out();
    let mut rows = Vec::new();
    for m in MARGINS {
        let margin = Margin::for_head(policy, m)?;
        let (k, v) = margin.json_key();
        let mut row = serde_json::Map::new();
        row.insert("margin".into(), json!(m));
        if k == "absolute_margin" {
            row.insert(k.into(), json!(v));
        }
        if policy.head().is_gaussian() {
            let (c, _) = cells(policy, &mu, n, margin)?;
            row.insert("p11".into(), json!(c.p11));
            row.insert("p10".into(), json!(c.p10));
            row.insert("p01".into(), json!(c.p01));
            row.insert("p00".into(), json!(c.p00));
        }
        row.insert("realized".into(), json!(occupancy(&states, margin.y_threshold()?)));
        rows.push(Value::Object(row));
    }
    let regression = match eval {
        None => Value::Null,
        Some(e) => {
            let five = rows.iter().find(|r| r["margin"].as_f64() == Some(0.05)).unwrap();
            let mut ok = true;
            let mut diffs = serde_json::Map::new();
            for key in ["p11", "p10", "p01"] {
                let want = e.pointer(&format!("/geometry/{key}")).and_then(Value::as_f64);
                let got = five.get(key).and_then(Value::as_f64);
                match (want, got) {
                    (Some(w), Some(g)) => {
                        let diff = g - w;
                        ok &= diff.abs() <= TOLERANCE;
                        diffs.insert(key.into(), json!({ "eval": w, "margins": g, "diff_pp": 100.0 * diff }));
                    }
                    (None, None) => {}
                    _ => ok = false,
                }
            }
            json!({ "tolerance_pp": 100.0 * TOLERANCE, "ok": ok, "cells": diffs,
                    "eval_p11": e.pointer("/geometry/p11"), "eval_p10": e.pointer("/geometry/p10"), "eval_p01": e.pointer("/geometry/p01") })
        }
    };
    let mut out = header("bppo.margins/1", &s.to_json());
    out.insert("checkpoint".into(), run.checkpoint_json());
    out.insert("run".into(), run.run_json());
    out.insert("episodes".into(), json!(s.episodes));
    out.insert("n_states".into(), json!(n));
    out.insert("rows".into(), Value::Array(rows));
    out.insert("regression".into(), regression);
    Ok(Value::Object(out))
}

pub fn summary(v: &Value) -> String {
    let mut s = format!("margin sweep on {} states (P11 / P10 / P01, percent)\n", v["n_states"]);
    for r in v["rows"].as_array().into_iter().flatten() {
        let p = |k: &str| {
            r.get(k).and_then(Value::as_f64).map(|x| format!("{:7.3}", 100.0 * x)).unwrap_or_else(|| "    n/a".into())
        };
        s += &format!(
            "  {:>5.1}%  {} {} {}   realized {}\n",
            100.0 * r["margin"].as_f64().unwrap_or(0.0),
            p("p11"),
            p("p10"),
            p("p01"),
            p("realized")
        );
    }
    match v.get("regression") {
        Some(Value::Null) | None => s += "  regression check: not run (no --eval-json given)\n",
        Some(r) => {
            s += &format!(
                "  regression check against eval (tolerance {} pp): {}\n",
                r["tolerance_pp"],
                if r["ok"] == true { "ok" } else { "FAILED" }
            )
        }
    }
    s
}
