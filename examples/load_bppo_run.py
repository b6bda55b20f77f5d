"""Load a bppo training run in Python and diagnose its policy.

    python examples/load_bppo_run.py RUN_DIR [--step STEP] [--env bppo/DogStand-v0] [--episodes 30] [--plot diag.png]
    python examples/load_bppo_run.py --train-reach runs/reach     # trains a small bounded-reach run first

`bppo.load_policy` reads a checkpoint of `bppo train`'s run directory (its SHA-256 checked) as a
Python policy on raw observations: the frozen observation normaliser, the Gaussian mean and log
sigma, the head. `bppo.diagnose` then runs the canonical evaluator on it, which for a bppo policy
gives the numbers of `bppo eval` on the same checkpoint, and `Diagnosis.plot()` draws each dimension's
four cells and the |mu| distribution against the margin's band (the wheel's `[plot]` extra,
matplotlib). The run's task decides the environment:
`bppo/DogStand-v0` for `dog-stand`, `bppo/MyoLegWalk-v0` for `myoleg-walk`, `bppo/BoundedReach-v0`
for `bounded-reach`.
"""

import argparse
import os
import subprocess
import sys

import bppo

ENVS = {"dog-stand": "bppo/DogStand-v0", "myoleg-walk": "bppo/MyoLegWalk-v0", "bounded-reach": "bppo/BoundedReach-v0"}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", nargs="?", help="a run directory written by `bppo train`")
    p.add_argument("--train-reach", metavar="DIR", help="first train the built-in bounded-reach task (preset quick) into DIR")
    p.add_argument("--train-steps", type=int, help="with --train-reach: steps (default: the preset's)")
    p.add_argument("--step", type=int, help="checkpoint step (default: the latest)")
    p.add_argument("--env", help="Gymnasium id to evaluate on (default: the run's own task)")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--plot", metavar="PNG", help="save the diagnosis' picture here")
    args = p.parse_args()
    run_dir = args.run_dir or args.train_reach
    if run_dir is None:
        p.error("give RUN_DIR or --train-reach DIR")
    if args.train_reach:
        subprocess.run([sys.executable, "-m", "bppo", "train", "--task", "bounded-reach", "--preset", "quick",
                        "--condition", "executed", "--seed", "0", "--out", run_dir, "--quiet"]
                       + (["--steps", str(args.train_steps)] if args.train_steps else []), check=True)

    policy = bppo.load_policy(os.fspath(run_dir), args.step)
    print(f"{run_dir}: task {policy.task}, condition {policy.condition}, head {policy.head}, step {policy.step}")
    env = args.env or ENVS.get(policy.task)
    if env is None:
        raise SystemExit(f"no Gymnasium id known for task {policy.task!r}; pass --env")
    diagnosis = bppo.diagnose(policy, env, episodes=args.episodes)
    print(diagnosis)
    if args.plot:
        diagnosis.plot().savefig(args.plot)
        if os.path.getsize(args.plot) == 0:
            raise SystemExit(f"{args.plot}: the picture is empty")
        print(f"picture: {args.plot}")


if __name__ == "__main__":
    main()
