//! `bppo audit common-states` (`app:common`): does state visitation explain the geometry ordering?
//!
//! Every policy donates `episodes` stochastic episodes of *raw* (pre-normalisation) observations
//! (stream `Donor` of the seed convention). Every policy is then scored — P10 and P11 at the 5%
//! margin of its head's convention — on every donor set and on an equal-mixture pool, applying its
//! *own* frozen observation normaliser. The pool holds the first `min_d n_d` states of every donor,
//! so each donor contributes equally.

use crate::error::{EvalError, Result};
use envs::EnvFactory;
use serde_json::json;

use geometry::cells::{FourCells, PolicyBatch};
use ppo::policy::PolicyEval;

use crate::collect::{Mode, Record, collect};
use crate::protocol::Stream;
use crate::results::{COMMON_STATES_SCHEMA, CommonStatesResult};
use crate::run::{FrozenRun, header};

pub fn audit(
    runs: &[FrozenRun],
    labels: &[String],
    factory: &dyn EnvFactory,
    episodes: usize,
    eval_seed: u64,
    margin: f64,
) -> Result<CommonStatesResult> {
    if runs.len() < 2 {
        return Err(EvalError::Refused(format!("the common-state audit needs at least two runs, got {}", runs.len())));
    }
    if labels.len() != runs.len() {
        return Err(EvalError::Refused(format!("{} labels for {} runs", labels.len(), runs.len())));
    }
    let obs_dim = runs[0].policy().obs_dim();
    for r in runs {
        if r.policy().obs_dim() != obs_dim || r.task().name != runs[0].task().name {
            return Err(EvalError::Refused(format!(
                "run {} is on task {} (obs dim {}), not {} (obs dim {obs_dim}); common states need one task",
                r.run_dir.display(),
                r.task().name,
                r.policy().obs_dim(),
                runs[0].task().name
            )));
        }
        if !r.policy().head().has_latent_gaussian() {
            return Err(EvalError::Refused(format!(
                "run {} has a Beta head; the common-state audit scores the Gaussian four cells",
                r.run_dir.display()
            )));
        }
    }
    // Only the donors' raw observations are held; the pool is scored from slices of them.
    let mut donors: Vec<Vec<f64>> = Vec::new();
    for r in runs {
        let mut c = collect(
            r.policy(),
            factory,
            r.task(),
            eval_seed,
            Stream::Donor,
            episodes,
            Mode::Stochastic,
            Record::DONOR,
        )?;
        donors.push(c.take_raw_obs());
    }
    let n_min = donors.iter().map(|d| d.len() / obs_dim).min().unwrap();
    let mut sets: Vec<(Vec<&[f64]>, String)> =
        donors.iter().zip(labels).map(|(d, l)| (vec![d.as_slice()], l.clone())).collect();
    sets.push((donors.iter().map(|d| &d[..n_min * obs_dim]).collect(), "pool".into()));
    let mut p10 = Vec::new();
    let mut p11 = Vec::new();
    let mut n_states = Vec::new();
    for (parts, _) in &sets {
        n_states.push(parts.iter().map(|p| p.len() / obs_dim).sum());
        let mut r10 = Vec::new();
        let mut r11 = Vec::new();
        for r in runs {
            let cells = score(r.policy(), parts, margin)?;
            r10.push(cells.p10);
            r11.push(cells.p11);
        }
        p10.push(r10);
        p11.push(r11);
    }
    let settings = json!({ "episodes_per_donor": episodes, "eval_seed": eval_seed, "margin": margin });
    Ok(CommonStatesResult {
        header: header(COMMON_STATES_SCHEMA, &settings),
        checkpoints: runs.iter().map(|r| r.checkpoint_ref()).collect(),
        runs: runs.iter().map(|r| r.run_ref()).collect(),
        episodes_per_donor: episodes,
        policies: labels.to_vec(),
        donors: sets.iter().map(|s| s.1.clone()).collect(),
        p10,
        p11,
        n_states,
    })
}

/// States per forward pass when scoring a set: bounds the network's activations however many
/// states the set holds.
const SCORE_CHUNK: usize = 2048;

/// The four cells of `policy` at `margin` (its head's convention) on the states of `parts`, in
/// order. Scored chunk by chunk; the actor's outputs for a state do not depend on the other states
/// of its forward pass, and the cell sums run in state order, so the numbers equal one pass over
/// the whole set.
fn score(policy: &dyn PolicyEval, parts: &[&[f64]], margin: f64) -> Result<FourCells> {
    let head = policy.head();
    let boundary = head.boundary()?.expect("the audit refuses heads without a latent Gaussian");
    let d = policy.action_dim();
    let mut cells = boundary.chunked_cells(&head.kind.margin(margin)?, d)?;
    for part in parts {
        for chunk in part.chunks(SCORE_CHUNK * policy.obs_dim()) {
            let n = chunk.len() / policy.obs_dim();
            let out = policy.actor_outputs_raw(chunk, n);
            let (mu, log_std) = head.geometry_rows(&out, policy.log_std(), n);
            cells.add(&PolicyBatch::new(&mu, &log_std, n, d)?)?;
        }
    }
    Ok(cells.finish()?.cells)
}

pub fn summary(r: &CommonStatesResult) -> String {
    let v = &crate::results::to_json_value(r);
    let policies: Vec<String> =
        v["policies"].as_array().into_iter().flatten().filter_map(|x| x.as_str().map(String::from)).collect();
    let mut s = String::new();
    for key in ["p10", "p11"] {
        s += &format!("common-state {} (%), donor rows x policy columns\n  {:<18}", key.to_uppercase(), "donor");
        for p in &policies {
            s += &format!("{p:>14}");
        }
        s += &format!("{:>10}\n", "states");
        for (i, d) in v["donors"].as_array().into_iter().flatten().enumerate() {
            s += &format!("  {:<18}", d.as_str().unwrap_or("?"));
            for j in 0..policies.len() {
                s += &format!("{:>14.2}", 100.0 * v[key][i][j].as_f64().unwrap_or(f64::NAN));
            }
            s += &format!("{:>10}\n", v["n_states"][i].as_u64().unwrap_or(0));
        }
    }
    s
}
