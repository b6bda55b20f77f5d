//! `cargo xtask <command>`: project chores that plain cargo cannot do.
//!
//! - `setup`: the pinned Python environment (`.venv`, from `python/requirements.lock`) and the
//!   directory `.mujoco/lib` that `mujoco-rs` links against (symlinks to the `mujoco==3.17.0`
//!   wheel's `libmujoco.so.3.17.0`), then the `bppo` Python package (`crates/bppo-py`, built with
//!   `maturin develop` into `.venv`). Idempotent; a few seconds when done.
//! - `test [ARGS...]`: `setup`, then (for the whole workspace) `cargo fmt --check`, clippy and the
//!   checks of `docs`, then `cargo test --workspace [ARGS...]` (without `--workspace`
//!   when ARGS name a package with `-p`) with the environment the
//!   Python parity tests need (`BPPO_PYTHON`, `MUJOCO_GL=disable`), then the Python package's
//!   pytest suite (`crates/bppo-py/tests`, against the CLI the same run built), then `wheel` and
//!   `tools/installed_check.py`: the wheel in a fresh venv, every entry point run with the
//!   checkout out of reach.
//! - `wheel`: the wheel users install, `dist/bppo-VERSION-cp310-abi3-manylinux_2_28_x86_64.whl`
//!   (maturin linking with zig against glibc 2.28, checked by auditwheel with libmujoco excluded:
//!   it comes from the `mujoco` wheel at run time), and the sdist `dist/bppo-VERSION.tar.gz`.
//! - `loom`: the loom models of the thread primitives (`envs::crew`, `nn::threads`), built with
//!   `--cfg loom` in `target/loom`; `test` runs them too.
//! - `lock`: re-resolves `python/requirements.in` in a scratch venv and rewrites
//!   `python/requirements.lock` (a maintainer's command; commit the result).
//! - `docs`: `setup`, then the documentation checks that `test` also runs: `CITATION.cff` validated
//!   by `cffconvert --validate`, `cargo doc --workspace --no-deps` with every rustdoc warning an
//!   error, and the MkDocs site (`mkdocs.yml`: `docs/` and the Python API reference) built with
//!   `--strict` into `target/site` (a broken link or a missing reference fails), and the tables of
//!   `docs/results/` against the JSON beside them (`tools/results_tables.py --self-test`, `--check`).
//!   The tools come from `python/requirements-docs.lock`, in a venv of their own (`target/docs-venv`).
//!
//! Every failure is reported as one line naming what is missing and how to get it.

use std::ffi::OsString;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

mod modules;
mod wheel;
use wheel::wheel;

/// The libmujoco file inside the `mujoco` wheel; `mujoco-rs` 7.0.0+mj-3.17.0 binds exactly this.
const LIBMUJOCO: &str = "libmujoco.so.3.17.0";
const LOCK: &str = "python/requirements.lock";
const REQUIREMENTS_IN: &str = "python/requirements.in";
/// Copy of the lock that the venv was last installed from; setup skips pip when it matches.
const STAMP: &str = ".venv/.bppo-installed.lock";
/// The libraries the Python package's adapters are tested against (PyTorch, SB3), installed by `test`.
const ML_LOCK: &str = "python/requirements-ml.lock";
const ML_STAMP: &str = ".venv/.bppo-ml-installed.lock";
/// zig, auditwheel and patchelf, installed by `wheel`.
const WHEEL_LOCK: &str = "python/requirements-wheel.lock";
const WHEEL_STAMP: &str = ".venv/.bppo-wheel-installed.lock";
/// The platform tag of the wheel: glibc 2.28, the floor of the pinned mujoco wheel.
const MANYLINUX: &str = "manylinux_2_28";
/// cffconvert, MkDocs and mkdocstrings for `docs`, in a venv apart from `.venv` so that their
/// dependencies can never move a pin of the project's environment.
const DOCS_LOCK: &str = "python/requirements-docs.lock";
const DOCS_VENV: &str = "target/docs-venv";
const DOCS_STAMP: &str = "target/docs-venv/.bppo-installed.lock";
/// Where `docs` writes the static site.
const SITE_DIR: &str = "target/site";

