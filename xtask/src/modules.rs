//! The lint that no two top-level modules of a crate import each other, directly or through
//! others: every `crate::NAME` path in a module's files (comments and `#[cfg(test)]` code left
//! out) is an edge, and a cycle among a crate's modules is a finding.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Every crate's import cycles, as `crate: a -> b -> a` lines (empty: none).
pub fn import_cycles(root: &Path) -> Result<Vec<String>, String> {
    let mut findings = Vec::new();
    let crates = std::fs::read_dir(root.join("crates")).map_err(|e| format!("reading crates/: {e}"))?;
    let mut dirs: Vec<_> = crates.filter_map(|e| e.ok()).map(|e| e.path()).filter(|p| p.join("src").is_dir()).collect();
    dirs.push(root.join("xtask"));
    dirs.sort();
    for dir in dirs {
        let src = dir.join("src");
        let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        let mut files = Vec::new();
        collect(&src, &mut files)?;
        for file in files {
            let rel = file.strip_prefix(&src).expect("below src");
            let top = rel
                .components()
                .next()
                .expect("a file")
                .as_os_str()
                .to_string_lossy()
                .trim_end_matches(".rs")
                .to_string();
            if top == "lib" || top == "main" {
                continue;
            }
            let text = std::fs::read_to_string(&file).map_err(|e| format!("reading {}: {e}", file.display()))?;
            let code = text.split("#[cfg(test)]").next().unwrap_or("");
            let targets = edges.entry(top.clone()).or_default();
            for line in code.lines().map(|l| l.split("//").next().unwrap_or("")) {
                for (at, _) in line.match_indices("crate::") {
                    let name: String =
                        line[at + 7..].chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
                    if !name.is_empty() && name != top && name.chars().next().is_some_and(|c| c.is_ascii_lowercase()) {
                        targets.insert(name);
                    }
                }
            }
        }
        let name = dir.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
        for cycle in cycles(&edges) {
            findings.push(format!("{name}: {}", cycle.join(" -> ")));
        }
    }
    Ok(findings)
}

fn collect(dir: &Path, out: &mut Vec<std::path::PathBuf>) -> Result<(), String> {
    for entry in std::fs::read_dir(dir).map_err(|e| format!("reading {}: {e}", dir.display()))? {
        let path = entry.map_err(|e| e.to_string())?.path();
        if path.is_dir() {
            collect(&path, out)?;
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    Ok(())
}

/// One path around each cycle: for every module that reaches itself, the shortest way back.
fn cycles(edges: &BTreeMap<String, BTreeSet<String>>) -> BTreeSet<Vec<String>> {
    let mut found = BTreeSet::new();
    for start in edges.keys() {
        // Breadth-first from `start`, remembering each module's predecessor.
        let mut prev: BTreeMap<&str, &str> = BTreeMap::new();
        let mut queue = std::collections::VecDeque::from([start.as_str()]);
        while let Some(m) = queue.pop_front() {
            for next in edges.get(m).into_iter().flatten() {
                if next == start {
                    // Back from `m` to `start` along the predecessors: [m, .., start], reversed.
                    let mut body = vec![m.to_string()];
                    let mut at = m;
                    while at != start {
                        at = prev[at];
                        body.push(at.to_string());
                    }
                    body.reverse();
                    // The same cycle from its smallest module, so each is reported once.
                    let k = (0..body.len()).min_by_key(|&i| &body[i]).unwrap_or(0);
                    let mut canon: Vec<String> = body[k..].iter().chain(&body[..k]).cloned().collect();
                    canon.push(canon[0].clone());
                    found.insert(canon);
                    queue.clear();
                    break;
                }
                if edges.contains_key(next.as_str()) && !prev.contains_key(next.as_str()) {
                    prev.insert(next, m);
                    queue.push_back(next);
                }
            }
        }
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    fn graph(pairs: &[(&str, &str)]) -> BTreeMap<String, BTreeSet<String>> {
        let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (a, b) in pairs {
            g.entry(a.to_string()).or_default().insert(b.to_string());
            g.entry(b.to_string()).or_default();
        }
        g
    }

    #[test]
    fn cycles_are_found_once_and_chains_are_not_cycles() {
        assert!(cycles(&graph(&[("a", "b"), ("b", "c")])).is_empty());
        let found = cycles(&graph(&[("gemm", "real"), ("real", "mlp"), ("mlp", "gemm"), ("x", "gemm")]));
        assert_eq!(found.len(), 1, "{found:?}");
        assert_eq!(found.iter().next().unwrap(), &["gemm", "real", "mlp", "gemm"]);
        assert_eq!(cycles(&graph(&[("a", "b"), ("b", "a")])).len(), 1);
    }

    #[test]
    fn the_workspace_has_no_import_cycles() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
        let found = import_cycles(root).unwrap();
        assert!(found.is_empty(), "import cycles:\n{}", found.join("\n"));
    }
}
