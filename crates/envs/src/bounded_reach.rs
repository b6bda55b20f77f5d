//! `bounded-reach`: a pure-Rust bounded reaching task for tests and quick experiments.
//!
//! A point `x` in the action box follows the executed action with a first-order lag,
//! `x' = x + rate * (a - x)`. Every episode draws a target per dimension; the per-step reward is
//! `1 - mean_i (x_i - t_i)^2 / 4` (in box coordinates rescaled to [-1, 1]).
//!
//! The geometry is the point of the task. Dimensions are of two kinds:
//! - **bound dimensions** (even indices by default, `bound-dims` of them): the target lies *outside* the
//!   box (`+-1.25` in rescaled coordinates, sign drawn per episode), so the best executed action sits on
//!   a bound and a squashed-Gaussian policy must push its mean far into saturation;
//! - **interior dimensions**: the target is drawn uniformly in `[-0.6, 0.6]` and is reachable exactly,
//!   so the best action is interior and the policy mean must stay near the centre.
//!
//! Latent and executed entropy regularisers therefore disagree on the bound dimensions only, which is
//! what the conditions of the paper are about. Episodes never terminate; they are truncated after
//! `max-steps` steps (default 200).
//!
//! Observation (`2 * action_dim + 1` values): the position `x` and the *clamped* target (both in
//! rescaled [-1, 1] coordinates), then the episode phase `step / max_steps`.
//!
//! Options (`TaskSpec::options`): `action-dim` (default 16), `bound-dims` (default `action-dim / 2`),
//! `box` (`11` for [-1, 1], the default, or `01` for [0, 1]), `max-steps` (default 200), `rate`
//! (default 0.5).

use std::collections::BTreeMap;

use crate::error::{EnvError, Result};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{EnvSpec, StepOutcome};

/// Rescaled coordinate of an out-of-box target on a bound dimension.
const BOUND_TARGET: f64 = 1.25;
/// Interior targets are uniform in `[-INTERIOR_TARGET, INTERIOR_TARGET]`.
const INTERIOR_TARGET: f64 = 0.6;

#[derive(Clone, Debug)]
pub struct BoundedReach {
    spec: EnvSpec,
    /// `is_bound[i]`: dimension `i` has its target outside the box.
    is_bound: Vec<bool>,
    rate: f64,
    /// Position in rescaled [-1, 1] coordinates.
    position: Vec<f64>,
    /// Target in rescaled coordinates (may lie outside [-1, 1] on bound dimensions).
    target: Vec<f64>,
    steps: usize,
}

impl BoundedReach {
    pub const NAME: &'static str = "bounded-reach";

    /// The option keys [`BoundedReach::from_options`] accepts.
    pub const OPTIONS: [&'static str; 5] = ["action-dim", "bound-dims", "box", "max-steps", "rate"];

    /// The default instance: 16 dimensions, 8 of them bound, box [-1, 1], 200 steps.
    pub fn new(action_dim: usize) -> Result<Self> {
        Self::build(action_dim, action_dim / 2, false, 200, 0.5)
    }

    pub fn from_options(options: &BTreeMap<String, String>) -> Result<Self> {
        for key in options.keys() {
            if !Self::OPTIONS.contains(&key.as_str()) {
                return Err(EnvError::unknown_option(Self::NAME, key, &Self::OPTIONS));
            }
        }
        fn parse<T: std::str::FromStr>(options: &BTreeMap<String, String>, key: &str, default: T) -> Result<T>
        where
            T::Err: std::fmt::Display,
        {
            match options.get(key) {
                None => Ok(default),
                Some(v) => v.parse::<T>().map_err(|e| {
                    EnvError::bad_option(
                        BoundedReach::NAME,
                        key,
                        format!("{v:?}"),
                        format!("a {} ({e})", std::any::type_name::<T>()),
                    )
                }),
            }
        }
        let action_dim: usize = parse(options, "action-dim", 16)?;
        let bound_dims: usize = parse(options, "bound-dims", action_dim / 2)?;
        let max_steps: usize = parse(options, "max-steps", 200)?;
        let rate: f64 = parse(options, "rate", 0.5)?;
        let unit_box = match options.get("box").map(String::as_str) {
            None | Some("11") => false,
            Some("01") => true,
            Some(other) => {
                return Err(EnvError::bad_option(
                    Self::NAME,
                    "box",
                    format!("{other:?}"),
                    "\"11\" ([-1, 1]) or \"01\" ([0, 1])",
                ));
            }
        };
        Self::build(action_dim, bound_dims, unit_box, max_steps, rate)
    }

    fn build(action_dim: usize, bound_dims: usize, unit_box: bool, max_steps: usize, rate: f64) -> Result<Self> {
        if action_dim == 0 {
            return Err(EnvError::bad_option(Self::NAME, "action-dim", 0, "at least 1"));
        }
        if bound_dims > action_dim {
            return Err(EnvError::bad_option(
                Self::NAME,
                "bound-dims",
                bound_dims,
                format!("at most action-dim = {action_dim}"),
            ));
        }
        if max_steps == 0 {
            return Err(EnvError::bad_option(Self::NAME, "max-steps", 0, "at least 1"));
        }
        if !(rate > 0.0 && rate <= 1.0) {
            return Err(EnvError::bad_option(Self::NAME, "rate", rate, "a value in (0, 1]"));
        }
        // Bound dimensions are spread out: the even indices first, then odd ones if more are asked for.
        let mut is_bound = vec![false; action_dim];
        let order = (0..action_dim).step_by(2).chain((1..action_dim).step_by(2));
        for i in order.take(bound_dims) {
            is_bound[i] = true;
        }
        let (lo, hi) = if unit_box { (0.0, 1.0) } else { (-1.0, 1.0) };
        let spec = EnvSpec {
            name: Self::NAME.to_string(),
            obs_dim: 2 * action_dim + 1,
            action_dim,
            action_low: vec![lo; action_dim],
            action_high: vec![hi; action_dim],
            control_dt: 0.02,
            max_episode_steps: max_steps,
        };
        Ok(Self { spec, is_bound, rate, position: vec![0.0; action_dim], target: vec![0.0; action_dim], steps: 0 })
    }

    /// Which dimensions have their target outside the box.
    pub fn bound_dims(&self) -> &[bool] {
        &self.is_bound
    }

    fn write_obs(&self, obs: &mut [f64]) {
        let d = self.spec.action_dim;
        assert_eq!(obs.len(), self.spec.obs_dim, "observation buffer length");
        obs[..d].copy_from_slice(&self.position);
        for (o, t) in obs[d..2 * d].iter_mut().zip(&self.target) {
            *o = t.clamp(-1.0, 1.0);
        }
        obs[2 * d] = self.steps as f64 / self.spec.max_episode_steps as f64;
    }
}

impl BoundedReach {
    /// [`crate::Env::reset`] of this task, which cannot fail.
    pub fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for i in 0..self.spec.action_dim {
            self.position[i] = rng.random_range(-1.0..1.0);
            self.target[i] = if self.is_bound[i] {
                if rng.random_bool(0.5) { BOUND_TARGET } else { -BOUND_TARGET }
            } else {
                rng.random_range(-INTERIOR_TARGET..INTERIOR_TARGET)
            };
        }
        self.steps = 0;
        self.write_obs(obs);
    }