type Result<T> = std::result::Result<T, String>;

fn main() -> ExitCode {
    let mut args = std::env::args_os().skip(1);
    let command = args.next().map(|a| a.to_string_lossy().into_owned());
    let rest: Vec<OsString> = args.collect();
    let root = repo_root();
    let result = match command.as_deref() {
        Some("setup") => setup(&root).map(|env| {
            eprintln!("xtask: {} and {} are ready", env.python.display(), env.mujoco_lib_dir.display());
            ExitCode::SUCCESS
        }),
        Some("test") => setup(&root).and_then(|env| {
            install_ml(&root, &env)?;
            test(&root, &env, &rest)
        }),
        Some("lock") => lock(&root).map(|_| ExitCode::SUCCESS),
        Some("wheel") => setup(&root).and_then(|env| wheel(&root, &env)).map(|built| {
            println!("{}", built.wheel.display());
            println!("{}", built.sdist.display());
            ExitCode::SUCCESS
        }),
        Some("quickstart") => setup(&root).and_then(|env| quickstart(&root, &env, &rest)),
        Some("loom") if !rest.is_empty() => Err(format!("`loom` takes no arguments; got {rest:?}")),
        Some("loom") => {
            loom(&root, &std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into())).map(|_| ExitCode::SUCCESS)
        }
        Some("docs") => setup(&root).and_then(|_| docs(&root)).map(|_| {
            println!("{}", root.join(SITE_DIR).join("index.html").display());
            ExitCode::SUCCESS
        }),
        other => Err(format!(
            "unknown xtask command {:?}; expected one of: setup, test [CARGO TEST ARGS...], quickstart [STUDY RUN ARGS...], wheel, docs, loom, lock",
            other.unwrap_or("")
        )),
    };
    match result {
        Ok(code) => code,
        Err(message) => {
            eprintln!("xtask error: {message}");
            ExitCode::from(2)
        }
    }
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("xtask lives in the workspace root").to_path_buf()
}

/// What setup produced, for the commands that run after it.
pub struct PythonEnv {
    /// `.venv/bin/python`, absolute.
    pub python: PathBuf,
    /// `.mujoco/lib`, absolute.
    pub mujoco_lib_dir: PathBuf,
}

fn setup(root: &Path) -> Result<PythonEnv> {
    let venv = root.join(".venv");
    let python = venv.join("bin/python");
    if !python.exists() {
        let python3 = find_python3()?;
        eprintln!("xtask: creating {} with {}", venv.display(), python3);
        run_quiet(Command::new(&python3).args(["-m", "venv"]).arg(&venv))
            .map_err(|e| format!("`{python3} -m venv .venv` failed ({e}); on Debian/Ubuntu install python3-venv"))?;
    }
    pip_install_lock(root, &python, LOCK, STAMP, "pinned mujoco, dm_control, myosuite, ...")?;

    let wheel_lib = find_wheel_libmujoco(&venv)?;
    let lib_dir = root.join(".mujoco/lib");
    fs::create_dir_all(&lib_dir).map_err(|e| format!("cannot create {}: {e}", lib_dir.display()))?;
    // Relative targets keep the link valid when the checkout is moved as a whole.
    let target = relative_to(&wheel_lib, &lib_dir)?;
    for name in ["libmujoco.so", LIBMUJOCO] {
        ensure_symlink(&lib_dir.join(name), &target)?;
    }
    if !lib_dir.join("libmujoco.so").is_file() {
        return Err(format!("{} does not resolve to {}", lib_dir.join("libmujoco.so").display(), wheel_lib.display()));
    }
    install_python_package(root, &venv)?;
    Ok(PythonEnv { python, mujoco_lib_dir: lib_dir })
}

