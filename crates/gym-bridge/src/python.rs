//! The Python environment bppo works with: the interpreter that runs `gym:` workers and
//! `bppo diagnose`, and the installed packages whose files the native tasks read (dm_control's
//! `dog.xml`, MyoSuite's models). Nothing here is a path of the machine bppo was built on.
//!
//! The interpreter, the first that applies:
//! 1. `BPPO_PYTHON`;
//! 2. the interpreter hosting this process, when the `bppo` Python package registered it
//!    ([`register_host`]: `import bppo`, and the `bppo` command a wheel installs);
//! 3. `.venv/bin/python` of the checkout whose `target/` holds the running executable (what
//!    `cargo xtask setup` creates), found from the executable's own location;
//! 4. `python3` on `PATH`.
//!
//! A package's directory, the first that applies: `BPPO_SITE_PACKAGES/NAME` (an explicit
//! `site-packages`); the hosting interpreter's registration; the interpreter above, asked once per
//! process with `importlib.util.find_spec` (which locates a package without importing it).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock, RwLock};

/// The packages whose directories the native tasks ask for, located together in one query.
pub const KNOWN_PACKAGES: &[&str] = &["dm_control", "myosuite", "myo_sim"];

/// Why a package's directory is not known.
#[derive(Debug, thiserror::Error)]
pub enum PythonEnvError {
    #[error("BPPO_SITE_PACKAGES={0} is not a directory")]
    SitePackagesNotADirectory(PathBuf),
    #[error("{package} is not installed in BPPO_SITE_PACKAGES={site}")]
    NotInSitePackages { package: String, site: PathBuf },
    #[error("{package} is not installed in the Python environment of {python}")]
    NotInstalled { package: String, python: PathBuf },
    #[error("cannot ask {python} where {package} is installed: {detail}")]
    Query { package: String, python: PathBuf, detail: String },
}

struct Host {
    python: PathBuf,
    packages: BTreeMap<String, Option<PathBuf>>,
}

fn host() -> &'static RwLock<Option<Host>> {
    static HOST: RwLock<Option<Host>> = RwLock::new(None);
    &HOST
}

/// Records the interpreter hosting this process and where it found each of [`KNOWN_PACKAGES`]
/// (`None`: not installed). Called by the `bppo` Python package when it is imported.
pub fn register_host(python: PathBuf, packages: BTreeMap<String, Option<PathBuf>>) {
    *host().write().unwrap_or_else(|e| e.into_inner()) = Some(Host { python, packages });
}

/// The interpreter (see the module docs for the order).
pub fn interpreter() -> PathBuf {
    if let Some(p) = std::env::var_os("BPPO_PYTHON") {
        return PathBuf::from(p);
    }
    if let Some(h) = host().read().unwrap_or_else(|e| e.into_inner()).as_ref() {
        return h.python.clone();
    }
    if let Some(p) = checkout_python() {
        return p;
    }
    PathBuf::from("python3")
}

/// `.venv/bin/python` of [`checkout_of_executable`].
fn checkout_python() -> Option<PathBuf> {
    checkout_of_executable().map(|checkout| checkout.join(".venv/bin/python")).filter(|p| p.exists())
}

/// The bppo checkout whose `target/<profile>/` or `target/<profile>/deps/` holds the running
/// executable (a workspace `Cargo.toml` beside that `target/`); `None` for an installed bppo.
pub fn checkout_of_executable() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    exe.ancestors()
        .skip(1)
        .take(3)
        .filter(|dir| dir.file_name().is_some_and(|n| n == "target"))
        .filter_map(Path::parent)
        .find(|checkout| checkout.join("Cargo.toml").is_file() && checkout.join("crates/bppo").is_dir())
        .map(Path::to_path_buf)
}

