//! `bppo eval` and `bppo audit margins|common-states|gradients` end to end with the real binary on
//! small `bounded-reach` runs trained in the test: results are reproducible and independent of the
//! thread count, the margins regression check fails loudly on a tampered eval result, and bad input
//! exits 2 with one line naming the problem, writing nothing.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

const BPPO: &str = env!("CARGO_BIN_EXE_bppo");

fn bppo(args: &[&str]) -> Output {
    Command::new(BPPO).args(args).output().expect("running bppo")
}

fn bppo_threads(threads: usize, args: &[&str]) -> Output {
    Command::new(BPPO).env("RAYON_NUM_THREADS", threads.to_string()).args(args).output().expect("running bppo")
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "bppo failed ({:?}):\n{}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Exit 2 with exactly one stderr line `error: ...` containing every `needle`; returns that line.
fn bad_input(o: &Output, needles: &[&str]) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "expected exit 2, got {:?}; stderr:\n{err}", o.status);
    assert!(!err.contains("panicked"), "{err}");
    let line = err.trim_end();
    assert!(!line.contains('\n'), "expected one line, got:\n{err}");
    for n in needles {
        assert!(line.contains(n), "{line:?} should mention {n:?}");
    }
    line.to_string()
}

/// A 2048-step (one-iteration) bounded-reach run, 4 dimensions, 50-step episodes.
fn train(dir: &Path, condition: &str, seed: u64) -> PathBuf {
    let out = dir.join(format!("{condition}-{seed}"));
    ok(&bppo(&[
        "train",
        "--task",
        "bounded-reach",
        "--condition",
        condition,
        "--seed",
        &seed.to_string(),
        "--steps",
        "2048",
        "--quiet",
        "--set",
        "tensorboard=false",
        "--out",
        out.to_str().unwrap(),
        "--action-dim",
        "4",
        "--max-steps",
        "50",
    ]));
    out
}

fn read(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn eval_is_reproducible_and_margins_check_catches_a_tampered_eval() {
    let tmp = tempfile::tempdir().unwrap();
    let run = train(tmp.path(), "executed", 0);
    let (e1, e2) = (tmp.path().join("e1.json"), tmp.path().join("e2.json"));
    let table = ok(&bppo_threads(1, &["eval", s(&run), "--episodes", "4", "--json", s(&e1)]));
    assert!(table.contains("R_stoch") && table.contains("P11"), "{table}");
    ok(&bppo_threads(2, &["eval", s(&run), "--episodes", "4", "--json", s(&e2)]));
    // Same checkpoint, same settings: byte-identical result files, whatever the thread count.
    assert_eq!(std::fs::read(&e1).unwrap(), std::fs::read(&e2).unwrap());
    let e = read(&e1);
    assert_eq!(e["schema"], "bppo.eval/2");
    assert_eq!(e["protocol"], "canonical-v1");
    assert!(e["seed_convention"].as_str().unwrap().contains("episode i"));
    assert_eq!(e["checkpoint"]["sha256"].as_str().unwrap().len(), 64);
    assert_eq!(e["evaluator_revision"]["settings_hash"].as_str().unwrap().len(), 64);
    assert_eq!(e["geometry"]["n_states"], 200);
    assert_eq!(e["geometry"]["margins"][0]["margin"], 0.05);

    // The 5% row reproduces eval exactly, and the check says so.
    let m = tmp.path().join("m.json");
    let out = ok(&bppo(&["audit", "margins", s(&run), "--episodes", "4", "--eval-json", s(&e1), "--json", s(&m)]));
    assert!(out.contains("regression check against eval (tolerance 0.05 pp): ok"), "{out}");
    let mv = read(&m);
    for key in ["p11", "p10", "p01"] {
        assert_eq!(mv["geometry"]["margins"][2][key], e["geometry"]["margins"][0][key], "{key}");
    }

    // A tampered eval result: exit 1 (a check that ran and failed), loudly, and the result is still written.
    let mut t = e.clone();
    t["geometry"]["margins"][0]["p11"] = Value::from(e["geometry"]["margins"][0]["p11"].as_f64().unwrap() + 0.001);
    let tampered = tmp.path().join("tampered.json");
    std::fs::write(&tampered, serde_json::to_string(&t).unwrap()).unwrap();
    let m2 = tmp.path().join("m2.json");
    let o = bppo(&["audit", "margins", s(&run), "--episodes", "4", "--eval-json", s(&tampered), "--json", s(&m2)]);
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("FAILED"));
    assert!(String::from_utf8_lossy(&o.stderr).contains("REGRESSION"));
    assert_eq!(read(&m2)["regression"]["ok"], false);
    // An eval result of other settings is bad input, not a failed check.
    bad_input(&bppo(&["audit", "margins", s(&run), "--episodes", "3", "--eval-json", s(&e1)]), &["other settings"]);
}

