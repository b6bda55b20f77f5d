//! `bppo._native`: the Python extension module of the `bppo` package.
//!
//! Every number comes from the workspace crates (`geometry`, `envs`, `mujoco-tasks`); this crate
//! only converts arrays and errors. Results that the CLI also prints are returned as the same
//! serde JSON the CLI writes, so the Python package and `bppo ... --json` agree bit for bit; the
//! Python layer turns them into dataclasses. Bad input raises `ValueError` naming the argument.
//! Long computations and environment steps run with the GIL released.

use std::collections::BTreeMap;

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

mod convert;
mod diagnose;
mod numerics;
mod policy;
mod rollout;
mod tasks;

use numerics::*;
use policy::FrozenPolicy;
use tasks::*;

/// Records the interpreter that imported bppo and where it found dm_control, myosuite and myo_sim
/// (`None`: not installed), so the native tasks read their models from that environment.
#[pyfunction]
fn register_host(python: std::path::PathBuf, packages: BTreeMap<String, Option<std::path::PathBuf>>) {
    gym_bridge::python::register_host(python, packages);
}

/// The `bppo` command line (the same code as the native executable): `argv[0]` is the program
/// name; `launcher` is the command a study's jobs run (`[python, "-m", "bppo"]`). Returns the
/// exit status. The GIL is released while it runs.
#[pyfunction]
fn cli_main(py: Python<'_>, argv: Vec<std::ffi::OsString>, launcher: Vec<std::ffi::OsString>) -> PyResult<u8> {
    let mut launcher = launcher.into_iter();
    let program =
        launcher.next().ok_or_else(|| PyValueError::new_err("launcher is empty; expected [program, args...]"))?;
    let command = study::BppoCommand { program: program.into(), leading_args: launcher.collect() };
    Ok(py.detach(|| {
        let code = bppo_cli::run(argv, command).0;
        use std::io::Write;
        // The native executable's runtime flushes stdout at exit; inside Python nothing else will.
        let _ = std::io::stdout().flush();
        code
    }))
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<FrozenPolicy>()?;
    m.add_function(wrap_pyfunction!(register_host, m)?)?;
    m.add("PYTHON_PACKAGES", gym_bridge::python::KNOWN_PACKAGES.to_vec())?;
    m.add_function(wrap_pyfunction!(cli_main, m)?)?;
    m.add_function(wrap_pyfunction!(diagnose::canonical_eval, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_report, m)?)?;
    m.add_function(wrap_pyfunction!(entropy, m)?)?;
    m.add_function(wrap_pyfunction!(matched_lambdas, m)?)?;
    m.add_function(wrap_pyfunction!(resolve_objective, m)?)?;
    m.add_function(wrap_pyfunction!(rollout::rollout_geometry, m)?)?;
    m.add_function(wrap_pyfunction!(executed_entropy_estimate, m)?)?;
    m.add_function(wrap_pyfunction!(temporal_metrics, m)?)?;
    m.add_function(wrap_pyfunction!(task_names, m)?)?;
    m.add_function(wrap_pyfunction!(reset_seed, m)?)?;
    m.add_function(wrap_pyfunction!(execute, m)?)?;
    m.add_class::<NormalStream>()?;
    m.add_class::<Task>()?;
    m.add_class::<VecTask>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