/// Installs `lock` into the venv unless `stamp` holds the same bytes (the lock last installed).
fn pip_install_lock(root: &Path, python: &Path, lock: &str, stamp: &str, what: &str) -> Result<()> {
    let lock_path = root.join(lock);
    let bytes = fs::read(&lock_path).map_err(|e| format!("cannot read {}: {e}", lock_path.display()))?;
    let stamp_path = root.join(stamp);
    if fs::read(&stamp_path).map(|s| s == bytes).unwrap_or(false) {
        return Ok(());
    }
    if Command::new(python).args(["-m", "pip", "--version"]).output().map(|o| !o.status.success()).unwrap_or(true) {
        return Err(format!(
            "pip is missing from {} (run `{} -m ensurepip`, or delete .venv and install python3-venv)",
            python.display(),
            python.display()
        ));
    }
    let venv = python.parent().and_then(Path::parent).unwrap_or(python);
    eprintln!("xtask: installing {lock} into {} ({what})", venv.display());
    let status = Command::new(python)
        .args(["-m", "pip", "install", "--disable-pip-version-check", "--no-cache-dir", "--quiet", "-r"])
        .arg(&lock_path)
        .status()
        .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    if !status.success() {
        return Err(format!(
            "`pip install -r {lock}` failed ({status}); the lock was resolved for CPython 3.11 on linux x86_64"
        ));
    }
    write_atomic(&stamp_path, &bytes)
}

/// Free space in the ML lock's install, in GiB: 5.3 installed plus the largest wheel (torch,
/// about 0.9) while it is unpacked, when the wheels go in one at a time.
const ML_LOCK_NEEDS_GIB: f64 = 6.5;

/// Installs the ML lock one pinned wheel at a time (`--no-deps`, no pip cache), so the disk holds
/// the installed set plus one download rather than every download, the pip cache's copy of each
/// and the installed set at once (over 11 GiB for PyTorch's CUDA build). A last `pip install -r`
/// over the whole lock downloads nothing and checks that its dependencies are all satisfied.
fn pip_install_ml_lock(root: &Path, python: &Path) -> Result<()> {
    let lock_path = root.join(ML_LOCK);
    let bytes = fs::read(&lock_path).map_err(|e| format!("cannot read {}: {e}", lock_path.display()))?;
    let stamp_path = root.join(ML_STAMP);
    if fs::read(&stamp_path).map(|s| s == bytes).unwrap_or(false) {
        return Ok(());
    }
    let venv = root.join(".venv");
    if let Some(free) = free_gib(&venv).filter(|&free| free < ML_LOCK_NEEDS_GIB) {
        return Err(format!(
            "{} has {free:.1} GiB free; installing {ML_LOCK} (PyTorch's CUDA build, SB3) needs about {ML_LOCK_NEEDS_GIB} GiB",
            venv.display()
        ));
    }
    let pins = lock_pins(&String::from_utf8_lossy(&bytes));
    eprintln!(
        "xtask: installing {ML_LOCK} into .venv ({} wheels one at a time: PyTorch and SB3 for the adapter tests, about 3 GB)",
        pins.len()
    );
    for pin in &pins {
        let status = Command::new(python)
            .args(["-m", "pip", "install", "--disable-pip-version-check", "--no-cache-dir", "--quiet", "--no-deps"])
            .arg(pin)
            .status()
            .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
        if !status.success() {
            let free = free_gib(&venv).map(|g| format!("; {g:.1} GiB free in .venv")).unwrap_or_default();
            return Err(format!("`pip install --no-deps {pin}` from {ML_LOCK} failed ({status}){free}"));
        }
    }
    pip_install_lock(root, python, ML_LOCK, ML_STAMP, "checking its dependencies; everything is installed")
}

/// The `name==version` lines of a lock, in order.
fn lock_pins(lock: &str) -> Vec<String> {
    lock.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')).map(str::to_string).collect()
}

/// Free space on the file system holding `path` (the nearest existing ancestor), from `df`.
fn free_gib(path: &Path) -> Option<f64> {
    let existing = path.ancestors().find(|p| p.exists())?;
    let out = Command::new("df").arg("-Pk").arg(existing).output().ok()?;
    let text = String::from_utf8_lossy(&out.stdout);
    let kib: f64 = text.lines().nth(1)?.split_whitespace().nth(3)?.parse().ok()?;
    Some(kib / (1024.0 * 1024.0))
}

/// CleanRL's scripts from PyPI (the 1.2.0 wheel, the last release; it declares Python < 3.11 but
/// its scripts run on 3.11), for the CleanRL adapter and runner tests. Its dependencies are not
/// installed: the ML lock provides what the scripts import.
const CLEANRL: &str = "cleanrl==1.2.0";

