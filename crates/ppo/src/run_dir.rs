//! A run directory: `config.toml` (the resolved configuration), `metrics.csv`, TensorBoard events,
//! `checkpoints/` with `checkpoints.sha256`, and `resume.safetensors`. [`train`] owns the loop
//! around [`Trainer::run_iteration`]: it writes metrics, scheduled and final checkpoints and the
//! resume state, and resumes bit-identically from the last resume state.
//!
//! A run directory has one writer at a time: [`train`] holds its [`DirLock`] for as long as it runs,
//! and a second `bppo train --resume` on the same directory is refused with the holder's pid.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use crate::error::{PpoError, Result};
use artifacts::{DirLock, Sha256Record, write_atomic};
use envs::EnvFactory;

use crate::checkpoint::{CheckpointFile, CheckpointKind, checkpoint_stem};
use crate::config::{Precision, TrainConfig};
use crate::metrics::IterationMetrics;
use crate::tensorboard::EventWriter;
use crate::trainer::Trainer;
use nn::real::Real;

/// What [`train`] did.
#[derive(Clone, Debug)]
pub struct RunSummary {
    pub run_dir: PathBuf,
    pub iterations: u64,
    pub global_step: u64,
    pub final_checkpoint: PathBuf,
    pub last: Option<IterationMetrics>,
    /// Wall seconds from the call to the first iteration: building (or restoring) the trainer,
    /// its environments with their first resets, and the run directory's files.
    pub setup_seconds: f64,
}

/// The exit status of `bppo train` (and of a study job around it) that stopped on request with its
/// resume state written: EX_TEMPFAIL, "try again later". Schedulers requeue on it.
pub const INTERRUPTED_EXIT: u8 = 75;

static STOP: AtomicBool = AtomicBool::new(false);

/// Asks every training loop of the process to stop after its current iteration, write its resume
/// state and return [`PpoError::Interrupted`]. Async-signal-safe (one atomic store), so a signal
/// handler may call it (`bppo train` does on SIGTERM and SIGUSR1).
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}

/// Whether [`request_stop`] was called.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

pub const CONFIG_FILE: &str = "config.toml";
pub const METRICS_FILE: &str = "metrics.csv";
pub const RESUME_FILE: &str = "resume.safetensors";
pub const TB_DIR: &str = "tensorboard";
/// SHA-256 of every checkpoint file, `sha256sum` format, relative to the run directory.
pub const CHECKPOINT_HASHES: &str = "checkpoints.sha256";

/// Prepares a fresh run directory: it must not exist or be empty. Writes `config.toml` and returns
/// the directory's lock, for [`train_holding`] to keep (so no other writer can slip in between). A directory
/// that is not empty is refused before anything is written to it; otherwise the check is repeated
/// under the directory's lock, so two fresh runs on one directory cannot both start.
pub fn create_run_dir(dir: &Path, cfg: &TrainConfig) -> Result<DirLock> {
    if dir.exists() && !dir.is_dir() {
        return Err(PpoError::RunDir(format!("output path {} exists and is not a directory", dir.display())));
    }
    let refuse_unless_empty = || -> Result<()> {
        let occupied = dir.exists()
            && std::fs::read_dir(dir)
                .map_err(PpoError::io(format!("reading {}", dir.display())))?
                .filter_map(|e| e.ok())
                .any(|e| e.file_name() != DirLock::FILE);
        if occupied {
            return Err(PpoError::RunDir(format!(
                "output directory {} is not empty; pass --resume {} to continue that run, or choose a new --out",
                dir.display(),
                dir.display()
            )));
        }
        Ok(())
    };
    refuse_unless_empty()?;
    std::fs::create_dir_all(dir).map_err(PpoError::io(format!("cannot create output directory {}", dir.display())))?;
    let lock = DirLock::acquire(dir)?;
    refuse_unless_empty()?;
    // config.toml first: once it exists the directory is a resumable run.
    write_atomic(&dir.join(CONFIG_FILE), cfg.to_toml()?.as_bytes())
        .map_err(|e| PpoError::RunDir(format!("output directory {} is not writable: {e}", dir.display())))?;
    let checkpoints = dir.join("checkpoints");
    std::fs::create_dir_all(&checkpoints).map_err(PpoError::io(format!("creating {}", checkpoints.display())))?;
    Ok(lock)
}

