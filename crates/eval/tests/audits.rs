//! The evaluator's and the audits' guarantees, on small `bounded-reach` runs trained inside the
//! test (a few hundred steps; well under a second each) and on policies constructed from them.

use std::path::Path;

use envs::{BuiltinFactory, TaskSpec};
use eval::FrozenRun;
use eval::canonical::{EvalSettings, evaluate};
use eval::collect::{Mode, Record, collect};
use eval::gradients::{audit_buffers, audit_loss_settings, buffer_parts, collect_buffer, entropy_eps, minibatch};
use eval::protocol::Stream;
use eval::results::to_json_value;
use ppo::checkpoint::CheckpointFile;
use ppo::config::{Precision, TrainConfig};
use ppo::loss::{LossGrads, LossStats, minibatch_loss};
use ppo::objective::Condition;

const ACTION_DIM: usize = 4;

/// A tiny bounded-reach run: 4 dimensions (2 bound), 50-step episodes, 2 x 64-step rollouts,
/// 4 iterations.
fn small_config(condition: Condition, seed: u64, precision: Precision) -> TrainConfig {
    let mut cfg = TrainConfig::quick();
    cfg.condition = condition;
    cfg.seed = seed;
    cfg.num_envs = 2;
    cfg.num_steps = 64;
    cfg.minibatch_size = 64;
    cfg.total_steps = 4 * 128;
    cfg.precision = precision;
    cfg.tensorboard = false;
    cfg.task = TaskSpec::new("bounded-reach").with("action-dim", ACTION_DIM).with("max-steps", 50);
    cfg
}

fn train_run(dir: &Path, cfg: &TrainConfig) -> FrozenRun {
    ppo::run_dir::create_run_dir(dir, cfg).unwrap();
    ppo::run_dir::train(cfg, &BuiltinFactory, dir, false, &mut |_| {}).unwrap();
    FrozenRun::open(dir, None).unwrap()
}

fn run(tmp: &Path, name: &str, condition: Condition, seed: u64) -> FrozenRun {
    train_run(&tmp.join(name), &small_config(condition, seed, Precision::F64))
}

/// The run's policy with the final actor bias set to `bias` (alternating sign per dimension), so
/// that the means sit far from 0: a constructed policy for `eq:hamean`.
fn with_pushed_means(mut r: FrozenRun, bias: f64) -> FrozenRun {
    let file = CheckpointFile::read(&r.path).unwrap();
    let mut p = file.policy::<f64>().unwrap();
    let n = p.actor.params.len();
    for (i, b) in p.actor.params[n - ACTION_DIM..].iter_mut().enumerate() {
        *b = if i % 2 == 0 { bias } else { -bias };
    }
    r.loaded.policy = Box::new(p);
    r
}

fn settings(episodes: usize) -> EvalSettings {
    EvalSettings { episodes, eval_seed: 7, margin: 0.05 }
}

