"""bppo.sb3: SB3's PPO with the paper's entropy conditions and mean penalties, with real SB3."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import bppo
import bppo.sb3 as bs
import bppo.torch as bt


def _reach(latent_bound=None):
    return bs.TanhLatentAction(gym.make("bppo/BoundedReach-v0"), latent_bound=latent_bound)


def _model(tmp_path, **kw):
    kw.setdefault("ent_coef", 1e-3)
    return bs.PPO("MlpPolicy", _reach(), n_steps=64, batch_size=32, n_epochs=2, seed=3, device="cpu",
                  tensorboard_log=None, **kw)


def _fixed_batch(model, n=16):
    rng = np.random.default_rng(0)
    obs = torch.tensor(rng.normal(size=(n,) + model.observation_space.shape), dtype=torch.float32)
    actions = torch.tensor(rng.normal(size=(n,) + model.action_space.shape), dtype=torch.float32)
    return obs, actions


@pytest.mark.parametrize(
    "entropy, penalty",
    [("latent", None), ("executed", None), ("none", None), ("none", "tanh2"), ("none", "l2")],
)
def test_the_regulariser_is_the_conditions_term_on_sb3s_own_forward_pass(tmp_path, entropy, penalty):
    model = _model(tmp_path, entropy=entropy, mean_penalty=penalty)
    policy = model.policy
    obs, actions = _fixed_batch(model)
    values, log_prob, term = policy.evaluate_actions(obs, actions)
    # SB3's own values and log-probabilities are untouched.
    base_values, base_log_prob, base_entropy = bs.ActorCriticPolicy.evaluate_actions(policy, obs, actions)
    assert torch.equal(values, base_values) and torch.equal(log_prob, base_log_prob)
    mu = policy.get_distribution(obs).distribution.mean
    log_std = torch.broadcast_to(policy.log_std, mu.shape)
    expected = torch.zeros(len(obs))
    if entropy == "latent":
        # H(u) is SB3's own Gaussian entropy.
        torch.testing.assert_close(bt.latent_entropy(log_std), base_entropy)
        expected = 1e-3 * base_entropy
    elif entropy == "executed":
        g = torch.Generator().manual_seed(3)  # the policy's noise: seeded with the model's seed, drawn first here
        expected = 1e-3 * bt.executed_entropy(mu, log_std, map="tanh11", samples=4, generator=g)
    if penalty is not None:
        lam = bppo.matched_lambdas(1e-3)[penalty]
        assert model.condition["penalty_coef"] == pytest.approx(lam)
        expected = expected - bt.mean_penalty(mu, penalty, lam)
    torch.testing.assert_close(term, expected, rtol=1e-6, atol=1e-9)
    # The term's gradient reaches the actor's mean and the shared log sigma.
    if entropy != "none" or penalty is not None:
        policy.zero_grad()
        term.sum().backward()
        assert policy.action_net.weight.grad is not None or entropy == "latent"


@pytest.mark.parametrize("entropy, penalty", [("executed", None), ("none", "tanh2")])
def test_a_saved_model_reloads_with_its_condition_and_learns_on(tmp_path, entropy, penalty):
    model = _model(tmp_path, entropy=entropy, mean_penalty=penalty)
    # ent_coef is the user's c_ent, in the object and in the saved zip.
    assert model.ent_coef == 1e-3
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = bs.PPO.load(path, env=_reach(), device="cpu")
    assert loaded.ent_coef == 1e-3
    assert loaded.condition == model.condition
    assert isinstance(loaded.policy, bs.BoundedActorCriticPolicy)
    # Both train identically: the same updates from the same weights, seed and environment.
    for m in (model, loaded):
        m.set_random_seed(5)
        m.learn(128)
    assert model.ent_coef == loaded.ent_coef == 1e-3
    for a, b in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values()):
        assert torch.equal(a, b)
    term = "bppo/executed_entropy" if entropy == "executed" else "bppo/mean_penalty"
    assert math.isfinite(loaded.logger.name_to_value.get(term, float("nan")))


def test_bad_conditions_are_refused_with_value_error(tmp_path):
    with pytest.raises(ValueError, match="entropy: got 'executd'"):
        _model(tmp_path, entropy="executd")
    with pytest.raises(ValueError, match="mean_penalty: got 'l1'"):
        _model(tmp_path, mean_penalty="l1")
    with pytest.raises(ValueError, match="ent_samples: got 3"):
        _model(tmp_path, ent_samples=3)
    with pytest.raises(ValueError, match="latent_bound: got -1"):
        _reach(latent_bound=-1)
    # bppo's conditions: a mean penalty has no entropy term; with no entropy coefficient its lambda
    # must be given.
    with pytest.raises(ValueError, match="no bppo condition has both"):
        _model(tmp_path, entropy="latent", mean_penalty="tanh2")
    with pytest.raises(ValueError, match="ent_coef = 0 has no matched lambda"):
        _model(tmp_path, entropy="none", mean_penalty="l2", ent_coef=0.0)
    assert _model(tmp_path, entropy="none", mean_penalty="l2", ent_coef=0.0, penalty_coef=0.5).condition[
        "penalty_coef"] == 0.5
    with pytest.raises(TypeError):
        bs.PPO("MlpPolicy", _reach(), "latent")  # the new arguments are keyword-only


@pytest.mark.parametrize("condition", [{"entropy": "executed"}, {"entropy": "none", "mean_penalty": "tanh2"}])
def test_an_env_without_an_executed_map_is_refused_naming_its_space(condition):
    env = gym.make("bppo/BoundedReach-v0")
    with pytest.raises(ValueError, match=r"action space Box\(-1\.0, 1\.0.*TanhLatentAction"):
        bs.PPO("MlpPolicy", env, ent_coef=1e-3, n_steps=64, batch_size=32, device="cpu", **condition)
    # The latent entropy needs no map: SB3's clip head.
    bs.PPO("MlpPolicy", env, entropy="latent", ent_coef=1e-3, n_steps=64, batch_size=32, device="cpu")


def test_the_executed_map_is_read_through_get_attr_in_subprocesses():
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    def make():
        import bppo.sb3

        return bppo.sb3.TanhLatentAction(gym.make("bppo/BoundedReach-v0", box="01"))

    sub = SubprocVecEnv([make, make], start_method="spawn")
    try:
        assert bs.executed_map(sub) == "tanh01"
        assert bs.executed_map(VecNormalize(sub)) == "tanh01"
        model = bs.PPO("MlpPolicy", sub, entropy="executed", ent_coef=1e-3, n_steps=32, batch_size=32, device="cpu")
        assert model.condition["squash"] == "tanh01"
    finally:
        sub.close()
    assert bs.executed_map(DummyVecEnv([lambda: gym.make("bppo/BoundedReach-v0")])) is None


def test_the_wrapper_exposes_the_latent_box_and_executes_tanh_onto_the_envs_bounds():
    env = bs.TanhLatentAction(gym.make("bppo/MyoLegWalk-v0"), latent_bound=10.0)
    assert env.squash == "tanh01"
    assert np.all(env.action_space.low == -10) and np.all(env.action_space.high == 10)
    u = np.linspace(-3, 3, env.action_space.shape[0])
    np.testing.assert_allclose(env.action(u), ((np.tanh(u) + 1) / 2).astype(np.float32), rtol=1e-6)
    assert _reach().squash == "tanh11" and np.all(_reach().action_space.high == bs.UNBOUNDED_LATENT)


@pytest.mark.parametrize("env_id", ["bppo/DogStand-v0", "Hopper-v5"])
def test_it_trains_on_dog_stand_and_a_gymnasium_mujoco_task(tmp_path, env_id):
    env = bs.TanhLatentAction(gym.make(env_id))
    model = bs.PPO("MlpPolicy", env, entropy="executed", ent_coef=1e-3, n_steps=512, batch_size=64, n_epochs=2,
                   seed=0, device="cpu")
    model.learn(1024)
    logged = model.logger.name_to_value
    assert math.isfinite(logged["bppo/executed_entropy"]) and math.isfinite(logged["bppo/latent_entropy"])
    path = tmp_path / "m.zip"
    model.save(path)
    # bppo's diagnostic reads it with the tanh head (the policy acts in the latent space).
    from stable_baselines3 import PPO as SB3PPO

    adapted = bppo.adapters.sb3_policy(SB3PPO.load(path, device="cpu"))
    assert adapted.head == "tanh"


def test_myoleg_hyperparameters_are_the_sb3_myoleg_preset():
    hp = bs.myoleg_hyperparameters()
    assert (hp["n_steps"], hp["batch_size"], hp["n_epochs"], hp["learning_rate"], hp["gae_lambda"]) == (
        2048, 128, 10, 1e-4, 0.99)
    assert hp["policy_kwargs"]["net_arch"] == {"pi": [512, 512], "vf": [512, 512]}
