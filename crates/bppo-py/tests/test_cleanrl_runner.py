"""``python -m bppo.cleanrl`` runs a script written against Gymnasium 0.29's API on Gymnasium 1.x."""

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import gymnasium as gym
    import numpy as np

    def thunk():
        env = gym.make("bppo:bppo/BoundedReach-v0", max_steps=5)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env = gym.wrappers.TransformObservation(env, lambda obs: np.clip(obs, -10, 10))   # 0.29: two arguments
        return env

    envs = gym.vector.SyncVectorEnv([thunk, thunk])
    obs, _ = envs.reset(seed=0)
    episodes, steps = 0, 0
    for _ in range(12):
        obs, r, term, trunc, infos = envs.step(envs.action_space.sample())
        steps += 1
        if "final_info" in infos:                     # 0.29: one dict or None per environment
            for info in infos["final_info"]:
                if info and "episode" in info:
                    episodes += 1
                    assert info["episode"]["l"] == 5
    print(episodes, steps)
    """
)


def test_a_gymnasium_029_script_runs_unmodified(tmp_path):
    script = tmp_path / "old_api.py"
    script.write_text(SCRIPT)
    plain = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert plain.returncode != 0 and "observation_space" in plain.stderr
    run = subprocess.run([sys.executable, "-m", "bppo.cleanrl", str(script)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    # Same-step autoreset: every 5th step ends an episode in both environments, no reset steps in between.
    assert run.stdout.split() == ["4", "12"]
