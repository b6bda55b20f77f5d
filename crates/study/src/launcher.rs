//! How a study starts `bppo` again for each of its jobs: the native executable, or the interpreter
//! and module of an installed Python package (`python -m bppo`), whichever is running the study,
//! so that job processes and Slurm batch scripts run the same installed command.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A program and the arguments that come before a `bppo` subcommand.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BppoCommand {
    pub program: PathBuf,
    pub leading_args: Vec<OsString>,
}

impl BppoCommand {
    /// A `bppo` executable.
    pub fn executable(program: impl Into<PathBuf>) -> Self {
        Self { program: program.into(), leading_args: Vec::new() }
    }

    /// A command ready for the subcommand's arguments.
    pub fn command(&self) -> Command {
        let mut c = Command::new(&self.program);
        c.args(&self.leading_args);
        c
    }

    /// The command as one POSIX shell word per part (for batch scripts), the program made absolute
    /// so that the script does not depend on the submitting shell's directory or `PATH`.
    pub fn shell_words(&self) -> String {
        let program = absolute(&self.program);
        std::iter::once(program.into_os_string())
            .chain(self.leading_args.iter().cloned())
            .map(|w| shell_quote(&w.to_string_lossy()))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

impl std::fmt::Display for BppoCommand {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.program.display())?;
        for a in &self.leading_args {
            write!(f, " {}", a.to_string_lossy())?;
        }
        Ok(())
    }
}

fn absolute(p: &Path) -> PathBuf {
    if p.components().count() > 1 || p.is_absolute() {
        // A path that names a directory: made absolute without resolving links (a venv's
        // `bin/python` must stay the venv's).
        std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
    } else {
        p.to_path_buf()
    }
}

/// `word` as one POSIX shell word.
pub fn shell_quote(word: &str) -> String {
    let plain = !word.is_empty()
        && word
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '/' | '.' | '_' | '-' | '+' | ':' | '=' | ','));
    if plain { word.to_string() } else { format!("'{}'", word.replace('\'', r"'\''")) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shell_words_quote_what_the_shell_would_split_or_expand() {
        let c = BppoCommand {
            program: PathBuf::from("/opt/my env/bin/python"),
            leading_args: vec!["-m".into(), "bppo".into(), "it's".into()],
        };
        assert_eq!(c.shell_words(), r"'/opt/my env/bin/python' -m bppo 'it'\''s'");
        assert_eq!(BppoCommand::executable("/usr/bin/bppo").shell_words(), "/usr/bin/bppo");
        let out = Command::new("sh").arg("-c").arg(format!("printf '%s|' {}", c.shell_words())).output().unwrap();
        assert_eq!(String::from_utf8_lossy(&out.stdout), "/opt/my env/bin/python|-m|bppo|it's|");
    }
}