    /// [`crate::Env::step`] of this task, which cannot fail.
    pub fn step(&mut self, action: &[f64], obs: &mut [f64]) -> StepOutcome {
        let d = self.spec.action_dim;
        assert_eq!(action.len(), d, "action length");
        let mut sq = 0.0;
        for i in 0..d {
            let (lo, hi) = (self.spec.action_low[i], self.spec.action_high[i]);
            // Actions are promised to be inside the box; clamp anyway so that a caller's rounding
            // (e.g. tanh(u) evaluating to exactly 1) can never move the point outside.
            let a = action[i].clamp(lo, hi);
            let z = 2.0 * (a - lo) / (hi - lo) - 1.0;
            self.position[i] += self.rate * (z - self.position[i]);
            let e = self.position[i] - self.target[i];
            sq += e * e;
        }
        self.steps += 1;
        self.write_obs(obs);
        StepOutcome {
            reward: 1.0 - sq / (4.0 * d as f64),
            terminated: false,
            truncated: self.steps >= self.spec.max_episode_steps,
            unstable: false,
        }
    }
}

crate::impl_infallible_env!(BoundedReach);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Env;

    #[test]
    fn reset_is_a_pure_function_of_the_seed() {
        let mut a = BoundedReach::new(16).unwrap();
        let mut b = BoundedReach::new(16).unwrap();
        let (mut oa, mut ob) = (vec![0.0; 33], vec![0.0; 33]);
        a.reset(7, &mut oa);
        // History must not matter: step b around under another seed first.
        b.reset(8, &mut ob);
        b.step(&[0.3; 16], &mut ob);
        b.reset(7, &mut ob);
        assert_eq!(oa, ob);
        a.reset(9, &mut ob);
        assert_ne!(oa, ob);
    }

    #[test]
    fn saturating_bound_dims_beats_centre() {
        let mut env = BoundedReach::new(4).unwrap();
        let mut obs = vec![0.0; 9];
        env.reset(3, &mut obs);
        // Optimal: push bound dims to the bound on the side of their target, interior dims to the target.
        let optimal: Vec<f64> = (0..4).map(|i| obs[4 + i]).collect();
        let (mut r_opt, mut r_zero) = (0.0, 0.0);
        for _ in 0..200 {
            r_opt += env.step(&optimal, &mut obs).reward;
        }
        env.reset(3, &mut obs);
        let mut last = StepOutcome::default();
        for _ in 0..200 {
            last = env.step(&[0.0; 4], &mut obs);
            r_zero += last.reward;
        }
        assert!(last.truncated && !last.terminated);
        assert!(r_opt > r_zero + 5.0, "optimal {r_opt} vs zero {r_zero}");
        assert!(r_opt <= 200.0);
    }

    #[test]
    fn options_are_validated() {
        let opts = |k: &str, v: &str| BTreeMap::from([(k.to_string(), v.to_string())]);
        assert!(BoundedReach::from_options(&opts("action-dim", "x")).is_err());
        assert!(BoundedReach::from_options(&opts("colour", "1")).is_err());
        assert!(BoundedReach::from_options(&opts("box", "02")).is_err());
        let unit = BoundedReach::from_options(&opts("box", "01")).unwrap();
        assert_eq!(unit.spec().action_low, vec![0.0; 16]);
        let e = BoundedReach::from_options(&opts("action-dim", "6")).unwrap();
        assert_eq!(e.spec().obs_dim, 13);
        assert_eq!(e.bound_dims(), &[true, false, true, false, true, false]);
    }
}
