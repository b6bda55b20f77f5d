//! The native `bppo` executable: the command line of [`bppo_cli`].

use std::process::ExitCode;

fn main() -> ExitCode {
    let argv: Vec<_> = std::env::args_os().collect();
    // A study's jobs run this same executable; argv[0] is the fallback where the OS cannot say.
    let exe = std::env::current_exe().unwrap_or_else(|_| argv.first().cloned().unwrap_or_default().into());
    ExitCode::from(bppo_cli::run(argv, study::BppoCommand::executable(exe)).0)
}
