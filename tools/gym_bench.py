#!/usr/bin/env python3
"""Steps per second of bppo's Gymnasium environments against dm_control's through Shimmy, in Python.

  .venv/bin/python tools/gym_bench.py [--steps 3000] [--repeats 3] [--num-envs 2] [--json]

Both sides step the same uniform(-1, 1) actions (numpy default_rng(0)) and reset on episode end.
Single env: `gymnasium.make("bppo/DogStand-v0")` vs `gymnasium.make("dm_control/dog-stand-v0")`
(with FlattenObservation, as the paper's replication runs it). Vector of N: bppo's vector entry
point (N native instances on Rust threads, GIL released) vs Gymnasium's AsyncVectorEnv over N
Shimmy processes (next-step autoreset both). Reports the median of --repeats measurements.
"""

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "disable")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402


def dm_env():
    import shimmy
    from gymnasium.wrappers import FlattenObservation

    gym.register_envs(shimmy)
    return FlattenObservation(gym.make("dm_control/dog-stand-v0"))


def single(make, steps, actions):
    env = make()
    env.reset(seed=0)
    t0 = time.perf_counter()
    for t in range(steps):
        _, _, term, trunc, _ = env.step(actions[t % len(actions)])
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def vector(venv, steps, actions, n):
    venv.reset(seed=0)
    t0 = time.perf_counter()
    for t in range(steps):
        venv.step(np.stack([actions[(t * n + i) % len(actions)] for i in range(n)]))
    rate = steps * n / (time.perf_counter() - t0)
    venv.close()
    return rate


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--num-envs", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    import bppo  # noqa: F401

    actions = np.random.default_rng(0).uniform(-1, 1, size=(4096, 38)).astype(np.float32)
    n = a.num_envs
    res = {}
    runs = {
        "bppo/DogStand-v0, 1 env": lambda: single(lambda: gym.make("bppo/DogStand-v0"), a.steps, actions),
        "dm_control/dog-stand-v0 (Shimmy), 1 env": lambda: single(dm_env, a.steps, actions),
        f"bppo/DogStand-v0, vector of {n} (Rust threads)": lambda: vector(
            gym.make_vec("bppo/DogStand-v0", num_envs=n, vectorization_mode="vector_entry_point"), a.steps // n, actions, n
        ),
        f"dm_control/dog-stand-v0, AsyncVectorEnv of {n}": lambda: vector(
            gym.vector.AsyncVectorEnv([dm_env] * n), a.steps // n, actions, n
        ),
    }
    for name, fn in runs.items():
        res[name] = statistics.median(fn() for _ in range(a.repeats))
    if a.json:
        print(json.dumps(res))
        return
    keys = list(res)
    for k in keys:
        print(f"{k:<50} {res[k]:>10.1f} steps/s")
    print(f"single-env ratio bppo / dm_control: {res[keys[0]] / res[keys[1]]:.2f}x")
    print(f"vector ratio bppo / dm_control (N = {n}): {res[keys[2]] / res[keys[3]]:.2f}x")


if __name__ == "__main__":
    main()
