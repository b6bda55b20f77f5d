//! gSDE against Stable-Baselines3's own `StateDependentNoiseDistribution`
//! (`tools/sb3_gsde_reference.py`, float64): for fixed features, means, parameter matrix and
//! exploration matrix, every combination of `full_std` and `use_expln` gives the same standard
//! deviations, sampled actions, log-probabilities, entropies, and gradients of the log-probability
//! and of the entropy with respect to the parameter matrix (SB3's by autograd; bppo's through the
//! head's log sigma gradient and `Gsde::backward`).

mod common;

use common::{floats, python};
use std::path::Path;
use std::process::Command;

use geometry::maps::SquashMap;
use ppo::gsde::Gsde;
use ppo::head::{ActionHead, HeadKind};
use ppo::objective::EntropyTerm;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::{Value, json};

fn close(what: &str, got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (i, (a, b)) in got.iter().zip(want).enumerate() {
        assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{what}[{i}]: bppo {a} vs SB3 {b}");
    }
}

#[test]
fn gsde_equals_stable_baselines3() {
    let (l, d, n) = (6, 3, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut n01 = || -> f64 { StandardNormal.sample(&mut rng) };
    let mut cases = Vec::new();
    let mut ours = Vec::new();
    for (full_std, use_expln) in [(true, false), (false, false), (true, true), (false, true)] {
        let g = Gsde { features: l, action_dim: d, full_std, use_expln, sample_freq: -1 };
        let p: Vec<f64> = (0..g.num_params()).map(|_| 0.6 * n01()).collect();
        let phi: Vec<f64> = (0..n * l).map(|_| n01().tanh()).collect();
        let mu: Vec<f64> = (0..n * d).map(|_| n01()).collect();
        let e: Vec<f64> = (0..l * d).map(|_| 0.7 * n01()).collect();
        cases.push(json!({
            "features": l, "action_dim": d, "full_std": full_std, "use_expln": use_expln,
            "log_std": p, "phi": phi, "mu": mu, "exploration": e,
        }));

        let head = ActionHead::new(HeadKind::Tanh, SquashMap::Tanh11, vec![-1.0; d], vec![1.0; d], None)
            .unwrap()
            .with_gsde(Some(g))
            .unwrap();
        let (mut std, mut actions, mut logps, mut ents) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut g_logp, mut g_ent) = (vec![0.0; p.len()], vec![0.0; p.len()]);
        for s in 0..n {
            let f = &phi[s * l..(s + 1) * l];
            let mut ls = vec![0.0; d];
            g.log_std(f, &p, &mut ls);
            std.extend(ls.iter().map(|x| x.exp()));
            let row: Vec<f64> = mu[s * d..(s + 1) * d].iter().chain(&ls).copied().collect();
            let mut u = vec![0.0; d];
            let sampled_logp = g.sample(f, &e, &row[..d], &ls, &mut u);
            let (mut d_out, mut d_ls) = (vec![0.0; 2 * d], vec![0.0; d]);
            let logp = head.log_prob_grad(&row, &p, &u, &mut d_out, &mut d_ls).unwrap();
            assert!((logp - sampled_logp).abs() < 1e-12, "the rollout's log-density is the loss's");
            g.backward(f, &p, &d_ls, &mut g_logp);
            let h = head.entropy_grad(EntropyTerm::Latent, &row, &p, &[], false, &mut d_out, &mut d_ls).unwrap();
            g.backward(f, &p, &d_ls, &mut g_ent);
            actions.extend(u);
            logps.push(logp);
            ents.push(h);
        }
        ours.push((std, actions, logps, ents, g_logp, g_ent));
    }

    let dir = tempfile::tempdir().unwrap();
    let (input, output) = (dir.path().join("in.json"), dir.path().join("out.json"));
    std::fs::write(&input, serde_json::to_string(&cases).unwrap()).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/sb3_gsde_reference.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(&input)
        .arg(&output)
        .env("OMP_NUM_THREADS", "1")
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", python().display()));
    assert!(out.status.success(), "sb3_gsde_reference.py failed: {}", String::from_utf8_lossy(&out.stderr));
    let sb3: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&output).unwrap()).unwrap();
    for (k, (mine, theirs)) in ours.iter().zip(&sb3).enumerate() {
        let c = &cases[k];
        let name = format!("full_std={} use_expln={}", c["full_std"], c["use_expln"]);
        close(&format!("{name} std"), &mine.0, &floats(&theirs["std"]));
        close(&format!("{name} actions"), &mine.1, &floats(&theirs["actions"]));
        close(&format!("{name} log_prob"), &mine.2, &floats(&theirs["log_prob"]));
        close(&format!("{name} entropy"), &mine.3, &floats(&theirs["entropy"]));
        close(&format!("{name} d log_prob / d log_std"), &mine.4, &floats(&theirs["grad_log_prob"]));
        close(&format!("{name} d entropy / d log_std"), &mine.5, &floats(&theirs["grad_entropy"]));
    }
}
