"""SAC policies under the paper's diagnostic: SB3's SAC (a saved zip, through ``bppo diagnose``) and
CleanRL's SAC ``Actor`` (the class of CleanRL 1.2.0's ``sac_continuous_action.py``, read from the
installed package's source: the script itself imports the retired ``gym`` package)."""

import ast
import json
import pathlib
import subprocess

import gymnasium as gym
import numpy as np
import pytest
import torch

import bppo
from bppo.adapters import cleanrl_sac_policy, sb3_policy


def test_an_sb3_sac_model_is_diagnosed_with_the_tanh_head_and_per_state_sigma(tmp_path, bppo_bin):
    from stable_baselines3 import SAC

    env = gym.make("bppo/BoundedReach-v0")
    model = SAC("MlpPolicy", env, learning_starts=32, batch_size=32, seed=0, device="cpu",
                policy_kwargs={"net_arch": [32, 32]})
    model.learn(96)
    adapted = sb3_policy(model)
    assert adapted.head == "tanh"
    obs = np.stack([env.observation_space.sample() for _ in range(5)])
    mu, log_std = adapted.policy(obs)
    assert mu.shape == log_std.shape == (5, env.action_space.shape[0])
    assert np.ptp(log_std, axis=0).max() > 0, "SAC's log sigma depends on the state"
    # The executed action of the adapter's latent is SB3's own deterministic action.
    want = model.predict(obs, deterministic=True)[0]
    low, high = env.action_space.low, env.action_space.high
    np.testing.assert_allclose(low + (np.tanh(mu) + 1) * (high - low) / 2, want, rtol=1e-5, atol=1e-6)
    path = tmp_path / "sac.zip"
    model.save(path)
    out = tmp_path / "d.json"
    run = subprocess.run(
        [bppo_bin, "diagnose", str(path), "--env", "bppo/BoundedReach-v0", "--episodes", "2", "--json", str(out)],
        capture_output=True, text=True,
    )
    assert run.returncode == 0, run.stderr
    assert json.loads(out.read_text())["head"] == "tanh"


def _cleanrl_sac_actor_class():
    import importlib.util

    source = pathlib.Path(importlib.util.find_spec("cleanrl.sac_continuous_action").origin)
    tree = ast.parse(source.read_text())
    keep = [n for n in tree.body if (isinstance(n, ast.ClassDef) and n.name == "Actor")
            or (isinstance(n, ast.Assign) and any(getattr(t, "id", "").startswith("LOG_STD") for t in n.targets))]
    assert len(keep) == 3, "CleanRL's Actor and its LOG_STD_MIN / LOG_STD_MAX"
    namespace = {"nn": torch.nn, "F": torch.nn.functional, "torch": torch, "np": np}
    exec(compile(ast.Module(body=keep, type_ignores=[]), str(source), "exec"), namespace)
    return namespace["Actor"]


def test_cleanrl_sac_actor_is_diagnosed_with_its_state_dependent_log_sigma():
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("bppo/BoundedReach-v0")])
    torch.manual_seed(0)
    actor = _cleanrl_sac_actor_class()(envs)
    adapted = cleanrl_sac_policy(actor)
    obs = np.stack([envs.single_observation_space.sample() for _ in range(4)]).astype(np.float32)
    mu, log_std = adapted.policy(obs)
    assert ((-5 <= log_std) & (log_std <= 2)).all()
    # CleanRL's deterministic action: tanh(mean) * scale + bias.
    _, _, det = actor.get_action(torch.as_tensor(obs))
    low, high = envs.single_action_space.low, envs.single_action_space.high
    np.testing.assert_allclose(low + (np.tanh(mu) + 1) * (high - low) / 2, det.detach().numpy(), rtol=1e-5, atol=1e-6)
    d = bppo.diagnose(adapted, gym.make("bppo/BoundedReach-v0"), episodes=2, seed=0)
    assert d.head == "tanh" and 0.0 <= d.geometry.cells.p11 <= 1.0


def test_adapters_refuse_what_is_not_theirs():
    with pytest.raises(ValueError, match="fc_mean"):
        cleanrl_sac_policy(torch.nn.Linear(2, 2))
