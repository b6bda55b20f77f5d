//! `bppo study` end to end with the real binary on the built-in `bounded-reach` task: a study runs
//! to a report; SIGKILLed mid-study and restarted it finishes with the same results as an
//! uninterrupted run without retraining finished runs; damaged files are named by status/report.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

const BPPO: &str = env!("CARGO_BIN_EXE_bppo");

fn spec(steps: u64) -> String {
    format!(
        r#"
name = "tiny"
task = {{ name = "bounded-reach" }}
preset = "quick"
seeds = [0, 1]
steps = {steps}
checkpoints = [{half}, {steps}]
evaluate_at = [{half}, {steps}]
[[conditions]]
label = "latent"
condition = "latent"
[[conditions]]
label = "none"
condition = "none"
[[conditions]]
label = "executed"
condition = "executed"
[analyses]
episodes = 4
margins = true
common_states = true
common_state_episodes = 2
gradient_buffers = 3
"#,
        half = steps / 2
    )
}

fn write_spec(dir: &Path, steps: u64) -> PathBuf {
    let p = dir.join("tiny.toml");
    std::fs::write(&p, spec(steps)).unwrap();
    p
}

fn run(args: &[&str]) -> std::process::Output {
    Command::new(BPPO).args(args).env("RAYON_NUM_THREADS", "1").output().unwrap()
}

/// The numbers of a result file, without the paths that name its study directory.
fn numbers(path: &Path) -> Value {
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let obj = v.as_object_mut().unwrap();
    for k in ["checkpoint", "checkpoints"] {
        if let Some(c) = obj.get_mut(k) {
            strip_paths(c);
        }
    }
    v
}

fn strip_paths(v: &mut Value) {
    match v {
        Value::Object(m) => {
            m.remove("run_dir");
            m.remove("path");
        }
        Value::Array(a) => a.iter_mut().for_each(strip_paths),
        _ => {}
    }
}

fn results(dir: &Path) -> Vec<(String, Value)> {
    let mut out = Vec::new();
    for kind in ["eval", "margins", "gradients", "common-states"] {
        let d = dir.join("results").join(kind);
        // Outputs kept aside from incomplete attempts (`*.incomplete`) are not results.
        let mut files: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect();
        files.sort();
        for f in files {
            out.push((format!("{kind}/{}", f.file_name().unwrap().to_string_lossy()), numbers(&f)));
        }
    }
    out
}

