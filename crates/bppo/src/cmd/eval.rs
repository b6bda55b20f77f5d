//! `bppo eval` and `bppo audit margins|common-states|gradients`: the canonical evaluator and the
//! paper's audits on frozen checkpoints (schemas: docs/eval-schema.md). Each prints a human table
//! and, with `--json OUT`, writes the result atomically; an existing OUT is never overwritten unless
//! `--force` is given.

use crate::ExitCode;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use eval::FrozenRun;
use eval::canonical::EvalSettings;
use eval::results::{EvalResult, to_json_value};
use mujoco_tasks::TaskRegistry;

#[derive(Args)]
pub struct EvalArgs {
    /// Run directory written by `bppo train`.
    run_dir: PathBuf,
    #[command(flatten)]
    at: Frozen,
    /// Stochastic and deterministic episodes each.
    #[arg(long, default_value_t = 30)]
    episodes: usize,
    /// Margin: fraction of the range for tanh heads, absolute distance for clip heads.
    #[arg(long, default_value_t = 0.05)]
    margin: f64,
    #[command(flatten)]
    out: JsonOut,
}

/// Which frozen checkpoint, under which evaluation seed.
#[derive(Args)]
struct Frozen {
    /// Checkpoint step (default: the latest checkpoint).
    #[arg(long)]
    checkpoint: Option<u64>,
    /// Evaluation seed (the paired seed convention's s).
    #[arg(long, default_value_t = 0)]
    eval_seed: u64,
}

#[derive(Args)]
struct JsonOut {
    /// Write the result JSON here (atomically).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Replace an existing --json file.
    #[arg(long)]
    force: bool,
}

#[derive(Args)]
pub struct AuditArgs {
    #[command(subcommand)]
    command: AuditCommand,
}

#[derive(Subcommand)]
enum AuditCommand {
    /// P11/P10/P01 at margins 1%, 2.5%, 5%, 10% on the canonical state set; 5% row checked against eval.
    Margins {
        run_dir: PathBuf,
        #[command(flatten)]
        at: Frozen,
        #[arg(long, default_value_t = 30)]
        episodes: usize,
        /// A `bppo eval --json` result of the same checkpoint and settings for the regression check.
        #[arg(long)]
        eval_json: Option<PathBuf>,
        #[command(flatten)]
        out: JsonOut,
    },
    /// Every policy scored on every policy's raw visited states and on an equal-mixture pool.
    CommonStates {
        /// Two or more run directories (one task).
        #[arg(required = true, num_args = 2..)]
        run_dirs: Vec<PathBuf>,
        #[command(flatten)]
        at: Frozen,
        /// Column labels, comma-separated (default: run directory names).
        #[arg(long, value_delimiter = ',')]
        labels: Vec<String>,
        /// Episodes each policy donates.
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        #[arg(long, default_value_t = 0.05)]
        margin: f64,
        #[command(flatten)]
        out: JsonOut,
    },
    /// Frozen-buffer actor-loss gradient decomposition (surrogate / entropy / penalty).
    Gradients {
        run_dir: PathBuf,
        #[command(flatten)]
        at: Frozen,
        /// Independent on-policy buffers (the paper: 10 for MyoLeg, 30 for Dog).
        #[arg(long)]
        buffers: Option<usize>,
        #[command(flatten)]
        out: JsonOut,
    },
}

fn check_out(out: &JsonOut) -> Result<()> {
    if let Some(p) = &out.json
        && p.exists()
        && !out.force
    {
        bail!("{} already exists; pass --force to replace it (nothing was written)", p.display());
    }
    Ok(())
}

fn write_out<T: serde::Serialize>(out: &JsonOut, result: &T) -> Result<()> {
    if let Some(p) = &out.json {
        let text = serde_json::to_string_pretty(&to_json_value(result))? + "\n";
        artifacts::write_atomic(p, text.as_bytes())?;
    }
    Ok(())
}

