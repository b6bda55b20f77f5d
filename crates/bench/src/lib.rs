//! Measurements, kept out of the crates they measure: `tasks` times raw MuJoCo stepping, the native
//! tasks, vector environments and dm_control through Python; `update` times one PPO update phase
//! on stand-in data of a task's dimensions; `replay` times the bare physics of a training run's own
//! dog-stand trajectories; `peak` measures the cores' f32 FMA peak (the update's arithmetic limit);
//! `alternation` times two pieces of code against each other for the
//! `cargo bench` targets. The CLI's `bppo bench` and `bppo env bench` print them,
//! and `cargo bench -p bench` runs the same measurements without the CLI. This crate sits at the
//! edge (its callers print its reports), so it reports errors with `anyhow`.

pub mod alternation;
pub mod peak;
pub mod replay;
pub mod tasks;
pub mod update;
