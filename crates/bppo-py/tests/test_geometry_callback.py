"""bppo.sb3.GeometryCallback: the trainer's per-iteration geometry while SB3 trains, with real SB3."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import bppo
import bppo.sb3 as bs


def _check_against_four_cells(cb, head, map_name, margin):
    """The callback's scalars on its buffer equal bppo.four_cells (the report's Rust code) on the
    same mu / log sigma, recomputed here through the policy."""
    from bppo.adapters import sb3_policy

    obs, actions = cb.states()
    mu, log_std = sb3_policy(cb.model).policy(obs)
    got = cb.geometry()
    assert set(got) == set(bs.GEOMETRY_SCALARS)
    report = bppo.four_cells(mu, log_std, map=map_name, **margin)
    cells = report.margins[0].cells
    assert (got["p11"], got["p10"], got["p01"]) == (cells.p11, cells.p10, cells.p01)
    assert got["mean_abs_mu"] == pytest.approx(np.mean(np.abs(mu)), rel=1e-12)
    assert got["abs_mu_p95"] == pytest.approx(np.percentile(np.abs(mu), 95), rel=1e-12)
    assert got["mean_log_std"] == pytest.approx(np.mean(log_std), rel=1e-12)
    return got, actions, mu


def test_on_a_fixed_buffer_the_scalars_are_those_of_four_cells():
    from stable_baselines3 import PPO

    env = gym.make("bppo/BoundedReach-v0", action_dim=4)
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
    with torch.no_grad():
        model.policy.action_net.bias.fill_(0.95)  # means on either side of the 0.95 threshold
    cb = bs.GeometryCallback()
    model.learn(128, callback=cb)
    assert set(cb.last) == set(bs.GEOMETRY_SCALARS)
    # SB3's clip head: the evaluator's absolute margin, |a| >= 0.95 on [-1, 1].
    got, actions, mu = _check_against_four_cells(cb, "clip", "clip11", {"absolute_margin": 0.05})
    assert 0.0 < got["p10"] < 1.0
    # Realized: SB3's executed (clipped) actions within 0.05 of a bound.
    a = np.clip(actions, -1.0, 1.0)
    assert got["realized_near_boundary"] == float(np.mean(np.abs(a) >= 0.95))


def test_bppo_sb3_ppo_adds_it_and_reads_the_tanh_map():
    env = bs.TanhLatentAction(gym.make("bppo/BoundedReach-v0", action_dim=4))
    model = bs.PPO("MlpPolicy", env, entropy="executed", ent_coef=1e-3, n_steps=64, batch_size=32, n_epochs=1,
                   seed=1, device="cpu")
    model.learn(64)
    logged = model.logger.name_to_value
    assert all(math.isfinite(logged[f"policy/{k}"]) for k in bs.GEOMETRY_SCALARS)
    cb = bs.GeometryCallback()
    cb.init_callback(model)
    got, actions, mu = _check_against_four_cells(cb, "tanh", "tanh11", {"margins": [0.05]})
    assert got["realized_near_boundary"] == float(np.mean(np.abs(np.tanh(np.clip(actions, -100, 100))) >= 0.9))


def test_sac_reads_the_most_recent_replay_states():
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", gym.make("Pendulum-v1"), learning_starts=50, seed=0, device="cpu")
    cb = bs.GeometryCallback(window=100)
    model.learn(200, callback=cb)
    obs, actions = cb.states()
    assert obs.shape == (100, 3) and np.array_equal(obs, model.replay_buffer.observations[100:200, 0])
    assert set(cb.last) == set(bs.GEOMETRY_SCALARS) and 0.0 <= cb.last["realized_near_boundary"] <= 1.0


def test_a_short_run_writes_the_scalars_to_tensorboard(tmp_path):
    from stable_baselines3 import PPO
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu",
                tensorboard_log=str(tmp_path))
    cb = bs.GeometryCallback(warn_p10=0.0)
    with pytest.warns(UserWarning, match="P10 = .* reached warn_p10"):
        model.learn(192, callback=cb)
    (run,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    events = EventAccumulator(str(run))
    events.Reload()
    for name in bs.GEOMETRY_SCALARS:
        values = [e.value for e in events.Scalars(f"policy/{name}")]
        assert len(values) == 3 and all(math.isfinite(v) for v in values), name
    assert events.Scalars("policy/p10")[-1].value == pytest.approx(cb.last["p10"], rel=1e-6)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="warn_p10: got 2"):
        bs.GeometryCallback(warn_p10=2)
    with pytest.raises(ValueError, match="window: got 0"):
        bs.GeometryCallback(window=0)