/// The directory of an installed top-level package (`dm_control` -> `.../site-packages/dm_control`).
pub fn package_dir(package: &str) -> Result<PathBuf, PythonEnvError> {
    if let Some(site) = std::env::var_os("BPPO_SITE_PACKAGES") {
        let site = PathBuf::from(site);
        if !site.is_dir() {
            return Err(PythonEnvError::SitePackagesNotADirectory(site));
        }
        let dir = site.join(package);
        return if dir.is_dir() {
            Ok(dir)
        } else {
            Err(PythonEnvError::NotInSitePackages { package: package.into(), site })
        };
    }
    if std::env::var_os("BPPO_PYTHON").is_none()
        && let Some(h) = host().read().unwrap_or_else(|e| e.into_inner()).as_ref()
        && let Some(found) = h.packages.get(package)
    {
        return found
            .clone()
            .ok_or_else(|| PythonEnvError::NotInstalled { package: package.into(), python: h.python.clone() });
    }
    let python = interpreter();
    let located = located_by(&python)?;
    match located.get(package) {
        Some(Some(dir)) => Ok(dir.clone()),
        Some(None) => Err(PythonEnvError::NotInstalled { package: package.into(), python }),
        None => located_one(&python, package),
    }
}

type Located = BTreeMap<String, Option<PathBuf>>;

/// [`KNOWN_PACKAGES`] as `python` locates them, asked once per interpreter and process.
fn located_by(python: &Path) -> Result<Located, PythonEnvError> {
    static CACHE: OnceLock<Mutex<BTreeMap<PathBuf, Located>>> = OnceLock::new();
    let cache = CACHE.get_or_init(Default::default);
    if let Some(found) = cache.lock().unwrap_or_else(|e| e.into_inner()).get(python) {
        return Ok(found.clone());
    }
    let found = find_specs(python, KNOWN_PACKAGES)?;
    cache.lock().unwrap_or_else(|e| e.into_inner()).insert(python.to_path_buf(), found.clone());
    Ok(found)
}

fn located_one(python: &Path, package: &str) -> Result<PathBuf, PythonEnvError> {
    find_specs(python, &[package])?
        .remove(package)
        .flatten()
        .ok_or_else(|| PythonEnvError::NotInstalled { package: package.into(), python: python.to_path_buf() })
}

/// Runs `importlib.util.find_spec` in `python` for each package: its first search location.
fn find_specs(python: &Path, packages: &[&str]) -> Result<Located, PythonEnvError> {
    const CODE: &str = "import importlib.util, json, sys\n\
        def where(name):\n    \
            try:\n        spec = importlib.util.find_spec(name)\n    \
            except (ImportError, ValueError):\n        return None\n    \
            locations = list(spec.submodule_search_locations or []) if spec else []\n    \
            return locations[0] if locations else None\n\
        print(json.dumps({name: where(name) for name in sys.argv[1:]}))";
    let query_error =
        |detail: String| PythonEnvError::Query { package: packages.join(", "), python: python.to_path_buf(), detail };
    let out = std::process::Command::new(python)
        .args(["-c", CODE])
        .args(packages)
        .stdin(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .output()
        .map_err(|e| query_error(e.to_string()))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        return Err(query_error(stderr.lines().last().unwrap_or("no output").to_string()));
    }
    let parsed: BTreeMap<String, Option<String>> =
        serde_json::from_slice(&out.stdout).map_err(|e| query_error(format!("unreadable answer: {e}")))?;
    Ok(parsed.into_iter().map(|(k, v)| (k, v.map(PathBuf::from))).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_interpreter_locates_its_packages_and_names_missing_ones() {
        let python = interpreter();
        let found = find_specs(&python, &["json", "no_such_package_bppo"]).unwrap();
        let json = found["json"].as_ref().expect("the standard library's json package");
        assert!(json.join("__init__.py").is_file(), "{}", json.display());
        assert_eq!(found["no_such_package_bppo"], None);
        let missing = located_one(&python, "no_such_package_bppo").unwrap_err();
        assert!(missing.to_string().contains("no_such_package_bppo is not installed"), "{missing}");
    }

    #[test]
    fn an_interpreter_that_does_not_exist_is_a_clear_error() {
        let e = find_specs(Path::new("/nonexistent/python"), &["dm_control"]).unwrap_err();
        assert!(e.to_string().starts_with("cannot ask /nonexistent/python where dm_control"), "{e}");
    }
}
