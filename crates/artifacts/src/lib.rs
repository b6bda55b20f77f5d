//! Files that must survive crashes and concurrent writers, for every crate that writes results:
//!
//! * [`write_atomic`]: a reader sees the old file or the complete new one, never a prefix; a failed
//!   write names the file it was writing (a full disk says which file did not fit).
//! * [`sha256_hex`], [`sha256_file`], [`Sha256Record`]: the content hashes that checkpoints, results
//!   and done records are verified against (`sha256sum` format: `HASH  PATH`).
//! * [`DirLock`]: one writer per directory (a run directory, a study directory). The lock is an
//!   `flock` on `DIR/.lock`, which the kernel drops when the holder dies, so a killed process never
//!   leaves a lock that blocks the next one; the file names the holder's pid for the error message.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

/// A file operation that failed, with the file it was about.
#[derive(Debug, thiserror::Error)]
pub enum ArtifactError {
    // The message carries the I/O error itself, so it is not also chained as a source (a caller
    // printing the chain would show it twice).
    #[error("{action} {}: {error}", path.display())]
    Io { action: &'static str, path: PathBuf, error: std::io::Error },
    #[error("{} is in use by another process ({holder}); wait for it to finish or stop it", dir.display())]
    Locked { dir: PathBuf, holder: String },
}

impl ArtifactError {
    fn io<'a>(action: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> ArtifactError + 'a {
        move |error| ArtifactError::Io { action, path: path.to_path_buf(), error }
    }
}

pub type Result<T> = std::result::Result<T, ArtifactError>;

/// Writes `bytes` to `path` atomically: a temporary file (named after the target and this
/// process, so two writers never share one) in the same directory, fsync, rename, fsync of the
/// directory. Creates the directory when it is missing.
/// Whether `name` is a temporary file of [`write_atomic`] (`.TARGET.PID.N.tmp`).
pub fn is_temporary(name: &str) -> bool {
    let Some(inner) = name.strip_prefix('.').and_then(|n| n.strip_suffix(".tmp")) else { return false };
    let mut parts = inner.rsplitn(3, '.');
    let (n, pid, target) = (parts.next(), parts.next(), parts.next());
    matches!((n, pid, target), (Some(n), Some(p), Some(t)) if !t.is_empty()
        && n.chars().all(|c| c.is_ascii_digit()) && p.chars().all(|c| c.is_ascii_digit()))
}

/// Removes the temporary files [`write_atomic`] left in `dir` (not recursive) when its process
/// was killed between writing and renaming. Call it only while holding the directory's
/// [`DirLock`], when no writer can be active. Returns how many were removed.
pub fn remove_stale_temporaries(dir: &Path) -> Result<usize> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(ArtifactError::io("listing", dir)(e)),
    };
    let mut removed = 0;
    for entry in entries {
        let entry = entry.map_err(ArtifactError::io("listing", dir))?;
        if is_temporary(&entry.file_name().to_string_lossy()) {
            let path = entry.path();
            std::fs::remove_file(&path).map_err(ArtifactError::io("removing", &path))?;
            removed += 1;
        }
    }
    Ok(removed)
}

pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(ArtifactError::io("creating directory", dir))?;
    let Some(name) = path.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return Err(ArtifactError::io("writing", path)(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "the path has no file name",
        )));
    };
    // Unique per process and per write, so concurrent writers never share a temporary file.
    static WRITES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(".{name}.{}.{n}.tmp", std::process::id()));
    let result = (|| {
        let mut f = File::create(&tmp).map_err(ArtifactError::io("creating", &tmp))?;
        // The error names the target: that is the file the user asked for.
        f.write_all(bytes).map_err(ArtifactError::io("writing", path))?;
        f.sync_all().map_err(ArtifactError::io("writing", path))?;
        std::fs::rename(&tmp, path).map_err(ArtifactError::io("replacing", path))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result?;
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// SHA-256 of a file, read in 64 KiB blocks.
pub fn sha256_file(path: &Path) -> Result<String> {
    let mut f = File::open(path).map_err(ArtifactError::io("opening", path))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf).map_err(ArtifactError::io("reading", path))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex::encode(h.finalize()))
}

