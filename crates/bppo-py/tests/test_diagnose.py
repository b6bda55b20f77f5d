"""bppo.diagnose on a plain callable policy: the canonical protocol, repeatable, the same cells as four_cells."""

import gymnasium as gym
import numpy as np
import pytest

import bppo


def _policy(d, obs_dim, seed=0, scale=0.5):
    w = np.random.default_rng(seed).normal(scale=scale / np.sqrt(obs_dim), size=(obs_dim, d))
    log_std = np.full(d, -0.5)

    def policy(obs):
        return obs @ w * 3.0, log_std

    return policy


def test_diagnose_is_repeatable_and_reports_the_cells_of_its_states():
    env = gym.make("bppo/BoundedReach-v0", action_dim=6, max_steps=30)
    pol = _policy(6, env.observation_space.shape[0])
    a = bppo.diagnose(pol, env, episodes=4, seed=2, head="tanh")
    b = bppo.diagnose(pol, env, episodes=4, seed=2, head="tanh")
    assert a.geometry.raw == b.geometry.raw
    np.testing.assert_array_equal(a.stochastic_returns, b.stochastic_returns)
    assert a.states == 4 * 30 and len(a.deterministic_returns) == 4
    assert [r.margin for r in a.geometry.margins] == [0.01, 0.025, 0.05, 0.1]
    text = str(a)
    assert "P10" in text and "P01" in text and a.reading() in text
    c = bppo.diagnose(pol, env, episodes=4, seed=3, head="tanh")
    assert c.geometry.raw != a.geometry.raw


def test_diagnose_clip_head_on_dog_stand_has_atoms():
    env = gym.make("bppo/DogStand-v0")
    d = bppo.diagnose(_policy(38, 223, scale=2.0), env, episodes=1, seed=0, head="clip", max_steps=50)
    assert d.geometry.atoms is not None
    assert d.geometry.map == "clip11"


def test_diagnose_refuses_bad_arguments():
    env = gym.make("bppo/BoundedReach-v0")
    with pytest.raises(ValueError, match="head"):
        bppo.diagnose(_policy(16, env.observation_space.shape[0]), env, head="beta")
    with pytest.raises(ValueError, match="episodes"):
        bppo.diagnose(_policy(16, env.observation_space.shape[0]), env, episodes=0)
