"""`bppo.diagnose` against `bppo eval` on the same checkpoint: environment steps per second of the
canonical evaluation (stochastic and deterministic episodes), both sides, alternated in rounds.

    .venv/bin/python crates/bppo-py/bench/diagnose_vs_eval.py --bppo target/release/bppo RUN \
        --env bppo/DogStand-v0 --episodes 4 --rounds 3

Sides: `bppo eval RUN --episodes N` (the native executable: episodes in parallel on its threads);
`bppo.diagnose(bppo.load_policy(RUN), gym.make(ENV))` (one Gymnasium environment, episodes one
after another through Python); `bppo.diagnose(policy, ENV)` (an environment id: the evaluator
makes one instance per thread and runs episodes side by side). Every side must give the same
returns (checked), so the timings are of the same work. Steps/s = all steps of both modes /
wall seconds (the native side's process start and checkpoint load included).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import tempfile
import time

import gymnasium as gym

import bppo


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", help="a bppo run directory")
    p.add_argument("--bppo", default="target/release/bppo", help="the native executable")
    p.add_argument("--env", default="bppo/DogStand-v0")
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--rounds", type=int, default=3)
    a = p.parse_args()
    policy = bppo.load_policy(a.run)
    rates: dict[str, list[float]] = {"bppo eval": [], "diagnose(env)": [], "diagnose(env id)": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.rounds):
            out = os.path.join(tmp, f"e{r}.json")
            t = time.perf_counter()
            subprocess.run([a.bppo, "eval", a.run, "--episodes", str(a.episodes), "--json", out], check=True,
                           capture_output=True)
            wall = time.perf_counter() - t
            with open(out) as f:
                e = json.load(f)
            steps = sum(e["stochastic"]["lengths"]) + sum(e["deterministic"]["lengths"])
            rates["bppo eval"].append(steps / wall)
            for side, env in (("diagnose(env)", gym.make(a.env)), ("diagnose(env id)", a.env)):
                t = time.perf_counter()
                d = bppo.diagnose(policy, env, episodes=a.episodes)
                wall = time.perf_counter() - t
                if d.stochastic.returns.tolist() != e["stochastic"]["returns"]:
                    raise SystemExit(f"{side}: returns differ from bppo eval's")
                rates[side].append(steps / wall)
    for side, v in rates.items():
        print(f"{side:<18} median {statistics.median(v):8.0f} steps/s  (rounds: {', '.join(f'{x:.0f}' for x in v)})")


if __name__ == "__main__":
    main()
