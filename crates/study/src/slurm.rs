//! The Slurm executor: one array job for the unfinished training runs, one dependent array job for
//! the evaluations and audits, and a report job after both, submitted with `sbatch`. Every array
//! task runs `bppo study run-job DIR --list LIST --index $SLURM_ARRAY_TASK_ID`, the same code
//! path as the local executor, so done records, resumption and integrity checks are identical.
//!
//! Training runs longer than a partition's time limit continue without a person: training array
//! tasks ask Slurm for SIGUSR1 `stop_grace_s` seconds before their limit (`--signal=B:USR1@...`).
//! The batch script passes it to the job's processes; the training run stops after its current
//! iteration with its resume state written (exit status 75) and the script requeues the task
//! (`--requeue`, `scontrol requeue`), whose next attempt resumes the run. The analysis arrays depend
//! on the training array with `afterok`, which a requeued task has not yet satisfied, so they wait
//! for the last attempt. Slurm holds a requeued task for about two minutes before it is eligible.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::error::{Result, StudyError};
use serde::{Deserialize, Serialize};

use crate::exec::{JobState, StudyDir};
use crate::fsutil::atomic_write;
use crate::launcher::BppoCommand;
use crate::plan::JobKind;

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Submission {
    /// Slurm job ids: training array, analysis arrays (one per dependency level: evaluations and
    /// audits, then the margins audits that check against those evaluations), report.
    pub train: Option<String>,
    #[serde(default)]
    pub analysis: Vec<String>,
    pub report: Option<String>,
}

#[derive(Clone, Debug)]
pub struct SlurmOptions {
    /// Extra `#SBATCH` lines (e.g. `--partition=cpu`, `--time=48:00:00`).
    pub extra: Vec<String>,
    pub cpus_per_task: u32,
    /// Seconds before a training task's time limit at which it is told to stop and requeue: more
    /// than one training iteration takes (Slurm may signal up to a minute early).
    pub stop_grace_s: u32,
}

impl Default for SlurmOptions {
    fn default() -> Self {
        Self { extra: Vec::new(), cpus_per_task: 1, stop_grace_s: 300 }
    }
}

/// The body of a training array task: run the job in its own process group, pass SIGUSR1 on to it,
/// and requeue the task when the run stopped early with its resume state written.
fn train_body(run_job: &str) -> String {
    format!(
        r#"setsid {run_job} &
child=$!
trap 'kill -USR1 -- "-$child" 2>/dev/null || true' USR1
trap '' TERM
status=0
while :; do
  wait "$child" && status=0 || status=$?
  kill -0 "$child" 2>/dev/null || break
done
if [ "$status" -eq {code} ]; then
  echo "bppo: task $SLURM_JOB_ID stopped before its time limit (attempt $((${{SLURM_RESTART_COUNT:-0}} + 1))); requeueing it to resume"
  scontrol requeue "$SLURM_JOB_ID"
  exit 0
fi
exit "$status""#,
        code = ppo::run_dir::INTERRUPTED_EXIT
    )
}