fn bits(xs: &[f64]) -> Vec<u64> {
    xs.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn two_evaluations_of_one_checkpoint_are_identical() {
    let tmp = tempfile::tempdir().unwrap();
    let r = run(tmp.path(), "a", Condition::Executed, 0);
    let s = settings(6);
    let a = evaluate(&r, &BuiltinFactory, &s).unwrap();
    // A second, independently opened copy of the same checkpoint.
    let r2 = FrozenRun::open(&r.run_dir, Some(r.step)).unwrap();
    let b = evaluate(&r2, &BuiltinFactory, &s).unwrap();
    assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
    // And the visited states themselves, bit for bit, in both modes.
    for mode in [Mode::Stochastic, Mode::Deterministic] {
        let x = collect(r.policy(), &BuiltinFactory, r.task(), 7, Stream::Canonical, 6, mode, Record::ALL).unwrap();
        let y = collect(r2.policy(), &BuiltinFactory, r2.task(), 7, Stream::Canonical, 6, mode, Record::ALL).unwrap();
        assert_eq!(bits(&x.raw_obs()), bits(&y.raw_obs()));
        assert_eq!(bits(&x.actor_out()), bits(&y.actor_out()));
    }
    // Task instances reused across episodes (collect) give exactly what fresh ones do.
    let x =
        collect(r.policy(), &BuiltinFactory, r.task(), 7, Stream::Canonical, 6, Mode::Stochastic, Record::ALL).unwrap();
    for i in 0..6 {
        let fresh = eval::collect::run_episode(
            r.policy(),
            &BuiltinFactory,
            r.task(),
            7,
            Stream::Canonical,
            i as u64,
            Mode::Stochastic,
            Record::ALL,
        )
        .unwrap();
        assert_eq!(bits(&fresh.raw_obs), bits(&x.episodes[i].raw_obs), "episode {i}");
        assert_eq!(bits(&fresh.samples), bits(&x.episodes[i].samples), "episode {i}");
    }
    // The numbers are not trivially constant: the two modes differ and returns vary over episodes.
    assert_ne!(a.stochastic.returns.returns, a.deterministic.returns.returns);
    assert!(a.stochastic.returns.return_sd > 0.0);
    // Another evaluation seed gives other states.
    let c = evaluate(&r, &BuiltinFactory, &EvalSettings { eval_seed: 8, ..s }).unwrap();
    assert_ne!(a.stochastic.returns.returns, c.stochastic.returns.returns);
}

#[test]
fn episodes_side_by_side_are_the_episodes_one_at_a_time() {
    use eval::canonical::{Detail, evaluate_policy, evaluate_policy_side_by_side};
    use eval::collect::collect_side_by_side;
    let tmp = tempfile::tempdir().unwrap();
    // Pushed means: clipped and near-boundary actions in both modes.
    let r = with_pushed_means(run(tmp.path(), "a", Condition::Latent, 3), 1.5);
    let s = settings(5);
    let detail = Detail { sweep: vec![0.01, 0.05], per_dimension: true };
    let one = evaluate_policy(r.policy(), &BuiltinFactory, r.task(), &s, &detail).unwrap();
    let side = evaluate_policy_side_by_side(r.policy(), &BuiltinFactory, r.task(), &s, &detail).unwrap();
    assert_eq!(to_json_value(&one), to_json_value(&side));
    // Every array of every episode, against `collect`.
    let groups = [(Mode::Stochastic, Record::ALL), (Mode::Deterministic, Record::ALL)];
    let both = collect_side_by_side(r.policy(), &BuiltinFactory, r.task(), 7, Stream::Canonical, 5, &groups).unwrap();
    for (c, (mode, record)) in both.iter().zip(groups) {
        let alone = collect(r.policy(), &BuiltinFactory, r.task(), 7, Stream::Canonical, 5, mode, record).unwrap();
        assert_eq!(c.episodes.len(), 5);
        for (a, b) in c.episodes.iter().zip(&alone.episodes) {
            assert_eq!((a.len, a.ret.to_bits(), a.clip, a.unstable), (b.len, b.ret.to_bits(), b.clip, b.unstable));
            for (x, y) in
                [(&a.raw_obs, &b.raw_obs), (&a.actor_out, &b.actor_out), (&a.samples, &b.samples), (&a.y, &b.y)]
            {
                assert_eq!(bits(x), bits(y));
            }
        }
    }
    // The canonical result of the checkpoint is the policy's.
    let e = evaluate(&r, &BuiltinFactory, &s).unwrap();
    assert_eq!(to_json_value(&e.stochastic), to_json_value(&one.stochastic));
    assert_eq!(to_json_value(&e.geometry), to_json_value(&one.geometry));
}

#[test]
fn different_policies_see_the_same_resets_and_noise() {
    let tmp = tempfile::tempdir().unwrap();
    let a = run(tmp.path(), "a", Condition::Executed, 0);
    let b = run(tmp.path(), "b", Condition::Latent, 1);
    assert_ne!(a.sha256, b.sha256);
    let episodes = 5;
    let ca =
        collect(a.policy(), &BuiltinFactory, a.task(), 3, Stream::Canonical, episodes, Mode::Stochastic, Record::ALL)
            .unwrap();
    let cb =
        collect(b.policy(), &BuiltinFactory, b.task(), 3, Stream::Canonical, episodes, Mode::Stochastic, Record::ALL)
            .unwrap();
    let da = collect(
        a.policy(),
        &BuiltinFactory,
        a.task(),
        3,
        Stream::Canonical,
        episodes,
        Mode::Deterministic,
        Record::ALL,
    )
    .unwrap();
    let od = a.policy().obs_dim();
    let d = ACTION_DIM;
    let (sa, sb) = (a.policy().log_std().to_vec(), b.policy().log_std().to_vec());
    assert_ne!(sa, sb, "the two policies should differ in sigma too");
    let mut first_obs = Vec::new();
    for i in 0..episodes {
        let (ea, eb) = (&ca.episodes[i], &cb.episodes[i]);
        // Identical reset state, for both policies and for the deterministic episode i.
        assert_eq!(bits(&ea.raw_obs[..od]), bits(&eb.raw_obs[..od]), "episode {i}");
        assert_eq!(bits(&ea.raw_obs[..od]), bits(&da.episodes[i].raw_obs[..od]), "episode {i}");
        first_obs.push(bits(&ea.raw_obs[..od]));
        // The policies act differently...
        assert_ne!(bits(&ea.actor_out), bits(&eb.actor_out));
        // ...on the same standard-normal draws: eps = (u - mu) / sigma agrees at every step.
        let t = ea.len.min(eb.len);
        assert!(t > 10);
        for k in 0..t * d {
            let i_dim = k % d;
            let eps_a = (ea.samples[k] - ea.actor_out[k]) / sa[i_dim].exp();
            let eps_b = (eb.samples[k] - eb.actor_out[k]) / sb[i_dim].exp();
            let scale = 1.0
                + (ea.actor_out[k].abs() + ea.samples[k].abs()) / sa[i_dim].exp()
                + (eb.actor_out[k].abs() + eb.samples[k].abs()) / sb[i_dim].exp();
            assert!((eps_a - eps_b).abs() <= 1e-13 * scale, "episode {i} component {k}: eps {eps_a} vs {eps_b}");
        }
    }
    // Episodes differ from each other, and the donor stream is not the canonical one.
    first_obs.sort();
    first_obs.dedup();
    assert_eq!(first_obs.len(), episodes);
    let donor =
        collect(a.policy(), &BuiltinFactory, a.task(), 3, Stream::Donor, 1, Mode::Stochastic, Record::ALL).unwrap();
    assert_ne!(bits(&donor.episodes[0].raw_obs[..od]), bits(&ca.episodes[0].raw_obs[..od]));
}

#[test]
fn margins_five_percent_row_reproduces_eval_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let r = run(tmp.path(), "a", Condition::Executed, 0);
    let s = settings(4);
    let e = evaluate(&r, &BuiltinFactory, &s).unwrap();
    let m = eval::margins::audit(&r, &BuiltinFactory, &s, Some(&e)).unwrap();
    assert_eq!(m.margins, vec![0.01, 0.025, 0.05, 0.10]);
    let rows = &m.geometry.as_ref().unwrap().margins;
    let five = &rows[2].cells;
    let want = e.cells().unwrap();
    for (key, got, want) in [
        ("p11", five.p11, want.p11),
        ("p10", five.p10, want.p10),
        ("p01", five.p01, want.p01),
        ("p00", five.p00, want.p00),
    ] {
        assert_eq!(got.to_bits(), want.to_bits(), "{key}: margins {got} vs eval {want}");
    }
    assert_eq!(m.realized[2], e.stochastic.near_boundary_realized);
    assert_eq!(m.n_states, e.geometry.as_ref().unwrap().n_states);
    assert!(m.regression.as_ref().unwrap().ok);
    // P11 grows with the margin.
    let p11: Vec<f64> = rows.iter().map(|r| r.cells.p11).collect();
    assert!(p11.windows(2).all(|w| w[0] <= w[1]), "{p11:?}");

    // A tampered eval result fails the check (0.06 pp > 0.05 pp) ...
    let shift_p10 = |by: f64| {
        let mut x = e.clone();
        x.geometry.as_mut().unwrap().margins[0].cells.p10 += by;
        x
    };
    let m = eval::margins::audit(&r, &BuiltinFactory, &s, Some(&shift_p10(0.0006))).unwrap();
    assert!(!m.regression.unwrap().ok);
    // ... one within tolerance passes, one of another checkpoint or other settings is refused.
    assert!(eval::margins::audit(&r, &BuiltinFactory, &s, Some(&shift_p10(0.0004))).unwrap().regression.unwrap().ok);
    let mut other = e.clone();
    other.checkpoint.sha256 = "00".into();
    assert!(
        eval::margins::audit(&r, &BuiltinFactory, &s, Some(&other))
            .unwrap_err()
            .to_string()
            .contains("another checkpoint")
    );
    let err = eval::margins::audit(&r, &BuiltinFactory, &settings(5), Some(&e)).unwrap_err().to_string();
    assert!(err.contains("other settings"), "{err}");
}

