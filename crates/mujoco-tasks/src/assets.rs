//! Where the model files come from: the installed `dm_control` / `myosuite` wheels of the Python
//! environment bppo runs with (`gym_bridge::python`: `BPPO_SITE_PACKAGES`, the interpreter that
//! imported bppo, the checkout's `.venv`, `python3`), never files committed to this repository
//! and never a path of the machine bppo was built on.

use std::path::PathBuf;

use crate::error::{Result, TaskError};

/// The `pip install` extra of the bppo wheel that brings a package.
fn extra_for(package: &str) -> &'static str {
    match package {
        "dm_control" => "dog",
        _ => "myoleg",
    }
}

/// The directory of an installed package, or one line naming the extra that installs it.
pub fn package_dir(package: &str) -> Result<PathBuf> {
    gym_bridge::python::package_dir(package).map_err(|e| {
        TaskError::Assets(format!(
            "{e}; install it with `pip install \"bppo[{}]\"` (in a checkout: `cargo xtask setup`)",
            extra_for(package)
        ))
    })
}

/// A file inside an installed package, e.g. `package_file("dm_control", "suite/dog.xml")`.
pub fn package_file(package: &str, relative: &str) -> Result<PathBuf> {
    let path = package_dir(package)?.join(relative);
    if !path.is_file() {
        return Err(TaskError::Assets(format!(
            "{} not found: the installed {package} lacks it (bppo needs the version of `pip install \"bppo[{}]\"`)",
            path.display(),
            extra_for(package)
        )));
    }
    path.canonicalize().map_err(|e| TaskError::io(&path, e))
}