/// Reads the resolved configuration of an existing run directory.
pub fn read_run_config(dir: &Path) -> Result<TrainConfig> {
    let p = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&p).map_err(|e| {
        PpoError::RunDir(format!("{} is not a bppo run directory (no readable {CONFIG_FILE}): {e}", dir.display()))
    })?;
    let cfg = TrainConfig::from_toml(&text).map_err(|e| PpoError::RunDir(format!("parsing {}: {e}", p.display())))?;
    cfg.validate()?;
    Ok(cfg)
}

/// Trains (or, with `resume`, continues) the run in `dir`; `cfg` must be the run's resolved config.
/// `observer` sees every iteration's metrics.
pub fn train(
    cfg: &TrainConfig,
    factory: &dyn EnvFactory,
    dir: &Path,
    resume: bool,
    observer: &mut dyn FnMut(&IterationMetrics),
) -> Result<RunSummary> {
    let lock = DirLock::acquire(dir)?;
    train_holding(lock, cfg, factory, dir, resume, observer)
}

/// [`train`] for a caller that already holds the run directory's lock (from [`create_run_dir`]).
pub fn train_holding(
    lock: DirLock,
    cfg: &TrainConfig,
    factory: &dyn EnvFactory,
    dir: &Path,
    resume: bool,
    observer: &mut dyn FnMut(&IterationMetrics),
) -> Result<RunSummary> {
    let _lock = lock;
    match cfg.precision {
        Precision::F32 => train_typed::<f32>(cfg, factory, dir, resume, observer),
        Precision::F64 => train_typed::<f64>(cfg, factory, dir, resume, observer),
    }
}

fn truncate_lines(path: &Path, keep_lines: usize) -> Result<()> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let kept: String = text.lines().take(keep_lines).map(|l| format!("{l}\n")).collect();
    Ok(write_atomic(path, kept.as_bytes())?)
}

