//! Tests of the configuration: presets, overrides, validation, resolution.

use super::*;

#[test]
fn beta_drops_the_presets_latent_box_but_not_an_explicit_one() {
    let cfg = super::resolve(Preset::Sb3Myoleg, None, &["head=beta".to_string()], &Flags::default()).unwrap();
    let flagged = Flags { head: Some(HeadKind::Beta), ..Flags::default() };
    assert_eq!(super::resolve(Preset::Sb3Myoleg, None, &[], &flagged).unwrap().latent_box, None);
    assert_eq!(cfg.latent_box, None);
    let gauss = super::resolve(Preset::Sb3Myoleg, None, &["head=clip".to_string()], &Flags::default()).unwrap();
    assert_eq!(gauss.latent_box, Some(10.0));
    let err = super::resolve(
        Preset::Sb3Myoleg,
        None,
        &["head=beta".to_string(), "latent_box=10.0".to_string()],
        &Flags::default(),
    )
    .unwrap_err();
    assert!(format!("{err:#}").contains("latent_box"), "{err:#}");
}

#[test]
fn presets_reproduce_the_appendix_table() {
    let d = TrainConfig::cleanrl_dog();
    assert_eq!(
        (d.num_envs, d.num_steps, d.batch_size(), d.minibatch_size, d.batch_size() / d.minibatch_size),
        (1, 2048, 2048, 64, 32)
    );
    assert_eq!((d.update_epochs, d.learning_rate, d.anneal_lr, d.gamma, d.gae_lambda), (10, 3e-4, true, 0.99, 0.95));
    assert_eq!(
        (d.clip_coef, d.vf_coef, d.clip_vloss, d.vf_clip_coef, d.max_grad_norm, d.adam_eps),
        (0.2, 0.5, true, 0.2, 0.5, 1e-5)
    );
    assert!(
        d.normalize_obs && d.normalize_reward && d.obs_clip == 10.0 && d.reward_clip == 10.0 && d.latent_box.is_none()
    );
    assert_eq!((d.total_steps, d.num_iterations()), (3_000_320, 1465));
    assert_eq!(d.checkpoint_steps, vec![2_015_232, 2_519_040, 3_000_320]);
    assert_eq!(d.network.actor_hidden, vec![64, 64]);
    assert_eq!(d.network.activation, Activation::Tanh);
    let m = TrainConfig::sb3_myoleg();
    assert_eq!(
        (m.num_envs, m.num_steps, m.batch_size(), m.minibatch_size, m.update_epochs),
        (12, 2048, 24_576, 128, 10)
    );
    assert_eq!(
        (m.learning_rate, m.anneal_lr, m.gamma, m.gae_lambda, m.clip_coef, m.vf_coef),
        (1e-4, false, 0.99, 0.99, 0.2, 0.5)
    );
    assert!(!m.clip_vloss && !m.normalize_obs && !m.normalize_reward && m.norm_adv);
    assert_eq!(
        (m.latent_box, m.squash, m.truncation, m.max_grad_norm),
        (Some(10.0), Squash::Tanh01, Truncation::Sb3, 0.5)
    );
    assert_eq!(
        (m.total_steps, m.network.activation, m.network.actor_hidden.clone()),
        (145_022_976, Activation::Relu, vec![512, 512])
    );
    for c in [d, m, TrainConfig::quick()] {
        c.validate().unwrap();
        assert_eq!(TrainConfig::from_toml(&c.to_toml().unwrap()).unwrap(), c);
    }
}

#[test]
fn thread_counts_are_a_number_or_auto() {
    let c =
        resolve(Preset::Sb3Myoleg, None, &["env_threads=3".into(), "update_threads=auto".into()], &Flags::default())
            .unwrap();
    assert_eq!((c.env_threads, c.update_threads), (Threads::Count(3), Threads::AUTO));
    assert!(c.to_toml().unwrap().contains("update_threads = \"auto\""));
    assert_eq!(TrainConfig::from_toml(&c.to_toml().unwrap()).unwrap(), c);
    // auto: never more than the useful count, never more than the machine has.
    assert_eq!(Threads::AUTO.resolve(1), 1);
    assert!(Threads::AUTO.resolve(64) <= available_cores());
    assert_eq!(Threads::Count(3).resolve(1), 3);
    assert!(resolve(Preset::Quick, None, &["env_threads=0".into()], &Flags::default()).is_err());
    assert!(resolve(Preset::Quick, None, &["update_threads=3".into()], &Flags::default()).is_err());
    assert!(resolve(Preset::Quick, None, &["env_threads=\"many\"".into()], &Flags::default()).is_err());
    assert_eq!("auto".parse::<Threads>(), Ok(Threads::AUTO));
    assert_eq!("4".parse::<Threads>(), Ok(Threads::Count(4)));
    assert!("0".parse::<Threads>().is_err());
}

