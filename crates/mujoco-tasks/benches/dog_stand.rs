//! `cargo bench -p mujoco-tasks --bench dog_stand [-- STEPS REPEATS]`: the same measurement as
//! `bppo env bench --task dog-stand` (see `mujoco_tasks::bench`).

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let steps = args.first().map(|s| s.parse()).transpose()?.unwrap_or(3000);
    let repeats = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let settings =
        mujoco_tasks::bench::BenchSettings { steps, repeats, python: Some(mujoco_tasks::bench::default_python()) };
    print!("{}", mujoco_tasks::bench::run(&settings)?);
    Ok(())
}
