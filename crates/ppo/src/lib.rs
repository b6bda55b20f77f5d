//! Bounded-action PPO: hand-written MLPs, policy heads, the paper's entropy conditions and
//! mean penalties, GAE, normalisers, the CleanRL/SB3 presets, checkpoints and bit-exact resume.
//!
//! # Library API for other crates (evaluator, audits)
//!
//! * **Conditions and heads** — [`objective::Objective::resolve`] turns a condition and a
//!   [`head::HeadKind`] into the entropy term, its noise draws and the mean penalty; the head's
//!   rules ([`head_kind::HeadKind::has_latent_gaussian`], [`objective::EntropyTerm::for_head`], `margin`) are asked, never
//!   re-implemented. [`head::ActionHead::boundary`] and [`head::ActionHead::entropy_grad`] give the
//!   geometry and the entropy of a head.
//! * **Load a checkpoint** — [`checkpoint::load_policy`]`(path)` returns a [`checkpoint::LoadedPolicy`]:
//!   `policy: Box<dyn `[`policy::PolicyEval`]`>` (weights + the *frozen* observation normaliser, any
//!   precision) and `meta: `[`checkpoint::CheckpointMeta`] (numeric `step`, `kind`, resolved `config`,
//!   `head`, reward-normaliser state, code revision). Checkpoints live in `RUN/checkpoints/step-<12
//!   digits>.safetensors` (+ `.json` sidecar); [`checkpoint::list_checkpoints`] lists them by numeric
//!   step; `RUN/checkpoints.sha256` holds their SHA-256.
//! * **Run the policy** — `PolicyEval::normalize_obs(raw, out)`, `actor_outputs_raw(raw, n)` /
//!   `actor_outputs_normalized(obs, n)` (mu per state for Gaussian heads; `2d` pre-softplus Beta
//!   outputs), `log_std()` (state-independent log sigma), `values_normalized`, `sample(out, rng, ..)`
//!   (caller-supplied RNG; Gaussian heads draw `d` standard normals in dimension order, `u = mu +
//!   sigma * eps`), `execute(sample, action, ..)` (latent -> executed action in the task box, with the
//!   latent interface clip counted), `deterministic_action(out, action)`. `head()` gives the
//!   [`head::ActionHead`] (kind, squash map, box) for geometry.
//! * **Gradient split** — [`loss::minibatch_loss`] with `Some(&mut `[`loss::GradientParts`]`)` returns
//!   `d loss / d mu` per state (`surrogate_out`, `entropy_out`, `penalty_out`, each `n x
//!   actor_outputs`) and `d loss / d log sigma` (`*_log_std`), each term with its coefficient and the
//!   minibatch mean. The frozen-buffer gradient audit (`eval::gradients`) collects its buffers under
//!   the evaluator's seed convention and calls it on the whole buffer.
//! * **Train** — [`run_dir::train`]`(cfg, factory, run_dir, resume, observer)` around the PPO
//!   iteration [`trainer::Trainer::run_iteration`]; configs from [`config::resolve`] /
//!   [`config::TrainConfig::preset`]; rollouts in [`rollout::RolloutBuffer`].
//!
//! Numerics: networks and Adam on their parameters (the `nn` crate) are generic over [`nn::real::Real`] (`f32` default
//! for training speed, `f64` for tests); everything else (losses, distributions, GAE, normalisers,
//! log sigma and its moments) is f64.
//! Every gradient is tested against f64 central differences.

pub mod checkpoint;
pub mod config;
pub mod draws;
pub mod error;
pub mod gsde;

pub use error::{PpoError, Result};
pub mod fast_entropy;
pub mod gae;
pub mod head;
pub mod head_kind;
pub mod loss;
pub mod metrics;
pub mod normalize;
pub mod objective;
pub mod policy;
pub mod rollout;
pub mod run_dir;
pub mod step;
pub mod tensorboard;
pub mod trainer;