#[test]
fn a_per_state_log_std_is_named_and_checked() {
    let set = |extra: &[&str]| {
        let over: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        resolve(Preset::Quick, None, &over, &Flags::default())
    };
    let c = set(&["network.log_std=\"state-tanh\""]).unwrap();
    let state = c.network.state_log_std().unwrap().unwrap();
    assert_eq!((state.kind, state.min, state.max), (LogStdKind::StateTanh, -5.0, 2.0));
    assert!((state.log_std(state.output_for(-0.7).unwrap()) + 0.7).abs() < 1e-12);
    let toml = c.to_toml().unwrap();
    assert!(toml.contains("log_std = \"state-tanh\"") && !toml.contains("log_std_range"));
    assert_eq!(TrainConfig::from_toml(&toml).unwrap(), c);
    // The paper's default writes nothing new into config.toml.
    assert!(!TrainConfig::quick().to_toml().unwrap().contains("log_std ="));
    let clamp = set(&["network.log_std=\"state-clamp\"", "network.log_std_range=[-3.0, 1.0]"]).unwrap();
    let s = clamp.network.state_log_std().unwrap().unwrap();
    assert_eq!((s.log_std(-9.0), s.log_std(0.5), s.derivative(-9.0), s.derivative(0.5)), (-3.0, 0.5, 0.0, 1.0));
    for bad in [
        &["network.log_std=\"state-tanh\"", "head=\"beta\""][..],
        &["network.log_std_range=[-1.0, 1.0]"],
        &["network.log_std=\"state-clamp\"", "network.log_std_range=[1.0, -1.0]"],
        &["network.log_std=\"state-tanh\"", "network.log_std_init=2.0"],
        &["network.log_std=\"state\""],
    ] {
        assert!(set(bad).is_err(), "{bad:?}");
    }
}

#[test]
fn matched_penalty_coefficients() {
    let mut c = TrainConfig::quick();
    c.condition = Condition::Tanh2Penalty;
    assert!((c.objective().unwrap().penalty.unwrap().1 - 0.0105263158).abs() < 1e-9);
    c.condition = Condition::L2Penalty;
    assert!((c.objective().unwrap().penalty.unwrap().1 - 0.0012226438).abs() < 1e-9);
    c.penalty_coef = Some(0.5);
    assert_eq!(c.objective().unwrap().penalty.unwrap().1, 0.5);
}

#[test]
fn overrides_and_bad_input() {
    let c = resolve(
        Preset::Quick,
        Some("learning_rate = 1e-3\n[network]\nactivation = \"relu\"\n"),
        &["condition=executed".into(), "task.options.action-dim=4".into(), "network.actor_hidden=[8]".into()],
        &Flags::default(),
    )
    .unwrap();
    assert_eq!(c.learning_rate, 1e-3);
    assert_eq!(c.network.activation, Activation::Relu);
    assert_eq!(c.network.critic_hidden, vec![64, 64]);
    assert_eq!(c.condition, Condition::Executed);
    assert_eq!(c.task.options["action-dim"], "4");
    assert_eq!(c.network.actor_hidden, vec![8]);
    let err = |r: Result<TrainConfig>| format!("{:#}", r.unwrap_err());
    assert!("nope".parse::<Preset>().unwrap_err().to_string().contains("unknown preset \"nope\""));
    assert!(err(resolve(Preset::Quick, None, &["condition=entropic".into()], &Flags::default())).contains("entropic"));
    assert!(
        err(resolve(Preset::Quick, None, &["minibatch_size=4096".into()], &Flags::default()))
            .contains("minibatch_size = 4096")
    );
    assert!(err(resolve(Preset::Quick, None, &["lerning_rate=1".into()], &Flags::default())).contains("lerning_rate"));
    assert!(
        err(resolve(Preset::Quick, None, &["head=clip".into(), "condition=executed".into()], &Flags::default()))
            .contains("not invertible")
    );
    assert!("bogus".parse::<Condition>().is_err());
}
