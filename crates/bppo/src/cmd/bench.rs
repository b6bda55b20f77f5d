//! `bppo bench ...`: performance measurements (results go to BENCHMARKS.md; never thresholds in
//! tests). Other families add their own subcommand variant here.

use std::process::ExitCode;

use clap::{Args, Subcommand};
use ppo::bench::bench_update;
use ppo::config::Precision;
use ppo::objective::Condition;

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
}

geometry::named_enum! {
    /// The two network sizes of the paper.
    enum UpdateSize: "size" {
        /// CleanRL Dog-Stand: 223-64-64-38 tanh, 320 minibatches of 64.
        Dog = "dog",
        /// SB3 MyoLeg: 101-512-512-80 ReLU, 160 minibatches of 128.
        Myoleg = "myoleg",
    }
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
    }
}

fn update(a: UpdateArgs) -> anyhow::Result<ExitCode> {
    let sizes: Vec<&str> = match a.size {
        None => vec!["dog", "myoleg"],
        Some(s) => vec![s.name()],
    };
    let precisions: Vec<Precision> = match a.precision {
        None => vec![Precision::F32, Precision::F64],
        Some(p) => vec![p],
    };
    let condition = a.condition;
    if !a.json {
        println!(
            "{:<7} {:<4} {:>7} {:>12} {:>10} {:>14}",
            "size", "prec", "threads", "minibatches", "median_s", "ms/minibatch"
        );
    }
    for size in sizes {
        let threads: &[usize] = if size == "myoleg" { &[1, 2] } else { &[1] };
        for &p in &precisions {
            for &th in threads {
                let t = bench_update(size, p, th, condition, a.repeats)?;
                if a.json {
                    println!("{}", serde_json::to_string(&t)?);
                } else {
                    println!(
                        "{:<7} {:<4} {:>7} {:>8} x{:<3} {:>10.4} {:>14.3}",
                        t.size,
                        t.precision,
                        t.update_threads,
                        t.minibatches,
                        t.minibatch_size,
                        t.median_seconds,
                        t.ms_per_minibatch
                    );
                }
            }
        }
    }
    if !a.json {
        println!(
            "PyTorch is not installed here; reference numbers for CleanRL (0.7-0.8 s Dog-size) and SB3 (1.1-1.3 s MyoLeg-size) are in BENCHMARKS.md."
        );
    }
    Ok(ExitCode::SUCCESS)
}