/// A `sha256sum`-format file (`HASH  RELATIVE/PATH` per line, sorted by path).
pub struct Sha256Record {
    path: PathBuf,
}

impl Sha256Record {
    pub fn at(path: impl Into<PathBuf>) -> Self {
        Self { path: path.into() }
    }

    /// Every recorded `(relative path, hash)`; empty when the file does not exist.
    pub fn entries(&self) -> Result<BTreeMap<String, String>> {
        let text = match std::fs::read_to_string(&self.path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BTreeMap::new()),
            Err(e) => return Err(ArtifactError::io("reading", &self.path)(e)),
        };
        Ok(text.lines().filter_map(|l| l.split_once("  ")).map(|(h, p)| (p.to_string(), h.to_string())).collect())
    }

    /// The recorded hash of `rel`.
    pub fn get(&self, rel: &str) -> Result<Option<String>> {
        Ok(self.entries()?.remove(rel))
    }

    /// Records (or replaces) the hash of `rel`, rewriting the file atomically.
    pub fn insert(&self, rel: &str, bytes: &[u8]) -> Result<()> {
        let mut entries = self.entries()?;
        entries.insert(rel.to_string(), sha256_hex(bytes));
        let text: String = entries.iter().map(|(p, h)| format!("{h}  {p}\n")).collect();
        write_atomic(&self.path, text.as_bytes())
    }
}

/// Exclusive use of a directory by this process, until dropped (see the crate docs).
#[derive(Debug)]
pub struct DirLock {
    file: File,
}

impl Drop for DirLock {
    /// A holder that exits normally leaves an empty lock file, so a named holder in a free lock
    /// file means that process died while holding it.
    fn drop(&mut self) {
        let _ = self.file.set_len(0);
    }
}

impl DirLock {
    /// The name of the lock file inside a locked directory.
    pub const FILE: &'static str = ".lock";

