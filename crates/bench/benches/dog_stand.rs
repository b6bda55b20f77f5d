//! `cargo bench -p bench --bench dog_stand [-- STEPS REPEATS]`: the same measurement as
//! `bppo env bench --task dog-stand` (see `bench::tasks`).

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let steps = args.first().map(|s| s.parse()).transpose()?.unwrap_or(3000);
    let repeats = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let settings = bench::tasks::BenchSettings { steps, repeats, python: Some(gym_bridge::python::interpreter()) };
    print!("{}", bench::tasks::run(&settings)?);
    Ok(())
}
