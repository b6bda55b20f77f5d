//! Refactoring guard: a fixed set of small runs (every condition and head on bounded-reach, one
//! Dog-Stand and one MyoLeg run), their evaluations, audits and the geometry CLI, reduced to SHA-256
//! fingerprints and compared with `tests/data/behaviour-fingerprints.txt`.
//!
//! Everything that must not change when code is reorganised is hashed: checkpoint tensors and
//! metadata, metrics rows, result JSON. What legitimately differs between two builds of the same
//! behaviour is removed first: the code revision (git HEAD), file hashes that depend on it, wall-clock
//! columns, and the temporary directory's path.
//!
//! A deliberate change of behaviour regenerates the file with `BPPO_BLESS=1 cargo test -p bppo --test
//! behaviour_fingerprint`; the diff of the fingerprint file then shows exactly which outputs changed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use ndarray::{Array1, Array2};
use ndarray_npy::write_npy;
use serde_json::Value;
use sha2::{Digest, Sha256};

const BIN: &str = env!("CARGO_BIN_EXE_bppo");
const FINGERPRINTS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/behaviour-fingerprints.txt");

fn bppo(args: &[String]) -> String {
    let out = Command::new(BIN).args(args).output().expect("run bppo");
    assert!(
        out.status.success(),
        "bppo {} failed ({}):\n{}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn strs(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

fn sha(bytes: &[u8]) -> String {
    hex_encode(&Sha256::digest(bytes))
}

fn hex_encode(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Keys whose values depend on the build or on where the test runs, not on behaviour.
const VOLATILE_KEYS: [&str; 6] = ["code", "code_revision", "sha256", "run_dir", "path", "checkpoint_sha256"];

fn scrub(v: &mut Value, root: &str) {
    match v {
        Value::Object(m) => {
            for k in VOLATILE_KEYS {
                m.remove(k);
            }
            for x in m.values_mut() {
                scrub(x, root);
            }
        }
        Value::Array(a) => a.iter_mut().for_each(|x| scrub(x, root)),
        Value::String(s) if s.contains(root) => *s = s.replace(root, "<tmp>"),
        _ => {}
    }
}

fn json_fingerprint(text: &str, root: &str) -> String {
    let mut v: Value = serde_json::from_str(text).expect("result is JSON");
    scrub(&mut v, root);
    sha(serde_json::to_string(&v).unwrap().as_bytes())
}

/// A safetensors file: every tensor's name, dtype, shape and bytes, and the metadata without the
/// code revision.
fn checkpoint_fingerprint(path: &Path, root: &str) -> String {
    let bytes = std::fs::read(path).unwrap();
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: Value = serde_json::from_slice(&bytes[8..8 + header_len]).unwrap();
    let data = &bytes[8 + header_len..];
    let mut h = Sha256::new();
    if let Some(meta) = header.as_object_mut().and_then(|m| m.remove("__metadata__")) {
        let mut meta: BTreeMap<String, String> = serde_json::from_value(meta).unwrap();
        for (_, v) in meta.iter_mut() {
            if let Ok(mut j) = serde_json::from_str::<Value>(v)
                && j.is_object()
            {
                scrub(&mut j, root);
                *v = serde_json::to_string(&j).unwrap();
            }
        }
        h.update(serde_json::to_vec(&meta).unwrap());
    }
    let tensors: BTreeMap<String, Value> = serde_json::from_value(header).unwrap();
    for (name, t) in &tensors {
        let off = t["data_offsets"].as_array().unwrap();
        let (a, b) = (off[0].as_u64().unwrap() as usize, off[1].as_u64().unwrap() as usize);
        h.update(name.as_bytes());
        h.update(t["dtype"].as_str().unwrap().as_bytes());
        h.update(t["shape"].to_string().as_bytes());
        h.update(&data[a..b]);
    }
    hex_encode(&h.finalize())
}

/// metrics.csv without the wall-clock `sps` column (the last one).
fn metrics_fingerprint(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    let rows: Vec<&str> = text.lines().map(|l| l.rsplit_once(',').map(|(a, _)| a).unwrap_or(l)).collect();
    sha(rows.join("\n").as_bytes())
}

struct Runs {
    root: PathBuf,
    prints: BTreeMap<String, String>,
}

impl Runs {
    fn root_str(&self) -> String {
        self.root.display().to_string()
    }

    fn record_run(&mut self, name: &str) {
        let dir = self.root.join(name);
        let root = self.root_str();
        let mut cps: Vec<PathBuf> = std::fs::read_dir(dir.join("checkpoints"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
            .collect();
        cps.sort();
        for p in cps {
            let key = format!("{name}/{}", p.file_name().unwrap().to_string_lossy());
            self.prints.insert(key, checkpoint_fingerprint(&p, &root));
        }
        self.prints.insert(
            format!("{name}/resume.safetensors"),
            checkpoint_fingerprint(&dir.join("resume.safetensors"), &root),
        );
        self.prints.insert(format!("{name}/metrics.csv"), metrics_fingerprint(&dir.join("metrics.csv")));
        let config = std::fs::read(dir.join("config.toml")).unwrap();
        self.prints.insert(format!("{name}/config.toml"), sha(&config));
    }

    fn record_json(&mut self, key: &str, file: &Path) {
        let text = std::fs::read_to_string(file).unwrap();
        let fp = json_fingerprint(&text, &self.root_str());
        self.prints.insert(key.to_string(), fp);
    }

    fn train(&mut self, name: &str, args: &[&str]) {
        let out = self.root.join(name);
        let mut a = strs(&["train", "--quiet", "--seed", "0", "--out"]);
        a.push(out.display().to_string());
        a.extend(strs(args));
        bppo(&a);
        self.record_run(name);
    }

    /// `bppo eval`, `audit margins` (checked against that eval) and, for Gaussian heads, `audit gradients`.
    fn evaluate(&mut self, name: &str, episodes: &str, gradients: bool) {
        let run = self.root.join(name).display().to_string();
        let eval = self.root.join(format!("{name}.eval.json"));
        bppo(&[strs(&["eval", &run, "--episodes", episodes, "--json"]), vec![eval.display().to_string()]].concat());
        self.record_json(&format!("{name}/eval.json"), &eval);
        let margins = self.root.join(format!("{name}.margins.json"));
        bppo(
            &[
                strs(&["audit", "margins", &run, "--episodes", episodes, "--eval-json"]),
                vec![eval.display().to_string(), "--json".into(), margins.display().to_string()],
            ]
            .concat(),
        );
        self.record_json(&format!("{name}/margins.json"), &margins);
        if gradients {
            let grads = self.root.join(format!("{name}.gradients.json"));
            bppo(
                &[strs(&["audit", "gradients", &run, "--buffers", "2", "--json"]), vec![grads.display().to_string()]]
                    .concat(),
            );
            self.record_json(&format!("{name}/gradients.json"), &grads);
        }
    }
}

/// Small bounded-reach runs: 2 rollouts of 4 x 128 steps, checkpoints after each.
const REACH: [&str; 14] = [
    "--steps",
    "1024",
    "--set",
    "num_envs=4",
    "--set",
    "num_steps=128",
    "--set",
    "minibatch_size=128",
    "--set",
    "update_epochs=2",
    "--set",
    "checkpoint_every=512",
    "--action-dim",
    "3",
];

#[test]
fn behaviour_matches_the_recorded_fingerprints() {
    let tmp = tempfile::tempdir().unwrap();
    let mut runs = Runs { root: tmp.path().canonicalize().unwrap(), prints: BTreeMap::new() };

    let reach: [(&str, &str, &str, &[&str]); 10] = [
        ("reach-tanh-latent", "latent", "tanh", &[]),
        ("reach-tanh-none", "none", "tanh", &[]),
        ("reach-tanh-executed", "executed", "tanh", &[]),
        ("reach-tanh-executed-f64", "executed", "tanh", &["--precision", "f64"]),
        ("reach-tanh-tanh2", "tanh2-penalty", "tanh", &[]),
        ("reach-tanh-l2", "l2-penalty", "tanh", &[]),
        ("reach-clip-latent", "latent", "clip", &[]),
        ("reach-clip-l2", "l2-penalty", "clip", &[]),
        ("reach-beta-latent", "latent", "beta", &[]),
        ("reach-beta-executed", "executed", "beta", &[]),
    ];
    for (name, condition, head, extra) in reach {
        let mut args = vec!["--condition", condition, "--head", head];
        args.extend(extra);
        args.extend(REACH);
        runs.train(name, &args);
        runs.evaluate(name, "2", head != "beta");
    }
    let common = runs.root.join("common-states.json");
    let mut a = strs(&["audit", "common-states"]);
    for r in ["reach-tanh-latent", "reach-tanh-none", "reach-tanh-executed"] {
        a.push(runs.root.join(r).display().to_string());
    }
    a.extend(strs(&["--episodes", "2", "--json"]));
    a.push(common.display().to_string());
    bppo(&a);
    runs.record_json("common-states.json", &common);

    runs.train(
        "dog-executed",
        &[
            "--task",
            "dog-stand",
            "--preset",
            "cleanrl-dog",
            "--condition",
            "executed",
            "--steps",
            "1024",
            "--set",
            "num_steps=512",
            "--set",
            "update_epochs=1",
            "--set",
            "checkpoint_steps=[512]",
        ],
    );
    runs.evaluate("dog-executed", "1", true);

    runs.train(
        "myoleg-latent",
        &[
            "--task",
            "myoleg-walk",
            "--preset",
            "sb3-myoleg",
            "--condition",
            "latent",
            "--steps",
            "512",
            "--set",
            "num_envs=2",
            "--set",
            "num_steps=128",
            "--set",
            "minibatch_size=128",
            "--set",
            "update_epochs=1",
            "--set",
            "checkpoint_every=256",
            "--set",
            "network.actor_hidden=[32,32]",
            "--set",
            "network.critic_hidden=[32,32]",
        ],
    );

    // Geometry and entropy CLI on fixed arrays.
    let mu = Array2::from_shape_fn((64, 3), |(i, j)| ((i * 7 + j * 3) % 23) as f64 / 4.0 - 2.8);
    let ls = Array1::from(vec![-0.7, 0.1, -1.9]);
    write_npy(runs.root.join("mu.npy"), &mu).unwrap();
    write_npy(runs.root.join("ls.npy"), &ls).unwrap();
    let (mu_p, ls_p) = (runs.root.join("mu.npy").display().to_string(), runs.root.join("ls.npy").display().to_string());
    for (key, extra) in [
        ("geometry-tanh11", vec!["--map", "tanh11", "--margin", "0.01,0.05,0.1"]),
        ("geometry-tanh01-absolute", vec!["--map", "tanh01", "--absolute-margin", "0.05"]),
        ("geometry-clip11", vec!["--map", "clip11", "--margin", "0.025,0.05"]),
        ("geometry-clip01-absolute", vec!["--map", "clip01", "--absolute-margin", "0.1"]),
        ("entropy-tanh11", vec!["entropy", "--map", "tanh11"]),
    ] {
        let mut a = if extra[0] == "entropy" { strs(&extra) } else { [strs(&["geometry"]), strs(&extra)].concat() };
        a.extend([String::from("--mu"), mu_p.clone(), "--log-std".into(), ls_p.clone(), "--json".into()]);
        let out = bppo(&a);
        let fp = json_fingerprint(&out, &runs.root_str());
        runs.prints.insert(key.to_string(), fp);
    }

    let text: String = runs.prints.iter().map(|(k, v)| format!("{v}  {k}\n")).collect();
    if std::env::var_os("BPPO_BLESS").is_some() {
        std::fs::create_dir_all(Path::new(FINGERPRINTS).parent().unwrap()).unwrap();
        std::fs::write(FINGERPRINTS, &text).unwrap();
        return;
    }
    let want =
        std::fs::read_to_string(FINGERPRINTS).expect("tests/data/behaviour-fingerprints.txt (BPPO_BLESS=1 writes it)");
    let parse = |t: &str| -> BTreeMap<String, String> {
        t.lines().filter_map(|l| l.split_once("  ")).map(|(h, k)| (k.to_string(), h.to_string())).collect()
    };
    let (want, got) = (parse(&want), parse(&text));
    let mut diffs = Vec::new();
    for k in want.keys().chain(got.keys()).collect::<std::collections::BTreeSet<_>>() {
        match (want.get(k), got.get(k)) {
            (Some(a), Some(b)) if a == b => {}
            (a, b) => diffs.push(format!("{k}: recorded {a:?}, now {b:?}")),
        }
    }
    assert!(diffs.is_empty(), "{} outputs changed:\n{}", diffs.len(), diffs.join("\n"));
}
