//! Loading a study's verified results (typed, by job kind) and training curves.

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Result, StudyError};
use serde_json::Value;

use eval::results::{CommonStatesResult, EvalResult, GradientsResult, MarginsResult};

use crate::exec::{JobState, StudyDir};
use crate::plan::JobKind;

/// One verified result file, parsed.
#[derive(Clone, Debug)]
pub struct Loaded {
    pub rel: String,
    pub label: Option<String>,
    pub seed: Option<u64>,
    pub step: Option<u64>,
    pub result: ResultFile,
}

/// A result file, typed by the job kind that wrote it.
#[derive(Clone, Debug)]
pub enum ResultFile {
    Eval(Box<EvalResult>),
    Margins(Box<MarginsResult>),
    CommonStates(Box<CommonStatesResult>),
    Gradients(Box<GradientsResult>),
}

impl Loaded {
    pub fn eval(&self) -> Option<&EvalResult> {
        match &self.result {
            ResultFile::Eval(r) => Some(r),
            _ => None,
        }
    }
    pub fn margins(&self) -> Option<&MarginsResult> {
        match &self.result {
            ResultFile::Margins(r) => Some(r),
            _ => None,
        }
    }
    pub fn common_states(&self) -> Option<&CommonStatesResult> {
        match &self.result {
            ResultFile::CommonStates(r) => Some(r),
            _ => None,
        }
    }
    pub fn gradients(&self) -> Option<&GradientsResult> {
        match &self.result {
            ResultFile::Gradients(r) => Some(r),
            _ => None,
        }
    }
}

fn parse_result(kind: JobKind, text: &str) -> std::result::Result<ResultFile, String> {
    fn typed<T: serde::de::DeserializeOwned>(json: Value, schema: &str) -> std::result::Result<Box<T>, String> {
        serde_json::from_value(json).map(Box::new).map_err(|e| format!("not a {schema} result ({e})"))
    }
    let json: Value = serde_json::from_str(text).map_err(|e| format!("not valid JSON ({e})"))?;
    Ok(match kind {
        JobKind::Eval => ResultFile::Eval(typed(json, eval::results::EVAL_SCHEMA)?),
        JobKind::Margins => ResultFile::Margins(typed(json, eval::results::MARGINS_SCHEMA)?),
        JobKind::CommonStates => ResultFile::CommonStates(typed(json, eval::results::COMMON_STATES_SCHEMA)?),
        JobKind::Gradients => ResultFile::Gradients(typed(json, eval::results::GRADIENTS_SCHEMA)?),
        JobKind::Train => return Err("a training run is not a result file".into()),
    })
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
        let text = std::fs::read_to_string(&path).map_err(StudyError::io(format!("reading {}", path.display())))?;
        match parse_result(job.kind, &text) {
            Ok(result) => inputs.results.entry(job.kind).or_default().push(Loaded {
                rel: job.output.clone(),
                label: job.label.clone(),
                seed: job.seed,
                step: job.step,
                result,
            }),
            Err(e) => inputs.problems.push(format!("{}: {e}; not used", job.output)),
        }
    }
    Ok(inputs)
}

/// Reads `(global step, mean log sigma)` from a trainer's metrics CSV.
pub(super) fn read_curve(path: &Path) -> Result<Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(path).map_err(StudyError::io(format!("reading {}", path.display())))?;
    let mut lines = text.lines();
    let header: Vec<&str> =
        lines.next().ok_or_else(|| StudyError::Report("empty metrics file".into()))?.split(',').collect();
    let col = |names: &[&str]| header.iter().position(|h| names.contains(&h.trim()));
    let xs = col(&["global_step", "step", "env_steps"])
        .ok_or_else(|| StudyError::Report(format!("no step column in {header:?}")))?;
    let ys = col(&["mean_log_std", "mean_log_sigma", "log_std_mean"])
        .ok_or_else(|| StudyError::Report(format!("no mean_log_std column in {header:?}")))?;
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
