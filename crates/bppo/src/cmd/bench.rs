//! `bppo bench ...`: performance measurements (results go to BENCHMARKS.md; never thresholds in
//! tests). Other families add their own subcommand variant here.

use crate::ExitCode;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use bench::replay::{OwnTrajectories, RecordingFactory};
use bench::tasks::{ceiling_steps_per_second, process_cpu_seconds};
use bench::update::{UpdateSize, bench_update};
use clap::{Args, Subcommand};
use envs::EnvFactory;
use ppo::config::{Flags, Precision, Preset, resolve};
use ppo::objective::Condition;
use ppo::run_dir::{create_run_dir, train_holding};
use rand::SeedableRng;

#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    command: BenchCommand,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// PPO update phase of one rollout at Dog size (223-64-64-38 tanh, 320 minibatches of 64) and
    /// MyoLeg size (101-512-512-80 ReLU, 160 minibatches of 128).
    Update(UpdateArgs),
    /// Training steps/s of a preset on a task (rollouts, updates, metrics, checkpoints: a real run
    /// in a scratch directory) next to the raw-physics ceiling of the same task, measured in the
    /// same process in slices between the training iterations; on dog-stand and myoleg-walk also
    /// next to a bare mj_step replay of each iteration's own steps, on the rollout's threads.
    Train(TrainBenchArgs),
}

