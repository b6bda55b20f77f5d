"""CleanRL's PPO on Dog-Stand with executed-action entropy H(a), then its diagnosis.

    python examples/cleanrl_dog_stand.py [--steps 3000320] [--entropy executed] [--episodes 30] [--out runs-cleanrl]

Runs `python -m bppo.cleanrl_ppo` (CleanRL's `ppo_continuous_action.py` in one file, with the
paper's Dog-Stand options: the tanh map on an unbounded latent, the entropy condition, the mean
penalties), which writes TensorBoard events (`tensorboard --logdir OUT`) and a `.cleanrl_model`,
then `bppo diagnose` on that model. The default is the paper's Dog budget, 3,000,320 steps;
`--steps 4096` runs two rollouts. Needs the wheel's `[dog]`, `[sb3]` and
`[cleanrl]` extras.
"""

import argparse
import glob
import os
import subprocess
import sys


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=3_000_320)
    p.add_argument("--entropy", choices=["latent", "executed", "none"], default="executed")
    p.add_argument("--mean-penalty", choices=["tanh2", "l2"], help="with --entropy none: a direct penalty on the mean")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs-cleanrl", help="TensorBoard and model directory")
    args = p.parse_args()

    train = [sys.executable, "-m", "bppo.cleanrl_ppo", "--env-id", "bppo/DogStand-v0", "--entropy", args.entropy,
             "--ent-coef", "1e-3", "--total-timesteps", str(args.steps), "--seed", str(args.seed),
             "--log-dir", args.out, "--exp-name", "dog", "--save-model", "true"]
    if args.steps < 2048:
        raise SystemExit("--steps: one rollout is 2048 steps")
    if args.mean_penalty:
        train += ["--mean-penalty", args.mean_penalty]
    subprocess.run(train, check=True)

    models = sorted(glob.glob(os.path.join(args.out, "*", "dog.cleanrl_model")), key=os.path.getmtime)
    if not models:
        raise SystemExit(f"no dog.cleanrl_model under {args.out}")
    subprocess.run([sys.executable, "-m", "bppo", "diagnose", models[-1], "--env", "bppo/DogStand-v0",
                    "--episodes", str(args.episodes)], check=True)


if __name__ == "__main__":
    main()