fn check_episodes(episodes: usize) -> Result<()> {
    if episodes == 0 {
        bail!("--episodes 0: expected at least one episode");
    }
    Ok(())
}

fn read_eval(p: &Path) -> Result<EvalResult> {
    let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not valid JSON", p.display()))?;
    let schema = json.get("schema").and_then(|s| s.as_str()).unwrap_or("none");
    if schema != eval::results::EVAL_SCHEMA {
        bail!(
            "{} has schema {schema}, expected {}; rerun `bppo eval` to write it in this version's layout",
            p.display(),
            eval::results::EVAL_SCHEMA
        );
    }
    serde_json::from_value(json).with_context(|| format!("{} is not a `bppo eval --json` result", p.display()))
}

pub fn run_eval(a: EvalArgs) -> Result<ExitCode> {
    check_out(&a.out)?;
    check_episodes(a.episodes)?;
    let run = FrozenRun::open(&a.run_dir, a.at.checkpoint)?;
    let s = EvalSettings { episodes: a.episodes, eval_seed: a.at.eval_seed, margin: a.margin };
    let v = eval::canonical::evaluate(&run, &TaskRegistry, &s)?;
    print!("{}", eval::canonical::summary(&v));
    write_out(&a.out, &v)?;
    Ok(ExitCode::SUCCESS)
}

pub fn run_audit(a: AuditArgs) -> Result<ExitCode> {
    match a.command {
        AuditCommand::Margins { run_dir, at, episodes, eval_json, out } => {
            check_out(&out)?;
            check_episodes(episodes)?;
            let run = FrozenRun::open(&run_dir, at.checkpoint)?;
            let eval = eval_json.as_deref().map(read_eval).transpose()?;
            let s = EvalSettings { episodes, eval_seed: at.eval_seed, margin: 0.05 };
            let v = eval::margins::audit(&run, &TaskRegistry, &s, eval.as_ref())?;
            print!("{}", eval::margins::summary(&v));
            write_out(&out, &v)?;
            if let Some(r) = v.regression.as_ref().filter(|r| !r.ok) {
                eprintln!(
                    "REGRESSION: the 5% row differs from the canonical evaluation by more than 0.05 pp: {}",
                    serde_json::to_string(&r.cells)?
                );
                return Ok(ExitCode::from(1));
            }
            Ok(ExitCode::SUCCESS)
        }
        AuditCommand::CommonStates { run_dirs, at, labels, episodes, margin, out } => {
            check_out(&out)?;
            check_episodes(episodes)?;
            let runs: Vec<FrozenRun> =
                run_dirs.iter().map(|d| FrozenRun::open(d, at.checkpoint)).collect::<Result<_, _>>()?;
            let labels = if labels.is_empty() {
                run_dirs
                    .iter()
                    .map(|d| {
                        d.file_name()
                            .map(|n| n.to_string_lossy().into_owned())
                            .unwrap_or_else(|| d.display().to_string())
                    })
                    .collect()
            } else {
                labels
            };
            let v = eval::common_states::audit(&runs, &labels, &TaskRegistry, episodes, at.eval_seed, margin)?;
            print!("{}", eval::common_states::summary(&v));
            write_out(&out, &v)?;
            Ok(ExitCode::SUCCESS)
        }
        AuditCommand::Gradients { run_dir, at, buffers, out } => {
            check_out(&out)?;
            let run = FrozenRun::open(&run_dir, at.checkpoint)?;
            // The paper's defaults: 10 buffers for MyoLeg, 30 for Dog.
            let buffers = buffers.unwrap_or(if run.task().name.starts_with("myoleg") { 10 } else { 30 });
            let v = eval::gradients::audit(&run, &TaskRegistry, buffers, at.eval_seed)?;
            print!("{}", eval::gradients::summary(&v));
            write_out(&out, &v)?;
            Ok(ExitCode::SUCCESS)
        }
    }
}