/// Which LossStats entry is each part's loss.
fn part_loss(st: &LossStats, part: usize) -> f64 {
    [st.pg_loss, st.entropy_loss, st.penalty_loss][part]
}

#[test]
fn gradient_split_equals_finite_differences_of_each_part() {
    let tmp = tempfile::tempdir().unwrap();
    for (i, condition) in
        [Condition::Executed, Condition::Latent, Condition::None, Condition::Tanh2Penalty, Condition::L2Penalty]
            .into_iter()
            .enumerate()
    {
        let r = with_pushed_means(run(tmp.path(), &format!("r{i}"), condition, i as u64), 0.8);
        let b = 1;
        let buf = collect_buffer(&r, &BuiltinFactory, 0, b).unwrap();
        let parts = buffer_parts(&r, &buf, 0, b).unwrap();
        let eps = entropy_eps(&r, buf.len(), 0, b).unwrap();
        let head = r.policy().head().clone();
        let settings = audit_loss_settings(&r).unwrap();
        let loss_at = |actor_out: &[f64], log_std: &[f64]| -> LossStats {
            let mut mb = minibatch(&r, &buf, &eps);
            mb.actor_out = actor_out;
            mb.log_std = log_std;
            minibatch_loss(&head, &settings, &mb, &mut LossGrads::default(), None).unwrap()
        };
        let h = 1e-6;
        let close = |fd: f64, an: f64| (fd - an).abs() <= 1e-8 + 1e-5 * an.abs();
        let analytic_out = [&parts.surrogate_out, &parts.entropy_out, &parts.penalty_out];
        let analytic_ls = [&parts.surrogate_log_std, &parts.entropy_log_std, &parts.penalty_log_std];
        let mut out = buf.actor_out.clone();
        let mut nonzero = [0usize; 3];
        for k in 0..out.len() {
            let x = out[k];
            out[k] = x + h;
            let lp = loss_at(&out, r.policy().log_std());
            out[k] = x - h;
            let lm = loss_at(&out, r.policy().log_std());
            out[k] = x;
            for part in 0..3 {
                let fd = (part_loss(&lp, part) - part_loss(&lm, part)) / (2.0 * h);
                let an = analytic_out[part][k];
                assert!(close(fd, an), "{condition:?} part {part} d/dmu[{k}]: finite difference {fd} vs split {an}");
                nonzero[part] += (an != 0.0) as usize;
            }
        }
        let mut ls = r.policy().log_std().to_vec();
        for j in 0..ls.len() {
            let x = ls[j];
            ls[j] = x + h;
            let lp = loss_at(&buf.actor_out, &ls);
            ls[j] = x - h;
            let lm = loss_at(&buf.actor_out, &ls);
            ls[j] = x;
            for part in 0..3 {
                let fd = (part_loss(&lp, part) - part_loss(&lm, part)) / (2.0 * h);
                let an = analytic_ls[part][j];
                assert!(
                    close(fd, an),
                    "{condition:?} part {part} d/dlog sigma[{j}]: finite difference {fd} vs split {an}"
                );
            }
        }
        // Each part is present exactly where the condition has it (so the check above is not vacuous).
        assert_eq!(nonzero[0], out.len(), "{condition:?}: surrogate");
        assert_eq!(nonzero[1] > 0, condition == Condition::Executed, "{condition:?}: entropy on mu");
        assert_eq!(
            nonzero[2] > 0,
            matches!(condition, Condition::Tanh2Penalty | Condition::L2Penalty),
            "{condition:?}: penalty"
        );
    }
}

