"""Diagnose a Stable-Baselines3 PPO policy on a Gymnasium MuJoCo task.

    python examples/diagnose_sb3_ppo.py [--env Hopper-v5] [--steps 100000] [--episodes 30] [--json diag.json]

Trains SB3's own PPO (nothing of bppo in the training), then runs bppo's canonical evaluator on
it: paired stochastic and deterministic episodes, the four cells P11 / P10 / P01 / P00 on the
visited states, the margin sweep, and the P10-against-P01 reading (is the policy near its bounds
because of its mean or because of its dispersion?). SB3's PPO samples a Gaussian and clips it to
the action box, so the diagnosis uses the clip head. Needs the wheel's `[sb3]` extra.
"""

import argparse

import gymnasium as gym
from stable_baselines3 import PPO

import bppo
from bppo.adapters import sb3_policy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="Hopper-v5", help="a Gymnasium id with a Box action space")
    p.add_argument("--steps", type=int, default=100_000, help="SB3 training steps")
    p.add_argument("--episodes", type=int, default=30, help="evaluation episodes per mode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write the diagnosis as JSON to this file")
    args = p.parse_args()

    model = PPO("MlpPolicy", gym.make(args.env), seed=args.seed, device="cpu", verbose=0)
    model.learn(args.steps)

    diagnosis = bppo.diagnose(sb3_policy(model), args.env, episodes=args.episodes, seed=args.seed)
    print(diagnosis)
    if not 0.0 <= diagnosis.near_boundary_realized <= 1.0:
        raise SystemExit(f"near-boundary share outside [0, 1]: {diagnosis.near_boundary_realized}")
    if args.json:
        with open(args.json, "x") as f:
            f.write(diagnosis.to_json())


if __name__ == "__main__":
    main()
