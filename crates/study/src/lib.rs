//! Studies end to end: a spec (conditions x seeds x checkpoints plus analyses) becomes a job graph
//! of `bppo` commands, run by a crash-safe local executor or submitted to Slurm, followed by the
//! manifest and the paper's tables and figures.

pub mod error;
pub mod exec;
pub mod fsutil;
pub mod launcher;
pub mod manifest;
pub mod plan;
pub mod report;
pub mod slurm;
pub mod spec;
pub mod status;

pub use error::{Result, StudyError};
pub use exec::StudyDir;
pub use launcher::BppoCommand;
pub use spec::StudySpec;
