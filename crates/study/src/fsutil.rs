//! Study files on disk (atomic writes and hashes come from [`artifacts`]).

use std::path::Path;

use crate::error::{Result, StudyError};
pub use artifacts::{sha256_file, write_atomic as atomic_write};

/// Every regular file below `root`, as sorted paths relative to `root` ('/'-separated).
pub fn files_below(root: &Path) -> Result<Vec<String>> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) -> Result<()> {
        for entry in std::fs::read_dir(dir).map_err(StudyError::io(format!("listing {}", dir.display())))? {
            let entry = entry.map_err(StudyError::io(format!("listing {}", dir.display())))?;
            let path = entry.path();
            let ty =
                entry.file_type().map_err(StudyError::io(format!("reading the type of {}", entry.path().display())))?;
            if ty.is_dir() {
                walk(root, &path, out)?;
            } else if ty.is_file() {
                let rel = path.strip_prefix(root).unwrap();
                let rel = rel.components().map(|c| c.as_os_str().to_string_lossy()).collect::<Vec<_>>().join("/");
                // Temporary files of an interrupted atomic write, and the writer's lock, are not part
                // of the result.
                let name = rel.rsplit('/').next().unwrap_or(&rel);
                if !artifacts::is_temporary(name) && name != artifacts::DirLock::FILE {
                    out.push(rel);
                }
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(root, root, &mut out)?;
    out.sort();
    Ok(out)
}