fn sbatch(script: &Path, dependency: Option<String>) -> Result<String> {
    let mut cmd = Command::new("sbatch");
    // A failed dependency cancels its dependents instead of leaving them pending forever.
    cmd.args(["--parsable", "--kill-on-invalid-dep=yes"]);
    if let Some(d) = dependency {
        cmd.arg(format!("--dependency={d}"));
    }
    cmd.arg(script);
    let out = cmd
        .output()
        .map_err(|e| StudyError::Slurm(format!("running sbatch (is Slurm installed and on PATH?): {e}")))?;
    if !out.status.success() {
        return Err(StudyError::Slurm(format!(
            "sbatch {} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() {
        return Err(StudyError::Slurm(format!("sbatch {} printed no job id", script.display())));
    }
    Ok(id)
}

fn script(dir: &StudyDir, name: &str, body: &str, array: Option<usize>, opts: &SlurmOptions) -> String {
    let log = dir.root.join("logs").join(format!("slurm-{name}-%A_%a.out"));
    let mut s = format!(
        "#!/bin/bash\n#SBATCH --job-name=bppo-{}-{name}\n#SBATCH --output={}\n#SBATCH --cpus-per-task={}\n",
        dir.spec.name,
        log.display(),
        opts.cpus_per_task
    );
    if let Some(n) = array {
        s.push_str(&format!("#SBATCH --array=0-{}\n", n - 1));
    }
    for e in &opts.extra {
        s.push_str(&format!("#SBATCH {e}\n"));
    }
    s.push_str("set -euo pipefail\n");
    s.push_str(body);
    s.push('\n');
    s
}

/// Submits every unfinished job. Returns the submission (also stored in `slurm/submission.json`).
pub fn submit(dir: &StudyDir, bppo: &BppoCommand, opts: &SlurmOptions) -> Result<Submission> {
    let states = dir.states()?;
    if let Some((id, JobState::Corrupt(bad))) = states.iter().find(|(_, s)| matches!(s, JobState::Corrupt(_))) {
        return Err(StudyError::Slurm(format!(
            "job {id} is recorded done but its outputs changed: {}",
            bad.join(", ")
        )));
    }
    let pending = |kinds: &[JobKind]| -> Vec<String> {
        dir.plan
            .jobs
            .iter()
            .filter(|j| kinds.contains(&j.kind) && states[&j.id] != JobState::Done)
            .map(|j| j.id.clone())
            .collect()
    };
    let train = pending(&[JobKind::Train]);
    // Analyses grouped by dependency depth (train = 0): one array per level, each after the last.
    fn depth(dir: &StudyDir, id: &str) -> usize {
        let job = dir.plan.job(id).expect("plan job");
        job.deps.iter().map(|d| 1 + depth(dir, d)).max().unwrap_or(0)
    }
    let mut levels: std::collections::BTreeMap<usize, Vec<String>> = std::collections::BTreeMap::new();
    for id in pending(&[JobKind::Eval, JobKind::Margins, JobKind::CommonStates, JobKind::Gradients]) {
        levels.entry(depth(dir, &id)).or_default().push(id);
    }
    let sdir = dir.root.join("slurm");
    std::fs::create_dir_all(&sdir).map_err(StudyError::io(format!("creating {}", sdir.display())))?;
    std::fs::create_dir_all(dir.root.join("logs"))
        .map_err(StudyError::io(format!("creating {}", dir.root.join("logs").display())))?;
    let root = dir.root.canonicalize().map_err(StudyError::io(format!("resolving {}", dir.root.display())))?;
    let exe = bppo.shell_words();
    let mut sub = Submission::default();
    let write_list = |name: &str, ids: &[String]| -> Result<PathBuf> {
        let p = sdir.join(format!("{name}.list"));
        atomic_write(&p, (ids.join("\n") + "\n").as_bytes())?;
        Ok(p)
    };
    let mut last: Option<String> = None;
    if !train.is_empty() {
        let list = write_list("train", &train)?;
        let run_job = format!(
            "{} study run-job {} --list {} --index \"$SLURM_ARRAY_TASK_ID\"",
            exe,
            root.display(),
            list.display()
        );
        let mut train_opts = opts.clone();
        train_opts.extra.splice(
            0..0,
            [
                "--requeue".to_string(),
                "--open-mode=append".to_string(),
                format!("--signal=B:USR1@{}", opts.stop_grace_s),
            ],
        );
        let path = sdir.join("train.sbatch");
        atomic_write(&path, script(dir, "train", &train_body(&run_job), Some(train.len()), &train_opts).as_bytes())?;
        let id = sbatch(&path, None)?;
        sub.train = Some(id.clone());
        last = Some(id);
    }
    for (level, ids) in &levels {
        let name = format!("analysis{level}");
        let list = write_list(&name, ids)?;
        let body = format!(
            "exec {} study run-job {} --list {} --index \"$SLURM_ARRAY_TASK_ID\"",
            exe,
            root.display(),
            list.display()
        );
        let path = sdir.join(format!("{name}.sbatch"));
        atomic_write(&path, script(dir, &name, &body, Some(ids.len()), opts).as_bytes())?;
        let id = sbatch(&path, last.as_ref().map(|t| format!("afterok:{t}")))?;
        sub.analysis.push(id.clone());
        last = Some(id);
    }
    let body = format!("exec {} study report {}", exe, root.display());
    let path = sdir.join("report.sbatch");
    atomic_write(&path, script(dir, "report", &body, None, opts).as_bytes())?;
    let dep = last.map(|t| format!("afterany:{t}"));
    sub.report = Some(sbatch(&path, dep)?);
    atomic_write(&sdir.join("submission.json"), serde_json::to_string_pretty(&sub)?.as_bytes())?;
    Ok(sub)
}

/// Scheduler view of the last submission: `squeue` for live jobs, `sacct` for finished ones.
pub fn scheduler_status(dir: &StudyDir) -> Result<Option<String>> {
    let p = dir.root.join("slurm/submission.json");
    if !p.exists() {
        return Ok(None);
    }
    let sub: Submission = serde_json::from_str(
        &std::fs::read_to_string(&p).map_err(StudyError::io(format!("reading {}", p.display())))?,
    )?;
    let ids: Vec<String> = sub.train.into_iter().chain(sub.analysis).chain(sub.report).collect();
    let mut out = format!("slurm jobs: {}\n", ids.join(", "));
    let joined = ids.join(",");
    match Command::new("squeue").args(["-h", "-j", &joined, "-o", "%i %j %T %R"]).output() {
        Ok(o) => out.push_str(&format!("squeue:\n{}", String::from_utf8_lossy(&o.stdout))),
        Err(e) => out.push_str(&format!("squeue unavailable: {e}\n")),
    }
    // Clusters without slurmdbd have no accounting storage; the job-completion log still answers.
    let sacct = |extra: &[&str]| {
        Command::new("sacct")
            .args(extra)
            .args(["-n", "-P", "-X", "-j", &joined, "-o", "JobID,JobName,State,ExitCode"])
            .output()
    };
    match sacct(&[]) {
        Ok(o) if o.status.success() && !String::from_utf8_lossy(&o.stderr).contains("disabled") => {
            out.push_str(&format!("sacct:\n{}", String::from_utf8_lossy(&o.stdout)))
        }
        Ok(_) => match sacct(&["-c"]) {
            Ok(o) => out.push_str(&format!("sacct (job completion log):\n{}", String::from_utf8_lossy(&o.stdout))),
            Err(e) => out.push_str(&format!("sacct unavailable: {e}\n")),
        },
        Err(e) => out.push_str(&format!("sacct unavailable: {e}\n")),
    }
    Ok(Some(out))
}

/// Runs the `index`-th job of a list file (one job id per line); the array-task entry point.
pub fn run_listed(dir: &StudyDir, list: &Path, index: usize, bppo: &BppoCommand) -> Result<()> {
    let text = std::fs::read_to_string(list).map_err(StudyError::io(format!("reading job list {}", list.display())))?;
    let ids: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let id = ids.get(index).ok_or_else(|| {
        StudyError::Slurm(format!("index {index} is outside job list {} ({} jobs)", list.display(), ids.len()))
    })?;
    let job = dir
        .plan
        .job(id)
        .ok_or_else(|| StudyError::Slurm(format!("job {id:?} from {} is not in the study plan", list.display())))?;
    if dir.states()?.get(*id) == Some(&JobState::Done) {
        return Ok(());
    }
    dir.run_job(job, bppo)
}
