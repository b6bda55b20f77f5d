//! Executor semantics with a stand-in for the `bppo` binary (a shell script that writes the files
//! each command declares). The real binary end to end is tested in `crates/bppo/tests/study_cli.rs`.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

use study::StudyDir;
use study::exec::JobState;
use study::spec::StudySpec;

const SPEC: &str = r#"
name = "tiny"
task = { name = "bounded-reach" }
preset = "cleanrl-dog"
seeds = [0, 1]
steps = 4096
checkpoints = [2048, 4096]
evaluate_at = [4096]
[[conditions]]
label = "latent"
condition = "latent"
[[conditions]]
label = "executed"
condition = "executed"
[analyses]
episodes = 2
margins = true
common_states = true
gradient_buffers = 2
"#;

/// Appends its arguments to `$FAKE_LOG`, then writes what the command would write. Fails when an
/// argument contains `$FAKE_FAIL`.
const FAKE: &str = r#"#!/bin/bash
set -eu
echo "$*" >> "$FAKE_LOG"
out=""; json=""; prev=""
for a in "$@"; do
  case "$prev" in --out|--resume) out="$a";; --json) json="$a";; esac
  prev="$a"
done
# A failing training run has already created its run directory, as a killed trainer would.
if [ "$1" = train ]; then mkdir -p "$out"; echo 'condition = "x"' > "$out/config.toml"; fi
if [ -n "${FAKE_FAIL:-}" ] && [[ "$*" == *"$FAKE_FAIL"* ]]; then echo "forced failure" >&2; exit 3; fi
if [ "$1" = train ]; then
  printf 'global_step,mean_log_std\n50,-0.1\n100,-0.2\n' > "$out/metrics.csv"
elif [ "$1" = eval ]; then
  mkdir -p "$(dirname "$json")"; cp "$FAKE_RESULTS/eval.json" "$json"
elif [ "$2" = margins ]; then
  mkdir -p "$(dirname "$json")"; cp "$FAKE_RESULTS/margins.json" "$json"
elif [ "$2" = gradients ]; then
  mkdir -p "$(dirname "$json")"; cp "$FAKE_RESULTS/gradients.json" "$json"
elif [ "$2" = common-states ]; then
  mkdir -p "$(dirname "$json")"; cp "$FAKE_RESULTS/common-states.json" "$json"
else
  mkdir -p "$(dirname "$json")"
  echo '{"schema":"fake","geometry":{"p11":0.5,"p10":0.4,"p01":0.1,"p00":0.0,"mean_log_std":-0.2},"stochastic":{"return_mean":1.0}}' > "$json"
fi
"#;

