//! The presets of the appendix (`tab:hyperparams`, `tab:networks`): CleanRL on Dog-Stand, SB3 on
//! MyoLeg, and a quick one for the built-in task.

use super::*;

impl TrainConfig {
    /// The configuration of a preset.
    pub fn preset(preset: Preset) -> Self {
        match preset {
            Preset::CleanrlDog => Self::cleanrl_dog(),
            Preset::Sb3Myoleg => Self::sb3_myoleg(),
            Preset::Quick => Self::quick(),
        }
    }

    /// Dog-Stand / CleanRL PPO column of `tab:hyperparams` and `tab:networks`.
    pub fn cleanrl_dog() -> Self {
        Self {
            preset: Preset::CleanrlDog,
            condition: Condition::Latent,
            head: HeadKind::Tanh,
            seed: 0,
            total_steps: 3_000_320,
            num_envs: 1,
            num_steps: 2048,
            minibatch_size: 64,
            update_epochs: 10,
            learning_rate: 3e-4,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_coef: 0.2,
            clip_vloss: true,
            vf_clip_coef: 0.2,
            vf_coef: 0.5,
            value_loss_scale: 0.5,
            norm_adv: true,
            max_grad_norm: 0.5,
            adam_eps: 1e-5,
            ent_coef: 1e-3,
            executed_samples: 4,
            penalty_coef: None,
            squash: Squash::Tanh11,
            latent_box: None,
            truncation: Truncation::Cleanrl,
            normalize_obs: true,
            normalize_reward: true,
            obs_clip: 10.0,
            reward_clip: 10.0,
            precision: Precision::F32,
            env_threads: Threads::AUTO,
            update_threads: Threads::AUTO,
            checkpoint_steps: vec![2_015_232, 2_519_040, 3_000_320],
            checkpoint_every: 0,
            resume_every: 1,
            tensorboard: true,
            exploration: Exploration::Gaussian,
            gsde: GsdeConfig::default(),
            task: TaskSpec::new("dog-stand"),
            network: NetworkConfig {
                actor_hidden: vec![64, 64],
                critic_hidden: vec![64, 64],
                activation: Activation::Tanh,
                init: InitScheme::Cleanrl,
                log_std_init: 0.0,
                log_std: LogStdKind::Parameter,
                log_std_range: None,
            },
        }
    }

    /// MyoLeg / Stable-Baselines3 PPO column of `tab:hyperparams` and `tab:networks`.
    pub fn sb3_myoleg() -> Self {
        Self {
            preset: Preset::Sb3Myoleg,
            total_steps: 145_022_976,
            num_envs: 12,
            num_steps: 2048,
            minibatch_size: 128,
            learning_rate: 1e-4,
            anneal_lr: false,
            gae_lambda: 0.99,
            clip_vloss: false,
            value_loss_scale: 1.0,
            squash: Squash::Tanh01,
            latent_box: Some(10.0),
            truncation: Truncation::Sb3,
            normalize_obs: false,
            normalize_reward: false,
            env_threads: Threads::AUTO,
            update_threads: Threads::AUTO,
            checkpoint_steps: vec![],
            checkpoint_every: 10_027_008,
            task: TaskSpec::new("myoleg-walk"),
            network: NetworkConfig {
                actor_hidden: vec![512, 512],
                critic_hidden: vec![512, 512],
                activation: Activation::Relu,
                init: InitScheme::Sb3,
                log_std_init: 0.0,
                log_std: LogStdKind::Parameter,
                log_std_range: None,
            },
            ..Self::cleanrl_dog()
        }
    }

    /// CleanRL-style PPO sized for `bounded-reach` (learns in well under a minute on one core).
    pub fn quick() -> Self {
        Self {
            preset: Preset::Quick,
            total_steps: 409_600,
            num_envs: 8,
            num_steps: 256,
            minibatch_size: 256,
            squash: Squash::Auto,
            checkpoint_steps: vec![],
            checkpoint_every: 0,
            tensorboard: true,
            task: TaskSpec::new(envs::BoundedReach::NAME),
            ..Self::cleanrl_dog()
        }
    }
}
