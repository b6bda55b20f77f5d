//! The rollout: every environment stepped `num_steps` times with actions sampled from the policy,
//! into the rollout buffer (rewards normalised and, under SB3's convention, timeouts bootstrapped).
//!
//! Environments do not depend on each other between steps: each has its own normalisers, the
//! forward pass of a state does not depend on the other rows of its batch (the bits of
//! `nn::mlp::PackedMlp` and `Mlp::forward` are those of a row alone), and the action noise of a
//! Gaussian head is a fixed count of standard normals per state, drawn here for the whole rollout
//! in the order one step after another would draw them (step, environment, dimension). So the
//! environments run in groups, one group per thread, each group a whole rollout of its own with
//! its own forward passes ([`envs::VecEnv::run_groups`]), and the threads meet once per rollout
//! instead of at every step: a thread that another job preempts delays its own group and no other.
//! The buffer is then filled in the order of the lock-step rollout, which gives the same bits.

use rand_distr::{Distribution, StandardNormal};
use std::sync::Mutex;

use envs::vec_env::{EnvGroup, EpisodeSummary, VecStep};
use nn::mlp::FEW_ROWS;
use nn::real::Real;
use nn::threads::UpdateThreads;

use super::{RolloutStats, Trainer};
use crate::config::Truncation;
use crate::error::{PpoError, Result};
use crate::head::ClipCounts;
use crate::normalize::ObsNormalizer;
use crate::policy::PolicyWorkspace;

/// One environment's part of a rollout collected in groups, in step order.
#[derive(Default)]
struct EnvRollout {
    /// The environment's current normalised observation.
    obs: Vec<f64>,
    norm: Option<ObsNormalizer>,
    /// Per step: the observation the policy saw, its sample, log-density, actor outputs and value.
    seen: Vec<f64>,
    samples: Vec<f64>,
    logp: Vec<f64>,
    actor_out: Vec<f64>,
    values: Vec<f64>,
    /// Per step: the raw reward, and whether the step terminated or ended the episode.
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    dones: Vec<bool>,
    /// Steps that timed out under SB3's convention, with the value of their terminal observation.
    timeouts: Vec<(usize, f64)>,
    /// Episodes that ended, with the step that ended them.
    finished: Vec<(usize, EpisodeSummary)>,
    counts: ClipCounts,
    error: Option<PpoError>,
}

impl<T: Real> Trainer<T> {
    /// Steps every environment `num_steps` times with actions sampled from the policy, filling the
    /// rollout buffer (see the module docs).
    pub(super) fn collect_rollout(&mut self) -> Result<RolloutStats> {
        match (self.policy.head.normals_per_sample(), &self.policy.head.gsde) {
            (Some(per_sample), None) => self.collect_rollout_in_groups(per_sample),
            _ => self.collect_rollout_in_lockstep(),
        }
    }

