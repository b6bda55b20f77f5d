//! The rollout buffer shared by the trainer and the frozen-buffer gradient audit (SB3's
//! `RolloutBuffer`): `T x N` rows in `t * N + k` order (stream `k` at step `t`), the stored samples
//! with their log-densities and values, rewards as the loss sees them, done flags, and the GAE
//! advantages and returns computed once the rollout is complete.

use sha2::{Digest, Sha256};

use crate::gae::gae;
use nn::real::Real;

#[derive(Clone, Debug, Default, PartialEq)]
pub struct RolloutBuffer<T: Real> {
    /// Number of parallel streams N.
    pub num_envs: usize,
    /// Normalised observations, in the network's precision.
    pub obs: Vec<T>,
    /// Stored samples: latent `u` (Gaussian heads) or Beta `x`.
    pub samples: Vec<f64>,
    /// Actor outputs at sampling time.
    pub actor_out: Vec<f64>,
    pub logp: Vec<f64>,
    pub values: Vec<f64>,
    /// Rewards after reward normalisation and the SB3 timeout bootstrap.
    pub rewards: Vec<f64>,
    /// The transition ended an episode (terminated or truncated).
    pub dones: Vec<bool>,
    pub advantages: Vec<f64>,
    pub returns: Vec<f64>,
}

impl<T: Real> RolloutBuffer<T> {
    pub fn new(num_envs: usize) -> Self {
        Self { num_envs, ..Default::default() }
    }

    /// Empties the buffer, keeping its allocations.
    pub fn clear(&mut self) {
        for v in [&mut self.samples, &mut self.actor_out, &mut self.logp, &mut self.values, &mut self.rewards] {
            v.clear();
        }
        self.obs.clear();
        self.dones.clear();
        self.advantages.clear();
        self.returns.clear();
    }

    /// Rows stored so far.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Appends observations (f64, stored in `T`).
    pub fn push_obs(&mut self, obs: &[f64]) {
        self.obs.extend(obs.iter().map(|&x| T::from_f64(x)));
    }

    /// Appends what the policy produced for one or more rows.
    pub fn push_policy(&mut self, actor_out: &[f64], values: &[f64]) {
        self.actor_out.extend_from_slice(actor_out);
        self.values.extend_from_slice(values);
    }

    /// Appends one row's sample and its log-density.
    pub fn push_sample(&mut self, sample: &[f64], logp: f64) {
        self.samples.extend_from_slice(sample);
        self.logp.push(logp);
    }

    /// Appends one row's reward (as the loss sees it) and done flag.
    pub fn push_outcome(&mut self, reward: f64, done: bool) {
        self.rewards.push(reward);
        self.dones.push(done);
    }

    /// SB3's timeout bootstrap: adds `gamma * V(terminal observation)` to the reward of `row`.
    pub fn bootstrap_timeout(&mut self, row: usize, gamma: f64, terminal_value: f64) {
        self.rewards[row] += gamma * terminal_value;
    }

    /// GAE over the complete rollout; `last_values` are the values of the observations after it.
    pub fn compute_advantages(&mut self, last_values: &[f64], gamma: f64, lambda: f64) {
        let rows = self.len();
        self.advantages.resize(rows, 0.0);
        self.returns.resize(rows, 0.0);
        gae(
            &self.rewards,
            &self.values,
            &self.dones,
            last_values,
            self.num_envs,
            gamma,
            lambda,
            &mut self.advantages,
            &mut self.returns,
        );
    }

    /// Fraction of the return variance the values explain (NaN when the returns are constant).
    pub fn explained_variance(&self) -> f64 {
        let var = |xs: &mut dyn Iterator<Item = f64>| {
            let v: Vec<f64> = xs.collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64
        };
        let var_y = var(&mut self.returns.iter().copied());
        if var_y == 0.0 {
            f64::NAN
        } else {
            1.0 - var(&mut self.returns.iter().zip(&self.values).map(|(a, b)| a - b)) / var_y
        }
    }

    /// SHA-256 of observations, samples, rewards and done flags: two buffers with the same
    /// fingerprint hold the same data.
    pub fn fingerprint(&self) -> String {
        let mut h = Sha256::new();
        for x in
            self.obs.iter().map(|x| x.to_f64()).chain(self.samples.iter().copied()).chain(self.rewards.iter().copied())
        {
            h.update(x.to_le_bytes());
        }
        h.update(self.dones.iter().map(|&d| d as u8).collect::<Vec<_>>());
        hex::encode(h.finalize())
    }
}
