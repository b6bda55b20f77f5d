//! `bppo diagnose MODEL.zip --env ID ...`: the paper's diagnostic of a saved Stable-Baselines3
//! model, run by the `bppo` Python package (`python -m bppo diagnose`) in the project's
//! interpreter; arguments and exit status pass through (`--help` lists them).

use std::ffi::OsString;
use std::process::Command;

use crate::ExitCode;

use anyhow::{Result, bail};
use clap::Args;

#[derive(Args, Debug)]
#[command(disable_help_flag = true)]
pub struct DiagnoseArgs {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, value_name = "MODEL.zip --env ID [OPTIONS]")]
    pub args: Vec<OsString>,
}

pub fn run_diagnose(a: DiagnoseArgs) -> Result<ExitCode> {
    let python = gym_bridge::python::interpreter();
    // A bare name (`python3`) is looked up on PATH by the spawn below.
    if python.components().count() > 1 && !python.is_file() {
        bail!(
            "{} not found: bppo diagnose runs the bppo Python package (install the wheel with `pip install \"bppo[sb3]\"`, or set BPPO_PYTHON)",
            python.display()
        );
    }
    let status = Command::new(&python)
        .args(["-m", "bppo", "diagnose"])
        .args(&a.args)
        .status()
        .map_err(|e| anyhow::anyhow!("cannot run {}: {e}", python.display()))?;
    Ok(ExitCode::from(status.code().unwrap_or(1).clamp(0, 255) as u8))
}
