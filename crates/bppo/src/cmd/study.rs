//! `bppo study run|status|report|run-job`: whole studies from a spec.

use crate::ExitCode;
use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand, ValueEnum};
use ppo::config::Threads;
use study::StudyDir;
use study::spec::StudySpec;

#[derive(Args)]
pub struct StudyArgs {
    #[command(subcommand)]
    command: StudyCommand,
}

#[derive(Clone, Copy, ValueEnum)]
enum Executor {
    Local,
    Slurm,
}

#[derive(Subcommand)]
enum StudyCommand {
    /// Runs (or resumes) a study: training, evaluations, audits, then the report.
    Run {
        /// A study spec TOML file, or the name of a built-in spec (quick, paper-dog, paper-myoleg,
        /// myoleg-10m, dims, dims-controlled, dispersion, ent-sweep; an unknown name is answered
        /// with the list).
        spec: String,
        /// Run the same plan at this fraction of its step budgets and evaluation episodes (whole
        /// rollouts, at least one; at least 2 episodes), in studies/<name>-scaled.
        #[arg(long)]
        scale: Option<f64>,
        #[arg(long, value_enum, default_value = "local")]
        executor: Executor,
        /// Jobs at a time for the local executor: a number, or `auto` (the cores this process may use:
        /// affinity, cgroup quota and SLURM_CPUS_PER_TASK respected).
        #[arg(long, default_value = "auto")]
        jobs: Threads,
        /// Study directory (default: studies/<spec name>).
        #[arg(long)]
        dir: Option<PathBuf>,
        /// Extra `#SBATCH` option lines for the Slurm executor, e.g. --sbatch=--partition=cpu.
        #[arg(long = "sbatch")]
        sbatch: Vec<String>,
        /// Slurm executor: seconds before a training job's time limit at which Slurm signals it to
        /// stop after its current iteration and requeue itself (longer than one iteration).
        #[arg(long, default_value_t = study::slurm::SlurmOptions::default().stop_grace_s)]
        stop_grace: u32,
    },
    /// Shows done / ready / waiting jobs and names damaged or unrecorded files.
    Status { dir: PathBuf },
    /// Writes report/ (HTML, Markdown, LaTeX tables, PNG/SVG figures) and manifest.json.
    Report {
        dir: PathBuf,
        /// Other studies whose margin rows join this report's tab:margins (one combined table
        /// across tasks, as the paper's).
        #[arg(long = "with")]
        with: Vec<PathBuf>,
    },
    /// Runs one job of a list file (the Slurm array-task entry point).
    #[command(hide = true)]
    RunJob {
        dir: PathBuf,
        #[arg(long)]
        list: PathBuf,
        #[arg(long)]
        index: usize,
    },
}

fn bppo_exe() -> Result<study::BppoCommand> {
    Ok(crate::launcher().clone())
}

impl StudyArgs {
    /// `bppo study run-job`: one job of a study, run by a scheduler.
    pub fn is_run_job(&self) -> bool {
        matches!(self.command, StudyCommand::RunJob { .. })
    }
}

pub fn run_study(args: StudyArgs) -> Result<ExitCode> {
    match args.command {
        StudyCommand::Run { spec, scale, executor, jobs, dir, sbatch, stop_grace } => {
            let spec = StudySpec::load(&spec)?;
            let spec = match scale {
                Some(f) => spec.scaled(f)?,
                None => spec,
            };
            let dir = dir.unwrap_or_else(|| PathBuf::from("studies").join(&spec.name));
            let study = StudyDir::create_or_open(&dir, &spec)?;
            let _lock = study.lock()?;
            match executor {
                Executor::Local => {
                    let jobs = jobs.resolve(study.plan.jobs.len());
                    eprintln!(
                        "study {} in {} ({} jobs, {} at a time)",
                        spec.name,
                        dir.display(),
                        study.plan.jobs.len(),
                        jobs
                    );
                    let result = study.run_local(&bppo_exe()?, jobs, |msg| eprintln!("  {msg}"));
                    // Report whatever is verified even when some jobs failed, then surface the failure.
                    let report = write_report(&study)?;
                    result?;
                    println!("{}", report.display());
                    Ok(ExitCode::SUCCESS)
                }
                Executor::Slurm => {
                    let opts =
                        study::slurm::SlurmOptions { extra: sbatch, stop_grace_s: stop_grace, ..Default::default() };
                    let sub = study::slurm::submit(&study, &bppo_exe()?, &opts)?;
                    println!(
                        "submitted: train {} analysis {} report {}; follow with `bppo study status {}`",
                        sub.train.as_deref().unwrap_or("-"),
                        if sub.analysis.is_empty() { "-".to_string() } else { sub.analysis.join(",") },
                        sub.report.as_deref().unwrap_or("-"),
                        dir.display()
                    );
                    Ok(ExitCode::SUCCESS)
                }
            }
        }
        StudyCommand::Status { dir } => {
            let study = StudyDir::open(&dir)?;
            let rep = study::status::status(&study)?;
            print!("{}", rep.table);
            if let Some(s) = study::slurm::scheduler_status(&study)? {
                print!("{s}");
            }
            Ok(if rep.problems.is_empty() { ExitCode::SUCCESS } else { ExitCode::from(1) })
        }
        StudyCommand::Report { dir, with } => {
            let study = StudyDir::open(&dir)?;
            let others = with.iter().map(|d| StudyDir::open(d)).collect::<Result<Vec<_>, _>>()?;
            let path = write_report_with(&study, &others)?;
            println!("{}", path.display());
            Ok(ExitCode::SUCCESS)
        }
        StudyCommand::RunJob { dir, list, index } => {
            let study = StudyDir::open(&dir)?;
            study::slurm::run_listed(&study, &list, index, &bppo_exe()?)?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn write_report(study: &StudyDir) -> Result<PathBuf> {
    write_report_with(study, &[])
}

fn write_report_with(study: &StudyDir, others: &[StudyDir]) -> Result<PathBuf> {
    let report = study::report::build_report_with(study, others)?;
    study::manifest::write_manifest(study, &report)?;
    for p in &report.problems {
        eprintln!("  problem: {p}");
    }
    Ok(report.dir.join("index.html"))
}
