//! Trainer-level tests on the built-in bounded-reach task: determinism across thread counts,
//! in-process save/restore, checkpoints, and SB3/CleanRL truncation handling.

use envs::{BuiltinFactory, Env, EnvFactory, EnvSpec, StepOutcome, TaskSpec};
use ppo::checkpoint::{CheckpointFile, CheckpointKind, load_policy};
use ppo::config::{Flags, Preset, TrainConfig, Truncation, resolve};
use ppo::gsde::Exploration;
use ppo::head::{HeadKind, LogStdKind};
use ppo::objective::Condition;
use ppo::run_dir::{create_run_dir, train};
use ppo::trainer::Trainer;

fn small(condition: Condition, head: HeadKind) -> TrainConfig {
    let mut c = resolve(
        Preset::Quick,
        None,
        &["task.options.action-dim=4".into(), "task.options.max-steps=20".into()],
        &Flags::default(),
    )
    .unwrap();
    c.num_envs = 3;
    c.num_steps = 32;
    c.minibatch_size = 32;
    c.update_epochs = 2;
    c.total_steps = 96 * 4;
    c.condition = condition;
    c.head = head;
    c.network.actor_hidden = vec![16];
    c.network.critic_hidden = vec![16];
    c.validate().unwrap();
    c
}

fn weights<T: nn::real::Real>(t: &Trainer<T>) -> (Vec<u64>, Vec<u64>, Vec<u64>) {
    (
        t.policy.actor.params.iter().map(|x| x.to_f64().to_bits()).collect(),
        t.policy.critic.params.iter().map(|x| x.to_f64().to_bits()).collect(),
        t.policy.log_std.iter().map(|x| x.to_bits()).collect(),
    )
}

#[test]
fn results_do_not_depend_on_thread_counts() {
    for (k, (cond, head, log_std)) in [
        (Condition::Executed, HeadKind::Tanh, LogStdKind::Parameter),
        (Condition::Latent, HeadKind::Beta, LogStdKind::Parameter),
        (Condition::Executed, HeadKind::Tanh, LogStdKind::StateTanh),
        (Condition::Executed, HeadKind::Tanh, LogStdKind::Parameter),
        (Condition::Executed, HeadKind::Tanh, LogStdKind::Parameter),
        (Condition::Executed, HeadKind::Tanh, LogStdKind::Parameter),
    ]
    .into_iter()
    .enumerate()
    {
        let mut reference = None;
        for (env_threads, update_threads) in [(1, 1), (2, 1), (3, 2)] {
            let mut c = small(cond, head);
            c.network.log_std = log_std;
            if k == 3 {
                c.exploration = Exploration::Gsde;
                c.gsde.sample_freq = 8;
            }
            if k == 4 {
                // Wide enough that the rollout's forward passes run the actor and the critic on
                // two threads.
                c.network.actor_hidden = vec![512, 512];
                c.network.critic_hidden = vec![512, 512];
            }
            if k == 5 {
                // 96 minibatches: with two update threads the pacer runs some of them without the
                // helper (it tries that after nn::threads::Pacer::TRY_EVERY_MIN minibatches).
                c.minibatch_size = 8;
            }
            c.env_threads = ppo::config::Threads::Count(env_threads);
            c.update_threads = ppo::config::Threads::Count(update_threads);
            let mut t = Trainer::<f32>::new(c, &BuiltinFactory).unwrap();
            let mut rows = Vec::new();
            while !t.is_done() {
                let mut m = t.run_iteration().unwrap();
                m.sps = 0.0;
                m.phases = Default::default();
                rows.push(m.csv_row());
            }
            let got = (weights(&t), rows);
            match &reference {
                None => reference = Some(got),
                Some(r) => assert!(r == &got, "{cond:?}/{head:?}: threads {env_threads}/{update_threads} differ"),
            }
        }
    }
}

