//! `bppo study status`: what is done, what is next, and what is damaged.

use std::fmt::Write as _;

use anyhow::Result;

use crate::exec::{JobState, StudyDir};
use crate::plan::JobKind;

#[derive(Debug, Default)]
pub struct StatusReport {
    pub done: usize,
    pub ready: usize,
    pub blocked: usize,
    /// Human-readable problems: corrupt outputs, unrecorded result files, failed logs.
    pub problems: Vec<String>,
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
                if job.kind == JobKind::Train && dir.root.join(&job.output).exists() {
                    "ready (will resume)".to_string()
                } else {
                    "ready".to_string()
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
    for p in &rep.problems {
        writeln!(table, "  problem: {p}")?;
    }
    rep.table = table;
    Ok(rep)
}
