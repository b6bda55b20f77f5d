//! Running observation and reward normalisation, matching Gymnasium 0.29's `NormalizeObservation` and
//! `NormalizeReward` wrappers followed by CleanRL's `[-10, 10]` clips.
//!
//! * `RunningMeanStd` (gymnasium `utils/running_mean_std`): mean 0, var 1, count 1e-4 initially;
//!   a batch with mean `b`, population variance `s2` and count `n` updates by the parallel rule
//!   `delta = b - mean`, `tot = count + n`, `mean += delta n / tot`,
//!   `var = (var count + s2 n + delta^2 count n / tot) / tot`, `count = tot`.
//! * Observations: every observation an environment returns (after `reset` and after every `step`,
//!   including the terminal one before an auto-reset) updates the statistics as a batch of one, and is
//!   then normalised as `(obs - mean) / sqrt(var + 1e-8)` and clipped.
//! * Rewards: each environment keeps a discounted return `R = R gamma (1 - terminated) + r` (only a
//!   termination resets it, as in Gymnasium); the statistics are updated with `R` and the reward is
//!   scaled by `1 / sqrt(var + 1e-8)` (not centred) and clipped.
//!
//! CleanRL wraps each sub-environment separately, and so does the trainer: every environment keeps
//! its own observation and return statistics. The policy carries environment 0's observation
//! statistics (what `bppo.cleanrl_ppo` saves beside its model), and the resume state all of them.
//! Because no environment's normalisation depends on another's, the environments of a rollout run
//! on their own threads without meeting at every step (`crate::trainer`).

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
}

impl RunningMeanStd {
    pub fn new(dim: usize) -> Self {
        Self { mean: vec![0.0; dim], var: vec![1.0; dim], count: 1e-4 }
    }

    /// Update with a single sample (a batch of one: batch variance 0).
    pub fn update_one(&mut self, x: &[f64]) {
        let n = 1.0;
        let tot = self.count + n;
        for i in 0..self.mean.len() {
            let delta = x[i] - self.mean[i];
            self.mean[i] += delta * n / tot;
            let m2 = self.var[i] * self.count + delta * delta * self.count * n / tot;
            self.var[i] = m2 / tot;
        }
        self.count = tot;
    }

    /// Update with a batch of `rows` samples (row-major), by the parallel rule.
    pub fn update_batch(&mut self, xs: &[f64], rows: usize) {
        let d = self.mean.len();
        let n = rows as f64;
        let tot = self.count + n;
        for i in 0..d {
            let bm = (0..rows).map(|r| xs[r * d + i]).sum::<f64>() / n;
            let bv = (0..rows).map(|r| (xs[r * d + i] - bm).powi(2)).sum::<f64>() / n;
            let delta = bm - self.mean[i];
            self.mean[i] += delta * n / tot;
            let m2 = self.var[i] * self.count + bv * n + delta * delta * self.count * n / tot;
            self.var[i] = m2 / tot;
        }
        self.count = tot;
    }
}

pub const NORMALIZE_EPSILON: f64 = 1e-8;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNormalizer {
    pub rms: RunningMeanStd,
    pub clip: f64,
}

impl ObsNormalizer {
    pub fn new(dim: usize, clip: f64) -> Self {
        Self { rms: RunningMeanStd::new(dim), clip }
    }

    /// Normalises with the current (frozen) statistics.
    pub fn apply(&self, obs: &[f64], out: &mut [f64]) {
        for i in 0..obs.len() {
            let z = (obs[i] - self.rms.mean[i]) / (self.rms.var[i] + NORMALIZE_EPSILON).sqrt();
            out[i] = z.clamp(-self.clip, self.clip);
        }
    }

    /// Updates the statistics with `obs`, then normalises it (Gymnasium's order).
    pub fn update_apply(&mut self, obs: &[f64], out: &mut [f64]) {
        self.rms.update_one(obs);
        self.apply(obs, out);
    }
}

/// Every environment's `NormalizeReward`: its discounted return and that return's statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RewardNormalizer {
    /// Return statistics of every environment. (A state written when the environments shared one
    /// set holds a single entry; [`RewardNormalizer::fits`] tells whether it can be resumed.)
    #[serde(deserialize_with = "one_or_many")]
    pub rms: Vec<RunningMeanStd>,
    /// Discounted return of every environment.
    pub returns: Vec<f64>,
    pub gamma: f64,
    pub clip: f64,
}

impl RewardNormalizer {
    pub fn new(num_envs: usize, gamma: f64, clip: f64) -> Self {
        Self { rms: vec![RunningMeanStd::new(1); num_envs], returns: vec![0.0; num_envs], gamma, clip }
    }

    /// Whether this state has statistics for each of `num_envs` environments.
    pub fn fits(&self, num_envs: usize) -> bool {
        self.rms.len() == num_envs && self.returns.len() == num_envs
    }

    /// The scaling of environment 0's frozen normaliser (what the gradient audit applies to the
    /// rewards of its buffers: the statistics stop where the checkpoint stopped them).
    pub fn frozen(&self) -> FrozenRewardScale {
        FrozenRewardScale { scale: 1.0 / (self.rms[0].var[0] + NORMALIZE_EPSILON).sqrt(), clip: self.clip }
    }