    fn collect_rollout_in_groups(&mut self, per_sample: usize) -> Result<RolloutStats> {
        let (n_envs, steps) = (self.cfg.num_envs, self.cfg.num_steps);
        let (od, ad) = (self.spec.obs_dim, self.spec.action_dim);
        let rng = &mut self.rng_action;
        let normals: Vec<f64> = (0..steps * n_envs * per_sample).map(|_| StandardNormal.sample(&mut *rng)).collect();
        let mut norms = std::mem::take(&mut self.obs_norms).into_iter();
        let records: Vec<Mutex<EnvRollout>> = (0..n_envs)
            .map(|k| {
                Mutex::new(EnvRollout {
                    obs: self.current_obs[k * od..(k + 1) * od].to_vec(),
                    norm: norms.next(),
                    ..Default::default()
                })
            })
            .collect();
        let largest_group = n_envs.div_ceil(self.vec_env.threads());
        // The parameters stay fixed through the rollout: one packed snapshot serves every step.
        let nets = (largest_group < FEW_ROWS).then(|| self.policy.rollout_nets());
        let (policy, cfg) = (&self.policy, &self.cfg);
        let run_group = |g: &mut EnvGroup<'_>| {
            let first = g.indices().start;
            let mut recs: Vec<_> = g.indices().map(|k| records[k].lock().unwrap_or_else(|e| e.into_inner())).collect();
            let n = recs.len();
            // The group's thread is one of the environments' threads; the update's threads are
            // not for it.
            let serial = UpdateThreads::default();
            let mut ws = PolicyWorkspace::<T>::default();
            let (mut obs, mut out, mut values) = (Vec::new(), Vec::new(), Vec::new());
            let (mut actions, mut sample, mut term_obs) = (vec![0.0; n * ad], vec![0.0; ad], vec![0.0; od]);
            let mut vstep = VecStep::default();
            let w = policy.head.actor_outputs();
            let mut run = || -> Result<()> {
                for t in 0..steps {
                    obs.clear();
                    for r in &recs {
                        obs.extend_from_slice(&r.obs);
                    }
                    policy.forward_normalized_with(
                        nets.as_ref(),
                        &serial,
                        &obs,
                        n,
                        &mut ws,
                        &mut out,
                        Some(&mut values),
                    );
                    for (j, r) in recs.iter_mut().enumerate() {
                        let row = &out[j * w..(j + 1) * w];
                        let k = first + j;
                        let e = &normals[(t * n_envs + k) * per_sample..(t * n_envs + k + 1) * per_sample];
                        let logp = policy.head.sample_from_normals(row, &policy.log_std, e, &mut sample);
                        policy.head.execute(&sample, &mut actions[j * ad..(j + 1) * ad], &mut r.counts);
                        r.seen.extend_from_slice(&obs[j * od..(j + 1) * od]);
                        r.samples.extend_from_slice(&sample);
                        r.logp.push(logp);
                        r.actor_out.extend_from_slice(row);
                        r.values.push(values[j]);
                    }
                    g.step(&actions, &mut vstep)?;
                    let mut timeouts: Vec<(usize, Vec<f64>)> = Vec::new();
                    for (j, r) in recs.iter_mut().enumerate() {
                        let done = vstep.done(j);
                        if done {
                            // The terminal observation is what the wrapped environment returned.
                            let t_raw = &vstep.terminal_obs[j * od..(j + 1) * od];
                            match r.norm.as_mut() {
                                Some(nm) => nm.update_apply(t_raw, &mut term_obs),
                                None => term_obs.copy_from_slice(t_raw),
                            }
                            if cfg.truncation == Truncation::Sb3 && vstep.truncated[j] && !vstep.terminated[j] {
                                timeouts.push((j, term_obs.clone()));
                            }
                        }
                        let EnvRollout { obs: current, norm, .. } = &mut **r;
                        match norm.as_mut() {
                            Some(nm) => nm.update_apply(g.obs(j), current),
                            None => current.copy_from_slice(g.obs(j)),
                        }
                        r.rewards.push(vstep.reward[j]);
                        r.terminated.push(vstep.terminated[j]);
                        r.dones.push(done);
                    }
                    for f in &vstep.finished {
                        recs[f.env_index - first].finished.push((t, f.clone()));
                    }
                    if !timeouts.is_empty() {
                        let o: Vec<f64> = timeouts.iter().flat_map(|(_, o)| o.iter().copied()).collect();
                        let (mut o2, mut v2) = (Vec::new(), Vec::new());
                        policy.forward_normalized_with(
                            nets.as_ref(),
                            &serial,
                            &o,
                            timeouts.len(),
                            &mut ws,
                            &mut o2,
                            Some(&mut v2),
                        );
                        for (&(j, _), v) in timeouts.iter().zip(v2) {
                            recs[j].timeouts.push((t, v));
                        }
                    }
                }
                Ok(())
            };
            if let Err(e) = run() {
                recs[0].error = Some(e);
            }
        };
        self.vec_env.run_groups(&run_group);
        let mut records: Vec<EnvRollout> =
            records.into_iter().map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner())).collect();
        // The lowest-numbered group's error, whatever the thread count.
        if let Some(e) = records.iter_mut().find_map(|r| r.error.take()) {
            return Err(e);
        }
        self.fill_buffer_in_step_order(records, steps)
    }

    /// Moves the environments' records into the buffer row by row (`t * N + k`), applies the reward
    /// normaliser and the timeout bootstrap, and keeps each environment's state.
    fn fill_buffer_in_step_order(&mut self, mut records: Vec<EnvRollout>, steps: usize) -> Result<RolloutStats> {
        let (n_envs, od, ad) = (self.cfg.num_envs, self.spec.obs_dim, self.spec.action_dim);
        let w = self.policy.head.actor_outputs();
        let mut stats = RolloutStats::default();
        self.rollout.clear();
        let mut next_timeout = vec![0; n_envs];
        let mut next_finished = vec![0; n_envs];
        for t in 0..steps {
            // Each kind of row goes to its own column of the buffer, so one pass over the
            // environments keeps every column in `t * N + k` order.
            for (k, r) in records.iter().enumerate() {
                self.rollout.push_obs(&r.seen[t * od..(t + 1) * od]);
                self.rollout.push_sample(&r.samples[t * ad..(t + 1) * ad], r.logp[t]);
                self.rollout.push_policy(&r.actor_out[t * w..(t + 1) * w], &r.values[t..t + 1]);
                let mut rew = r.rewards[t];
                if let Some(rn) = self.reward_norm.as_mut() {
                    rew = rn.step(k, rew, r.terminated[t]);
                }
                self.rollout.push_outcome(rew, r.dones[t]);
                if let Some(&(at, v)) = r.timeouts.get(next_timeout[k])
                    && at == t
                {
                    self.rollout.bootstrap_timeout(t * n_envs + k, self.cfg.gamma, v);
                    next_timeout[k] += 1;
                }
                if let Some((at, f)) = r.finished.get(next_finished[k])
                    && *at == t
                {
                    stats.episodes += 1;
                    stats.return_sum += f.episode_return;
                    stats.length_sum += f.length as f64;
                    next_finished[k] += 1;
                }
            }
        }
        for (k, r) in records.iter_mut().enumerate() {
            self.current_obs[k * od..(k + 1) * od].copy_from_slice(&r.obs);
            stats.counts.latent_components += r.counts.latent_components;
            stats.counts.latent_steps += r.counts.latent_steps;
            stats.counts.beta_edge_clamps += r.counts.beta_edge_clamps;
            if let Some(n) = r.norm.take() {
                self.obs_norms.push(n);
            }
        }
        Ok(stats)
    }

    /// [`Trainer::collect_rollout`] one step at a time, all environments together: for heads whose
    /// samples take a varying number of draws (Beta) or whose noise is a matrix drawn during the
    /// rollout (gSDE), the noise stream cannot be drawn ahead.
    fn collect_rollout_in_lockstep(&mut self) -> Result<RolloutStats> {
        let (n_envs, steps) = (self.cfg.num_envs, self.cfg.num_steps);
        let (od, ad) = (self.spec.obs_dim, self.spec.action_dim);
        let w = self.policy.head.actor_outputs();
        self.rollout.clear();
        let mut stats = RolloutStats::default();
        let mut vstep = VecStep::default();
        let (mut out, mut values) = (Vec::new(), Vec::new());
        let mut sample = vec![0.0; ad];
        let mut actions = vec![0.0; n_envs * ad];
        let mut term_obs = vec![0.0; od];
        let gsde = self.policy.head.gsde;
        let mut phi = Vec::new();
        // The parameters stay fixed through the rollout: one packed snapshot serves every step.
        let nets = (n_envs < FEW_ROWS).then(|| self.policy.rollout_nets());
        for t in 0..steps {
            self.policy.forward_normalized_with(
                nets.as_ref(),
                &self.threads,
                &self.current_obs,
                n_envs,
                &mut self.ws,
                &mut out,
                Some(&mut values),
            );
            self.rollout.push_obs(&self.current_obs);
            // gSDE: one exploration matrix per environment, drawn in environment order from the
            // action-noise stream at the rollout's start and every `sample_freq` steps.
            if let Some(g) = &gsde
                && g.redraw_at(t)
            {
                self.gsde_noise.resize_with(n_envs, Vec::new);
                for e in &mut self.gsde_noise {
                    g.draw_matrix(&self.policy.log_std, &mut self.rng_action, e);
                }
            }
            for i in 0..n_envs {
                let row = &out[i * w..(i + 1) * w];
                let logp = match &gsde {
                    None => self.policy.head.sample(
                        row,
                        &self.policy.log_std,
                        &mut self.rng_action,
                        &mut sample,
                        &mut stats.counts,
                    )?,
                    Some(g) => {
                        self.policy.features(&self.ws.actor_tape, i, &mut phi);
                        g.sample(&phi, &self.gsde_noise[i], &row[..ad], &row[ad..], &mut sample)
                    }
                };
                self.policy.head.execute(&sample, &mut actions[i * ad..(i + 1) * ad], &mut stats.counts);
                self.rollout.push_sample(&sample, logp);
            }
            self.rollout.push_policy(&out, &values);
            self.vec_env.step(&actions, &mut vstep)?;
            let raw = self.vec_env.obs().to_vec();
            let mut timeouts: Vec<(usize, Vec<f64>)> = Vec::new();
            for i in 0..n_envs {
                let done = vstep.done(i);
                if done {
                    // The terminal observation is what the wrapped environment returned from `step`.
                    let t_raw = &vstep.terminal_obs[i * od..(i + 1) * od];
                    match self.obs_norms.get_mut(i) {
                        Some(n) => n.update_apply(t_raw, &mut term_obs),
                        None => term_obs.copy_from_slice(t_raw),
                    }
                    if self.cfg.truncation == Truncation::Sb3 && vstep.truncated[i] && !vstep.terminated[i] {
                        timeouts.push((i, term_obs.clone()));
                    }
                }
                self.observe(&raw[i * od..(i + 1) * od], i);
                let mut rew = vstep.reward[i];
                if let Some(rn) = self.reward_norm.as_mut() {
                    rew = rn.step(i, rew, vstep.terminated[i]);
                }
                self.rollout.push_outcome(rew, done);
            }
            if !timeouts.is_empty() {
                let obs: Vec<f64> = timeouts.iter().flat_map(|(_, o)| o.iter().copied()).collect();
                let (mut o2, mut v2) = (Vec::new(), Vec::new());
                self.policy.forward_normalized_with(
                    nets.as_ref(),
                    &self.threads,
                    &obs,
                    timeouts.len(),
                    &mut self.ws,
                    &mut o2,
                    Some(&mut v2),
                );
                let base = self.rollout.len() - n_envs;
                for (j, (i, _)) in timeouts.iter().enumerate() {
                    self.rollout.bootstrap_timeout(base + i, self.cfg.gamma, v2[j]);
                }
            }
            for f in &vstep.finished {
                stats.episodes += 1;
                stats.return_sum += f.episode_return;
                stats.length_sum += f.length as f64;
            }
        }
        Ok(stats)
    }
}
