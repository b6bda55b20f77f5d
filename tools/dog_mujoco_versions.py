"""The same Dog-Stand policies, the same episodes, two MuJoCo releases: does the physics version
explain a common return offset?

    .venv/bin/python tools/dog_mujoco_versions.py RUN_DIR [RUN_DIR ...] \\
        --python tools/mujoco-3.3.0/.venv/bin/python [--episodes 10] [--eval-seed 0] [--json out.json]

The policy runs here, through ``bppo.load_policy`` (the checkpoint's frozen normaliser and
head, as ``bppo eval`` runs it). The physics runs in two worker processes, each dm_control's
``dog``/``stand`` with nothing else around it: one under this interpreter (the project's MuJoCo
3.17.0 and dm_control), one under ``--python`` (set up with
``python -m venv tools/mujoco-3.3.0/.venv && tools/mujoco-3.3.0/.venv/bin/pip install -r
tools/mujoco-3.3.0/requirements.txt``: the paper's MuJoCo 3.3.0 and the dm_control release made
for it). Both get, for episode ``i``, the reset seed of ``bppo eval``'s canonical episode ``i``
(docs/seeds.md, folded into [0, 2^32) as for ``gym:`` tasks) as dm_control's
``task_kwargs={"random": seed}``, the observation flattened as Shimmy's ``FlattenObservation``
flattens it (keys sorted), and, in a stochastic episode, the same standard normals per step (a
NumPy ``PCG64`` stream per episode; both environments pin the same NumPy). A deterministic
episode executes ``tanh(mu)``. So each episode is paired: the return difference between the two
versions is the physics version's effect on that policy from that start, and its standard error
over episodes is the paired one.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time

import numpy as np

WORKER = r"""
import json, sys
import numpy as np
from dm_control import suite
import mujoco
from importlib.metadata import version
print(json.dumps({"mujoco": mujoco.__version__, "dm_control": version("dm_control")}), flush=True)
env = None
for line in sys.stdin:
    msg = json.loads(line)
    if msg["op"] == "reset":
        env = suite.load("dog", "stand", task_kwargs={"random": msg["seed"]})
        ts = env.reset()
    else:
        ts = env.step(np.asarray(msg["action"], dtype=np.float64))
    obs = np.concatenate([np.asarray(ts.observation[k], dtype=np.float64).ravel() for k in sorted(ts.observation)])
    print(json.dumps({"obs": obs.tolist(), "reward": float(ts.reward or 0.0), "last": bool(ts.last())}), flush=True)
"""

def reset_seed(eval_seed: int, episode: int) -> int:
    """``bppo eval``'s canonical reset seed of the episode, folded into [0, 2^32) as for ``gym:`` tasks."""
    from bppo import _native

    e = _native.reset_seed(eval_seed, episode)
    return (e ^ (e >> 32)) & 0xFFFFFFFF


class Worker:
    def __init__(self, python: str):
        self.proc = subprocess.Popen(
            [python, "-c", WORKER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
            env={"MUJOCO_GL": "disable", "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"},
        )
        self.versions = json.loads(self.proc.stdout.readline())

    def call(self, **msg):
        self.proc.stdin.write(json.dumps(msg) + "\n")
        reply = self.proc.stdout.readline()
        if not reply:
            raise RuntimeError(f"the worker ({self.versions}) stopped")
        return json.loads(reply)

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(timeout=30)


def episode(worker: Worker, policy, seed: int, noise_seed: int | None) -> tuple[float, np.ndarray]:
    out = worker.call(op="reset", seed=seed)
    start = np.asarray(out["obs"])
    rng = np.random.Generator(np.random.PCG64(noise_seed)) if noise_seed is not None else None
    total = 0.0
    while True:
        obs = np.asarray(out["obs"], dtype=np.float64)[None, :]
        if rng is None:
            action = policy.deterministic_actions(obs)[0]
        else:
            mu, log_std = policy(obs)
            action = np.tanh(mu[0] + np.exp(log_std[0]) * rng.standard_normal(mu.shape[1]))
        out = worker.call(op="step", action=action.tolist())
        total += out["reward"]
        if out["last"]:
            return total, start


def paired(a: list[float], b: list[float]) -> tuple[float, float]:
    d = np.asarray(b) - np.asarray(a)
    se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else float("nan")
    return float(d.mean()), se


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", help="bppo run directories of dog-stand policies")
    p.add_argument("--python", required=True, help="the interpreter of the other MuJoCo release")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--eval-seed", type=int, default=0)
    p.add_argument("--json", dest="json_out")
    args = p.parse_args(argv)
    if args.episodes < 2:
        raise SystemExit(f"--episodes {args.episodes}: expected at least 2 (a paired standard error)")

    import bppo

    workers = [Worker(sys.executable), Worker(args.python)]
    names = [f"MuJoCo {w.versions['mujoco']}" for w in workers]
    rows = []
    try:
        for run in args.runs:
            policy = bppo.load_policy(run)
            if policy.head != "tanh" or policy.task != "dog-stand":
                raise SystemExit(f"{run}: head {policy.head}, task {policy.task}; expected a tanh dog-stand policy")
            started = time.monotonic()
            returns = {name: {"stochastic": [], "deterministic": []} for name in names}
            start_gap = 0.0
            for i in range(args.episodes):
                seed = reset_seed(args.eval_seed, i)
                starts = []
                for name, w in zip(names, workers):
                    ret, start = episode(w, policy, seed, noise_seed=seed)
                    returns[name]["stochastic"].append(ret)
                    returns[name]["deterministic"].append(episode(w, policy, seed, noise_seed=None)[0])
                    starts.append(start)
                start_gap = max(start_gap, float(np.abs(starts[0] - starts[1]).max()))
            row = {"run": run, "condition": str(policy.condition), "step": policy.step, "returns": returns,
                   "largest_start_difference": start_gap, "seconds": time.monotonic() - started}
            print(f"{run}: the two versions' first observations differ by at most {start_gap:.3g}", flush=True)
            for kind in ("stochastic", "deterministic"):
                a, b = returns[names[0]][kind], returns[names[1]][kind]
                row[f"{kind}_difference"] = paired(a, b)
                print(
                    f"{run} ({policy.condition}, step {policy.step}) {kind}: {names[0]} {np.mean(a):.1f}, "
                    f"{names[1]} {np.mean(b):.1f}, difference {row[f'{kind}_difference'][0]:+.1f} "
                    f"± {row[f'{kind}_difference'][1]:.1f} (paired SE, {len(a)} episodes)",
                    flush=True,
                )
            rows.append(row)
    finally:
        for w in workers:
            w.close()
    if args.json_out:
        with open(args.json_out, "x") as f:
            json.dump({"versions": [w.versions for w in workers], "eval_seed": args.eval_seed, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
