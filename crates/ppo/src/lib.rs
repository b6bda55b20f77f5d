//! Bounded-action PPO (issue 3): hand-written MLPs, policy heads, the paper's entropy conditions and
//! mean penalties, GAE, normalisers, the CleanRL/SB3 presets, checkpoints and bit-exact resume.
//!
//! # Library API for other crates (evaluator, audits)
//!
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
//! * **Frozen buffers with caller-provided seeds** — [`buffer::collect_buffer`]`(policy, cfg,
//!   reward_normalizer, factory, task, steps, episode_seeds, action_rng)` collects an on-policy
//!   [`buffer::OnPolicyBuffer`] (raw + normalised obs, mu, samples, actions, rewards, GAE) resetting
//!   episode `k` with `episode_seeds[k]`; `fingerprint()` hashes it.
//! * **Gradient split** — [`buffer::gradient_parts`]`(policy, cfg, buffer, eps_rng)` returns
//!   [`loss::GradientParts`]: `d loss / d mu` per state (`surrogate_out`, `entropy_out`,
//!   `penalty_out`, each `n x actor_outputs`) and `d loss / d log sigma` (`*_log_std`), each term with
//!   its coefficient and the minibatch mean, for the run's condition. [`loss::minibatch_loss`] is the
//!   same computation on any minibatch.
//! * **Train** — [`trainer::train`]`(cfg, factory, run_dir, resume, observer)`; configs from
//!   [`config::resolve`] / [`config::TrainConfig::preset`].
//!
//! Numerics: networks are generic over [`real::Real`] (`f32` default for training speed, `f64` for
//! tests); everything else (losses, distributions, GAE, normalisers, Adam moments, log sigma) is f64.
//! Every gradient is tested against f64 central differences.

pub mod adam;
pub mod bench;
pub mod buffer;
pub mod checkpoint;
pub mod config;
pub mod fastmath;
pub mod gae;
pub mod head;
pub mod loss;
pub mod mlp;
pub mod normalize;
pub mod policy;
pub mod real;
pub mod tensorboard;
pub mod trainer;
