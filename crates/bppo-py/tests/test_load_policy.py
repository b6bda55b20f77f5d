"""bppo.load_policy: a bppo checkpoint as a Python policy, acting exactly as `bppo eval` does."""

import json
import subprocess

import gymnasium as gym
import numpy as np
import pytest

import bppo


def test_a_checkpoint_acts_in_python_as_in_bppo_eval(tmp_path, bppo_bin):
    run = tmp_path / "run"
    train = ["train", "--task", "bounded-reach", "--action-dim", "3", "--steps", "4096", "--set", "num_steps=256"]
    subprocess.run([str(bppo_bin), *train, "--out", str(run), "--quiet"], check=True, capture_output=True)
    subprocess.run([str(bppo_bin), "eval", str(run), "--episodes", "3", "--json", str(tmp_path / "e.json")],
                   check=True, capture_output=True)
    evaluated = json.loads((tmp_path / "e.json").read_text())
    policy = bppo.load_policy(run)
    assert (policy.head, policy.condition, policy.task, policy.step) == ("tanh", "latent", "bounded-reach", 4096)
    env = gym.make("bppo/BoundedReach-v0", action_dim=3)
    for i, expected in enumerate(evaluated["deterministic"]["returns"]):
        obs, _ = env.reset(seed=bppo._native.reset_seed(0, i))
        total = 0.0
        while True:
            obs, r, term, trunc, _ = env.step(policy.deterministic_actions(obs[None, :])[0])
            total += r
            if term or trunc:
                break
        assert total == expected, (i, total, expected)
    with pytest.raises(ValueError, match="obs: shape"):
        policy(obs)
    mu, log_std = policy(np.stack([obs, obs]))
    assert mu.shape == log_std.shape == (2, 3)
    # float32 observations (what most Gymnasium environments return) are widened exactly.
    batch32 = np.stack([obs, obs]).astype(np.float32)
    mu32, _ = policy(batch32)
    np.testing.assert_array_equal(mu32, policy(batch32.astype(np.float64))[0])
    np.testing.assert_array_equal(policy.deterministic_actions(batch32),
                                  policy.deterministic_actions(batch32.astype(np.float64)))
    with pytest.raises(ValueError, match="obs: expected a float64 or float32 NumPy array, got int64"):
        policy(np.zeros((1, 3 * 0 + obs.shape[0]), dtype=np.int64))
    # The executed map is low + (tanh u + 1) (high - low) / 2, tanh u to within rounding on [-1, 1].
    np.testing.assert_allclose(policy.deterministic_actions(obs[None, :])[0], np.tanh(mu[0]), rtol=0, atol=4e-16)
    # The canonical protocol on it from Python: the same geometry bppo eval reports.
    d = bppo.diagnose(policy, env, episodes=3, seed=0, head=policy.head)
    assert d.states == sum(evaluated["stochastic"]["lengths"])


def test_bad_run_directories_raise_value_error(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        bppo.load_policy(tmp_path / "nothing")
    run = tmp_path / "r"
    run.mkdir()
    with pytest.raises(ValueError, match="is not a bppo run directory"):
        bppo.load_policy(run)