#[test]
fn a_replayed_buffer_is_rejected() {
    let tmp = tempfile::tempdir().unwrap();
    let r = run(tmp.path(), "a", Condition::Executed, 0);
    let b0 = collect_buffer(&r, &BuiltinFactory, 0, 0).unwrap();
    let b0_again = collect_buffer(&r, &BuiltinFactory, 0, 0).unwrap();
    let b1 = collect_buffer(&r, &BuiltinFactory, 0, 1).unwrap();
    assert_eq!(b0.fingerprint(), b0_again.fingerprint(), "collection is deterministic");
    assert_ne!(b0.fingerprint(), b1.fingerprint(), "buffer indices give independent buffers");
    // The environments of one buffer draw independent noise: eps = (u - mu) / sigma differs between
    // stream 0 and stream 1 at every step (rows t * N + k).
    let sigma: Vec<f64> = r.policy().log_std().iter().map(|l| l.exp()).collect();
    let n_envs = r.config().num_envs;
    assert_eq!(n_envs, 2);
    for t in 0..r.config().num_steps {
        let eps = |k: usize| -> Vec<f64> {
            (0..ACTION_DIM)
                .map(|i| {
                    (b1.samples[(t * n_envs + k) * ACTION_DIM + i] - b1.actor_out[(t * n_envs + k) * ACTION_DIM + i])
                        / sigma[i]
                })
                .collect()
        };
        let (e0, e1) = (eps(0), eps(1));
        assert!(
            e0.iter().zip(&e1).all(|(a, b)| (a - b).abs() > 1e-9),
            "step {t}: environments share noise {e0:?} vs {e1:?}"
        );
    }
    let fp1 = b1.fingerprint();
    // The same data passed as two buffers: refused before any statistic.
    let err = audit_buffers(&r, &[(0, b0), (1, b1), (2, b0_again)], 0).unwrap_err().to_string();
    assert!(err.contains("buffers 0 and 2 are identical"), "{err}");
    let v = audit_buffers(
        &r,
        &[
            (1, collect_buffer(&r, &BuiltinFactory, 0, 1).unwrap()),
            (2, collect_buffer(&r, &BuiltinFactory, 0, 2).unwrap()),
        ],
        0,
    )
    .unwrap();
    assert_eq!(v.fingerprints[0], fp1);
}