/// PyTorch and SB3 for the Python package's adapter tests (large: see python/requirements-ml.in),
/// then CleanRL's scripts.
fn install_ml(root: &Path, env: &PythonEnv) -> Result<()> {
    pip_install_ml_lock(root, &env.python)?;
    let have = Command::new(&env.python)
        .args(["-m", "pip", "show", "--disable-pip-version-check", "cleanrl"])
        .output()
        .map(|o| {
            o.status.success() && String::from_utf8_lossy(&o.stdout).contains(&format!("Version: {}", &CLEANRL[9..]))
        })
        .unwrap_or(false);
    if have {
        return Ok(());
    }
    eprintln!("xtask: installing {CLEANRL} (its scripts only, --no-deps) into .venv");
    let status = Command::new(&env.python)
        .args([
            "-m",
            "pip",
            "install",
            "--disable-pip-version-check",
            "--quiet",
            "--no-cache-dir",
            "--no-deps",
            "--ignore-requires-python",
        ])
        .arg(CLEANRL)
        .status()
        .map_err(|e| format!("cannot run {}: {e}", env.python.display()))?;
    if !status.success() {
        return Err(format!("`pip install --no-deps {CLEANRL}` failed ({status})"));
    }
    Ok(())
}

/// Builds `crates/bppo-py` (dev profile, sharing `target/` with cargo) and installs it into the
/// venv as the editable `bppo` package.
fn install_python_package(root: &Path, venv: &Path) -> Result<()> {
    let maturin = venv.join("bin/maturin");
    if !maturin.exists() {
        return Err(format!("{} is missing; it comes from {LOCK} (delete {STAMP} and rerun setup)", maturin.display()));
    }
    eprintln!("xtask: building the bppo Python package (crates/bppo-py) into .venv");
    let out = Command::new(&maturin)
        .current_dir(root.join("crates/bppo-py"))
        .args(["develop", "--quiet"])
        .env("VIRTUAL_ENV", venv)
        .env("PATH", prepend_path(&venv.join("bin")))
        .output()
        .map_err(|e| format!("cannot run {}: {e}", maturin.display()))?;
    if !out.status.success() {
        eprint!("{}", String::from_utf8_lossy(&out.stderr));
        return Err(format!("`maturin develop` in crates/bppo-py failed ({})", out.status));
    }
    Ok(())
}

/// What `wheel` wrote.
pub struct Built {
    pub wheel: PathBuf,
    pub sdist: PathBuf,
}

fn prepend_path(dir: &Path) -> OsString {
    let mut paths = vec![dir.to_path_buf()];
    if let Some(p) = std::env::var_os("PATH") {
        paths.extend(std::env::split_paths(&p));
    }
    std::env::join_paths(paths).unwrap_or_else(|_| dir.as_os_str().to_owned())
}