#[test]
fn every_condition_and_head_runs_and_restores_bit_identically() {
    let cases = [
        (Condition::Latent, HeadKind::Tanh),
        (Condition::None, HeadKind::Tanh),
        (Condition::Executed, HeadKind::Tanh),
        (Condition::Tanh2Penalty, HeadKind::Tanh),
        (Condition::L2Penalty, HeadKind::Clip),
        (Condition::Latent, HeadKind::Clip),
        (Condition::Latent, HeadKind::Beta),
        (Condition::Executed, HeadKind::Beta),
    ];
    let parameter = cases.map(|(c, h)| (c, h, LogStdKind::Parameter, Exploration::Gaussian));
    // A per-state log sigma, both maps, every entropy condition and a penalty.
    let g = Exploration::Gaussian;
    let state = [
        (Condition::Latent, HeadKind::Tanh, LogStdKind::StateClamp, g),
        (Condition::None, HeadKind::Tanh, LogStdKind::StateTanh, g),
        (Condition::Executed, HeadKind::Tanh, LogStdKind::StateTanh, g),
        (Condition::Executed, HeadKind::Tanh, LogStdKind::StateClamp, g),
        (Condition::L2Penalty, HeadKind::Clip, LogStdKind::StateTanh, g),
        // gSDE: its exploration matrices are redrawn at every rollout's start, so a resumed run
        // needs nothing more than the action-noise stream.
        (Condition::Latent, HeadKind::Tanh, LogStdKind::Parameter, Exploration::Gsde),
        (Condition::Executed, HeadKind::Tanh, LogStdKind::Parameter, Exploration::Gsde),
    ];
    for (cond, head, log_std, exploration) in parameter.into_iter().chain(state) {
        let mut c = small(cond, head);
        c.network.log_std = log_std;
        c.exploration = exploration;
        if exploration == Exploration::Gsde {
            c.gsde.sample_freq = 8;
        }
        c.validate().unwrap();
        let mut full = Trainer::<f64>::new(c.clone(), &BuiltinFactory).unwrap();
        while !full.is_done() {
            let m = full.run_iteration().unwrap();
            assert!(m.pg_loss.is_finite() && m.value_loss.is_finite());
        }
        let mut first = Trainer::<f64>::new(c.clone(), &BuiltinFactory).unwrap();
        first.run_iteration().unwrap();
        first.run_iteration().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("state.safetensors");
        std::fs::write(&p, first.state_bytes(CheckpointKind::Resume, 2).unwrap()).unwrap();
        drop(first);
        let file = CheckpointFile::read(&p).unwrap();
        let mut second = Trainer::<f64>::restore(&file, &BuiltinFactory).unwrap();
        while !second.is_done() {
            second.run_iteration().unwrap();
        }
        assert!(weights(&full) == weights(&second), "{cond:?}/{head:?}/{log_std}/{exploration}: restored run differs");
    }
}

