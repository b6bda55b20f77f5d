"""The training-time geometry of a study's runs, read from their metrics.csv, as a Markdown table.

    python3 tools/study_trajectories.py studies/myoleg-10m --every 245760

For each run under STUDY/runs (one column group per condition label, in the spec's order), every
``--every`` steps and at the last iteration: mean log sigma, E|mu| and the trainer's P11 / P10 /
P01 (in percent, at the 5% margin, on that iteration's rollout states), and the mean episode
return of the episodes that ended in the iteration. These are the trainer's own per-iteration
metrics (docs/eval-schema.md has the canonical evaluator's); they show the direction a run moves
in before its checkpoints are evaluated. Exit status 2 for a directory that is not a study.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tomllib


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("study")
    p.add_argument("--every", type=int, default=245760, help="steps between rows (default: ten SB3 rollouts)")
    args = p.parse_args()
    spec_path = os.path.join(args.study, "study.toml")
    if not os.path.isfile(spec_path):
        print(f"error: {args.study!r} is not a study directory (no study.toml)", file=sys.stderr)
        return 2
    if args.every < 1:
        print(f"error: --every {args.every}: expected a positive number of steps", file=sys.stderr)
        return 2
    with open(spec_path, "rb") as f:
        spec = tomllib.load(f)
    labels = [c["label"] for c in spec.get("conditions", [])]
    seed = spec["seeds"][0]
    rows: dict[str, list[dict]] = {}
    for label in labels:
        path = os.path.join(args.study, "runs", f"{label}-s{seed}", "metrics.csv")
        if os.path.isfile(path):
            with open(path) as f:
                rows[label] = list(csv.DictReader(f))
    if not rows:
        print(f"error: no runs with metrics.csv under {args.study}/runs", file=sys.stderr)
        return 2
    last = min(int(r[-1]["global_step"]) for r in rows.values())
    steps = sorted({s for s in range(args.every, last + 1, args.every)} | {last})
    fields = [("mean_log_std", "log σ", 1, 3), ("mean_abs_mu", "E\\|μ\\|", 1, 3), ("p11", "P11", 100, 2),
              ("p10", "P10", 100, 2), ("p01", "P01", 100, 2), ("episode_return", "return", 1, 1)]
    header = ["steps"] + [f"{name} {label}" for _, name, _, _ in fields for label in rows]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for step in steps:
        cells = [f"{step:,}"]
        for key, _, scale, digits in fields:
            for label, r in rows.items():
                row = next((x for x in r if int(x["global_step"]) >= step), r[-1])
                cells.append(f"{scale * float(row[key]):.{digits}f}")
        print("| " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
