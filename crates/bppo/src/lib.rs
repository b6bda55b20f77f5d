//! `bppo`: the command line over the workspace crates, as a library so that the native executable
//! (`src/main.rs`) and the Python package's `bppo` command (through its extension) run the same
//! code.
//!
//! Each subcommand lives in its own module under `cmd/`; this file only parses and dispatches.
//! Exit status: 0 success, 1 a check or regression that ran and failed, 2 bad input (a one-line
//! error naming the offending value; never a panic).

use std::ffi::OsString;
use std::sync::OnceLock;

use clap::{Parser, Subcommand};

mod cmd;

#[derive(Parser)]
#[command(name = "bppo", version, about = "Bounded-action PPO and policy-geometry diagnostics")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Four-cell geometry (P11, P10, P01, P00) of Gaussian policy means and log-stds.
    Geometry(cmd::geometry::GeometryArgs),
    /// Latent and executed entropy, by quadrature and by the antithetic estimator.
    Entropy(cmd::geometry::EntropyArgs),
    /// The canonical evaluator: stochastic and deterministic episodes of one frozen checkpoint.
    Eval(cmd::eval::EvalArgs),
    /// The paper's audits: margins, common-states, gradients.
    Audit(cmd::eval::AuditArgs),
    /// Studies: specs, local and Slurm executors, status, manifest and report.
    Study(cmd::study::StudyArgs),
    /// Tasks: list, info, replay (dm_control parity), bench.
    Env(cmd::env::EnvArgs),
    /// Train PPO (entropy conditions latent/none/executed/tanh2-penalty/l2-penalty; heads tanh/clip/beta).
    Train(cmd::train::TrainArgs),
    /// Performance measurements (PPO update phase, ...).
    Bench(cmd::bench::BenchArgs),
    /// The paper's diagnostic of a saved Stable-Baselines3 model (runs the bppo Python package).
    Diagnose(cmd::diagnose::DiagnoseArgs),
}

/// A command's exit status: 0 success, 1 a check or regression that ran and failed, 2 bad input,
/// 75 stopped on request with the resume state written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ExitCode(pub u8);

impl ExitCode {
    pub const SUCCESS: Self = Self(0);
}

impl From<u8> for ExitCode {
    fn from(code: u8) -> Self {
        Self(code)
    }
}

/// How this process's `bppo` is started again (by a study's jobs), set once by [`run`].
static LAUNCHER: OnceLock<study::BppoCommand> = OnceLock::new();

/// The command that runs this `bppo` again.
pub(crate) fn launcher() -> &'static study::BppoCommand {
    LAUNCHER.get().expect("bppo_cli::run sets the launcher before any subcommand runs")
}

/// Runs the command line `argv` (`argv[0]` is the program name) and returns its exit status.
/// `launcher` is how a study started from here runs `bppo` for its jobs.
pub fn run(argv: Vec<OsString>, launcher: study::BppoCommand) -> ExitCode {
    let _ = LAUNCHER.set(launcher);
    let argv = hoist_known_flags(&<Cli as clap::CommandFactory>::command(), argv);
    let cli = match Cli::try_parse_from(argv) {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // Help and version go to stdout with exit 0.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            // Usage errors: one line (clap's message and, for an enum, its possible values), exit 2.
            eprintln!("{}", one_line(&e.render().to_string()));
            return ExitCode::from(2);
        }
    };
    // A bad instruction-set override is refused before any work, not in the middle of a kernel.
    if let Err(e) = nn::simd::requested() {
        eprintln!("error: {e}");
        return ExitCode::from(2);
    }
    // A training run (alone or as a study job) stops after its current iteration on SIGTERM or
    // SIGUSR1, with its resume state written: what a scheduler sends before a time limit.
    if matches!(&cli.command, Command::Train(_)) || matches!(&cli.command, Command::Study(a) if a.is_run_job()) {
        for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGUSR1] {
            // SAFETY: the handler is one atomic store, which is async-signal-safe.
            if let Err(e) = unsafe { signal_hook::low_level::register(signal, ppo::run_dir::request_stop) } {
                eprintln!("error: cannot install the stop handler for signal {signal}: {e}");
                return ExitCode::from(1);
            }
        }
    }
    let result = match cli.command {
        Command::Geometry(args) => cmd::geometry::run_geometry(args),
        Command::Entropy(args) => cmd::geometry::run_entropy(args),
        Command::Study(args) => cmd::study::run_study(args),
        Command::Eval(args) => cmd::eval::run_eval(args),
        Command::Audit(args) => cmd::eval::run_audit(args),
        Command::Env(args) => cmd::env::run_env(args),
        Command::Train(args) => cmd::train::run_train(args),
        Command::Bench(args) => cmd::bench::run_bench(args),
        Command::Diagnose(args) => cmd::diagnose::run_diagnose(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            let interrupted = matches!(e.downcast_ref::<ppo::PpoError>(), Some(ppo::PpoError::Interrupted { .. }))
                || matches!(e.downcast_ref::<study::StudyError>(), Some(study::StudyError::Interrupted(_)));
            ExitCode::from(if interrupted { ppo::run_dir::INTERRUPTED_EXIT } else { 2 })
        }
    }
}

/// Moves a subcommand's own flags that follow its trailing task options (`bppo train --task T
/// --action-dim 8 --quiet`) in front of them, so that the documented flags work in any order
/// instead of being read as task options. A task option may not share a name with a flag of its
/// subcommand: the flag wins.
fn hoist_known_flags(root: &clap::Command, argv: Vec<std::ffi::OsString>) -> Vec<std::ffi::OsString> {
    let mut command = root;
    let mut at = 1;
    while let Some(sub) = argv.get(at).and_then(|a| a.to_str()).and_then(|a| command.find_subcommand(a)) {
        command = sub;
        at += 1;
    }
    if !command.get_arguments().any(|a| a.is_trailing_var_arg_set()) {
        return argv;
    }
    // The flag's name and whether it takes a value, for `--name` or `--name=value`.
    let known = |token: &str| -> Option<bool> {
        let name = token.strip_prefix("--")?.split('=').next()?;
        let arg = command.get_arguments().find(|a| a.get_long() == Some(name) && !a.is_positional())?;
        Some(arg.get_action().takes_values() && !token.contains('='))
    };
    let (mut head, mut tail): (Vec<_>, Vec<_>) = (argv[..at].to_vec(), Vec::new());
    let mut rest = argv[at..].iter();
    let mut in_options = false;
    while let Some(token) = rest.next() {
        let text = token.to_str().unwrap_or("");
        if text == "--" {
            tail.push(token.clone());
            tail.extend(rest.cloned());
            break;
        }
        match known(text) {
            Some(takes_value) => {
                head.push(token.clone());
                if takes_value && let Some(value) = rest.next() {
                    head.push(value.clone());
                }
            }
            None if in_options || (text.starts_with("--") && text.len() > 2) => {
                in_options = true;
                tail.push(token.clone());
            }
            None => head.push(token.clone()),
        }
    }
    head.extend(tail);
    head
}

/// clap's multi-line usage error as one line: the message and any `[possible values: ...]`, without
/// the usage block and the help tip.
fn one_line(rendered: &str) -> String {
    let mut parts = Vec::new();
    for line in rendered.lines().map(str::trim) {
        if line.is_empty() || line.starts_with("Usage:") || line.starts_with("For more information") {
            if line.starts_with("Usage:") {
                break;
            }
            continue;
        }
        parts.push(line);
    }
    parts.join(" ")
}
