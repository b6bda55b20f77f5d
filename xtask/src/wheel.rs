//! `cargo xtask wheel`: the manylinux wheel users install and the sdist.

use super::*;

/// Builds the manylinux wheel and the sdist into `dist/`.
pub(crate) fn wheel(root: &Path, env: &PythonEnv) -> Result<Built> {
    pip_install_lock(root, &env.python, WHEEL_LOCK, WHEEL_STAMP, "zig, auditwheel, patchelf for the wheel")?;
    let bin = root.join(".venv/bin");
    let version = env!("CARGO_PKG_VERSION");
    let dist = root.join("dist");
    let staging = root.join("target/wheel-staging");
    for dir in [&dist, &staging] {
        fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    }
    let tag = format!("cp310-abi3-{MANYLINUX}_x86_64");
    let wheel_name = format!("bppo-{version}-{tag}.whl");
    for stale in [staging.join(&wheel_name), dist.join(&wheel_name)] {
        if stale.exists() {
            fs::remove_file(&stale).map_err(|e| format!("cannot remove the previous {}: {e}", stale.display()))?;
        }
    }
    let started = std::time::Instant::now();
    eprintln!("xtask: maturin build --release --zig --compatibility {MANYLINUX} (crates/bppo-py)");
    let status = Command::new(bin.join("maturin"))
        .current_dir(root)
        .args(["build", "--release", "--zig", "--compatibility", MANYLINUX, "--auditwheel", "warn", "--strip"])
        .args(["-m", "crates/bppo-py/Cargo.toml", "-i"])
        .arg(&env.python)
        .arg("--out")
        .arg(&staging)
        // `python -m ziglang` is found through the venv's interpreter.
        .env("PATH", prepend_path(&bin))
        // These flags replace `.cargo/config.toml`'s rpaths into the checkout (`.mujoco/lib`),
        // which an installed wheel must not carry (the extension's own `$ORIGIN/../mujoco` comes
        // from its build script), and keep the build machine's paths out of the binary's debug
        // and panic locations.
        .env("CARGO_ENCODED_RUSTFLAGS", remapped_paths(root))
        // A separate target directory: the zig-linked build shares nothing with the dev builds
        // and must not leave their artefacts with another libc's symbols.
        .env("CARGO_TARGET_DIR", root.join("target/wheel"))
        .status()
        .map_err(|e| format!("cannot run maturin: {e}"))?;
    if !status.success() {
        return Err(format!("`maturin build --zig` failed ({status})"));
    }
    let built = staging.join(&wheel_name);
    if !built.is_file() {
        return Err(format!("maturin did not write {}", built.display()));
    }
    // The compliance check of the standard tool: libmujoco is the one library allowed outside the
    // manylinux policy (the `mujoco` requirement provides it); anything else fails here.
    eprintln!("xtask: auditwheel repair --exclude libmujoco.so.3.17.0 --plat {MANYLINUX}_x86_64");
    let status = Command::new(bin.join("auditwheel"))
        .args(["repair", "--exclude", LIBMUJOCO, "--plat", &format!("{MANYLINUX}_x86_64"), "-w"])
        .arg(&dist)
        .arg(&built)
        .env("PATH", prepend_path(&bin))
        .status()
        .map_err(|e| format!("cannot run auditwheel: {e}"))?;
    let wheel = dist.join(&wheel_name);
    if !status.success() || !wheel.is_file() {
        return Err(format!("auditwheel refused {} ({status})", built.display()));
    }
    let shown = Command::new(bin.join("auditwheel"))
        .arg("show")
        .arg(&wheel)
        .output()
        .map_err(|e| format!("cannot run auditwheel show: {e}"))?;
    let shown = String::from_utf8_lossy(&shown.stdout).split_whitespace().collect::<Vec<_>>().join(" ");
    if !shown.contains(&format!("{MANYLINUX}_x86_64")) {
        return Err(format!("auditwheel show does not place {} on {MANYLINUX}: {shown}", wheel.display()));
    }
    eprintln!("xtask: auditwheel show: {shown}");
    let size = fs::metadata(&wheel).map(|m| m.len()).unwrap_or(0);
    eprintln!("xtask: {} ({:.1} MB) in {:.0} s", wheel.display(), size as f64 / 1e6, started.elapsed().as_secs_f64());
    eprintln!("xtask: maturin sdist (crates/bppo-py)");
    let status = Command::new(bin.join("maturin"))
        .current_dir(root)
        .args(["sdist", "-m", "crates/bppo-py/Cargo.toml", "--out"])
        .arg(&dist)
        .status()
        .map_err(|e| format!("cannot run maturin sdist: {e}"))?;
    let sdist = dist.join(format!("bppo-{version}.tar.gz"));
    if !status.success() || !sdist.is_file() {
        return Err(format!("`maturin sdist` failed ({status})"));
    }
    Ok(Built { wheel, sdist })
}

/// `--remap-path-prefix` for the checkout and cargo's home, as `CARGO_ENCODED_RUSTFLAGS`.
pub(crate) fn remapped_paths(root: &Path) -> OsString {
    let mut flags = vec![format!("--remap-path-prefix={}=bppo", root.display())];
    let cargo_home = std::env::var_os("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cargo")));
    if let Some(home) = cargo_home {
        flags.push(format!("--remap-path-prefix={}=cargo", home.display()));
    }
    flags.join("\u{1f}").into()
}
