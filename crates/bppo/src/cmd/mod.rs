//! One module per subcommand family. Each `run_*` returns `Ok(ExitCode)` (1 for a check that ran
//! and failed) or `Err` for bad input, which `main` reports in one line with exit status 2.

pub mod bench;
pub mod diagnose;
pub mod env;
pub mod eval;
pub mod geometry;
pub mod study;
pub mod train;