fn train_typed<T: Real>(
    cfg: &TrainConfig,
    factory: &dyn EnvFactory,
    dir: &Path,
    resume: bool,
    observer: &mut dyn FnMut(&IterationMetrics),
) -> Result<RunSummary> {
    let setup = std::time::Instant::now();
    let metrics_path = dir.join(METRICS_FILE);
    let resume_path = dir.join(RESUME_FILE);
    std::fs::create_dir_all(dir.join("checkpoints"))
        .map_err(PpoError::io(format!("creating {}", dir.join("checkpoints").display())))?;
    let (mut trainer, mut metrics_rows, tb_bytes) = if resume && resume_path.exists() {
        let file = CheckpointFile::read(&resume_path)?;
        if file.meta.config != *cfg {
            return Err(PpoError::RunDir(format!(
                "{} was written with a different configuration than {}",
                resume_path.display(),
                dir.join(CONFIG_FILE).display()
            )));
        }
        let t = Trainer::<T>::restore(&file, factory)?;
        let rows = file.meta.metrics_rows;
        truncate_lines(&metrics_path, rows as usize + 1)?;
        (t, rows, tb_offset(&file))
    } else {
        let t = Trainer::<T>::new(cfg.clone(), factory)?;
        write_atomic(&metrics_path, format!("{}\n", IterationMetrics::header()).as_bytes())?;
        (t, 0, 0)
    };
    let mut tb = if cfg.tensorboard { Some(EventWriter::open(&dir.join(TB_DIR), tb_bytes)?) } else { None };
    let mut metrics_file = std::fs::OpenOptions::new()
        .append(true)
        .open(&metrics_path)
        .map_err(PpoError::io(format!("opening {}", metrics_path.display())))?;
    let mut last = None;
    let total = trainer.num_iterations();
    let batch = cfg.batch_size() as u64;
    let mut final_path = dir.join("checkpoints").join(format!("{}.safetensors", checkpoint_stem(total * batch)));
    let setup_seconds = setup.elapsed().as_secs_f64();
    while !trainer.is_done() {
        let prev = trainer.global_step;
        let m = trainer.run_iteration()?;
        writeln!(metrics_file, "{}", m.csv_row())
            .and_then(|_| metrics_file.sync_data())
            .map_err(PpoError::io(format!("writing {}", metrics_path.display())))?;
        metrics_rows += 1;
        if let Some(tb) = tb.as_mut() {
            tb.write_scalars(m.global_step as i64, &m.scalars())?;
        }
        let now = trainer.global_step;
        let mut kind = None;
        if trainer.is_done() {
            kind = Some(CheckpointKind::Final);
        } else if cfg.checkpoint_steps.iter().any(|&s| prev < s && s <= now) {
            kind = Some(CheckpointKind::Scheduled);
        } else if cfg.checkpoint_every > 0 && now / cfg.checkpoint_every > prev / cfg.checkpoint_every {
            kind = Some(CheckpointKind::Periodic);
        }
        if let Some(kind) = kind {
            let mut bytes = trainer.state_bytes(kind, metrics_rows)?;
            if let Some(tb) = tb.as_ref() {
                bytes = with_tb_offset(bytes, tb.bytes_written())?;
            }
            let stem = checkpoint_stem(now);
            let path = dir.join("checkpoints").join(format!("{stem}.safetensors"));
            write_atomic(&path, &bytes)?;
            let meta_json = serde_json::to_string_pretty(&CheckpointFile::read(&path)?.meta)?;
            let json_path = dir.join("checkpoints").join(format!("{stem}.json"));
            write_atomic(&json_path, meta_json.as_bytes())?;
            let record = Sha256Record::at(dir.join(CHECKPOINT_HASHES));
            record.insert(&format!("checkpoints/{stem}.safetensors"), &bytes)?;
            record.insert(&format!("checkpoints/{stem}.json"), meta_json.as_bytes())?;
            if kind == CheckpointKind::Final {
                final_path = path;
            }
        }
        let stop = stop_requested() && !trainer.is_done();
        if trainer.iteration % cfg.resume_every as u64 == 0 || trainer.is_done() || stop {
            let mut bytes = trainer.state_bytes(CheckpointKind::Resume, metrics_rows)?;
            if let Some(tb) = tb.as_ref() {
                bytes = with_tb_offset(bytes, tb.bytes_written())?;
            }
            write_atomic(&resume_path, &bytes)?;
        }
        observer(&m);
        last = Some(m);
        if stop {
            return Err(PpoError::Interrupted { dir: dir.to_path_buf(), step: trainer.global_step });
        }
    }
    Ok(RunSummary {
        run_dir: dir.to_path_buf(),
        iterations: trainer.iteration,
        global_step: trainer.global_step,
        final_checkpoint: final_path,
        last,
        setup_seconds,
    })
}

/// The TensorBoard file length is stored in the safetensors metadata under `"bppo_tb_bytes"`, so that
/// a resumed run can cut the event file back to the state it saved.
fn with_tb_offset(bytes: Vec<u8>, offset: u64) -> Result<Vec<u8>> {
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| PpoError::RunDir(format!("{e}")))?;
    let (_, md) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| PpoError::RunDir(format!("{e}")))?;
    let mut info = md.metadata().clone().unwrap_or_default();
    info.insert("bppo_tb_bytes".into(), offset.to_string());
    let tensors: Vec<(String, safetensors::tensor::TensorView<'_>)> = st.tensors();
    crate::checkpoint::canonical_header(safetensors::serialize(tensors, Some(info))?)
}

fn tb_offset(file: &CheckpointFile) -> u64 {
    file.raw_metadata("bppo_tb_bytes").and_then(|s| s.parse().ok()).unwrap_or(0)
}