    /// Takes the lock of `dir` or fails at once with [`ArtifactError::Locked`] naming the holder.
    pub fn acquire(dir: &Path) -> Result<DirLock> {
        let path = dir.join(Self::FILE);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(&path)
            .map_err(ArtifactError::io("opening lock", &path))?;
        // A few short retries: `holder` takes a shared lock for an instant to look.
        let mut attempts = 0;
        loop {
            match file.try_lock() {
                Ok(()) => break,
                Err(std::fs::TryLockError::WouldBlock) if attempts < 10 => {
                    attempts += 1;
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
                Err(std::fs::TryLockError::WouldBlock) => {
                    let holder = std::fs::read_to_string(&path).unwrap_or_default();
                    let holder =
                        if holder.trim().is_empty() { "holder unknown".to_string() } else { holder.trim().to_string() };
                    return Err(ArtifactError::Locked { dir: dir.to_path_buf(), holder });
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(ArtifactError::io("locking", &path)(e)),
            }
        }
        file.set_len(0).map_err(ArtifactError::io("writing", &path))?;
        let mut f = &file;
        writeln!(f, "{}", Self::this_process()).map_err(ArtifactError::io("writing", &path))?;
        Ok(DirLock { file })
    }

    /// How this process names itself in a lock file: `pid N on HOST`, plus `(Slurm job J)` inside a
    /// Slurm allocation.
    pub fn this_process() -> String {
        let host =
            std::fs::read_to_string("/proc/sys/kernel/hostname").map(|h| h.trim().to_string()).unwrap_or_default();
        let mut s = format!("pid {}", std::process::id());
        if !host.is_empty() {
            s += &format!(" on {host}");
        }
        if let Ok(job) = std::env::var("SLURM_JOB_ID") {
            s += &format!(" (Slurm job {job})");
        }
        s
    }

    /// The last holder named in `dir`'s lock file, whether or not it still holds the lock.
    pub fn last_holder(dir: &Path) -> Option<String> {
        std::fs::read_to_string(dir.join(Self::FILE)).ok().map(|t| t.trim().to_string()).filter(|t| !t.is_empty())
    }

    /// The holder named in `dir`'s lock file when the lock is held by a live process, `None` when
    /// the directory is free (no lock file, or a lock file left by a process that has died).
    pub fn holder(dir: &Path) -> Option<String> {
        let path = dir.join(Self::FILE);
        let file = File::open(&path).ok()?;
        match file.try_lock_shared() {
            Ok(()) => {
                let _ = file.unlock();
                None
            }
            Err(std::fs::TryLockError::WouldBlock) => {
                Some(std::fs::read_to_string(&path).unwrap_or_default().trim().to_string())
            }
            Err(std::fs::TryLockError::Error(_)) => None,
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn stale_temporaries_are_recognised_and_removed() {
        let dir = tempfile::tempdir().unwrap();
        write_atomic(&dir.path().join("a.json"), b"{}").unwrap();
        std::fs::write(dir.path().join(".a.json.4242.7.tmp"), b"partial").unwrap();
        std::fs::write(dir.path().join(".hidden"), b"kept").unwrap();
        assert!(is_temporary(".eval-s0.json.123.0.tmp") && !is_temporary(".a.tmp") && !is_temporary("a.json"));
        assert_eq!(remove_stale_temporaries(dir.path()).unwrap(), 1);
        let mut names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        names.sort();
        assert_eq!(names, [".hidden", "a.json"]);
    }

    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temporary() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("sub/a.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(p.parent().unwrap()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 1, "{names:?}");
    }

    #[test]
    fn a_failed_write_names_the_file() {
        let d = tempfile::tempdir().unwrap();
        // A directory where the file should go: the rename fails.
        let p = d.path().join("target");
        std::fs::create_dir(&p).unwrap();
        std::fs::write(p.join("x"), b"keep").unwrap();
        let err = write_atomic(&p, b"new").unwrap_err().to_string();
        assert!(err.contains(&p.display().to_string()), "{err}");
        assert_eq!(std::fs::read(p.join("x")).unwrap(), b"keep");
    }

    /// `/dev/full` answers every write with ENOSPC, as a full disk does.
    #[test]
    fn a_full_disk_names_the_file_being_written() {
        let mut f = std::fs::OpenOptions::new().write(true).open("/dev/full").unwrap();
        let e = f.write_all(&[0u8; 4096]).and_then(|_| f.sync_all()).unwrap_err();
        let err = ArtifactError::io("writing", Path::new("/runs/x/checkpoints/step-1.safetensors"))(e).to_string();
        assert!(err.starts_with("writing /runs/x/checkpoints/step-1.safetensors: No space left on device"), "{err}");
    }

    #[test]
    fn sha256_record_keeps_one_sorted_line_per_path() {
        let d = tempfile::tempdir().unwrap();
        let r = Sha256Record::at(d.path().join("checkpoints.sha256"));
        r.insert("b", b"x").unwrap();
        r.insert("a", b"y").unwrap();
        r.insert("b", b"z").unwrap();
        let text = std::fs::read_to_string(d.path().join("checkpoints.sha256")).unwrap();
        assert_eq!(text, format!("{}  a\n{}  b\n", sha256_hex(b"y"), sha256_hex(b"z")));
        assert_eq!(r.get("a").unwrap(), Some(sha256_hex(b"y")));
        assert_eq!(sha256_file(&d.path().join("checkpoints.sha256")).unwrap(), sha256_hex(text.as_bytes()));
    }

    #[test]
    fn a_second_lock_is_refused_with_the_holders_pid_and_freed_on_drop() {
        let d = tempfile::tempdir().unwrap();
        let lock = DirLock::acquire(d.path()).unwrap();
        let err = DirLock::acquire(d.path()).unwrap_err().to_string();
        assert!(err.contains(&format!("pid {}", std::process::id())), "{err}");
        assert_eq!(DirLock::holder(d.path()), Some(DirLock::this_process()));
        drop(lock);
        assert_eq!(DirLock::holder(d.path()), None);
        // A clean exit leaves no holder's name behind.
        assert_eq!(DirLock::last_holder(d.path()), None);
        DirLock::acquire(d.path()).unwrap();
    }
}