#[derive(Args)]
struct TrainBenchArgs {
    /// Task (default: the preset's).
    #[arg(long)]
    task: Option<String>,
    #[arg(long, value_enum, default_value_t = Preset::CleanrlDog)]
    preset: Preset,
    #[arg(long, value_enum, default_value_t = Condition::Executed)]
    condition: Condition,
    /// Environment steps to train (rounded down to whole rollouts; at least one rollout).
    #[arg(long, default_value_t = 8192)]
    steps: u64,
    #[arg(long)]
    num_envs: Option<usize>,
    /// Further trainer settings, `KEY=VALUE` as for `bppo train --set`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Control steps of each raw-physics ceiling slice, one after every iteration, at least 100
    /// (default: one environment's rollout, `num_steps`, or 100 if that is fewer).
    #[arg(long, value_parser = clap::value_parser!(u64).range(100..))]
    ceiling_steps: Option<u64>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct UpdateArgs {
    /// Network size (default: both).
    #[arg(long, value_enum)]
    size: Option<UpdateSize>,
    /// Network precision (default: both).
    #[arg(long, value_enum)]
    precision: Option<Precision>,
    /// Entropy condition of the measured loss (executed: the K = 4 estimator).
    #[arg(long, value_enum, default_value_t = Condition::Executed)]
    condition: Condition,
    /// Update threads, 1 or 2 (default: both).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=2))]
    threads: Option<u8>,
    /// Update phases timed per variant (the median is reported).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Print JSON lines instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run_bench(a: BenchArgs) -> anyhow::Result<ExitCode> {
    match a.command {
        BenchCommand::Update(u) => update(u),
        BenchCommand::Train(t) => train_bench(t),
    }
}

fn update(a: UpdateArgs) -> anyhow::Result<ExitCode> {
    let sizes: Vec<UpdateSize> = a.size.map_or(UpdateSize::ALL.to_vec(), |s| vec![s]);
    let precisions: Vec<Precision> = match a.precision {
        None => vec![Precision::F32, Precision::F64],
        Some(p) => vec![p],
    };
    let condition = a.condition;
    if !a.json {
        println!(
            "{:<7} {:<4} {:>7} {:>12} {:>10} {:>14} {:>20}",
            "size", "prec", "threads", "minibatches", "median_s", "ms/minibatch", "drawn ahead (ms)"
        );
    }
    for size in sizes {
        for &p in &precisions {
            let threads: Vec<usize> = a.threads.map_or(vec![1, 2], |t| vec![t as usize]);
            for &th in &threads {
                let t = bench_update(size, p, th, condition, a.repeats)?;
                if a.json {
                    println!("{}", serde_json::to_string(&t)?);
                } else {
                    println!(
                        "{:<7} {:<4} {:>7} {:>8} x{:<3} {:>10.4} {:>14.3} {:>20}",
                        t.size.name(),
                        t.precision,
                        t.update_threads,
                        t.minibatches,
                        t.minibatch_size,
                        t.median_seconds,
                        t.ms_per_minibatch,
                        format!("{} epochs, {:.1}", t.epochs_drawn_ahead, 1e3 * t.median_ahead_seconds)
                    );
                }
            }
        }
    }
    if !a.json {
        println!(
            "median_s leaves out the draws made ahead: in training they are made during the rollout, on the second update thread's core."
        );
        println!(
            "PyTorch is not installed here; reference numbers for CleanRL (0.7-0.8 s Dog-size) and SB3 (1.1-1.3 s MyoLeg-size) are in BENCHMARKS.md."
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn train_bench(a: TrainBenchArgs) -> anyhow::Result<ExitCode> {
    let flags =
        Flags { condition: Some(a.condition), total_steps: Some(a.steps), num_envs: a.num_envs, ..Flags::default() };
    let mut cfg = resolve(a.preset, None, &a.set, &flags)?;
    if let Some(t) = &a.task {
        cfg.task = crate::cmd::env::task_spec(t, &[])?;
    }
    cfg.validate()?;
    let scratch = std::env::temp_dir().join(format!("bppo-bench-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    let lock = create_run_dir(&scratch, &cfg)?;
    // The machine's speed drifts over seconds (shared VMs), so the ceiling is measured in a slice
    // after every iteration, outside the training clock, and each iteration is compared with its
    // own slice; the median of those ratios is the figure that a burst of load moves least.
    let slice = a.ceiling_steps.map_or(cfg.num_steps.max(100), |n| n as usize);
    let (wall, cpu) = (Instant::now(), process_cpu_seconds());
    let mut iteration_s: Vec<f64> = Vec::new();
    let mut slice_rates: Vec<f64> = Vec::new();
    let mut slice_error = None;
    // Dog-stand and myoleg-walk instances also log what they simulate, and after each iteration
    // that iteration's own steps are replayed through a bare mj_step loop, on as many threads as
    // the rollout stepped them: the physics work of the iteration alone.
    let trajectories = Arc::new(OwnTrajectories::default());
    let env_threads = cfg.env_threads();
    let factory = RecordingFactory { log: trajectories.clone() };
    let mut replay_rates: Vec<f64> = Vec::new();
    let mut iteration_start = Instant::now();
    let mut inner_s: Vec<f64> = Vec::new();
    let mut phases: Vec<ppo::metrics::PhaseSeconds> = Vec::new();
    let mut peaks: Vec<f64> = Vec::new();
    let update_threads = cfg.update_threads();
    let summary = train_holding(lock, &cfg, &factory, &scratch, false, &mut |m| {
        iteration_s.push(iteration_start.elapsed().as_secs_f64());
        inner_s.push(cfg.batch_size() as f64 / m.sps);
        phases.push(m.phases);
        // The cores' FMA peak right after the iteration, on as many threads as the update uses.
        peaks.push(bench::peak::fma_peak(update_threads, 0.05));
        match ceiling_steps_per_second(&cfg.task, slice) {
            Ok(Some(rate)) => slice_rates.push(rate),
            Ok(None) => {}
            Err(e) => slice_error = Some(e),
        }
        match trajectories.replay_steps_per_second(env_threads) {
            Ok(Some(rate)) => replay_rates.push(rate),
            Ok(None) => {}
            Err(e) => slice_error = Some(e),
        }
        iteration_start = Instant::now();
    });
    let (wall_s, cpu_s) = (wall.elapsed().as_secs_f64(), process_cpu_seconds() - cpu);
    let _ = std::fs::remove_dir_all(&scratch);
    let summary = summary.context("the benchmark's training run")?;
    if let Some(e) = slice_error {
        return Err(e.context("the ceiling measurement"));
    }
    let batch = cfg.batch_size() as f64;
    let train_s: f64 = iteration_s.iter().sum();
    let train_rate = summary.global_step as f64 / train_s;
    // Without building the trainer and its environments, as a peer's timing of `learn` alone.
    let setup_s = summary.setup_seconds;
    let after_setup_rate = summary.global_step as f64 / (train_s - setup_s);
    // From the second iteration on: without the start-up (model load, first allocation).
    let steady_rate =
        (iteration_s.len() > 1).then(|| batch * (iteration_s.len() - 1) as f64 / iteration_s[1..].iter().sum::<f64>());
    let ceiling = (!slice_rates.is_empty())
        .then(|| slice_rates.len() as f64 * slice as f64 / slice_rates.iter().map(|r| slice as f64 / r).sum::<f64>());
    let ratio = |r: Option<f64>| Some(r? / ceiling?);
    // Each iteration against the slice measured right after it, from the second iteration on.
    let median_paired = |rates: &[f64]| {
        let mut paired: Vec<f64> = iteration_s.iter().zip(rates).skip(1).map(|(t, c)| batch / t / c).collect();
        paired.sort_by(f64::total_cmp);
        (!paired.is_empty()).then(|| {
            let m = paired.len() / 2;
            if paired.len() % 2 == 1 { paired[m] } else { 0.5 * (paired[m - 1] + paired[m]) }
        })
    };
    let median_replay = median_paired(&replay_rates);
    // The share of an iteration spent after the rollout and update: metrics, TensorBoard,
    // checkpoints and the resume state.
    let mut outside: Vec<f64> = iteration_s.iter().zip(&inner_s).skip(1).map(|(t, i)| 1.0 - i / t).collect();
    outside.sort_by(f64::total_cmp);
    let median_outside = outside.get(outside.len() / 2).copied();
    let replay_ceiling = (!replay_rates.is_empty())
        .then(|| replay_rates.len() as f64 / replay_rates.iter().map(|r| 1.0 / r).sum::<f64>());
    let median_paired = median_paired(&slice_rates);
    let phase_table = phase_table(&cfg, &phases, &peaks, &replay_rates, &slice_rates)?;
    let row = serde_json::json!({
        "task": cfg.task.name, "preset": cfg.preset, "condition": cfg.condition, "num_envs": cfg.num_envs,
        "env_threads": cfg.env_threads(), "update_threads": cfg.update_threads(),
        "steps": summary.global_step, "train_s": train_s, "wall_s": wall_s, "cpu_percent": 100.0 * cpu_s / wall_s,
        "train_steps_per_s": train_rate, "setup_s": setup_s, "after_setup_steps_per_s": after_setup_rate,
        "steady_steps_per_s": steady_rate, "ceiling_steps_per_s": ceiling,
        "train_over_ceiling": ratio(Some(train_rate)), "steady_over_ceiling": ratio(steady_rate),
        "median_iteration_over_ceiling": median_paired,
        "own_trajectories_ceiling_steps_per_s": replay_ceiling,
        "median_iteration_over_own_trajectories": median_replay,
        "median_share_outside_rollout_and_update": median_outside,
        "phases": phase_table,
    });
    if a.json {
        println!("{row}");
    } else {
        println!(
            "{} / {} / {}: {} envs ({} env threads, {} update threads), {} steps in {wall_s:.2} s",
            cfg.task.name,
            cfg.preset,
            cfg.condition,
            cfg.num_envs,
            cfg.env_threads(),
            cfg.update_threads(),
            summary.global_step
        );
        println!(
            "  training        {train_rate:>10.1} steps/s   CPU {:.0}% (with the ceiling slices)",
            100.0 * cpu_s / wall_s
        );
        println!(
            "  after setup     {after_setup_rate:>10.1} steps/s   (setup: trainer and environments, {setup_s:.2} s)"
        );
        if let Some(r) = steady_rate {
            println!("  from iteration 2 {r:>9.1} steps/s");
        }
        if let Some(o) = median_outside {
            println!("  metrics, checkpoints, resume state: {:.1}% of an iteration (median)", 100.0 * o);
        }
        match ceiling {
            Some(c) => {
                println!("  raw ceiling     {c:>10.1} steps/s   training / ceiling {:.3}", train_rate / c);
                if let Some(r) = steady_rate {
                    println!("                                     from iteration 2 / ceiling {:.3}", r / c);
                }
                if let Some(m) = median_paired {
                    println!("                 median of each iteration / its own ceiling slice {m:.3}");
                }
            }
            None => println!("  raw ceiling     (not a MuJoCo task)"),
        }
        if let (Some(c), Some(m)) = (replay_ceiling, median_replay) {
            println!("  raw mj_step on the run's own trajectories {c:>10.1} steps/s");
            println!("                 median of each iteration / the replay of its own steps {m:.3}");
        }
        print_phases(&phase_table);
    }
    Ok(ExitCode::SUCCESS)
}

/// Each phase of an iteration against its own limit, medians from the second iteration on: the
/// rollout against the bare physics of the same number of steps (the replay of its own steps on
/// dog-stand and myoleg-walk, else the raw ceiling slice), the update against the time its arithmetic (the
/// networks' FLOP count) takes at the FMA peak measured right after the iteration.
fn phase_table(
    cfg: &ppo::config::TrainConfig,
    phases: &[ppo::metrics::PhaseSeconds],
    peaks: &[f64],
    replay_rates: &[f64],
    slice_rates: &[f64],
) -> anyhow::Result<serde_json::Value> {
    let spec = mujoco_tasks::TaskRegistry.make(&cfg.task)?.spec().clone();
    let policy = ppo::policy::Policy::<f64>::new(cfg, &spec, &mut rand_chacha::ChaCha8Rng::seed_from_u64(0))?;
    let batch = cfg.batch_size();
    let flops = cfg.update_epochs as f64 * (policy.actor.training_flops(batch) + policy.critic.training_flops(batch));
    let median = |mut xs: Vec<f64>| -> Option<f64> {
        xs.retain(|x| x.is_finite());
        xs.sort_by(f64::total_cmp);
        (!xs.is_empty()).then(|| xs[xs.len() / 2])
    };
    let skip = usize::from(phases.len() > 1);
    let rollout = median(phases.iter().skip(skip).map(|p| p.rollout).collect());
    let update = median(phases.iter().skip(skip).map(|p| p.update).collect());
    let (limit_rates, limit) = if replay_rates.is_empty() {
        (slice_rates, "raw ceiling slice")
    } else {
        (replay_rates, "replay of its own steps")
    };
    let physics = median(limit_rates.iter().skip(skip).map(|r| batch as f64 / r).collect());
    let peak = median(peaks.iter().skip(skip).copied().collect());
    let at_peak = peak.map(|p| flops / p);
    let share = |limit: Option<f64>, actual: Option<f64>| Some(limit? / actual?);
    Ok(serde_json::json!({
        "rollout_s": rollout, "rollout_limit": limit, "rollout_limit_s": physics,
        "rollout_limit_threads": if replay_rates.is_empty() { 1 } else { cfg.env_threads() },
        "rollout_limit_over_rollout": share(physics, rollout),
        "update_s": update, "update_flops": flops, "fma_peak_flops_per_s": peak,
        "fma_peak_isa": bench::peak::peak_isa().name(), "update_threads": cfg.update_threads(),
        "update_at_peak_s": at_peak, "update_at_peak_over_update": share(at_peak, update),
        "actor_sizes": policy.actor.sizes(), "critic_sizes": policy.critic.sizes(),
    }))
}

fn print_phases(t: &serde_json::Value) {
    let f = |k: &str| t[k].as_f64();
    println!("  phase      median s    limit s   limit / phase   the limit");
    if let (Some(r), Some(l)) = (f("rollout_s"), f("rollout_limit_s")) {
        let what = t["rollout_limit"].as_str().unwrap_or("");
        let threads = t["rollout_limit_threads"].as_u64().unwrap_or(1);
        let threads = if threads == 1 { "1 thread".to_string() } else { format!("{threads} threads") };
        println!("  rollout   {r:>9.3}  {l:>9.3}   {:>13.3}   physics of the same steps ({what}, {threads})", l / r);
    }
    if let (Some(u), Some(p), Some(flops)) = (f("update_s"), f("update_at_peak_s"), f("update_flops")) {
        let peak = f("fma_peak_flops_per_s").unwrap_or(f64::NAN);
        println!(
            "  update    {u:>9.3}  {p:>9.3}   {:>13.3}   {:.2} GFLOP at the {} FMA peak, {:.1} GFLOP/s on {} threads",
            p / u,
            flops / 1e9,
            t["fma_peak_isa"].as_str().unwrap_or(""),
            peak / 1e9,
            t["update_threads"]
        );
    }
}
