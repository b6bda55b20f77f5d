"""The MyoLeg iteration's phases on a quiet and on a loaded host, for several bppo variants.

    python3 tools/update_under_load.py --variant NAME=BPPO[,KEY=VALUE...] [--variant ...] \
        --rounds 2 [--steps 49152]

Each variant is a bppo executable and the ``--set`` overrides it runs with, for example
``--variant two=target/release/bppo --variant one=target/release/bppo,update_threads=1``. Runs
``bppo bench train --preset sb3-myoleg --condition none --steps N --json`` for every variant,
alternated within a round (the order rotates each round), first on the host as it is and then with
one competing CPU-bound process (a Python busy loop started before and stopped after the loaded
half, also on failure). Prints each run's median update and rollout seconds and its steps/s after
the setup, and per variant and load the medians over the rounds. Measurements only; nothing is
asserted. Exit status 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys


def bench(bppo: str, sets: list[str], steps: int) -> dict:
    cmd = [bppo, "bench", "train", "--preset", "sb3-myoleg", "--condition", "none", "--steps", str(steps), "--json"]
    for s in sets:
        cmd += ["--set", s]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, env={**os.environ, "MUJOCO_GL": "disable"})
    row = json.loads(out.stdout)
    return {
        "update_s": row["phases"]["update_s"],
        "rollout_s": row["phases"]["rollout_s"],
        "after_setup_steps_per_s": row["after_setup_steps_per_s"],
        "update_threads": row["update_threads"],
    }


def parse_variant(text: str) -> tuple[str, str, list[str]]:
    name, sep, rest = text.partition("=")
    if not sep or not name or not rest:
        raise ValueError(f"--variant {text!r}: expected NAME=BPPO[,KEY=VALUE...]")
    bppo, *sets = rest.split(",")
    if not os.access(bppo, os.X_OK):
        raise ValueError(f"--variant {text!r}: {bppo!r} is not an executable")
    for s in sets:
        if "=" not in s:
            raise ValueError(f"--variant {text!r}: override {s!r} is not KEY=VALUE")
    return name, bppo, sets


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variant", action="append", required=True, help="NAME=BPPO[,KEY=VALUE...] (repeat)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--steps", type=int, default=49152)
    p.add_argument("--loads", choices=["both", "quiet", "busy"], default="both")
    args = p.parse_args()
    if args.rounds < 1 or args.steps < 24576:
        print(f"error: --rounds {args.rounds} / --steps {args.steps}: expected >= 1 and >= 24576", file=sys.stderr)
        return 2
    try:
        variants = [parse_variant(v) for v in args.variant]
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if len({v[0] for v in variants}) != len(variants):
        print("error: --variant names must differ", file=sys.stderr)
        return 2
    loads = {"both": ["quiet", "one busy process"], "quiet": ["quiet"], "busy": ["one busy process"]}[args.loads]
    results: dict = {}
    for load in loads:
        hog = None
        if load != "quiet":
            hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            for r in range(args.rounds):
                k = r % len(variants)
                for name, bppo, sets in variants[k:] + variants[:k]:
                    row = bench(bppo, sets, args.steps)
                    results.setdefault((load, name), []).append(row)
                    print(json.dumps({"load": load, "round": r, "variant": name, **row}), flush=True)
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()
    print("load              variant        update s (each round)      rollout s   after setup steps/s")
    for load in loads:
        for name, _, _ in variants:
            rows = results[(load, name)]
            each = ", ".join(f"{x['update_s']:.2f}" for x in rows)
            med = lambda k: statistics.median(x[k] for x in rows)  # noqa: E731
            print(f"{load:17} {name:14} {med('update_s'):6.2f} ({each})   {med('rollout_s'):6.2f}   "
                  f"{med('after_setup_steps_per_s'):7.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
