//! The study directory and the local executor.
//!
//! Layout of a study directory:
//! ```text
//! study.toml            the spec, written once; a rerun with a different spec is refused
//! .lock                 held (flock) by the one runner working on the directory
//! runs/<label>-s<seed>/ training runs (checkpoints, metrics, resolved config)
//! results/<kind>/*.json evaluation and audit results
//! jobs/<id>.done.json   a job's done record: command, outputs and their SHA-256
//! logs/<id>.log         stdout+stderr of the job's last attempt
//! manifest.json, report/
//! ```
//! A job is done exactly when its done record exists and every output it lists still has the
//! recorded hash. Done records are written atomically after the job's command exited 0, so a
//! SIGKILL at any moment leaves either a complete record or none; unfinished training runs resume
//! from their last checkpoint (`bppo train --resume`), finished ones are never rerun.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;

use crate::error::{Result, StudyError};
use serde::{Deserialize, Serialize};

use artifacts::DirLock;

use crate::fsutil::{atomic_write, files_below, sha256_file};
use crate::launcher::BppoCommand;
use crate::plan::{Job, JobKind, Plan};
use crate::spec::StudySpec;

pub struct StudyDir {
    pub root: PathBuf,
    pub spec: StudySpec,
    pub plan: Plan,
}

/// Holding this keeps other runners out of the directory; released when dropped or when the
/// process dies (the kernel drops the flock), so a SIGKILLed runner never leaves a stale lock.
pub struct StudyLock {
    _lock: DirLock,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct DoneRecord {
    pub id: String,
    pub kind: JobKind,
    pub command: Vec<String>,
    pub finished_unix: u64,
    /// Output files (relative to the study dir) and their SHA-256.
    pub outputs: BTreeMap<String, String>,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum JobState {
    Done,
    /// Not done and all dependencies done.
    Ready,
    /// Waiting for dependencies.
    Blocked,
    /// Recorded as done but an output no longer matches its hash (or is missing).
    Corrupt(Vec<String>),
}

impl StudyDir {
    /// Opens an existing study directory (reading its `study.toml`).
    pub fn open(root: &Path) -> Result<Self> {
        let spec_path = root.join("study.toml");
        if !spec_path.exists() {
            return Err(StudyError::Dir(format!(
                "{} is not a study directory (no study.toml); create one with `bppo study run SPEC --dir DIR`",
                root.display()
            )));
        }
        let text =
            std::fs::read_to_string(&spec_path).map_err(StudyError::io(format!("reading {}", spec_path.display())))?;
        let spec = StudySpec::parse(&text, &spec_path.display().to_string())?;
        let plan = Plan::new(&spec);
        Ok(Self { root: root.to_path_buf(), spec, plan })
    }

    /// Creates the directory for `spec`, or reopens it if it already holds the same spec.
    pub fn create_or_open(root: &Path, spec: &StudySpec) -> Result<Self> {
        let spec_path = root.join("study.toml");
        if spec_path.exists() {
            let existing = Self::open(root)?;
            if &existing.spec != spec {
                return Err(StudyError::Dir(format!(
                    "{} already holds study {:?} with a different spec; use another --dir (nothing was changed)",
                    root.display(),
                    existing.spec.name
                )));
            }
            return Ok(existing);
        }
        if root.exists()
            && std::fs::read_dir(root).map_err(StudyError::io(format!("reading {}", root.display())))?.next().is_some()
        {
            return Err(StudyError::Dir(format!(
                "{} exists, is not empty and is not a study directory; choose an empty or new --dir",
                root.display()
            )));
        }
        std::fs::create_dir_all(root)
            .map_err(StudyError::io(format!("creating study directory {}", root.display())))?;
        let text = toml::to_string_pretty(spec)?;
        atomic_write(&spec_path, text.as_bytes())?;
        Ok(Self { root: root.to_path_buf(), spec: spec.clone(), plan: Plan::new(spec) })
    }

    /// Keeps other runners out of the directory until dropped (see [`DirLock`]).
    /// Removes the temporary files of writers killed mid-write (a job dies with the runner that
    /// spawned it) from the study's own directories; call it holding the study lock.
    pub fn remove_stale_temporaries(&self) -> Result<()> {
        let mut dirs = vec![self.root.clone(), self.root.join("jobs")];
        if let Ok(kinds) = std::fs::read_dir(self.root.join("results")) {
            dirs.extend(kinds.flatten().map(|e| e.path()).filter(|p| p.is_dir()));
        }
        for d in dirs {
            artifacts::remove_stale_temporaries(&d)?;
        }
        Ok(())
    }

    /// Waits until no run directory of the study is held by a process. Holding the study lock, the
    /// only possible holders are jobs of a runner that was killed; they are being killed with it
    /// (see the private `die_with_parent`) but may not have exited yet, and resuming their runs now would be
    /// refused. A holder still there after `patience` is named in the error.
    pub fn wait_for_orphaned_jobs(&self, patience: std::time::Duration) -> Result<()> {
        let Ok(entries) = std::fs::read_dir(self.root.join("runs")) else { return Ok(()) };
        let runs: Vec<PathBuf> = entries.flatten().map(|e| e.path()).filter(|p| p.is_dir()).collect();
        let t0 = std::time::Instant::now();
        for run in runs {
            while let Some(holder) = DirLock::holder(&run) {
                if t0.elapsed() > patience {
                    return Err(StudyError::Dir(format!(
                        "run directory {} is still held by {holder}, which is not a runner of this study",
                        run.display()
                    )));
                }
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
        }
        Ok(())
    }

    pub fn lock(&self) -> Result<StudyLock> {
        Ok(StudyLock { _lock: DirLock::acquire(&self.root)? })
    }

    fn done_path(&self, id: &str) -> PathBuf {
        self.root.join("jobs").join(format!("{id}.done.json"))
    }

    pub fn log_path(&self, id: &str) -> PathBuf {
        self.root.join("logs").join(format!("{id}.log"))
    }

    pub fn done_record(&self, id: &str) -> Result<Option<DoneRecord>> {
        let path = self.done_path(id);
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(StudyError::io(format!("reading {}", path.display())))?;
        let rec = serde_json::from_str(&text)
            .map_err(|e| StudyError::Dir(format!("done record {} is unreadable: {e}", path.display())))?;
        Ok(Some(rec))
    }

    /// Files whose current hash differs from the done record (or that are missing).
    pub fn verify(&self, rec: &DoneRecord) -> Vec<String> {
        let mut bad = Vec::new();
        for (rel, want) in &rec.outputs {
            match sha256_file(&self.root.join(rel)) {
                Ok(got) if &got == want => {}
                Ok(_) => bad.push(format!("{rel} (SHA-256 differs from the done record)")),
                Err(_) => bad.push(format!("{rel} (missing)")),
            }
        }
        bad
    }

    pub fn states(&self) -> Result<BTreeMap<String, JobState>> {
        let mut done = BTreeSet::new();
        let mut states = BTreeMap::new();
        for job in &self.plan.jobs {
            if let Some(rec) = self.done_record(&job.id)? {
                let bad = self.verify(&rec);
                if bad.is_empty() {
                    done.insert(job.id.clone());
                    states.insert(job.id.clone(), JobState::Done);
                } else {
                    states.insert(job.id.clone(), JobState::Corrupt(bad));
                }
            }
        }
        for job in &self.plan.jobs {
            if states.contains_key(&job.id) {
                continue;
            }
            let ready = job.deps.iter().all(|d| done.contains(d));
            states.insert(job.id.clone(), if ready { JobState::Ready } else { JobState::Blocked });
        }
        Ok(states)
    }

    /// Runs one job to completion and writes its done record. Used by both executors.
    pub fn run_job(&self, job: &Job, bppo: &BppoCommand) -> Result<()> {
        self.run_job_on(job, bppo, None)
    }

    /// [`Self::run_job`] with the job's `auto` thread counts limited to `cores` (`BPPO_CORES`), so
    /// that concurrent jobs share the machine instead of each taking all of it.
    fn run_job_on(&self, job: &Job, bppo: &BppoCommand, cores: Option<usize>) -> Result<()> {
        let out = self.root.join(&job.output);
        let resume = job.kind == JobKind::Train && out.join("config.toml").exists();
        let args = self.plan.command(&self.spec, job, &self.root, resume);
        if job.kind != JobKind::Train && out.is_file() {
            // An analysis output without a done record is an incomplete attempt (killed between the
            // command's write and the record). The commands refuse to overwrite, so keep it aside
            // under a name no reader looks at and recompute.
            let aside = PathBuf::from(format!("{}.incomplete", out.display()));
            std::fs::rename(&out, &aside).map_err(StudyError::io(format!(
                "moving the incomplete output {} aside to {}",
                out.display(),
                aside.display()
            )))?;
        }
        let log_path = self.log_path(&job.id);
        std::fs::create_dir_all(log_path.parent().unwrap())
            .map_err(StudyError::io(format!("creating the log directory of {}", log_path.display())))?;
        let log =
            File::create(&log_path).map_err(|e| StudyError::Dir(format!("creating {}: {e}", log_path.display())))?;
        let mut cmd = bppo.command();
        cmd.args(&args)
            .stdin(Stdio::null())
            .stdout(log.try_clone().map_err(StudyError::io(format!("opening {}", log_path.display())))?)
            .stderr(log);
        if let Some(c) = cores {
            cmd.env(ppo::config::CORES_ENV, c.to_string());
        }
        die_with_parent(&mut cmd);
        let status = cmd.status().map_err(|e| StudyError::Dir(format!("starting {bppo} for job {}: {e}", job.id)))?;
        if status.code() == Some(ppo::run_dir::INTERRUPTED_EXIT as i32) {
            return Err(StudyError::Interrupted(format!(
                "job {} stopped on request with its resume state written; it continues when run again (see {})",
                job.id,
                log_path.display()
            )));
        }
        if !status.success() {
            return Err(StudyError::Dir(format!("job {} failed ({status}); see {}", job.id, log_path.display())));
        }
        let mut outputs = BTreeMap::new();
        if out.is_dir() {
            for rel in files_below(&out)? {
                let full = format!("{}/{rel}", job.output);
                outputs.insert(full.clone(), sha256_file(&self.root.join(&full))?);
            }
        } else {
            outputs.insert(
                job.output.clone(),
                sha256_file(&out).map_err(|e| {
                    StudyError::Dir(format!("job {} exited 0 but wrote no {}: {e}", job.id, job.output))
                })?,
            );
        }
        let rec = DoneRecord {
            id: job.id.clone(),
            kind: job.kind,
            command: std::iter::once("bppo".to_string()).chain(args).collect(),
            finished_unix: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            outputs,
        };
        Ok(atomic_write(&self.done_path(&job.id), serde_json::to_string_pretty(&rec)?.as_bytes())?)
    }

    /// Runs every unfinished job with at most `jobs` at a time, in dependency order. Jobs whose
    /// dependencies failed are skipped and reported; finished jobs are never rerun.
    pub fn run_local(&self, bppo: &BppoCommand, jobs: usize, mut progress: impl FnMut(&str)) -> Result<()> {
        let jobs = jobs.max(1);
        self.remove_stale_temporaries()?;
        self.wait_for_orphaned_jobs(std::time::Duration::from_secs(30))?;
        // Each concurrent job's `auto` thread counts get an equal share of the cores.
        let share = (ppo::config::available_cores() / jobs).max(1);
        let states = self.states()?;
        if let Some((id, JobState::Corrupt(bad))) = states.iter().find(|(_, s)| matches!(s, JobState::Corrupt(_))) {
            return Err(StudyError::Dir(format!(
                "job {id} is recorded done but its outputs changed: {}; run `bppo study status` and remove the damaged run or result deliberately",
                bad.join(", ")
            )));
        }
        let mut done: BTreeSet<String> =
            states.iter().filter(|(_, s)| **s == JobState::Done).map(|(id, _)| id.clone()).collect();
        let mut failed: BTreeMap<String, String> = BTreeMap::new();
        let mut running: BTreeSet<String> = BTreeSet::new();
        let (tx, rx) = mpsc::channel::<(String, Result<()>)>();
        std::thread::scope(|scope| -> Result<()> {
            loop {
                // Propagate failures to dependents (transitively, in plan order) so the loop terminates.
                for job in &self.plan.jobs {
                    if !done.contains(&job.id)
                        && !failed.contains_key(&job.id)
                        && job.deps.iter().any(|d| failed.contains_key(d))
                    {
                        failed.insert(job.id.clone(), "skipped: a dependency failed".into());
                    }
                }
                while running.len() < jobs {
                    let next = self.plan.jobs.iter().find(|j| {
                        !done.contains(&j.id)
                            && !running.contains(&j.id)
                            && !failed.contains_key(&j.id)
                            && j.deps.iter().all(|d| done.contains(d))
                    });
                    let Some(job) = next else { break };
                    running.insert(job.id.clone());
                    progress(&format!("start {}", job.id));
                    let tx = tx.clone();
                    scope.spawn(move || {
                        let r = self.run_job_on(job, bppo, Some(share));
                        let _ = tx.send((job.id.clone(), r));
                    });
                }
                if running.is_empty() {
                    break;
                }
                let (id, result) = rx.recv().expect("worker threads hold a sender");
                running.remove(&id);
                match result {
                    Ok(()) => {
                        progress(&format!("done  {id}"));
                        done.insert(id);
                    }
                    Err(e) => {
                        progress(&format!("FAIL  {id}: {e:#}"));
                        failed.insert(id, format!("{e:#}"));
                    }
                }
            }
            Ok(())
        })?;
        if !failed.is_empty() {
            let list: Vec<String> = failed.iter().map(|(id, why)| format!("{id}: {why}")).collect();
            return Err(StudyError::Dir(format!("{} job(s) did not finish:\n  {}", failed.len(), list.join("\n  "))));
        }
        Ok(())
    }
}

/// The error of a job whose runner exited while the job was being started (ESRCH: no such
/// process). A raw OS error, because it is made between fork and exec, where allocating is not
/// allowed (`io::Error::other` would box its message).
#[cfg(target_os = "linux")]
fn runner_gone() -> std::io::Error {
    std::io::Error::from_raw_os_error(libc::ESRCH)
}

/// Children die with the runner: a SIGKILLed `bppo study run` must not leave training processes
/// writing into run directories that the next runner resumes. (PDEATHSIG fires when the spawning
/// *thread* exits; each child is spawned and waited for by the same worker thread.)
fn die_with_parent(cmd: &mut Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        let parent = std::process::id() as libc::pid_t;
        // SAFETY: the closure runs in the child between fork and exec, where only async-signal-safe
        // calls are allowed: prctl and getppid are, and it allocates nothing (an error from a raw
        // OS error code holds no heap memory), nor touches memory of the parent.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // A parent that died before the prctl would never send the signal.
                if libc::getppid() != parent {
                    return Err(runner_gone());
                }
                Ok(())
            });
        }
    }
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    /// The system allocator, counting this thread's allocations.
    struct Counting;
    thread_local! {
        static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
    }
    // SAFETY: every call is passed to the system allocator unchanged; the count is a const-initialised
    // thread-local `Cell`, which neither allocates nor re-enters the allocator.
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            unsafe { System.dealloc(ptr, layout) }
        }
    }
    #[global_allocator]
    static COUNTING: Counting = Counting;

    /// What the child makes between fork and exec must not allocate (another thread of the parent
    /// may have held the allocator's lock at the fork).
    #[test]
    fn the_error_made_between_fork_and_exec_allocates_nothing() {
        let before = ALLOCATIONS.with(Cell::get);
        let e = super::runner_gone();
        let after = ALLOCATIONS.with(Cell::get);
        assert_eq!(after - before, 0, "runner_gone allocated");
        assert_eq!(e.raw_os_error(), Some(libc::ESRCH));
        // The counter sees an allocation where there is one, so the check above can fail.
        let boxed = std::io::Error::other("a message");
        assert!(ALLOCATIONS.with(Cell::get) > after, "{boxed}");
    }
}