/// `eq:hamean` made checkable: the executed-entropy loss gradient on mu is `+c 2 E[tanh u] / n`, so
/// it points along mu (a descent step moves every mean inward); latent and no entropy put exactly
/// nothing on mu, and the cosine of that zero vector is undefined (null), never 0.
#[test]
fn entropy_mean_force_is_inward_only_under_executed_entropy() {
    let tmp = tempfile::tempdir().unwrap();
    let executed = with_pushed_means(run(tmp.path(), "x", Condition::Executed, 0), 2.0);
    let v = to_json_value(&eval::gradients::audit(&executed, &BuiltinFactory, 4, 0).unwrap());
    let cos = &v["mu"]["entropy"]["cosine"];
    assert!(cos["mean"].as_f64().unwrap() > 0.5, "{cos}");
    assert!(cos["ci95"][0].as_f64().unwrap() > 0.0, "{cos}");
    let inward = v["mu"]["entropy"]["inward_fraction"].as_f64().unwrap();
    assert!(inward > 0.99, "inward fraction {inward}");
    assert!(v["mu"]["entropy"]["per_buffer_dot_mu"].as_array().unwrap().iter().all(|x| x.as_f64().unwrap() > 0.0));
    // The fingerprints are recorded and unique.
    let fps = v["fingerprints"].as_array().unwrap();
    assert_eq!(fps.len(), 4);

    for (name, condition) in [("l", Condition::Latent), ("n", Condition::None)] {
        let r = with_pushed_means(run(tmp.path(), name, condition, 0), 2.0);
        let v = to_json_value(&eval::gradients::audit(&r, &BuiltinFactory, 3, 0).unwrap());
        let e = &v["mu"]["entropy"];
        assert_eq!(e["dot_mu"]["mean"].as_f64(), Some(0.0), "{condition:?}: {e}");
        assert!(e["per_buffer_dot_mu"].as_array().unwrap().iter().all(|x| x.as_f64() == Some(0.0)));
        assert!(e["cosine"].is_null(), "{condition:?}: cosine must be null, got {}", e["cosine"]);
        assert!(e["inward_fraction"].is_null(), "{condition:?}: {}", e["inward_fraction"]);
        // The surrogate part is there and defined.
        assert!(v["mu"]["surrogate"]["cosine"]["mean"].is_f64());
        // Latent entropy still acts on log sigma (exactly -c_ent per dimension); none does not.
        let ls = v["log_std"]["entropy"]["mean"].as_f64().unwrap();
        let want = if condition == Condition::Latent { -r.config().ent_coef } else { 0.0 };
        assert!((ls - want).abs() < 1e-12, "{condition:?}: entropy d/dlog sigma {ls}, expected {want}");
    }
}

