"""CleanRL's ppo_continuous_action.py (the PyPI release's script, unmodified) on bppo/DogStand-v0,
and the CleanRL adapter read against the script's own Agent."""

import importlib.util
import pathlib
import subprocess
import sys

import gymnasium as gym
import numpy as np
import torch

import bppo
from bppo.adapters import cleanrl_policy


def _script() -> pathlib.Path:
    spec = importlib.util.find_spec("cleanrl")
    assert spec is not None, "cleanrl is not installed (cargo xtask test installs cleanrl==1.2.0)"
    return pathlib.Path(list(spec.submodule_search_locations)[0]) / "ppo_continuous_action.py"


def test_the_unmodified_script_trains_on_bppo_dog_stand(tmp_path):
    script = _script()
    args = ["--env-id", "bppo:bppo/DogStand-v0", "--total-timesteps", "2048", "--num-steps", "1024", "--cuda", "False"]
    # Gymnasium 1.x refuses the script as it is; the runner restores 0.29's defaults.
    plain = subprocess.run([sys.executable, str(script), *args], cwd=tmp_path, capture_output=True, text=True)
    assert plain.returncode != 0 and "observation_space" in plain.stderr
    run = subprocess.run([sys.executable, "-m", "bppo.cleanrl", str(script), *args], cwd=tmp_path,
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "global_step=1000, episodic_return=" in run.stdout and "global_step=2000, episodic_return=" in run.stdout
    assert list((tmp_path / "runs").rglob("events.out.tfevents.*"))


def test_the_adapter_reads_the_agents_gaussian_and_diagnose_runs():
    from bppo.cleanrl import install_gymnasium_029_defaults

    install_gymnasium_029_defaults()
    spec = importlib.util.spec_from_file_location("cleanrl_ppo_continuous_action", _script())
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # definitions only: the script's training is under __main__
    torch.manual_seed(0)
    envs = gym.vector.SyncVectorEnv([mod.make_env("bppo:bppo/DogStand-v0", 0, False, "t", 0.99)])
    agent = mod.Agent(envs)
    with torch.no_grad():
        agent.actor_logstd.fill_(-0.7)
    obs, _ = envs.reset(seed=1)
    adapted = cleanrl_policy(agent, obs_rms=None)
    mu, log_std = adapted.policy(np.asarray(obs, np.float64))
    x = torch.as_tensor(obs, dtype=torch.float32)
    action, logprob, entropy, _ = agent.get_action_and_value(x)
    # The Gaussian the script samples from: its entropy and the log-density of its own sample.
    d = mu.shape[1]
    np.testing.assert_allclose(entropy.item(), log_std.sum() + d * 0.5 * np.log(2 * np.pi * np.e), rtol=1e-5)
    a = action.double().numpy()
    logp = -0.5 * (((a - mu) / np.exp(log_std)) ** 2).sum() - log_std.sum() - d * 0.5 * np.log(2 * np.pi)
    np.testing.assert_allclose(logprob.item(), logp, rtol=1e-4)
    assert adapted.head == "clip"
    env = gym.make("bppo/DogStand-v0")
    diag = bppo.diagnose(adapted, env, episodes=1, seed=0, max_steps=30)
    assert diag.states == 30 and diag.geometry.atoms is not None