/// Minimal but complete `bppo eval` and `bppo audit margins` results (P11 50%, P10 40%).
fn write_fake_results(dir: &std::path::Path) {
    let header = r#""protocol":"canonical-v1","seed_convention":"fake","evaluator_revision":{"code":"fake","settings_hash":"0"},"settings":{},"checkpoint":{"run_dir":"r","step":1,"path":"p","sha256":"0"},"run":{"condition":"latent","head":"tanh","seed":0,"task":{"name":"bounded-reach"},"preset":"quick"},"episodes":1"#;
    let cells = r#""p11":0.5,"p10":0.4,"p01":0.1,"p00":0.0,"interaction":0.0"#;
    let means = r#""mean_abs_mu":0.1,"abs_mu_quantiles":{"p90":0.2,"p95":0.3,"p99":0.4},"mean_log_std":-0.2,"frac_mu_outside":0.0,"outside_box":[-1.0,1.0]"#;
    let temporal =
        r#""temporal":{"flip_rate_hz":0.0,"mean_dwell_s":null,"mean_abs_diff":0.0,"flips":0,"transitions":0}"#;
    let returns = r#""return_mean":1.0,"return_sd":0.0,"returns":[1.0],"lengths":[10],"unstable_episodes":0"#;
    let eval = format!(
        r#"{{"schema":"bppo.eval/2",{header},"control_dt":0.01,"stochastic":{{{returns},"near_boundary_realized":0.5,{temporal},"latent_clip":null,"beta_edge_clamps":0}},"deterministic":{{{returns},"near_boundary":0.5,{temporal}}},"geometry":{{"n_states":10,"action_dim":1,"margins":[{{"margin":0.05,{cells}}}],{means}}},"beta_log_dispersion":null}}"#
    );
    let rows: Vec<String> =
        ["0.01", "0.025", "0.05", "0.1"].iter().map(|m| format!(r#"{{"margin":{m},{cells}}}"#)).collect();
    let margins = format!(
        r#"{{"schema":"bppo.margins/2",{header},"n_states":10,"margins":[0.01,0.025,0.05,0.1],"realized":[0.5,0.5,0.5,0.5],"geometry":{{"n_states":10,"action_dim":1,"margins":[{}],{means}}},"regression":null}}"#,
        rows.join(",")
    );
    let ci = r#"{"mean":0.001,"sd":0.0001,"n":3,"ci95":[0.0009,0.0011]}"#;
    let part = format!(
        r#"{{"dot_mu":{ci},"dot_mu_summed":{ci},"cosine":{ci},"inward_fraction":0.9,"per_buffer_dot_mu":[0.001],"per_buffer_dot_mu_summed":[0.001]}}"#
    );
    let gradients = format!(
        r#"{{"schema":"bppo.gradients/2",{header},"buffers":3,"fingerprints":["a","b","c"],"mu":{{"surrogate":{part},"entropy":{part},"penalty":null}},"log_std":{{"surrogate":{ci},"entropy":{ci},"penalty":null,"net":{ci}}}}}"#
    );
    let (ck, run) = (
        r#"{"run_dir":"r","step":1,"path":"p","sha256":"0"}"#,
        r#"{"condition":"latent","head":"tanh","seed":0,"task":{"name":"bounded-reach"},"preset":"quick"}"#,
    );
    let common = format!(
        r#"{{"schema":"bppo.common_states/1","protocol":"canonical-v1","seed_convention":"fake","evaluator_revision":{{"code":"fake","settings_hash":"0"}},"settings":{{}},"checkpoints":[{ck},{ck}],"runs":[{run},{run}],"episodes_per_donor":2,"policies":["latent","executed"],"donors":["latent","executed","pool"],"p10":[[0.4,0.3],[0.4,0.3],[0.4,0.3]],"p11":[[0.5,0.4],[0.5,0.4],[0.5,0.4]],"n_states":[10,10,20]}}"#
    );
    // All parse as the typed results the report reads.
    serde_json::from_str::<eval::results::EvalResult>(&eval).unwrap();
    serde_json::from_str::<eval::results::MarginsResult>(&margins).unwrap();
    serde_json::from_str::<eval::results::GradientsResult>(&gradients).unwrap();
    serde_json::from_str::<eval::results::CommonStatesResult>(&common).unwrap();
    std::fs::write(dir.join("gradients.json"), gradients).unwrap();
    std::fs::write(dir.join("common-states.json"), common).unwrap();
    std::fs::write(dir.join("eval.json"), eval).unwrap();
    std::fs::write(dir.join("margins.json"), margins).unwrap();
}

fn setup() -> (tempfile::TempDir, study::BppoCommand, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    write_fake_results(tmp.path());
    // SAFETY: the tests of this file hold `ENV` while they run (see above).
    unsafe { std::env::set_var("FAKE_RESULTS", tmp.path()) };
    let fake = tmp.path().join("fake-bppo");
    std::fs::write(&fake, FAKE).unwrap();
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let log = tmp.path().join("calls.log");
    (tmp, study::BppoCommand::executable(fake), log)
}

fn calls(log: &Path) -> Vec<String> {
    std::fs::read_to_string(log).unwrap_or_default().lines().map(String::from).collect()
}

// The stand-in reads FAKE_LOG / FAKE_FAIL from the environment; tests in this file run one at a
// time through this lock because the environment is process-wide.
static ENV: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn runs_everything_once_then_nothing() {
    let _g = ENV.lock().unwrap_or_else(|e| e.into_inner());
    let (tmp, fake, log) = setup();
    unsafe { std::env::set_var("FAKE_LOG", &log) };
    unsafe { std::env::remove_var("FAKE_FAIL") };
    let spec = StudySpec::parse(SPEC, "test").unwrap();
    let dir = tmp.path().join("study");
    let study = StudyDir::create_or_open(&dir, &spec).unwrap();
    study.run_local(&fake, 2, |_| {}).unwrap();
    let n = calls(&log).len();
    // 4 trainings, 4 evals, 4 margins, 4 gradients, 2 common-state audits.
    assert_eq!(n, 18, "{:?}", calls(&log));
    assert!(study.states().unwrap().values().all(|s| *s == JobState::Done));
    // A second run does no work.
    let study = StudyDir::create_or_open(&dir, &spec).unwrap();
    study.run_local(&fake, 2, |_| {}).unwrap();
    assert_eq!(calls(&log).len(), n);
    // The report is built from these results and names no problems.
    let rep = study::report::build_report(&study).unwrap();
    assert!(rep.problems.is_empty(), "{:?}", rep.problems);
    assert!(rep.markdown.contains("50.00"), "P11 of the fake results should appear: {}", rep.markdown);
    assert!(dir.join("report/index.html").exists());
    assert!(dir.join("report/figures/four-cells.png").exists());
    study::manifest::write_manifest(&study, &rep).unwrap();
}

#[test]
fn failures_block_dependents_and_resume_retrains_with_resume_flag() {
    let _g = ENV.lock().unwrap_or_else(|e| e.into_inner());
    let (tmp, fake, log) = setup();
    unsafe { std::env::set_var("FAKE_LOG", &log) };
    unsafe { std::env::set_var("FAKE_FAIL", "executed-s1") };
    let spec = StudySpec::parse(SPEC, "test").unwrap();
    let dir = tmp.path().join("study");
    let study = StudyDir::create_or_open(&dir, &spec).unwrap();
    let err = study.run_local(&fake, 1, |_| {}).unwrap_err();
    let msg = format!("{err:#}");
    assert!(msg.contains("train-executed-s1"), "{msg}");
    assert!(msg.contains("skipped"), "dependents of the failed run are skipped: {msg}");
    // The failed run's dependents never started.
    assert!(!calls(&log).iter().any(|c| c.contains("eval") && c.contains("executed-s1")));
    // Fix the cause and rerun: only the unfinished jobs run, and training resumes its run dir
    // (the failed attempt created it).
    unsafe { std::env::remove_var("FAKE_FAIL") };
    let before = calls(&log).len();
    study.run_local(&fake, 1, |_| {}).unwrap();
    let after: Vec<String> = calls(&log)[before..].to_vec();
    assert!(after.iter().any(|c| c.starts_with("train --quiet --resume") && c.contains("executed-s1")), "{after:?}");
    assert!(!after.iter().any(|c| c.contains("latent-s0") && c.starts_with("train")), "{after:?}");
}

#[test]
fn corrupt_and_unrecorded_files_are_named_not_used() {
    let _g = ENV.lock().unwrap_or_else(|e| e.into_inner());
    let (tmp, fake, log) = setup();
    unsafe { std::env::set_var("FAKE_LOG", &log) };
    unsafe { std::env::remove_var("FAKE_FAIL") };
    let spec = StudySpec::parse(SPEC, "test").unwrap();
    let dir = tmp.path().join("study");
    let study = StudyDir::create_or_open(&dir, &spec).unwrap();
    study.run_local(&fake, 2, |_| {}).unwrap();
    // Corrupt a checkpoint-like file of one run and truncate one result.
    std::fs::write(dir.join("runs/latent-s0/config.toml"), "tampered").unwrap();
    std::fs::remove_file(dir.join("jobs/eval-executed-s1-4096.done.json")).unwrap();
    std::fs::write(dir.join("results/eval/executed-s1-4096.json"), "{\"half\": ").unwrap();
    let st = study::status::status(&study).unwrap();
    let text = st.problems.join("\n");
    assert!(text.contains("runs/latent-s0/config.toml"), "{text}");
    assert!(text.contains("results/eval/executed-s1-4096.json"), "{text}");
    let rep = study::report::build_report(&study).unwrap();
    let text = rep.problems.join("\n");
    assert!(text.contains("runs/latent-s0/config.toml"), "{text}");
    assert!(text.contains("executed-s1-4096.json"), "{text}");
    // The executor refuses to build on a corrupt run.
    let err = study.run_local(&fake, 1, |_| {}).unwrap_err();
    assert!(format!("{err:#}").contains("train-latent-s0"), "{err:#}");
}

#[test]
fn second_runner_is_locked_out_and_other_spec_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = StudySpec::parse(SPEC, "test").unwrap();
    let dir = tmp.path().join("study");
    let study = StudyDir::create_or_open(&dir, &spec).unwrap();
    let _held = study.lock().unwrap();
    let other = StudyDir::open(&dir).unwrap();
    let err = other.lock().err().expect("second lock must fail");
    assert!(format!("{err:#}").contains("in use"), "{err:#}");
    let mut changed = spec.clone();
    changed.steps = 6144;
    changed.checkpoints = vec![6144];
    changed.evaluate_at = vec![6144];
    let err = StudyDir::create_or_open(&dir, &changed).err().expect("different spec must be refused");
    assert!(format!("{err:#}").contains("different spec"), "{err:#}");
    // A non-empty directory that is not a study is refused too.
    let junk = tmp.path().join("junk");
    std::fs::create_dir_all(&junk).unwrap();
    std::fs::write(junk.join("keep.txt"), "precious").unwrap();
    assert!(StudyDir::create_or_open(&junk, &spec).is_err());
    assert_eq!(std::fs::read_to_string(junk.join("keep.txt")).unwrap(), "precious");
}

/// `study status` names a training run that a live trainer holds (pid, host), its progress, rate
/// and ETA, the study's totals, and a runner lock whose holder is gone as stale.
#[test]
fn status_shows_running_trainings_and_stale_runner_locks() {
    let spec = StudySpec::parse(SPEC, "test").unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("study");
    let study = StudyDir::create_or_open(&dir, &spec).unwrap();
    let run = dir.join("runs/latent-s0");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("metrics.csv"), "iteration,global_step,sps\n1,1024,512.0\n2,2048,512.0\n").unwrap();
    let held = artifacts::DirLock::acquire(&run).unwrap();
    // A runner lock file left by a process that no longer holds it.
    std::fs::write(dir.join(".lock"), "pid 999999999 on nowhere\n").unwrap();
    let rep = study::status::status(&study).unwrap();
    let t = &rep.table;
    let me = artifacts::DirLock::this_process();
    assert!(t.contains(&format!("running ({me}): step 2048 of 4096, 512 steps/s, ETA 0h00m04s")), "{t}");
    assert!(t.contains("stale lock of a runner that is no longer running: pid 999999999 on nowhere"), "{t}");
    assert!(t.contains("training: 2048 of 16384 steps (12.5%), 512 steps/s in 1 running run(s), ETA 0h00m28s"), "{t}");
    assert_eq!(rep.running.len(), 1);
    drop(held);
    let t = study::status::status(&study).unwrap().table;
    assert!(t.contains("ready (will resume)") && !t.contains("running ("), "{t}");
}
