//! `bppo study status`: what is done, what is next, and what is damaged.

use std::fmt::Write as _;

use crate::error::Result;
use artifacts::DirLock;

use crate::exec::{JobState, StudyDir};
use crate::plan::JobKind;

/// A training run in progress: its holder (pid, host, Slurm job) and its progress so far.
#[derive(Clone, Debug, PartialEq)]
pub struct Running {
    pub holder: String,
    pub step: u64,
    pub total: u64,
    /// Mean environment steps per second over the last few iterations.
    pub steps_per_second: Option<f64>,
}

impl Running {
    pub fn eta_seconds(&self) -> Option<f64> {
        self.steps_per_second.filter(|&r| r > 0.0).map(|r| self.total.saturating_sub(self.step) as f64 / r)
    }
}

/// `(global_step, sps)` of the last rows of a run's metrics.csv.
fn progress(run_dir: &std::path::Path) -> (u64, Option<f64>) {
    let Ok(text) = std::fs::read_to_string(run_dir.join("metrics.csv")) else { return (0, None) };
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let (Some(step_col), Some(sps_col)) = (col("global_step"), col("sps")) else { return (0, None) };
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let step = rows.last().and_then(|r| r.get(step_col)).and_then(|x| x.parse().ok()).unwrap_or(0);
    let recent: Vec<f64> =
        rows.iter().rev().take(5).filter_map(|r| r.get(sps_col).and_then(|x| x.parse::<f64>().ok())).collect();
    let sps = (!recent.is_empty()).then(|| recent.iter().sum::<f64>() / recent.len() as f64);
    (step, sps)
}

fn duration(s: f64) -> String {
    let s = s.round() as u64;
    format!("{}h{:02}m{:02}s", s / 3600, s / 60 % 60, s % 60)
}

#[derive(Debug, Default)]
pub struct StatusReport {
    pub done: usize,
    pub ready: usize,
    pub blocked: usize,
    /// Human-readable problems: corrupt outputs, unrecorded result files, failed logs.
    pub problems: Vec<String>,
    /// Training jobs whose run directory is held by a live trainer, by job id.
    pub running: Vec<(String, Running)>,
    pub table: String,
}

impl StatusReport {
    pub fn complete(&self) -> bool {
        self.ready == 0 && self.blocked == 0 && self.problems.is_empty()
    }
}

pub fn status(dir: &StudyDir) -> Result<StatusReport> {
    let states = dir.states()?;
    let mut rep = StatusReport::default();
    let mut table = String::new();
    match (DirLock::holder(&dir.root), DirLock::last_holder(&dir.root)) {
        (Some(h), _) => writeln!(table, "runner: {h}, running")?,
        (None, Some(h)) => writeln!(table, "runner: none (stale lock of a runner that is no longer running: {h})")?,
        (None, None) => writeln!(table, "runner: none")?,
    }
    writeln!(table, "{:<44} {:<14} state", "job", "kind")?;
    for job in &dir.plan.jobs {
        let state = &states[&job.id];
        let text = match state {
            JobState::Done => {
                rep.done += 1;
                "done".to_string()
            }
            JobState::Ready => {
                rep.ready += 1;
                // A result file without a done record was written by an attempt that did not finish
                // (or by hand): it is never used.
                if job.kind != JobKind::Train && dir.root.join(&job.output).exists() {
                    rep.problems.push(format!(
                        "{}: {} exists but job {} has no done record (incomplete attempt); it will be recomputed, not used",
                        job.output, job.output, job.id
                    ));
                }
                let run_dir = dir.root.join(&job.output);
                match (job.kind, DirLock::holder(&run_dir)) {
                    (JobKind::Train, Some(holder)) => {
                        let (step, steps_per_second) = progress(&run_dir);
                        let c = dir.plan.condition(job.label.as_deref().unwrap_or_default());
                        let total = c.map(|c| c.steps).unwrap_or(0);
                        let r = Running { holder, step, total, steps_per_second };
                        let mut t = format!("running ({}): step {} of {}", r.holder, r.step, r.total);
                        if let Some(sps) = r.steps_per_second {
                            t += &format!(", {sps:.0} steps/s");
                        }
                        if let Some(eta) = r.eta_seconds() {
                            t += &format!(", ETA {}", duration(eta));
                        }
                        rep.running.push((job.id.clone(), r));
                        t
                    }
                    (JobKind::Train, None) if run_dir.exists() => "ready (will resume)".to_string(),
                    _ => "ready".to_string(),
                }
            }
            JobState::Blocked => {
                rep.blocked += 1;
                "waiting".to_string()
            }
            JobState::Corrupt(bad) => {
                for b in bad {
                    rep.problems.push(format!(
                        "{}: CORRUPT output of job {}: {b}",
                        dir.root.join(b.split(' ').next().unwrap_or("")).display(),
                        job.id
                    ));
                }
                "CORRUPT".to_string()
            }
        };
        writeln!(table, "{:<44} {:<14} {text}", job.id, job.kind.as_str())?;
    }
    writeln!(
        table,
        "\n{} done, {} ready, {} waiting, {} problem(s)",
        rep.done,
        rep.ready,
        rep.blocked,
        rep.problems.len()
    )?;
    if !rep.running.is_empty() {
        // Remaining training steps of the whole study at the rates of the runs in progress.
        let trains: Vec<_> = dir.plan.jobs.iter().filter(|j| j.kind == JobKind::Train).collect();
        let total: u64 = trains.iter().filter_map(|j| dir.plan.condition(j.label.as_deref()?)).map(|c| c.steps).sum();
        let done: u64 = trains
            .iter()
            .map(|j| match states[&j.id] {
                JobState::Done => dir.plan.condition(j.label.as_deref().unwrap_or_default()).map_or(0, |c| c.steps),
                _ => progress(&dir.root.join(&j.output)).0,
            })
            .sum();
        let rate: f64 = rep.running.iter().filter_map(|(_, r)| r.steps_per_second).sum();
        write!(table, "training: {done} of {total} steps ({:.1}%)", 100.0 * done as f64 / total.max(1) as f64)?;
        if rate > 0.0 {
            write!(
                table,
                ", {rate:.0} steps/s in {} running run(s), ETA {}",
                rep.running.len(),
                duration(total.saturating_sub(done) as f64 / rate)
            )?;
        }
        writeln!(table)?;
    }
    for p in &rep.problems {
        writeln!(table, "  problem: {p}")?;
    }
    rep.table = table;
    Ok(rep)
}