#[test]
fn common_states_score_every_policy_on_every_donor() {
    let tmp = tempfile::tempdir().unwrap();
    let a = run(tmp.path(), "a", Condition::Executed, 0);
    let b = with_pushed_means(run(tmp.path(), "b", Condition::Latent, 1), 1.5);
    let labels = vec!["executed".to_string(), "pushed".to_string()];
    let runs = [a, b];
    let v = to_json_value(&eval::common_states::audit(&runs, &labels, &BuiltinFactory, 3, 0, 0.05).unwrap());
    assert_eq!(v["donors"], serde_json::json!(["executed", "pushed", "pool"]));
    let n: Vec<u64> = v["n_states"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap()).collect();
    assert_eq!(n, vec![150, 150, 300]);
    // Policy j on donor j's states equals the four cells of its own donor-stream episodes.
    for (j, r) in runs.iter().enumerate() {
        let own =
            collect(r.policy(), &BuiltinFactory, r.task(), 0, Stream::Donor, 3, Mode::Stochastic, Record::ALL).unwrap();
        let report =
            eval::canonical::geometry_report(r.policy(), &own.actor_out(), own.n_states(), &[0.05]).unwrap().unwrap();
        let c = report.cells();
        assert_eq!(v["p10"][j][j].as_f64(), Some(c.p10));
        assert_eq!(v["p11"][j][j].as_f64(), Some(c.p11));
    }
    // The pushed policy is near the bound on every donor set; the trained one is not.
    for row in 0..3 {
        assert!(v["p11"][row][1].as_f64().unwrap() > v["p11"][row][0].as_f64().unwrap());
    }
}

