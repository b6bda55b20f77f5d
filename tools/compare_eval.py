#!/usr/bin/env python3
"""Whether two bppo binaries evaluate alike: the same JSON from `bppo eval`, `bppo audit margins` and
`bppo audit common-states` on the same checkpoints, every field but the code revision.

Usage: python3 tools/compare_eval.py OLD_BPPO NEW_BPPO [--dir /tmp/bppo-compare-eval]

Trains (with NEW_BPPO, unless they exist) two 4,096-step Dog-Stand checkpoints (H(u), H(a)) and an
8,192-step bounded-reach checkpoint with a clip head, then runs with each binary: eval on Dog
(20 episodes) and on the clip head (40 episodes, which also reports occupancy at the range
margin), the margins audit on both (12 and 40 episodes), and the common-state audit of the two Dog
policies (5 donor episodes each). Prints one line per output and exits 1 if any differs.
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

from dog_checkpoints import dog_checkpoints


def run(cmd):
    try:
        p = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    except OSError as e:
        sys.exit(f"cannot run {cmd[0]!r}: {e.strerror} (expected a bppo binary)")
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed (exit {p.returncode}): {(p.stderr.strip().splitlines() or [''])[-1]}")


def without_code(v):
    if isinstance(v, dict):
        return {k: without_code(x) for k, x in v.items() if k != "code"}
    if isinstance(v, list):
        return [without_code(x) for x in v]
    return v


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--dir", default="/tmp/bppo-compare-eval")
    a = ap.parse_args()
    d = Path(a.dir)
    d.mkdir(parents=True, exist_ok=True)
    dog = dog_checkpoints(a.new, d, run)
    clip = d / "reach-clip"
    if not (clip / "checkpoints" / "step-000000008192.safetensors").exists():
        run([a.new, "train", "--quiet", "--task", "bounded-reach", "--preset", "quick", "--head", "clip",
             "--steps", "8192", "--set", "checkpoint_steps=[8192]", "--out", str(clip)])
    jobs = {
        "eval-dog": ["eval", str(dog["executed"]), "--checkpoint", "4096", "--episodes", "20"],
        "eval-clip": ["eval", str(clip), "--episodes", "40"],
        "margins-dog": ["audit", "margins", str(dog["latent"]), "--checkpoint", "4096", "--episodes", "12"],
        "margins-clip": ["audit", "margins", str(clip), "--episodes", "40"],
        "common-states": ["audit", "common-states", str(dog["latent"]), str(dog["executed"]), "--labels",
                          "latent,executed", "--checkpoint", "4096", "--episodes", "5"],
    }
    same = True
    for name, args in jobs.items():
        outs = []
        for label, binary in [("old", a.old), ("new", a.new)]:
            path = d / f"{name}-{label}.json"
            run([binary, *args, "--json", str(path), "--force"])
            outs.append(without_code(json.loads(path.read_text())))
        ok = outs[0] == outs[1]
        same &= ok
        print(f"{'same     ' if ok else 'DIFFERENT'} {name}")
    sys.exit(0 if same else 1)


if __name__ == "__main__":
    main()
