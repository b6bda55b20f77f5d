#!/usr/bin/env python3
"""Steps/s of a Gymnasium environment through SB3's vector environments, the baseline of
`bppo env bench --task gym:ID` (which runs this with the project's interpreter).

  .venv/bin/python crates/bench/python/sb3_vec_bench.py ENV_ID --steps 3000 --num-envs 1,2 --repeats 3

Prints one JSON object {"dummy_1": steps/s, "subproc_N": steps/s, ...}: uniform random actions in
the action box (numpy default_rng(0)), auto-reset by SB3, the median of --repeats measurements.
N = 1 uses DummyVecEnv (in-process, SB3's default for one env); N > 1 SubprocVecEnv (one process
per env, as SB3 documents for using several cores).
"""

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "disable")


def make(env_id):
    def thunk():
        import gymnasium as gym

        return gym.make(env_id)

    return thunk


def measure(venv, steps, n):
    import numpy as np

    space = venv.action_space
    rng = np.random.default_rng(0)
    actions = rng.uniform(space.low, space.high, size=(512, n, space.shape[0])).astype(space.dtype)
    venv.reset()
    per_env = steps // n
    t0 = time.perf_counter()
    for t in range(per_env):
        venv.step(actions[t % 512])
    return per_env * n / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("env_id")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--num-envs", default="1,2")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    out = {}
    for n in [int(x) for x in a.num_envs.split(",")]:
        rates = []
        for _ in range(a.repeats):
            venv = DummyVecEnv([make(a.env_id)]) if n == 1 else SubprocVecEnv([make(a.env_id)] * n)
            rates.append(measure(venv, a.steps, n))
            venv.close()
        out[("dummy_" if n == 1 else "subproc_") + str(n)] = statistics.median(rates)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
