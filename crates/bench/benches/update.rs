//! Same measurement as `bppo bench update`, without the CLI crate:
//! `cargo bench -p bench --bench update -- [dog|myoleg|all] [repeats] [f32|f64]`.
use bench::update::{UpdateSize, bench_update};
use ppo::config::Precision;
use ppo::objective::Condition;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let size = args.get(1).map(String::as_str).unwrap_or("all");
    let repeats: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let sizes: Vec<UpdateSize> = if size == "all" { UpdateSize::ALL.to_vec() } else { vec![size.parse()?] };
    for s in sizes {
        let precisions = match args.get(3).map(String::as_str) {
            Some("f32") => vec![Precision::F32],
            Some("f64") => vec![Precision::F64],
            _ => vec![Precision::F32, Precision::F64],
        };
        for p in precisions {
            for th in if s == UpdateSize::Myoleg { vec![1, 2] } else { vec![1] } {
                let t = bench_update(s, p, th, Condition::Executed, repeats)?;
                println!("{}", serde_json::to_string(&t)?);
            }
        }
    }
    Ok(())
}
