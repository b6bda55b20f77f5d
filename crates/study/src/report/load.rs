//! Loading a study's verified results (typed for eval and margins) and training curves.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, anyhow};
use serde_json::Value;

use eval::results::{EvalResult, MarginsResult};

use crate::exec::{JobState, StudyDir};
use crate::plan::JobKind;

/// One verified result file, parsed.
#[derive(Clone, Debug)]
pub struct Loaded {
    pub rel: String,
    pub label: Option<String>,
    pub seed: Option<u64>,
    pub step: Option<u64>,
    pub json: Value,
    /// The typed result of an eval job.
    pub eval: Option<Box<EvalResult>>,
    /// The typed result of a margins job.
    pub margins: Option<Box<MarginsResult>>,
}

/// What the report was built from: verified results by kind, plus problems found on the way.
#[derive(Default)]
pub struct Inputs {
    pub results: BTreeMap<JobKind, Vec<Loaded>>,
    pub problems: Vec<String>,
    /// Training curves: (label, seed) -> [(step, mean log sigma)].
    pub curves: BTreeMap<(String, u64), Vec<(f64, f64)>>,
}

pub fn load_inputs(dir: &StudyDir) -> Result<Inputs> {
    let states = dir.states()?;
    let mut inputs = Inputs::default();
    for job in &dir.plan.jobs {
        let state = &states[&job.id];
        if let JobState::Corrupt(bad) = state {
            for b in bad {
                inputs.problems.push(format!("job {}: {b}; not used", job.id));
            }
            continue;
        }
        if job.kind == JobKind::Train {
            if *state == JobState::Done {
                let csv = dir.root.join(&job.output).join("metrics.csv");
                match read_curve(&csv) {
                    Ok(c) => {
                        inputs.curves.insert((job.label.clone().unwrap(), job.seed.unwrap()), c);
                    }
                    Err(e) => inputs.problems.push(format!("{}: {e:#}", csv.display())),
                }
            }
            continue;
        }
        let path = dir.root.join(&job.output);
        if *state != JobState::Done {
            if path.exists() {
                inputs.problems.push(format!(
                    "{}: present but job {} is not recorded done (incomplete attempt); not used",
                    job.output, job.id
                ));
            }
            continue;
        }
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let typed =
            serde_json::from_str::<Value>(&text).map_err(|e| format!("not valid JSON ({e})")).and_then(|json| {
                let eval = match job.kind {
                    JobKind::Eval => Some(Box::new(
                        serde_json::from_value::<EvalResult>(json.clone())
                            .map_err(|e| format!("not a {} result ({e})", eval::results::EVAL_SCHEMA))?,
                    )),
                    _ => None,
                };
                let margins = match job.kind {
                    JobKind::Margins => Some(Box::new(
                        serde_json::from_value::<MarginsResult>(json.clone())
                            .map_err(|e| format!("not a {} result ({e})", eval::results::MARGINS_SCHEMA))?,
                    )),
                    _ => None,
                };
                Ok((json, eval, margins))
            });
        match typed {
            Ok((json, eval, margins)) => inputs.results.entry(job.kind).or_default().push(Loaded {
                rel: job.output.clone(),
                label: job.label.clone(),
                seed: job.seed,
                step: job.step,
                json,
                eval,
                margins,
            }),
            Err(e) => inputs.problems.push(format!("{}: {e}; not used", job.output)),
        }
    }
    Ok(inputs)
}

/// Reads `(global step, mean log sigma)` from a trainer's metrics CSV.
pub(super) fn read_curve(path: &Path) -> Result<Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or_else(|| anyhow!("empty metrics file"))?.split(',').collect();
    let col = |names: &[&str]| header.iter().position(|h| names.contains(&h.trim()));
    let xs = col(&["global_step", "step", "env_steps"]).ok_or_else(|| anyhow!("no step column in {header:?}"))?;
    let ys = col(&["mean_log_std", "mean_log_sigma", "log_std_mean"])
        .ok_or_else(|| anyhow!("no mean_log_std column in {header:?}"))?;
    let mut out = Vec::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        if let (Some(x), Some(y)) = (f.get(xs), f.get(ys))
            && let (Ok(x), Ok(y)) = (x.trim().parse::<f64>(), y.trim().parse::<f64>())
        {
            out.push((x, y));
        }
    }
    Ok(out)
}

pub(super) fn get(v: &Value, path: &str) -> Option<f64> {
    let mut cur = v;
    for key in path.split('.') {
        cur = cur.get(key)?;
    }
    cur.as_f64()
}
