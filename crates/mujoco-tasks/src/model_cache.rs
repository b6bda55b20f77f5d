//! Compiled task models kept on disk as MJB files, so that a process loads a model instead of
//! compiling it.
//!
//! Compiling dog-stand from `dog.xml` peaks at about 290 MB above the finished model (mesh
//! processing), which dominated the peak memory of every evaluation; loading the same model from
//! its MJB costs the model itself (about 57 MB). The MJB holds every array of the compiled model, so
//! a loaded model steps exactly as the compiled one (a test compares their serialisations).
//!
//! A cache entry is named by the SHA-256 of everything the model is built from: the MuJoCo
//! version, the task's build recipe revision and the bytes of every input file (the XML and its
//! assets from the installed wheel). Any change to them names a new entry. Each entry has a
//! `.sha256` sidecar with the hash of the MJB itself, checked before every load; an entry that fails
//! the check, or that MuJoCo cannot load, is rebuilt. Entries are written to a temporary name and
//! renamed, so a killed writer never leaves a partial entry under the final name.
//!
//! Location: `BPPO_MODEL_CACHE` if set (an empty value disables the cache), else
//! `$XDG_CACHE_HOME/bppo/models`, else `~/.cache/bppo/models`. When the directory cannot be
//! created or written, the model is compiled in memory as before.

use std::io::Read;
use std::path::{Path, PathBuf};

use mujoco_rs::prelude::*;
use sha2::{Digest, Sha256};

use crate::error::{Result, TaskError};

/// The environment variable that sets (or, empty, disables) the cache directory.
pub const CACHE_ENV: &str = "BPPO_MODEL_CACHE";

/// What a model is built from: its name, the revision of the code that edits and compiles it, and
/// its input files and directories (read recursively, in sorted order).
pub struct ModelInputs<'a> {
    pub name: &'a str,
    pub recipe: u32,
    pub paths: Vec<PathBuf>,
}

/// The cache directory, or `None` when the cache is disabled or no home is known.
pub fn cache_dir() -> Option<PathBuf> {
    if let Some(v) = std::env::var_os(CACHE_ENV) {
        return (!v.is_empty()).then(|| PathBuf::from(v));
    }
    let base = std::env::var_os("XDG_CACHE_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").filter(|v| !v.is_empty()).map(|h| PathBuf::from(h).join(".cache")))?;
    Some(base.join("bppo").join("models"))
}

/// The model named by `inputs`: loaded from the cache in `dir` when a checked entry exists,
/// otherwise built with `build` and stored there. `dir = None` always builds.
pub fn load_or_build(
    dir: Option<&Path>,
    inputs: &ModelInputs<'_>,
    build: impl FnOnce() -> Result<MjModel>,
) -> Result<MjModel> {
    let Some(dir) = dir else { return build() };
    let key = key(inputs)?;
    let mjb = dir.join(format!("{}-{key}.mjb", inputs.name));
    let sidecar = dir.join(format!("{}-{key}.mjb.sha256", inputs.name));
    if let Some(model) = load_checked(&mjb, &sidecar) {
        return Ok(model);
    }
    let model = build()?;
    // A cache that cannot be written only costs the next process a compile.
    let _ = store(&model, dir, &mjb, &sidecar);
    Ok(model)
}

fn key(inputs: &ModelInputs<'_>) -> Result<String> {
    let mut h = Sha256::new();
    h.update(mujoco_rs::mujoco_c::mjVERSION_HEADER.to_le_bytes());
    h.update(inputs.recipe.to_le_bytes());
    for root in &inputs.paths {
        let mut files = Vec::new();
        collect_files(root, &mut files)?;
        files.sort();
        for f in files {
            let rel = f.strip_prefix(root).unwrap_or(&f).to_string_lossy().into_owned();
            h.update((rel.len() as u64).to_le_bytes());
            h.update(rel.as_bytes());
            let hash = hash_file(&f).map_err(|e| TaskError::io(&f, e))?;
            h.update(hash.as_bytes());
        }
    }
    Ok(hex(&h.finalize())[..32].to_string())
}

