"""1 against 2 environments on a quiet and on a loaded host, for one or two bppo binaries.

    python3 tools/envs_under_load.py --bppo target/release/bppo [--bppo OTHER] --rounds 3 [--steps 8192]

Runs ``bppo bench train --task dog-stand --preset cleanrl-dog --num-envs N --json`` for N = 1 and
2, each binary, alternated within a round (the order rotates each round), first on the host as it
is and then with one competing CPU-bound process (a Python busy loop started before and stopped
after the loaded half, also on failure). Prints each run's steady steps/s and, per binary and load,
the median over the rounds and the ratio 2 envs / 1 env. Measurements only; nothing is asserted.
Exit status 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys


def bench(bppo: str, num_envs: int, steps: int) -> float:
    out = subprocess.run(
        [bppo, "bench", "train", "--task", "dog-stand", "--preset", "cleanrl-dog", "--num-envs", str(num_envs),
         "--steps", str(steps), "--json"],
        capture_output=True, text=True, check=True, env={**os.environ, "MUJOCO_GL": "disable"},
    )
    return json.loads(out.stdout)["steady_steps_per_s"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bppo", action="append", required=True, help="a bppo executable (repeat to compare two)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=8192)
    args = p.parse_args()
    if args.rounds < 1 or args.steps < 2048:
        print(f"error: --rounds {args.rounds} / --steps {args.steps}: expected >= 1 and >= 2048", file=sys.stderr)
        return 2
    for b in args.bppo:
        if not os.access(b, os.X_OK):
            print(f"error: --bppo {b!r} is not an executable", file=sys.stderr)
            return 2
    results: dict = {}
    for load in ("quiet", "one busy process"):
        hog = None
        if load != "quiet":
            hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            for r in range(args.rounds):
                runs = [(b, n) for b in args.bppo for n in (1, 2)]
                k = r % len(runs)
                for b, n in runs[k:] + runs[:k]:
                    sps = bench(b, n, args.steps)
                    results.setdefault((load, b, n), []).append(sps)
                    print(json.dumps({"load": load, "round": r, "bppo": b, "num_envs": n, "steady_steps_per_s": round(sps, 1)}))
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()
    print("load              bppo                               1 env   2 envs   2/1")
    for load in ("quiet", "one busy process"):
        for b in args.bppo:
            one, two = (statistics.median(results[(load, b, n)]) for n in (1, 2))
            print(f"{load:17} {b:34} {one:6.0f}   {two:6.0f}   {two / one:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