#[test]
fn common_states_and_gradients_write_their_schemas() {
    let tmp = tempfile::tempdir().unwrap();
    let a = train(tmp.path(), "executed", 0);
    let b = train(tmp.path(), "latent", 1);
    let cs = tmp.path().join("cs.json");
    let out = ok(&bppo(&[
        "audit",
        "common-states",
        s(&a),
        s(&b),
        "--labels",
        "executed,latent",
        "--episodes",
        "2",
        "--json",
        s(&cs),
    ]));
    assert!(out.contains("pool"), "{out}");
    let v = read(&cs);
    assert_eq!(v["schema"], "bppo.common_states/1");
    assert_eq!(v["donors"], serde_json::json!(["executed", "latent", "pool"]));
    assert_eq!(v["p10"].as_array().unwrap().len(), 3);
    assert_eq!(v["p10"][0].as_array().unwrap().len(), 2);
    assert_eq!(v["checkpoints"].as_array().unwrap().len(), 2);

    let g = tmp.path().join("g.json");
    let out = ok(&bppo(&["audit", "gradients", s(&b), "--buffers", "3", "--json", s(&g)]));
    assert!(out.contains("undefined"), "latent entropy's mean-gradient cosine should print as undefined:\n{out}");
    let v = read(&g);
    assert_eq!(v["schema"], "bppo.gradients/2");
    assert!(v["mu"]["entropy"]["cosine"].is_null());
    assert!(v["mu"]["penalty"].is_null());
    assert_eq!(v["fingerprints"].as_array().unwrap().len(), 3);
    let g2 = tmp.path().join("g2.json");
    ok(&bppo(&["audit", "gradients", s(&a), "--buffers", "3", "--json", s(&g2)]));
    assert!(read(&g2)["mu"]["entropy"]["cosine"]["mean"].as_f64().unwrap() > 0.0);
}

#[test]
fn bad_input_exits_2_with_one_line_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let run = train(tmp.path(), "executed", 0);
    let missing = tmp.path().join("no-such-run");
    bad_input(&bppo(&["eval", s(&missing)]), &["no-such-run", "does not exist"]);
    bad_input(&bppo(&["audit", "margins", s(&missing)]), &["no-such-run"]);
    bad_input(&bppo(&["audit", "gradients", s(&missing)]), &["no-such-run"]);
    bad_input(&bppo(&["audit", "common-states", s(&run), s(&missing)]), &["no-such-run"]);
    // A directory that is not a run.
    bad_input(&bppo(&["eval", s(tmp.path())]), &["not a bppo run directory"]);

    // A step that does not exist: the error lists the steps there are.
    bad_input(&bppo(&["eval", s(&run), "--checkpoint", "999"]), &["no checkpoint at step 999", "2048"]);

    // --episodes 0, --buffers 1.
    bad_input(&bppo(&["eval", s(&run), "--episodes", "0"]), &["--episodes 0"]);
    bad_input(&bppo(&["audit", "margins", s(&run), "--episodes", "0"]), &["--episodes 0"]);
    bad_input(&bppo(&["audit", "common-states", s(&run), s(&run), "--episodes", "0"]), &["--episodes 0"]);
    bad_input(&bppo(&["audit", "gradients", s(&run), "--buffers", "1"]), &["--buffers 1"]);
    bad_input(&bppo(&["audit", "margins", s(&run), "--eval-json", s(&missing)]), &["no-such-run"]);
    std::fs::write(tmp.path().join("junk.json"), "{ not json").unwrap();
    bad_input(
        &bppo(&["audit", "margins", s(&run), "--eval-json", s(&tmp.path().join("junk.json"))]),
        &["junk.json", "not valid JSON"],
    );
    // Common states needs two runs and one label per run.
    let o = bppo(&["audit", "common-states", s(&run)]);
    assert_eq!(o.status.code(), Some(2));
    bad_input(
        &bppo(&["audit", "common-states", s(&run), s(&run), "--labels", "a,b,c", "--episodes", "1"]),
        &["3 labels for 2 runs"],
    );

    // An existing --json is never overwritten without --force.
    let out = tmp.path().join("keep.json");
    std::fs::write(&out, "precious").unwrap();
    for args in [
        vec!["eval", s(&run), "--episodes", "1", "--json", s(&out)],
        vec!["audit", "margins", s(&run), "--episodes", "1", "--json", s(&out)],
        vec!["audit", "common-states", s(&run), s(&run), "--episodes", "1", "--json", s(&out)],
        vec!["audit", "gradients", s(&run), "--buffers", "2", "--json", s(&out)],
    ] {
        bad_input(&bppo(&args), &["keep.json", "already exists", "--force"]);
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "precious");
    }
    ok(&bppo(&["eval", s(&run), "--episodes", "1", "--json", s(&out), "--force"]));
    assert_eq!(read(&out)["schema"], "bppo.eval/2");

    // A corrupted checkpoint: the SHA-256 mismatch is named, with the file.
    let ck = std::fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .unwrap();
    let mut bytes = std::fs::read(&ck).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x55;
    std::fs::write(&ck, &bytes).unwrap();
    let line = bad_input(
        &bppo(&["eval", s(&run), "--episodes", "1"]),
        &["SHA-256", "corrupt", ck.file_name().unwrap().to_str().unwrap()],
    );
    assert!(line.contains("checkpoints.sha256"), "{line}");
    bad_input(&bppo(&["audit", "gradients", s(&run), "--buffers", "2"]), &["SHA-256"]);
}