fn collect_files(path: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    if path.is_file() {
        out.push(path.to_path_buf());
        return Ok(());
    }
    for entry in std::fs::read_dir(path).map_err(|e| TaskError::io(path, e))? {
        let p = entry.map_err(|e| TaskError::io(path, e))?.path();
        if p.is_dir() {
            collect_files(&p, out)?;
        } else {
            out.push(p);
        }
    }
    Ok(())
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// SHA-256 of a file, read in blocks (the MJB is checked without holding a second copy of it).
fn hash_file(path: &Path) -> std::io::Result<String> {
    let mut f = std::fs::File::open(path)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

fn load_checked(mjb: &Path, sidecar: &Path) -> Option<MjModel> {
    let want = std::fs::read_to_string(sidecar).ok()?;
    if hash_file(mjb).ok()? != want.trim() {
        return None;
    }
    MjModel::from_mjb(mjb).ok()
}

fn store(model: &MjModel, dir: &Path, mjb: &Path, sidecar: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let tmp = dir.join(format!(".{}.{}.tmp", mjb.file_name().unwrap().to_string_lossy(), std::process::id()));
    let result = (|| {
        model.save_to_file(&tmp).map_err(|e| std::io::Error::other(e.to_string()))?;
        // mj_saveModel reports no errors: a short file (a full disk) is caught by its size.
        if std::fs::metadata(&tmp)?.len() != model.size() as u64 {
            return Err(std::io::Error::other("short MJB"));
        }
        let hash = hash_file(&tmp)?;
        let tmp_sidecar = tmp.with_extension("sha256.tmp");
        std::fs::write(&tmp_sidecar, format!("{hash}\n"))?;
        std::fs::rename(&tmp, mjb)?;
        std::fs::rename(&tmp_sidecar, sidecar)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn serialised(m: &MjModel) -> Vec<u8> {
        let mut buf = vec![0u8; m.size()];
        m.save_to_buffer(&mut buf).unwrap();
        buf
    }

    #[test]
    fn a_cached_model_equals_the_compiled_one_and_a_damaged_entry_is_rebuilt() {
        let dir = tempfile::tempdir().unwrap();
        let xml = dir.path().join("m.xml");
        std::fs::write(
            &xml,
            r#"<mujoco><worldbody><body><joint name="j" type="hinge"/><geom size="0.1" mass="1"/></body></worldbody>
               <actuator><motor joint="j" gear="2"/></actuator></mujoco>"#,
        )
        .unwrap();
        let cache = dir.path().join("cache");
        let inputs = ModelInputs { name: "tiny", recipe: 1, paths: vec![xml.clone()] };
        let compile = || MjModel::from_xml(&xml).map_err(|e| TaskError::Model(e.to_string()));
        let mut builds = 0;
        let first = load_or_build(Some(&cache), &inputs, || {
            builds += 1;
            compile()
        })
        .unwrap();
        let second = load_or_build(Some(&cache), &inputs, || {
            builds += 1;
            compile()
        })
        .unwrap();
        assert_eq!(builds, 1, "the second call loads the cached entry");
        assert_eq!(serialised(&first), serialised(&second));
        // Flip a byte of the entry: the check fails and the model is rebuilt and stored again.
        let mjb = std::fs::read_dir(&cache)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| p.extension().is_some_and(|x| x == "mjb"))
            .unwrap();
        let mut bytes = std::fs::read(&mjb).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        std::fs::write(&mjb, bytes).unwrap();
        let third = load_or_build(Some(&cache), &inputs, || {
            builds += 1;
            compile()
        })
        .unwrap();
        assert_eq!(builds, 2);
        assert_eq!(serialised(&third), serialised(&first));
        // Another recipe revision or changed input names another entry.
        let other = ModelInputs { name: "tiny", recipe: 2, paths: vec![xml.clone()] };
        load_or_build(Some(&cache), &other, || {
            builds += 1;
            compile()
        })
        .unwrap();
        assert_eq!(builds, 3);
        assert_eq!(std::fs::read_dir(&cache).unwrap().count(), 4, "two entries, each with its sidecar");
    }
}
