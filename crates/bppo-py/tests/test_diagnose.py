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


class _RescaledBox(gym.ActionWrapper):
    """The same task behind a per-dimension box [lo_i, hi_i]: the agent's action is mapped back
    affinely onto the inner [-1, 1] box."""

    def __init__(self, env, lo, hi):
        super().__init__(env)
        self.lo, self.hi = lo, hi
        self.action_space = gym.spaces.Box(lo, hi, dtype=np.float64)

    def action(self, a):
        return (2.0 * (np.asarray(a, np.float64) - self.lo) / (self.hi - self.lo) - 1.0).astype(np.float32)


@pytest.mark.parametrize("head", ["clip", "tanh"])
def test_any_finite_box_gives_the_geometry_of_the_unit_box(head):
    """A policy on a random per-dimension box and the same policy mapped onto [-1, 1] (clip: the
    latent mapped affinely; tanh: the same latent) have the same cells at every margin."""
    d = 5
    rng = np.random.default_rng(11)
    lo = rng.uniform(-3.0, 1.0, d)
    hi = lo + rng.uniform(0.2, 4.0, d)
    inner = gym.make("bppo/BoundedReach-v0", action_dim=d, max_steps=25)
    pol = _policy(d, inner.observation_space.shape[0], seed=4, scale=1.5)
    reference = bppo.diagnose(pol, inner, episodes=3, seed=1, head=head)

    def on_box(obs):
        mu, ls = pol(obs)
        if head == "tanh":
            return mu, ls
        half = (hi - lo) / 2.0
        return lo + (mu + 1.0) * half, ls + np.log(half)

    boxed = bppo.diagnose(on_box, _RescaledBox(gym.make("bppo/BoundedReach-v0", action_dim=d, max_steps=25), lo, hi),
                          episodes=3, seed=1, head=head)
    assert boxed.geometry.map == head + "01" and boxed.notes
    assert boxed.states == reference.states
    for a, b in zip(reference.geometry.margins, boxed.geometry.margins):
        assert a.margin == b.margin
        for cell in ("p11", "p10", "p01", "p00"):
            assert getattr(a.cells, cell) == pytest.approx(getattr(b.cells, cell), abs=1e-9), (a.margin, cell)
    np.testing.assert_allclose(boxed.stochastic_returns, reference.stochastic_returns, rtol=1e-9)
    assert boxed.realized_near_bound == pytest.approx(reference.realized_near_bound, abs=1e-12)
