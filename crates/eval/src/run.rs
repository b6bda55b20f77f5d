//! A frozen checkpoint of a run directory, with the provenance every result records.

use std::path::{Path, PathBuf};

use crate::error::{EvalError, Result};
use envs::TaskSpec;
use ppo::checkpoint::{LoadedPolicy, list_checkpoints, load_policy};
use ppo::config::TrainConfig;
use ppo::policy::PolicyEval;
use serde_json::Value;
use sha2::{Digest, Sha256};

use crate::protocol::{PROTOCOL, SEED_CONVENTION};
use crate::results::{CheckpointRef, Header, Revision, RunRef};

pub struct FrozenRun {
    pub run_dir: PathBuf,
    pub step: u64,
    pub path: PathBuf,
    /// SHA-256 of the checkpoint file as read (and checked against `checkpoints.sha256`).
    pub sha256: String,
    pub loaded: LoadedPolicy,
}

impl FrozenRun {
    /// Opens checkpoint `step` of `run_dir` (default: the latest). The file's SHA-256 must match the
    /// run's `checkpoints.sha256`; a mismatch is an error naming the file.
    pub fn open(run_dir: &Path, step: Option<u64>) -> Result<Self> {
        if !run_dir.is_dir() {
            return Err(EvalError::Run(format!("run directory {} does not exist", run_dir.display())));
        }
        let cks = list_checkpoints(run_dir)
            .map_err(|e| EvalError::Run(format!("{} is not a bppo run directory: {e}", run_dir.display())))?;
        if cks.is_empty() {
            return Err(EvalError::Run(format!("run directory {} has no checkpoints yet", run_dir.display())));
        }
        let (step, path) = match step {
            None => cks.last().cloned().unwrap(),
            Some(s) => cks.iter().find(|(k, _)| *k == s).cloned().ok_or_else(|| {
                let have: Vec<String> = cks.iter().map(|(k, _)| k.to_string()).collect();
                EvalError::Run(format!(
                    "run {} has no checkpoint at step {s}; it has steps {}",
                    run_dir.display(),
                    have.join(", ")
                ))
            })?,
        };
        let bytes = std::fs::read(&path).map_err(EvalError::io(format!("reading {}", path.display())))?;
        let sha256 = hex::encode(Sha256::digest(&bytes));
        let recorded = recorded_sha256(run_dir, &path)?;
        match recorded {
            Some(r) if r == sha256 => {}
            Some(r) => {
                return Err(EvalError::Run(format!(
                    "checkpoint {} has SHA-256 {sha256} but {} records {r}: the file is corrupt or was modified",
                    path.display(),
                    run_dir.join("checkpoints.sha256").display()
                )));
            }
            None => {
                return Err(EvalError::Run(format!(
                    "checkpoint {} is not listed in {}",
                    path.display(),
                    run_dir.join("checkpoints.sha256").display()
                )));
            }
        }
        let loaded =
            load_policy(&path).map_err(|e| EvalError::Run(format!("loading checkpoint {}: {e}", path.display())))?;
        Ok(Self { run_dir: run_dir.to_path_buf(), step, path, sha256, loaded })
    }

    pub fn policy(&self) -> &dyn PolicyEval {
        self.loaded.policy.as_ref()
    }

    pub fn config(&self) -> &TrainConfig {
        &self.loaded.meta.config
    }

    pub fn task(&self) -> &TaskSpec {
        &self.loaded.meta.config.task
    }

    pub fn checkpoint_ref(&self) -> CheckpointRef {
        CheckpointRef {
            run_dir: self.run_dir.display().to_string(),
            step: self.step,
            path: self.path.display().to_string(),
            sha256: self.sha256.clone(),
        }
    }

    pub fn run_ref(&self) -> RunRef {
        let c = self.config();
        RunRef {
            condition: c.condition,
            head: self.policy().head().kind,
            seed: c.seed,
            task: c.task.clone(),
            preset: c.preset,
        }
    }

    /// The header of a result about this checkpoint.
    pub fn header(&self, schema: &str, settings: &Value) -> Header {
        header(schema, settings)
    }
}

fn recorded_sha256(run_dir: &Path, path: &Path) -> Result<Option<String>> {
    let manifest = run_dir.join("checkpoints.sha256");
    let text = std::fs::read_to_string(&manifest).map_err(EvalError::io(format!("reading {}", manifest.display())))?;
    let rel = path.strip_prefix(run_dir).unwrap_or(path).to_string_lossy().replace('\\', "/");
    Ok(text.lines().find_map(|l| l.split_once("  ").filter(|(_, p)| *p == rel).map(|(h, _)| h.to_string())))
}

/// The header of every result file (docs/eval-schema.md), `settings` being what determines the
/// numbers besides the checkpoint (hashed into `settings_hash`).
pub fn header(schema: &str, settings: &Value) -> Header {
    let settings_hash = hex::encode(Sha256::digest(serde_json::to_vec(settings).unwrap_or_default()));
    Header {
        schema: schema.to_string(),
        protocol: PROTOCOL.to_string(),
        seed_convention: SEED_CONVENTION.to_string(),
        evaluator_revision: Revision { code: ppo::checkpoint::CODE_REVISION.to_string(), settings_hash },
        settings: settings.clone(),
    }
}