#[test]
fn study_runs_to_a_report_and_status_is_clean() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = write_spec(tmp.path(), 4096);
    let dir = tmp.path().join("study");
    let out = run(&["study", "run", spec.to_str().unwrap(), "--dir", dir.to_str().unwrap(), "--jobs", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed = String::from_utf8_lossy(&out.stdout);
    assert!(printed.trim().ends_with("report/index.html"), "prints the report path: {printed}");
    let md = std::fs::read_to_string(dir.join("report/report.md")).unwrap();
    // The Dog-style five-condition table: the study's three rows filled; the penalty conditions it
    // does not have are left out.
    assert!(md.contains("| H(u) |") && md.contains("| H(a) |"), "{md}");
    let ha_row = md.lines().find(|l| l.starts_with("| H(a) |")).unwrap();
    assert!(!ha_row.contains("missing"), "{ha_row}");
    assert!(!md.contains("| Tanh² mean penalty |"), "{md}");
    // tab:hyperparams and tab:networks, read back from the runs: bounded-reach's 33-dimensional
    // observation and 16-dimensional action under the quick preset's 64-64 networks.
    assert!(md.contains("| Actor mean | 33 → 64 → 64 → 16, tanh hidden layers |"), "{md}");
    assert!(md.contains("| Trainable parameters | 13,793 |"), "{md}");
    assert!(md.contains("| Entropy coefficient | 0.001; none: 0 |"), "{md}");
    for f in ["four-cells", "log-std-training", "operating-regime", "temporal", "entropy-cosine", "p11-checkpoints"] {
        assert!(dir.join(format!("report/figures/{f}.png")).exists(), "{f}.png");
        assert!(dir.join(format!("report/figures/{f}.svg")).exists(), "{f}.svg");
    }
    let manifest: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap();
    let arts = manifest["artifacts"].as_array().unwrap();
    assert!(arts.iter().any(|a| a["name"] == "table:networks"), "the manifest lists tab:networks");
    let table = arts.iter().find(|a| a["name"] == "table:dog-five-condition").unwrap();
    let src = table["sources"].as_array().unwrap();
    assert_eq!(src.len(), 6, "3 conditions x 2 seeds at the final checkpoint");
    for s in src {
        assert_eq!(s["checkpoints"][0]["sha256"].as_str().unwrap().len(), 64);
        assert_eq!(s["protocol"], "canonical-v1");
    }
    let st = run(&["study", "status", dir.to_str().unwrap()]);
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stdout));
    // A runner killed between an analysis command's write and its done record leaves the output
    // without a record: the rerun keeps that file aside and recomputes the same numbers.
    let eval_json = dir.join("results/eval/latent-s0-4096.json");
    let first = std::fs::read(&eval_json).unwrap();
    std::fs::remove_file(dir.join("jobs/eval-latent-s0-4096.done.json")).unwrap();
    let out = run(&["study", "run", spec.to_str().unwrap(), "--dir", dir.to_str().unwrap(), "--jobs", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(std::fs::read(&eval_json).unwrap(), first);
    assert_eq!(std::fs::read(dir.join("results/eval/latent-s0-4096.json.incomplete")).unwrap(), first);
    // Corrupt one checkpoint: status and report name it.
    let ck = dir.join("runs/none-s1/checkpoints/step-000000004096.safetensors");
    let mut bytes = std::fs::read(&ck).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&ck, bytes).unwrap();
    let st = run(&["study", "status", dir.to_str().unwrap()]);
    assert_eq!(st.status.code(), Some(1));
    let text = String::from_utf8_lossy(&st.stdout);
    assert!(text.contains("runs/none-s1/checkpoints/step-000000004096.safetensors"), "{text}");
    let rep = run(&["study", "report", dir.to_str().unwrap()]);
    assert!(rep.status.success());
    let md = std::fs::read_to_string(dir.join("report/report.md")).unwrap();
    assert!(md.contains("runs/none-s1/checkpoints/step-000000004096.safetensors"), "report names the damaged file");
    // Bad input: an unknown spec name and a different spec for the same directory.
    let bad = run(&["study", "run", "no-such-study", "--dir", dir.to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("no-such-study"));
}

#[test]
fn sigkill_mid_study_then_rerun_matches_an_uninterrupted_study() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = write_spec(tmp.path(), 16384);
    let reference = tmp.path().join("reference");
    let out = run(&["study", "run", spec.to_str().unwrap(), "--dir", reference.to_str().unwrap(), "--jobs", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let dir = tmp.path().join("killed");
    // Kill at several moments: while training, and later while analyses run.
    for delay_ms in [700u64, 1500, 2500] {
        let mut child = Command::new(BPPO)
            .args(["study", "run", spec.to_str().unwrap(), "--dir", dir.to_str().unwrap(), "--jobs", "2"])
            .env("RAYON_NUM_THREADS", "1")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_millis(delay_ms) {
            if child.try_wait().unwrap().is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = child.kill(); // SIGKILL
        let _ = child.wait();
    }
    // Finished training runs are never retrained: remember their done records.
    let done_before: Vec<String> = std::fs::read_dir(dir.join("jobs"))
        .map(|rd| {
            rd.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with("train-"))
                .collect()
        })
        .unwrap_or_default();
    let stamps: Vec<(String, String)> =
        done_before.iter().map(|n| (n.clone(), std::fs::read_to_string(dir.join("jobs").join(n)).unwrap())).collect();
    let out = run(&["study", "run", spec.to_str().unwrap(), "--dir", dir.to_str().unwrap(), "--jobs", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for (n, text) in stamps {
        assert_eq!(std::fs::read_to_string(dir.join("jobs").join(&n)).unwrap(), text, "{n} was redone");
    }
    // Same checkpoints (bit for bit) and the same numbers.
    for run_name in ["latent-s0", "latent-s1", "none-s0", "none-s1", "executed-s0", "executed-s1"] {
        let a = std::fs::read_to_string(reference.join("runs").join(run_name).join("checkpoints.sha256")).unwrap();
        let b = std::fs::read_to_string(dir.join("runs").join(run_name).join("checkpoints.sha256")).unwrap();
        assert_eq!(a, b, "checkpoints of {run_name} differ after kill and resume");
    }
    let (ra, rb) = (results(&reference), results(&dir));
    let names = |r: &[(String, Value)]| r.iter().map(|x| x.0.clone()).collect::<Vec<_>>();
    assert_eq!(names(&ra), names(&rb), "the result files differ");
    for ((na, va), (nb, vb)) in ra.iter().zip(&rb) {
        assert_eq!(na, nb);
        assert_eq!(va, vb, "{na} differs");
    }
    // One combined tab:margins across two studies: both studies' margin rows, the other's result
    // files named by its directory in the manifest.
    let rep = run(&["study", "report", dir.to_str().unwrap(), "--with", reference.to_str().unwrap()]);
    assert!(rep.status.success(), "{}", String::from_utf8_lossy(&rep.stderr));
    let tex = std::fs::read_to_string(dir.join("report/tables/margins.tex")).unwrap();
    assert_eq!(tex.lines().filter(|l| l.starts_with("bounded-reach &")).count(), 8, "{tex}");
    let manifest = std::fs::read_to_string(dir.join("manifest.json")).unwrap();
    assert!(manifest.contains(&format!("{}/results/margins/", reference.display())), "{manifest}");
    let bad = run(&["study", "report", dir.to_str().unwrap(), "--with", tmp.path().join("nothing").to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(2));
}