/// `MUJOCO_DYNAMIC_LINK_DIR` and the rpaths come from `.cargo/config.toml`; setting the variable
/// here as well would risk a different spelling of the same path, which makes mujoco-rs rebuild.
fn test(root: &Path, env: &PythonEnv, args: &[OsString]) -> Result<ExitCode> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    // `cargo xtask test -p X` narrows the run to a package; otherwise the whole workspace.
    let narrowed = args.iter().any(|a| a == "-p" || a == "--package" || a.to_string_lossy().starts_with("--package="));
    if !narrowed {
        lint(root, &cargo)?;
        docs(root)?;
        loom(root, &cargo)?;
    }
    let mut cmd = Command::new(cargo);
    cmd.current_dir(root).arg("test");
    if !narrowed {
        cmd.arg("--workspace");
    }
    // Report every failing test binary, not only the first (CI logs are read once).
    if !args.iter().any(|a| a == "--no-fail-fast") {
        cmd.arg("--no-fail-fast");
    }
    let status = cmd
        .args(args)
        // The parity tests run dm_control through this interpreter; they fail (never skip) without it.
        .env("BPPO_PYTHON", &env.python)
        .env("MUJOCO_GL", "disable")
        .status()
        .map_err(|e| format!("cannot run cargo test: {e}"))?;
    // Every daemon a test starts is stopped by the test, also when it fails (the Slurm test's
    // guard); anything still running from its private cluster is a failure of the suite.
    let left_running = daemons_left(root);
    if let Some(left) = &left_running {
        eprintln!("xtask: daemons the tests started are still running:\n{left}");
    }
    let status_ok = status.success() && left_running.is_none();
    if narrowed {
        return Ok(if status_ok { ExitCode::SUCCESS } else { ExitCode::from(1) });
    }
    eprintln!("xtask: pytest crates/bppo-py/tests (the Python package)");
    let py_status = Command::new(&env.python)
        .current_dir(root)
        .args(["-m", "pytest", "crates/bppo-py/tests", "-q", "-p", "no:cacheprovider"])
        .env("BPPO_BIN", root.join("target/debug/bppo"))
        .env("MUJOCO_GL", "disable")
        .status()
        .map_err(|e| format!("cannot run pytest: {e}"))?;
    // The typed API: mypy --strict on the package (its settings in crates/bppo-py/pyproject.toml),
    // and the extension's stub against the extension itself, so a stub cannot drift.
    let mut typed = true;
    for (what, args) in [
        (
            "mypy --strict crates/bppo-py/python/bppo",
            &["-m", "mypy", "--config-file", "crates/bppo-py/pyproject.toml", "crates/bppo-py/python/bppo"][..],
        ),
        ("python -m mypy.stubtest bppo._native", &["-m", "mypy.stubtest", "bppo._native"][..]),
    ] {
        eprintln!("xtask: {what}");
        let status = Command::new(&env.python)
            .current_dir(root)
            .args(args)
            .env("MUJOCO_GL", "disable")
            .status()
            .map_err(|e| format!("cannot run {what}: {e}"))?;
        typed &= status.success();
    }
    // The wheel as a user installs it: built, installed into a fresh venv outside the checkout with
    // the project's locks, and every entry point run with the checkout out of reach.
    let built = wheel(root, env)?;
    eprintln!("xtask: tools/installed_check.py (the wheel in a fresh venv, the checkout out of reach)");
    let installed = Command::new(find_python3()?)
        .current_dir(root)
        .arg("tools/installed_check.py")
        .arg("--wheel")
        .arg(&built.wheel)
        .arg("--sdist")
        .arg(&built.sdist)
        .args(["--constraint", LOCK, "--constraint", ML_LOCK, "--checkout", "."])
        .status()
        .map_err(|e| format!("cannot run tools/installed_check.py: {e}"))?;
    let all_ok = status_ok && py_status.success() && typed && installed.success();
    Ok(if all_ok { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// Processes of the Slurm test's private cluster (their command lines name its state directory,
/// `target/tmp/slurm`), as `pgrep -a` lists them; `None` when there are none.
fn daemons_left(root: &Path) -> Option<String> {
    let state = root.join("target/tmp/slurm");
    let out = Command::new("pgrep").arg("-af").arg(state.as_os_str()).output().ok()?;
    let text = String::from_utf8_lossy(&out.stdout).trim().to_string();
    (!text.is_empty()).then_some(text)
}

/// The thread primitives' loom models (`envs::crew`, `nn::threads`): a build with `--cfg loom`, in
/// which their atomics, mutexes, park / unpark and spawn are loom's, in a target directory of its
/// own so that the flag does not rebuild the workspace's. Optimised: loom's exploration is the
/// slow part (seconds at the models' preemption bound, `LOOM_MAX_PREEMPTIONS` to raise it).
fn loom(root: &Path, cargo: &std::ffi::OsStr) -> Result<()> {
    let what = "RUSTFLAGS='--cfg loom' cargo test --release -p envs -p nn --lib loom";
    eprintln!("xtask: {what}");
    let status = Command::new(cargo)
        .current_dir(root)
        .args(["test", "--release", "-p", "envs", "-p", "nn", "--lib", "--", "loom"])
        .env("RUSTFLAGS", "--cfg loom")
        .env("CARGO_TARGET_DIR", root.join("target/loom"))
        .status()
        .map_err(|e| format!("cannot run {what}: {e}"))?;
    if !status.success() {
        return Err(format!("`{what}` failed ({status}); a loom model found an interleaving that breaks the protocol"));
    }
    Ok(())
}

/// The documentation checks (module docs: `docs`), each a failure of the whole command.
fn docs(root: &Path) -> Result<()> {
    let python = root.join(DOCS_VENV).join("bin/python");
    if !python.exists() {
        let python3 = find_python3()?;
        run_quiet(Command::new(&python3).args(["-m", "venv"]).arg(root.join(DOCS_VENV))).map_err(|e| {
            format!("`{python3} -m venv {DOCS_VENV}` failed ({e}); on Debian/Ubuntu install python3-venv")
        })?;
    }
    pip_install_lock(root, &python, DOCS_LOCK, DOCS_STAMP, "cffconvert, MkDocs, mkdocstrings")?;
    let bin = root.join(DOCS_VENV).join("bin");
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut rustdoc = Command::new(cargo);
    rustdoc.args(["doc", "--workspace", "--no-deps"]).env("RUSTDOCFLAGS", "-D warnings");
    let mut cff = Command::new(bin.join("cffconvert"));
    cff.args(["--validate", "-i", "CITATION.cff"]);
    let mut site = Command::new(bin.join("mkdocs"));
    site.args(["build", "--strict", "--site-dir", SITE_DIR]);
    let mut tables_self_test = Command::new(bin.join("python"));
    tables_self_test.args(["tools/results_tables.py", "--self-test"]);
    let mut tables = Command::new(bin.join("python"));
    tables.args(["tools/results_tables.py", "--check"]);
    for (what, cmd) in [
        ("cffconvert --validate -i CITATION.cff", &mut cff),
        ("python3 tools/results_tables.py --self-test", &mut tables_self_test),
        ("python3 tools/results_tables.py --check (docs/results tables against their JSON)", &mut tables),
        ("RUSTDOCFLAGS='-D warnings' cargo doc --workspace --no-deps", &mut rustdoc),
        ("mkdocs build --strict (mkdocs.yml)", &mut site),
    ] {
        eprintln!("xtask: {what}");
        let status = cmd.current_dir(root).status().map_err(|e| format!("cannot run {what}: {e}"))?;
        if !status.success() {
            return Err(format!("`{what}` failed ({status}); fix the findings above"));
        }
    }
    Ok(())
}

/// The whole suite starts with the checks reviewers expect: `cargo fmt --check` and clippy with
/// every warning an error, over every target of the workspace.
fn lint(root: &Path, cargo: &std::ffi::OsStr) -> Result<()> {
    for (what, args) in [
        ("cargo fmt --all --check", &["fmt", "--all", "--check"][..]),
        (
            "cargo clippy --workspace --all-targets -- -D warnings",
            &["clippy", "--workspace", "--all-targets", "--", "-D", "warnings"][..],
        ),
    ] {
        eprintln!("xtask: {what}");
        let status =
            Command::new(cargo).current_dir(root).args(args).status().map_err(|e| format!("cannot run {what}: {e}"))?;
        if !status.success() {
            return Err(format!("`{what}` failed; fix the findings above (`cargo fmt --all` formats)"));
        }
    }
    eprintln!("xtask: no import cycles between the modules of a crate");
    let cycles = modules::import_cycles(root)?;
    if !cycles.is_empty() {
        return Err(format!("import cycles between modules: {}", cycles.join("; ")));
    }
    Ok(())
}

/// The README's main job: a release build, then the `quick` study (resumed if interrupted), ending
/// with the report's headline table and reading, and its path, on stdout.
fn quickstart(root: &Path, env: &PythonEnv, args: &[OsString]) -> Result<ExitCode> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let status = Command::new(&cargo)
        .current_dir(root)
        .args(["build", "--release", "--package", "bppo"])
        .env("MUJOCO_DYNAMIC_LINK_DIR", &env.mujoco_lib_dir)
        .status()
        .map_err(|e| format!("cannot run cargo build: {e}"))?;
    if !status.success() {
        return Ok(ExitCode::from(1));
    }
    let bppo = root.join("target/release/bppo");
    eprintln!("xtask: running `bppo study run quick --dir studies/quick` (about 12 minutes on two cores)");
    let status = Command::new(&bppo)
        .current_dir(root)
        .args(["study", "run", "quick", "--dir", "studies/quick"])
        .args(args)
        .env("MUJOCO_GL", "disable")
        .status()
        .map_err(|e| format!("cannot run {}: {e}", bppo.display()))?;
    if !status.success() {
        return Ok(ExitCode::from(1));
    }
    let report = root.join("studies/quick/report/report.md");
    let text = fs::read_to_string(&report).map_err(|e| format!("cannot read {}: {e}", report.display()))?;
    print!("{}", headline(&text));
    println!("report: {}", report.with_file_name("index.html").display());
    Ok(ExitCode::SUCCESS)
}

/// The report's title, its reading (the paragraphs before the first table) and its first table
/// with its heading.
fn headline(report_md: &str) -> String {
    let mut out = String::new();
    let mut in_table = false;
    for line in report_md.lines() {
        let table_line = line.starts_with('|');
        if in_table && !table_line {
            break;
        }
        in_table |= table_line;
        out.push_str(line);
        out.push('\n');
    }
    out
}

/// Re-resolves `python/requirements.in` in a scratch venv and writes the frozen set to the lock.
fn lock(root: &Path) -> Result<()> {
    let python3 = find_python3()?;
    let scratch = root.join("target/xtask-lock-venv");
    if scratch.exists() {
        fs::remove_dir_all(&scratch).map_err(|e| format!("cannot remove {}: {e}", scratch.display()))?;
    }
    run_quiet(Command::new(&python3).args(["-m", "venv"]).arg(&scratch))
        .map_err(|e| format!("`{python3} -m venv` failed ({e}); on Debian/Ubuntu install python3-venv"))?;
    let python = scratch.join("bin/python");
    let status = Command::new(&python)
        .args(["-m", "pip", "install", "--disable-pip-version-check", "--quiet", "-r"])
        .arg(root.join(REQUIREMENTS_IN))
        .status()
        .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    if !status.success() {
        return Err(format!("`pip install -r {REQUIREMENTS_IN}` failed ({status})"));
    }
    let out = Command::new(&python)
        .args(["-m", "pip", "freeze", "--disable-pip-version-check"])
        .output()
        .map_err(|e| format!("pip freeze: {e}"))?;
    if !out.status.success() {
        return Err("pip freeze failed".into());
    }
    let version = Command::new(&python).args(["-c", "import platform; print(platform.python_version())"]).output();
    let version = version.map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string()).unwrap_or_default();
    let mut text = format!(
        "# Generated by `cargo xtask lock` from {REQUIREMENTS_IN} (pip freeze of a fresh venv, Python {version}, {} {}).\n\
         # `cargo xtask setup` installs exactly this set.\n",
        std::env::consts::OS,
        std::env::consts::ARCH
    );
    text.push_str(&String::from_utf8_lossy(&out.stdout));
    write_atomic(&root.join(LOCK), text.as_bytes())?;
    eprintln!("xtask: wrote {LOCK}; commit it");
    Ok(())
}