/// A per-state log sigma (`network.log_std = "state-tanh"`) goes through training, the evaluator and
/// the gradient audit: the evaluator's four cells equal `FourCells` of the means and log sigmas
/// computed here from the actor's outputs, and the audit's log sigma parts equal, per state,
/// central differences of each loss part with respect to the log sigma outputs divided by the
/// map's derivative.
#[test]
fn a_per_state_log_sigma_runs_through_the_evaluator_and_the_audits() {
    use geometry::cells::{FourCells, PolicyBatch};
    use geometry::margin::RangeMargin;
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = small_config(Condition::Executed, 3, Precision::F64);
    cfg.network.log_std = ppo::head::LogStdKind::StateTanh;
    cfg.network.log_std_init = -0.5;
    cfg.validate().unwrap();
    let r = train_run(&tmp.path().join("state"), &cfg);
    let d = ACTION_DIM;
    assert_eq!(r.policy().head().actor_outputs(), 2 * d);
    assert!(r.policy().log_std().is_empty());
    // log sigma = -5 + 7 (tanh z + 1) / 2 (CleanRL's SAC map, its default range).
    let log_sigma = |z: f64| -5.0 + 3.5 * (z.tanh() + 1.0);

    let s = settings(3);
    let e = evaluate(&r, &BuiltinFactory, &s).unwrap();
    let c =
        collect(r.policy(), &BuiltinFactory, r.task(), 7, Stream::Canonical, 3, Mode::Stochastic, Record::ALL).unwrap();
    let out = c.actor_out();
    let n = out.len() / (2 * d);
    let mu: Vec<f64> = out.chunks(2 * d).flat_map(|row| row[..d].to_vec()).collect();
    let ls: Vec<f64> =
        out.chunks(2 * d).flat_map(|row| row[d..].iter().map(|&z| log_sigma(z)).collect::<Vec<_>>()).collect();
    let direct = FourCells::tanh(&PolicyBatch::new(&mu, &ls, n, d).unwrap(), RangeMargin::new(0.05).unwrap());
    let g = e.geometry.as_ref().unwrap();
    assert_eq!(g.n_states, n);
    assert_eq!(serde_json::to_value(g.cells()).unwrap(), serde_json::to_value(direct).unwrap());
    let mean_ls = ls.iter().sum::<f64>() / ls.len() as f64;
    assert!((g.mean_log_std - mean_ls).abs() < 1e-12, "{} vs {mean_ls}", g.mean_log_std);
    // The log sigmas really vary over states (the head is not a shared vector in disguise).
    let spread = ls.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b)) - ls.iter().fold(f64::INFINITY, |a, &b| a.min(b));
    assert!(spread > 1e-3, "per-state log sigma spread {spread}");

    let b = 0;
    let buf = collect_buffer(&r, &BuiltinFactory, 0, b).unwrap();
    let parts = buffer_parts(&r, &buf, 0, b).unwrap();
    let eps = entropy_eps(&r, buf.len(), 0, b).unwrap();
    let head = r.policy().head().clone();
    let settings = audit_loss_settings(&r).unwrap();
    let loss_at = |actor_out: &[f64]| -> LossStats {
        let mut mb = minibatch(&r, &buf, &eps);
        mb.actor_out = actor_out;
        minibatch_loss(&head, &settings, &mb, &mut LossGrads::default(), None).unwrap()
    };
    let h = 1e-6;
    let mut x = buf.actor_out.clone();
    let analytic = [&parts.surrogate_log_std, &parts.entropy_log_std, &parts.penalty_log_std];
    for i in 0..d {
        let mut through_map = [0.0; 3];
        for k in 0..buf.len() {
            let j = k * 2 * d + d + i;
            let z = x[j];
            x[j] = z + h;
            let lp = loss_at(&x);
            x[j] = z - h;
            let lm = loss_at(&x);
            x[j] = z;
            let t = z.tanh();
            let derivative = 3.5 * (1.0 - t * t);
            for part in 0..3 {
                through_map[part] += (part_loss(&lp, part) - part_loss(&lm, part)) / (2.0 * h) / derivative;
            }
        }
        for part in 0..3 {
            let an = analytic[part][i];
            assert!(
                (through_map[part] - an).abs() <= 1e-8 + 1e-5 * an.abs(),
                "part {part} d/dlog sigma[{i}]: finite differences {} vs split {an}",
                through_map[part]
            );
        }
        assert!(parts.entropy_log_std[i] != 0.0 && parts.surrogate_log_std[i] != 0.0);
    }
    let collected: Vec<(u64, _)> = (0..2).map(|b| (b, collect_buffer(&r, &BuiltinFactory, 0, b).unwrap())).collect();
    let audit = audit_buffers(&r, &collected, 0).unwrap();
    assert!(audit.mu.entropy.cosine.is_some());
}