    /// Scales the raw reward of environment `env` after one step.
    pub fn step(&mut self, env: usize, reward: f64, terminated: bool) -> f64 {
        let keep = if terminated { 0.0 } else { 1.0 };
        self.returns[env] = self.returns[env] * self.gamma * keep + reward;
        let rms = &mut self.rms[env];
        rms.update_one(&[self.returns[env]]);
        (reward / (rms.var[0] + NORMALIZE_EPSILON).sqrt()).clamp(-self.clip, self.clip)
    }
}

/// Reads a list of statistics, or the single set of a state written before there was one per
/// environment.
fn one_or_many<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<RunningMeanStd>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum OneOrMany {
        Many(Vec<RunningMeanStd>),
        One(RunningMeanStd),
    }
    Ok(match OneOrMany::deserialize(d)? {
        OneOrMany::Many(v) => v,
        OneOrMany::One(r) => vec![r],
    })
}

/// A reward normaliser's scaling, no longer updated: `clamp(r * scale, -clip, clip)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrozenRewardScale {
    pub scale: f64,
    pub clip: f64,
}

impl FrozenRewardScale {
    pub fn apply(&self, reward: f64) -> f64 {
        (reward * self.scale).clamp(-self.clip, self.clip)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_stats_match_direct_formulas() {
        // After n single updates from the prior (mean 0, var 1, count 1e-4), the statistics equal the
        // pooled mean and variance of {prior pseudo-sample mass 1e-4 with var 1} and the data.
        let xs = [1.0, 4.0, -2.0, 0.5, 3.0];
        let mut one = RunningMeanStd::new(1);
        for x in xs {
            one.update_one(&[x]);
        }
        let c0 = 1e-4;
        let n = xs.len() as f64;
        let tot = c0 + n;
        let mean = xs.iter().sum::<f64>() / tot; // prior mean is 0
        let m2 = c0 * 1.0 + c0 * mean * mean + xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>();
        assert!((one.mean[0] - mean).abs() < 1e-12);
        assert!((one.var[0] - m2 / tot).abs() < 1e-12);
        assert!((one.count - tot).abs() < 1e-12);
        let mut batch = RunningMeanStd::new(1);
        batch.update_batch(&xs, 5);
        assert!((batch.mean[0] - mean).abs() < 1e-12 && (batch.var[0] - m2 / tot).abs() < 1e-12);
    }

    #[test]
    fn observation_normaliser_clips_and_freezes() {
        let mut n = ObsNormalizer::new(2, 10.0);
        let mut out = [0.0; 2];
        n.update_apply(&[1.0, 1e9], &mut out);
        // After one update: mean ~ x, var ~ tiny -> huge z clipped to 10.
        assert!(out[0].abs() < 1e-2);
        let before = n.clone();
        n.apply(&[5.0, -1e12], &mut out);
        assert_eq!(out[1], -10.0);
        assert_eq!(n, before, "apply must not update");
    }

    #[test]
    fn reward_normaliser_uses_discounted_return_variance() {
        let mut rn = RewardNormalizer::new(1, 0.9, 10.0);
        let rewards = [1.0, 2.0, 0.5, 1.0];
        let mut rms = RunningMeanStd::new(1);
        let mut ret = 0.0;
        for (t, &r) in rewards.iter().enumerate() {
            let terminated = t == 1;
            let got = rn.step(0, r, terminated);
            ret = ret * 0.9 * if terminated { 0.0 } else { 1.0 } + r;
            rms.update_one(&[ret]);
            let want = (r / (rms.var[0] + 1e-8).sqrt()).clamp(-10.0, 10.0);
            assert!((got - want).abs() < 1e-15);
        }
        // Truncation does not reset the return, termination does.
        assert!((rn.returns[0] - ((2.0 * 0.9 + 0.5) * 0.9 + 1.0)).abs() < 1e-15);
    }

    #[test]
    fn each_environment_keeps_its_own_return_statistics() {
        let mut two = RewardNormalizer::new(2, 0.9, 10.0);
        let mut alone = RewardNormalizer::new(1, 0.9, 10.0);
        for t in 0..6 {
            let r = 1.0 + t as f64;
            assert_eq!(two.step(1, r, t == 3).to_bits(), alone.step(0, r, t == 3).to_bits());
            two.step(0, -50.0 * r, false);
        }
        assert_eq!(two.rms[1], alone.rms[0]);
        assert!(two.fits(2) && !two.fits(3));
        // A state with one shared set still reads (and does not fit two environments).
        let old = r#"{"rms":{"mean":[0.5],"var":[2.0],"count":3.0},"returns":[1.0,2.0],"gamma":0.9,"clip":10.0}"#;
        let read: RewardNormalizer = serde_json::from_str(old).unwrap();
        assert_eq!(read.rms.len(), 1);
        assert!(!read.fits(2) && read.frozen().scale == 1.0 / (2.0f64 + 1e-8).sqrt());
    }
}