fn find_python3() -> Result<String> {
    let candidate = std::env::var("BPPO_PYTHON3").unwrap_or_else(|_| "python3".into());
    match Command::new(&candidate).arg("--version").output() {
        Ok(o) if o.status.success() => Ok(candidate),
        _ => Err(format!(
            "`{candidate}` not found; install Python 3.11 with venv and pip (e.g. apt-get install python3 python3-venv) or set BPPO_PYTHON3"
        )),
    }
}

fn find_wheel_libmujoco(venv: &Path) -> Result<PathBuf> {
    let lib = venv.join("lib");
    let entries = fs::read_dir(&lib).map_err(|e| format!("cannot read {}: {e}", lib.display()))?;
    for entry in entries.flatten() {
        let candidate = entry.path().join("site-packages/mujoco").join(LIBMUJOCO);
        if candidate.is_file() {
            return Ok(candidate);
        }
    }
    Err(format!(
        "{LIBMUJOCO} not found under {}/python3*/site-packages/mujoco (is mujoco==3.17.0 installed in .venv?)",
        lib.display()
    ))
}

fn ensure_symlink(link: &Path, target: &Path) -> Result<()> {
    if fs::read_link(link).map(|t| t == target).unwrap_or(false) {
        return Ok(());
    }
    let tmp = link.with_extension("tmp-link");
    let _ = fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).map_err(|e| format!("cannot create symlink {}: {e}", tmp.display()))?;
    fs::rename(&tmp, link).map_err(|e| format!("cannot rename {} to {}: {e}", tmp.display(), link.display()))
}