/// A clip head with SB3's latent interface box: the analytic latent-clip tail agrees with the
/// counted clips within sampling error, and the range-margin occupancy (the like-for-like reading
/// of a clip head's absolute margin) is the share of executed components with |y| >= 0.9.
#[test]
fn latent_clip_tail_and_range_occupancy_of_a_clip_head() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = small_config(Condition::Latent, 5, Precision::F64);
    cfg.head = ppo::head::HeadKind::Clip;
    cfg.latent_box = Some(0.8);
    cfg.validate().unwrap();
    let r = train_run(&tmp.path().join("clip"), &cfg);
    let e = evaluate(&r, &BuiltinFactory, &settings(20)).unwrap();
    let clip = e.stochastic.latent_clip.unwrap();
    let analytic = clip.analytic_component_rate.unwrap();
    let n = (clip.components as f64 / clip.component_rate).round();
    let se = (analytic * (1.0 - analytic) / n).sqrt();
    assert!(clip.component_rate > 0.05, "the box clips: {}", clip.component_rate);
    assert!(
        (clip.component_rate - analytic).abs() < 5.0 * se,
        "counted {} vs analytic {analytic} (se {se})",
        clip.component_rate
    );
    let c = collect(r.policy(), &BuiltinFactory, r.task(), 7, Stream::Canonical, 20, Mode::Stochastic, Record::ALL)
        .unwrap();
    let y: Vec<f64> = c.episodes.iter().flat_map(|ep| ep.y.iter().copied()).collect();
    let direct = y.iter().filter(|v| v.abs() >= 0.9).count() as f64 / y.len() as f64;
    assert_eq!(e.stochastic.near_boundary_realized_range, Some(direct));
    // Tanh heads have no such reading.
    let t = run(tmp.path(), "tanh", Condition::Latent, 5);
    assert!(evaluate(&t, &BuiltinFactory, &settings(2)).unwrap().stochastic.near_boundary_realized_range.is_none());
}

/// The evaluation keeps the first stochastic episode's executed actions over its first steps
/// (fig:phenomenon A): exactly the collected episode's, and their near-boundary share.
#[test]
fn the_trace_is_the_first_stochastic_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let r = run(tmp.path(), "t", Condition::Executed, 2);
    let e = evaluate(&r, &BuiltinFactory, &settings(3)).unwrap();
    let t = e.trace.as_ref().unwrap();
    let c =
        collect(r.policy(), &BuiltinFactory, r.task(), 7, Stream::Canonical, 1, Mode::Stochastic, Record::ALL).unwrap();
    let ep = &c.episodes[0];
    assert_eq!((t.steps, t.action_dim), (ep.len.min(eval::results::TRACE_STEPS), ACTION_DIM));
    assert_eq!(bits(&t.y), bits(&ep.y[..t.steps * ACTION_DIM]));
    let near = t.y.iter().filter(|y| y.abs() >= 0.9).count() as f64 / t.y.len() as f64;
    assert_eq!(t.near_boundary, near);
}
