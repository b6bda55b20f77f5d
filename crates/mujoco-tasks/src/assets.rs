//! Where the model files come from: the installed `dm_control` / `myosuite` wheels in the project's
//! Python environment (never files committed to this repository).
//!
//! Search order for the `site-packages` directory:
//! 1. `BPPO_SITE_PACKAGES` (a `site-packages` directory), if set;
//! 2. `.venv/lib/python3*/site-packages` under the checkout this crate was built in (what
//!    `cargo xtask setup` creates);
//! 3. the same under the current directory.

use std::path::{Path, PathBuf};

use crate::error::{Result, TaskError};

/// The `site-packages` directory of the project's Python environment.
pub fn site_packages() -> Result<PathBuf> {
    if let Some(dir) = std::env::var_os("BPPO_SITE_PACKAGES") {
        let dir = PathBuf::from(dir);
        if !dir.is_dir() {
            return Err(TaskError::Assets(format!("BPPO_SITE_PACKAGES={} is not a directory", dir.display())));
        }
        return Ok(dir);
    }
    let built_in = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut tried = Vec::new();
    for root in [built_in, std::env::current_dir().unwrap_or_default()] {
        let lib = root.join(".venv/lib");
        tried.push(lib.display().to_string());
        if let Ok(entries) = std::fs::read_dir(&lib) {
            let mut found: Vec<PathBuf> =
                entries.flatten().map(|e| e.path().join("site-packages")).filter(|p| p.is_dir()).collect();
            found.sort();
            if let Some(dir) = found.pop() {
                return Ok(dir);
            }
        }
    }
    Err(TaskError::Assets(format!(
        "no Python environment found (looked in {}); run `cargo xtask setup` or set BPPO_SITE_PACKAGES",
        tried.join(", ")
    )))
}

/// A file inside an installed package, e.g. `package_file("dm_control", "suite/dog.xml")`.
pub fn package_file(package: &str, relative: &str) -> Result<PathBuf> {
    let path = site_packages()?.join(package).join(relative);
    if !path.is_file() {
        return Err(TaskError::Assets(format!(
            "{} not found (is {package} installed in the project's .venv? run `cargo xtask setup`)",
            path.display()
        )));
    }
    path.canonicalize().map_err(|e| TaskError::io(&path, e))
}
