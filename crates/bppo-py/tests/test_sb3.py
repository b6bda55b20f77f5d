"""SB3 trains on bppo/DogStand-v0, and diagnose reads its Gaussian through the adapter."""

import pathlib
import tempfile

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

import bppo
from bppo.adapters import sb3_policy

torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def sb3_logs_in_tmp_path(tmp_path, monkeypatch):
    """SB3's ``learn`` opens a log folder on every call: ``$SB3_LOGDIR``, else a new ``SB3-<date>``
    folder in the system temporary directory, which it leaves behind. Here each test's logs go to
    its own temporary directory instead."""
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3-logs"))


def sb3_folders():
    """The log folders SB3 opened in the system temporary directory."""
    return set(pathlib.Path(tempfile.gettempdir()).glob("SB3-*"))


def test_sb3_ppo_trains_on_dog_stand_and_diagnose_prints_its_cells(tmp_path, capsys):
    env = gym.make("bppo/DogStand-v0")
    model = PPO("MlpPolicy", env, n_steps=512, batch_size=128, n_epochs=2, seed=0, device="cpu")
    before = sb3_folders()
    model.learn(2048)
    assert model.num_timesteps == 2048
    assert sb3_folders() == before, "learn must log into the test's own directory (the fixture above)"
    model.save(tmp_path / "dog.zip")
    loaded = PPO.load(tmp_path / "dog.zip", device="cpu")

    adapted = sb3_policy(loaded)
    assert adapted.head == "clip"
    obs, _ = env.reset(seed=4)
    mu, log_std = adapted.policy(obs[None, :])
    # The adapter's mean, clipped to the box, is the action SB3 itself executes deterministically.
    action, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(bppo._native.execute("clip", mu[0], -1.0, 1.0), action, rtol=0, atol=1e-6)
    np.testing.assert_allclose(log_std[0], loaded.policy.log_std.detach().double().numpy(), rtol=0, atol=1e-7)

    d = bppo.diagnose(adapted, env, episodes=2, seed=0, max_steps=100)
    print(d)
    out = capsys.readouterr().out
    assert "P10" in out and "P01" in out
    assert d.states == 200 and d.geometry.map == "clip11" and d.geometry.atoms is not None
    assert d.geometry.raw == bppo.diagnose(adapted, env, episodes=2, seed=0, max_steps=100).geometry.raw


def test_sb3_vec_normalize_statistics_are_applied_frozen():
    venv = VecNormalize(make_vec_env("bppo/BoundedReach-v0", n_envs=2, seed=0), norm_reward=True)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(128)
    venv.training = False
    adapted = sb3_policy(model, vec_normalize=venv)
    obs_dim = venv.observation_space.shape[0]
    o = np.arange(obs_dim, dtype=np.float64)
    np.testing.assert_allclose(adapted.obs_transform(o), venv.normalize_obs(o))
    assert obs_dim == gym.make("bppo/BoundedReach-v0").observation_space.shape[0]


def test_bppo_diagnose_cli_on_a_saved_zip(tmp_path, bppo_bin):
    import json
    import subprocess

    env = gym.make("bppo/DogStand-v0")
    model = PPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=1, seed=1, device="cpu")
    model.learn(256)
    model.save(tmp_path / "m.zip")
    out = tmp_path / "d.json"
    args = [str(bppo_bin), "diagnose", str(tmp_path / "m.zip"), "--env", "bppo/DogStand-v0", "--episodes", "1",
            "--max-steps", "40", "--json", str(out)]
    run = subprocess.run(args, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "P10" in run.stdout and "P01" in run.stdout
    result = json.loads(out.read_text())
    inproc = bppo.diagnose(sb3_policy(PPO.load(tmp_path / "m.zip", device="cpu")), env, episodes=1, max_steps=40)
    # The file is the in-process Diagnosis's own JSON, under the CLI's schema.
    expected = inproc.to_dict()
    expected["evaluation_schema"] = expected.pop("schema")
    assert result["schema"] == "bppo.diagnose/2" and result["evaluation_schema"] == "bppo.eval/2"
    assert {k: result[k] for k in expected} == expected
    again = subprocess.run(args, capture_output=True, text=True)
    assert again.returncode == 2 and "exists" in again.stderr and len(again.stderr.strip().splitlines()) == 1
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip")
    refused = subprocess.run([str(bppo_bin), "diagnose", str(bad), "--env", "bppo/DogStand-v0"], capture_output=True,
                             text=True)
    # The loader's own error, in one line.
    assert refused.returncode == 2 and "not a readable SB3 zip (" in refused.stderr, refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1
    missing = subprocess.run([str(bppo_bin), "diagnose", str(tmp_path / "no.zip"), "--env", "bppo/DogStand-v0"],
                             capture_output=True, text=True)
    assert missing.returncode == 2 and "no such file" in missing.stderr
