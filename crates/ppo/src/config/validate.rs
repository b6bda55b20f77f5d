//! [`TrainConfig::validate`]: every field that can be checked without the task.

use super::*;

impl TrainConfig {
    /// Checks every field that can be checked without the task; errors name the field and value.
    pub fn validate(&self) -> Result<()> {
        let positive = |name: &str, v: usize| {
            if v == 0 { Err(PpoError::Config(format!("{name} = 0: expected at least 1"))) } else { Ok(()) }
        };
        positive("num_envs", self.num_envs)?;
        positive("num_steps", self.num_steps)?;
        positive("update_epochs", self.update_epochs)?;
        if self.env_threads == Threads::Count(0) {
            return Err(PpoError::Config("env_threads = 0: expected at least 1, or \"auto\"".into()));
        }
        positive("resume_every", self.resume_every)?;
        let batch = self.batch_size();
        if self.minibatch_size == 0 || self.minibatch_size > batch {
            return Err(PpoError::Config(format!(
                "minibatch_size = {} with a rollout batch of num_envs * num_steps = {batch}: expected 1..={batch}",
                self.minibatch_size
            )));
        }
        if !batch.is_multiple_of(self.minibatch_size) {
            return Err(PpoError::Config(format!(
                "minibatch_size = {} does not divide the rollout batch num_envs * num_steps = {batch}",
                self.minibatch_size
            )));
        }
        if self.norm_adv && self.minibatch_size < 2 {
            return Err(PpoError::Config(
                "minibatch_size = 1 with norm_adv = true: advantage normalisation needs at least 2 samples".into(),
            ));
        }
        if self.total_steps < batch as u64 {
            return Err(PpoError::Config(format!(
                "total_steps = {} is less than one rollout (num_envs * num_steps = {batch})",
                self.total_steps
            )));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return Err(PpoError::Config(format!(
                "learning_rate = {}: expected a finite value > 0",
                self.learning_rate
            )));
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return Err(PpoError::Config(format!("gamma = {}: expected a value in (0, 1]", self.gamma)));
        }
        if !(0.0..=1.0).contains(&self.gae_lambda) {
            return Err(PpoError::Config(format!("gae_lambda = {}: expected a value in [0, 1]", self.gae_lambda)));
        }
        for (name, v) in [
            ("clip_coef", self.clip_coef),
            ("vf_clip_coef", self.vf_clip_coef),
            ("max_grad_norm", self.max_grad_norm),
            ("adam_eps", self.adam_eps),
            ("obs_clip", self.obs_clip),
            ("reward_clip", self.reward_clip),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(PpoError::Config(format!("{name} = {v}: expected a finite value > 0")));
            }
        }
        for (name, v) in
            [("vf_coef", self.vf_coef), ("value_loss_scale", self.value_loss_scale), ("ent_coef", self.ent_coef)]
        {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(PpoError::Config(format!("{name} = {v}: expected a finite value >= 0")));
            }
        }
        if let Some(l) = self.penalty_coef
            && !(l >= 0.0 && l.is_finite())
        {
            return Err(PpoError::Config(format!("penalty_coef = {l}: expected a finite value >= 0")));
        }
        if let Threads::Count(n) = self.update_threads
            && !(1..=2).contains(&n)
        {
            return Err(PpoError::Config(format!(
                "update_threads = {n}: expected 1 or 2 (actor and critic), or \"auto\""
            )));
        }
        self.objective()?;
        if let Some(b) = self.latent_box {
            if !self.head.has_latent_gaussian() {
                return Err(PpoError::Config(format!(
                    "latent_box = {b} with head \"beta\": the latent box applies to Gaussian heads only"
                )));
            }
            if b.is_nan() || b <= 0.0 {
                return Err(PpoError::Config(format!("latent_box = {b}: expected a half-width > 0")));
            }
        }
        if self.network.actor_hidden.contains(&0) || self.network.critic_hidden.contains(&0) {
            return Err(PpoError::Config(format!(
                "network hidden widths {:?} / {:?}: every width must be at least 1",
                self.network.actor_hidden, self.network.critic_hidden
            )));
        }
        if self.exploration == Exploration::Gsde {
            if self.network.log_std != LogStdKind::Parameter || !self.head.has_latent_gaussian() {
                return Err(PpoError::Config(format!(
                    "exploration = gsde: needs a tanh or clip head with network.log_std = parameter, not {} / {}",
                    self.head, self.network.log_std
                )));
            }
            if self.network.actor_hidden.is_empty() {
                return Err(PpoError::Config(
                    "exploration = gsde: the actor needs a hidden layer (its features drive the noise)".into(),
                ));
            }
            if !(self.gsde.sample_freq == -1 || self.gsde.sample_freq > 0) {
                return Err(PpoError::Config(format!(
                    "gsde.sample_freq = {}: expected -1 (once per rollout) or a positive step count",
                    self.gsde.sample_freq
                )));
            }
        } else if !self.gsde.is_default() {
            return Err(PpoError::Config("gsde options are set but exploration is not \"gsde\"".into()));
        }
        if let Some(state) = self.network.state_log_std()? {
            if !self.head.has_latent_gaussian() {
                return Err(PpoError::Config(format!(
                    "network.log_std = {}: a per-state log sigma needs a Gaussian head (tanh or clip), not {}",
                    self.network.log_std, self.head
                )));
            }
            state.output_for(self.network.log_std_init)?;
        }
        if !self.network.log_std_init.is_finite() {
            return Err(PpoError::Config(format!(
                "network.log_std_init = {}: expected a finite value",
                self.network.log_std_init
            )));
        }
        if self.task.name.is_empty() {
            return Err(PpoError::Config("task.name is empty".into()));
        }
        Ok(())
    }
}
