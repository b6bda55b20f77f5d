"""Peak resident memory of `bppo eval` and `bppo audit common-states` on Dog-Stand.

Usage: python tools/eval_memory.py [--bppo target/release/bppo] [--dir /tmp/bppo-evalmem]

Trains two tiny Dog-Stand checkpoints (4,096 steps, H(u) and H(a)) unless they exist, then runs
each command as a child process and reads its peak RSS from os.wait4 (the child's own ru_maxrss,
in KiB on Linux): the evaluator at 1, 30, 60 and 120 episodes per mode, the margins audit at 30, the
common-state audit with two donors of 10 episodes, and the 30-episode evaluation once more with
the model cache disabled (BPPO_MODEL_CACHE=""), which compiles the model in the process.
"""

import argparse
import os
import subprocess
import sys
from pathlib import Path

from dog_checkpoints import dog_checkpoints


def peak_kib(cmd, env=None):
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read().decode()
    proc.stderr.close()
    if status != 0:
        sys.exit(f"{' '.join(cmd)} failed: {err.strip()}")
    return usage.ru_maxrss


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bppo", default="target/release/bppo")
    ap.add_argument("--dir", default="/tmp/bppo-evalmem")
    a = ap.parse_args()
    d = Path(a.dir)
    d.mkdir(parents=True, exist_ok=True)
    runs = {cond: str(path) for cond, path in dog_checkpoints(a.bppo, d, lambda cmd: subprocess.run(cmd, check=True)).items()}
    rows = []
    # Warm the model cache first, so that every measured row below loads the model.
    peak_kib([a.bppo, "eval", runs["latent"], "--checkpoint", "4096", "--episodes", "1"])
    for e in [1, 30, 60, 120]:
        rows.append((f"bppo eval, {e} + {e} episodes", peak_kib(
            [a.bppo, "eval", runs["latent"], "--checkpoint", "4096", "--episodes", str(e)])))
    rows.append(("bppo audit margins, 30 episodes", peak_kib(
        [a.bppo, "audit", "margins", runs["latent"], "--checkpoint", "4096", "--episodes", "30"])))
    rows.append(("bppo audit common-states, 2 donors x 10 episodes", peak_kib(
        [a.bppo, "audit", "common-states", runs["latent"], runs["executed"], "--labels", "latent,executed",
         "--checkpoint", "4096", "--episodes", "10"])))
    env = dict(os.environ, BPPO_MODEL_CACHE="")
    rows.append(("bppo eval, 30 + 30 episodes, model cache off", peak_kib(
        [a.bppo, "eval", runs["latent"], "--checkpoint", "4096", "--episodes", "30"], env=env)))
    print("| command | peak RSS (MiB) |\n|---|---:|")
    for name, kib in rows:
        print(f"| {name} | {kib / 1024:.1f} |")


if __name__ == "__main__":
    main()
