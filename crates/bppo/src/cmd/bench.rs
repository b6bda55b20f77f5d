//! `bppo bench ...`: performance measurements (results go to BENCHMARKS.md; never thresholds in
//! tests). Other families add their own subcommand variant here.

use std::process::ExitCode;

use clap::{Args, Subcommand};
use ppo::bench::bench_update;
use ppo::config::{Condition, Precision};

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

#[derive(Args)]
struct UpdateArgs {
    /// dog, myoleg or all.
    #[arg(long, default_value = "all")]
    size: String,
    /// f32, f64 or all.
    #[arg(long, default_value = "all")]
    precision: String,
    /// Entropy condition of the measured loss (the numbers include executed, K = 4).
    #[arg(long, default_value = "executed")]
    condition: String,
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
    let sizes: Vec<&str> = match a.size.as_str() {
        "all" => vec!["dog", "myoleg"],
        "dog" => vec!["dog"],
        "myoleg" => vec!["myoleg"],
        other => anyhow::bail!("unknown --size {other:?}; expected dog, myoleg or all"),
    };
    let precisions: Vec<Precision> = match a.precision.as_str() {
        "all" => vec![Precision::F32, Precision::F64],
        "f32" => vec![Precision::F32],
        "f64" => vec![Precision::F64],
        other => anyhow::bail!("unknown --precision {other:?}; expected f32, f64 or all"),
    };
    let condition: Condition = a.condition.parse()?;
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
