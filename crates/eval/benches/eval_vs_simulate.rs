//! What the canonical evaluation costs beyond simulating the same steps.
//!
//! `cargo bench -p eval --bench eval_vs_simulate -- RUN_DIR [EPISODES]` (default 30): runs
//! `bppo eval`'s computation (`eval::canonical::evaluate`: EPISODES stochastic + EPISODES
//! deterministic episodes, geometry, temporal metrics) on the latest checkpoint of RUN_DIR, then
//! replays the executed actions of those same episodes from the same resets (the same trajectories,
//! simulation only: the baseline), and simulates 2 x EPISODES episodes from the canonical reset seeds
//! with zero actions and with uniform random actions, and prints steps, wall and process-CPU seconds (all
//! threads; `/proc/self/stat`) and the ratios. Set `RAYON_NUM_THREADS=1` for a one-core comparison.

use std::time::Instant;

use envs::EnvFactory;
use eval::FrozenRun;
use eval::canonical::{EvalSettings, evaluate};
use eval::protocol::{Stream, noise_rng, reset_seed};
use mujoco_tasks::TaskRegistry;
use rand::RngExt;

/// User + system CPU seconds of this process (all threads).
fn process_cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").expect("reading /proc/self/stat");
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
    ticks / 100.0 // USER_HZ is 100 on Linux
}

fn measure<F: FnOnce() -> u64>(f: F) -> (u64, f64, f64) {
    let (c0, t0) = (process_cpu_s(), Instant::now());
    let steps = f();
    (steps, t0.elapsed().as_secs_f64(), process_cpu_s() - c0)
}

fn simulate(factory: &dyn EnvFactory, run: &FrozenRun, episodes: usize, random: bool) -> u64 {
    let mut env = factory.make(run.task()).unwrap();
    let spec = env.spec().clone();
    let mut obs = vec![0.0; spec.obs_dim];
    let mut action = vec![0.0; spec.action_dim];
    let mut steps = 0;
    for i in 0..2 * episodes as u64 {
        // Canonical reset seeds (each twice over, as eval's two modes).
        let e = i / 2;
        env.reset(reset_seed(0, Stream::Canonical, e), &mut obs).expect("a native task does not fail");
        let mut rng = noise_rng(0, Stream::Canonical, e);
        for _ in 0..spec.max_episode_steps {
            for (k, a) in action.iter_mut().enumerate() {
                *a = if random {
                    rng.random_range(spec.action_low[k]..spec.action_high[k])
                } else {
                    0.0f64.clamp(spec.action_low[k], spec.action_high[k])
                };
            }
            steps += 1;
            if env.step(&action, &mut obs).expect("a native task does not fail").done() {
                break;
            }
        }
    }
    steps
}

/// Replays the executed actions of eval's own episodes from the same resets: the same trajectories,
/// simulation only.
fn replay(factory: &dyn EnvFactory, run: &FrozenRun, episodes: &[(u64, Vec<f64>)]) -> u64 {
    let mut env = factory.make(run.task()).unwrap();
    let spec = env.spec().clone();
    let d = spec.action_dim;
    let mut obs = vec![0.0; spec.obs_dim];
    let mut action = vec![0.0; d];
    let mut steps = 0;
    for (e, y) in episodes {
        env.reset(reset_seed(0, Stream::Canonical, *e), &mut obs).expect("a native task does not fail");
        for row in y.chunks(d) {
            for k in 0..d {
                let (lo, hi) = (spec.action_low[k], spec.action_high[k]);
                action[k] = (lo + 0.5 * (row[k] + 1.0) * (hi - lo)).clamp(lo, hi);
            }
            steps += 1;
            if env.step(&action, &mut obs).expect("a native task does not fail").done() {
                break;
            }
        }
    }
    steps
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let run_dir = args.first().expect("usage: eval_vs_simulate RUN_DIR [EPISODES]");
    let episodes: usize = args.get(1).map(|s| s.parse().expect("EPISODES")).unwrap_or(30);
    let run = FrozenRun::open(std::path::Path::new(run_dir), None).unwrap();
    println!(
        "task {}, checkpoint step {}, {episodes} + {episodes} episodes, RAYON_NUM_THREADS={}",
        run.task().name,
        run.step,
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into())
    );
    let s = EvalSettings { episodes, ..EvalSettings::default() };
    let mut eval_steps = 0;
    let e = measure(|| {
        let v = evaluate(&run, &TaskRegistry, &s).unwrap();
        eval_steps =
            v.stochastic.returns.lengths.iter().chain(&v.deterministic.returns.lengths).map(|&l| l as u64).sum::<u64>();
        eval_steps
    });
    let mut own = Vec::new();
    for mode in [eval::collect::Mode::Stochastic, eval::collect::Mode::Deterministic] {
        let c = eval::collect::collect(
            run.policy(),
            &TaskRegistry,
            run.task(),
            0,
            Stream::Canonical,
            episodes,
            mode,
            eval::collect::Record::ACTIONS,
        )
        .unwrap();
        own.extend(c.episodes.into_iter().enumerate().map(|(i, ep)| (i as u64, ep.y)));
    }
    let p = measure(|| replay(&TaskRegistry, &run, &own));
    let z = measure(|| simulate(&TaskRegistry, &run, episodes, false));
    let r = measure(|| simulate(&TaskRegistry, &run, episodes, true));
    println!(
        "{:<40} {:>8} {:>9} {:>9} {:>12} {:>10}",
        "variant", "steps", "wall s", "CPU s", "CPU steps/s", "CPU/replay"
    );
    for (name, (steps, wall, cpu)) in [
        ("canonical eval (bppo eval)", e),
        ("replay eval's actions (same trajectories)", p),
        ("simulate, zero actions", z),
        ("simulate, uniform random actions", r),
    ] {
        println!(
            "{name:<40} {steps:>8} {wall:>9.2} {cpu:>9.2} {:>12.0} {:>10.3}",
            steps as f64 / cpu,
            (cpu / steps as f64) / (p.2 / p.0 as f64)
        );
    }
}