#[test]
fn run_directory_checkpoints_and_loaded_policy() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut c = small(Condition::Executed, HeadKind::Tanh);
    c.checkpoint_steps = vec![100, 200];
    c.checkpoint_every = 0;
    create_run_dir(&run, &c).unwrap();
    let mut seen = 0;
    let s = train(&c, &BuiltinFactory, &run, false, &mut |_| seen += 1).unwrap();
    assert_eq!(seen, 4);
    // Steps 96, 192, 288, 384: scheduled at 192 (>= 100) and 288 (>= 200), final at 384.
    let list = ppo::checkpoint::list_checkpoints(&run).unwrap();
    assert_eq!(list.iter().map(|(s, _)| *s).collect::<Vec<_>>(), vec![192, 288, 384]);
    let manifest = std::fs::read_to_string(run.join("checkpoints.sha256")).unwrap();
    assert_eq!(manifest.lines().count(), 6);
    for line in manifest.lines() {
        let (h, p) = line.split_once("  ").unwrap();
        assert_eq!(h, artifacts::sha256_hex(&std::fs::read(run.join(p)).unwrap()));
    }
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 5);
    assert!(run.join("tensorboard/events.out.tfevents.bppo").exists());
    let loaded = load_policy(&s.final_checkpoint).unwrap();
    assert_eq!(loaded.meta.step, 384);
    assert_eq!(loaded.meta.kind, CheckpointKind::Final);
    assert_eq!(loaded.meta.config, c);
    // The loaded policy reproduces the trainer's mu on a raw observation.
    let mut env = BuiltinFactory.make(&c.task).unwrap();
    let mut obs = vec![0.0; env.spec().obs_dim];
    env.reset(5, &mut obs).unwrap();
    let mu = loaded.policy.actor_outputs_raw(&obs, 1);
    assert_eq!(mu.len(), 4);
    assert!(mu.iter().all(|m| m.is_finite()));
    // Non-empty directory without resume is refused and nothing is touched.
    let before = std::fs::read(run.join("config.toml")).unwrap();
    let err = create_run_dir(&run, &c).unwrap_err().to_string();
    assert!(err.contains("not empty"), "{err}");
    assert_eq!(std::fs::read(run.join("config.toml")).unwrap(), before);
}

/// A one-dimensional task whose episodes always truncate after 3 steps with reward 1.
struct Timeout {
    spec: EnvSpec,
    t: usize,
}

impl Env for Timeout {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, _seed: u64, obs: &mut [f64]) -> envs::Result<()> {
        self.t = 0;
        obs[0] = 0.0;
        Ok(())
    }
    fn step(&mut self, _a: &[f64], obs: &mut [f64]) -> envs::Result<StepOutcome> {
        self.t += 1;
        obs[0] = self.t as f64;
        Ok(StepOutcome { reward: 1.0, truncated: self.t == 3, ..Default::default() })
    }
}

struct TimeoutFactory;
impl EnvFactory for TimeoutFactory {
    fn make(&self, _t: &TaskSpec) -> envs::Result<Box<dyn Env>> {
        Ok(Box::new(Timeout {
            spec: EnvSpec {
                name: "timeout".into(),
                obs_dim: 1,
                action_dim: 1,
                action_low: vec![-1.0],
                action_high: vec![1.0],
                control_dt: 0.1,
                max_episode_steps: 3,
            },
            t: 0,
        }))
    }
}

/// SB3 bootstraps a timeout with gamma * V(terminal obs); CleanRL does not. With the critic's output
/// layer set to a constant, the GAE returns of the step before a truncation differ by exactly that.
#[test]
fn truncation_conventions() {
    let mut returns = Vec::new();
    for trunc in [Truncation::Cleanrl, Truncation::Sb3] {
        let mut c = TrainConfig::quick();
        c.task = TaskSpec::new("timeout");
        c.num_envs = 1;
        c.num_steps = 6;
        c.minibatch_size = 6;
        c.total_steps = 6;
        c.normalize_obs = false;
        c.normalize_reward = false;
        c.truncation = trunc;
        c.gamma = 0.5;
        c.gae_lambda = 1.0;
        c.learning_rate = 1e-12;
        let mut t = Trainer::<f64>::new(c, &TimeoutFactory).unwrap();
        // V = 2 everywhere: zero critic weights, output bias 2.
        let n = t.policy.critic.params.len();
        t.policy.critic.params.iter_mut().for_each(|p| *p = 0.0);
        t.policy.critic.params[n - 1] = 2.0;
        t.run_iteration().unwrap();
        returns.push(t.last_returns().to_vec());
    }
    // CleanRL: episode [r=1, r=1, r=1 | trunc] -> returns 1 + .5 + .25, 1 + .5, 1 (no bootstrap).
    assert_eq!(&returns[0][..3], &[1.75, 1.5, 1.0]);
    // SB3: the last reward becomes 1 + 0.5 * V(terminal) = 2.
    assert_eq!(&returns[1][..3], &[2.0, 2.0, 2.0]);
}