/// `target` expressed relative to directory `from` (both absolute, no symlinks in between that matter).
fn relative_to(target: &Path, from: &Path) -> Result<PathBuf> {
    let t: Vec<_> = target.components().collect();
    let f: Vec<_> = from.components().collect();
    let common = t.iter().zip(&f).take_while(|(a, b)| a == b).count();
    if common == 0 {
        return Err(format!("{} and {} share no prefix", target.display(), from.display()));
    }
    let mut rel = PathBuf::new();
    for _ in common..f.len() {
        rel.push("..");
    }
    for c in &t[common..] {
        rel.push(c);
    }
    Ok(rel)
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    artifacts::write_atomic(path, bytes).map_err(|e| e.to_string())
}

fn run_quiet(cmd: &mut Command) -> std::result::Result<(), String> {
    match cmd.output() {
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => Err(String::from_utf8_lossy(&o.stderr).lines().last().unwrap_or("failed").to_string()),
        Err(e) => Err(e.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_headline_is_the_reading_and_the_first_table() {
        let md =
            "# Study `quick`\n\nValues are means.\n\n## Main\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n## Next\n\n| c |\n";
        assert_eq!(
            super::headline(md),
            "# Study `quick`\n\nValues are means.\n\n## Main\n\n| a | b |\n|---|---|\n| 1 | 2 |\n"
        );
    }

    #[test]
    fn relative_to_walks_up_from_the_link_directory() {
        let rel = relative_to(
            Path::new("/r/.venv/lib/python3.11/site-packages/mujoco/libmujoco.so.3.17.0"),
            Path::new("/r/.mujoco/lib"),
        )
        .unwrap();
        assert_eq!(rel, PathBuf::from("../../.venv/lib/python3.11/site-packages/mujoco/libmujoco.so.3.17.0"));
    }

    #[test]
    fn lock_pins_are_the_requirement_lines_in_order() {
        let lock = "# header\n# more\ncuda-bindings==13.5.1\n\n  torch==2.15.0\n";
        assert_eq!(lock_pins(lock), ["cuda-bindings==13.5.1", "torch==2.15.0"]);
        let shipped = fs::read_to_string(repo_root().join(ML_LOCK)).unwrap();
        let pins = lock_pins(&shipped);
        assert!(pins.iter().any(|p| p.starts_with("torch==")), "{pins:?}");
        assert!(
            pins.iter().all(|p| p.split_once("==").is_some_and(|(n, v)| !n.is_empty() && !v.is_empty())),
            "{pins:?}"
        );
    }

    #[test]
    fn free_gib_reads_the_file_system_of_the_nearest_existing_ancestor() {
        let free = free_gib(&std::env::temp_dir().join("no/such/dir")).expect("df reads the temp dir's file system");
        assert!(free > 0.0, "{free}");
    }

    #[test]
    fn ensure_symlink_is_idempotent_and_repoints_a_stale_link() {
        let dir = std::env::temp_dir().join(format!("xtask-symlink-test-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        fs::write(dir.join("a"), "a").unwrap();
        fs::write(dir.join("b"), "b").unwrap();
        let link = dir.join("link");
        ensure_symlink(&link, Path::new("a")).unwrap();
        ensure_symlink(&link, Path::new("a")).unwrap();
        assert_eq!(fs::read_to_string(&link).unwrap(), "a");
        ensure_symlink(&link, Path::new("b")).unwrap();
        assert_eq!(fs::read_to_string(&link).unwrap(), "b");
        fs::remove_dir_all(&dir).unwrap();
    }
}
