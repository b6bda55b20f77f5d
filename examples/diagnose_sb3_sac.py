"""Diagnose a Stable-Baselines3 SAC policy: the paper's geometry on a tanh-squashed Gaussian.

    python examples/diagnose_sb3_sac.py [--env Hopper-v5] [--steps 20000] [--episodes 30]

SAC samples a Gaussian with a per-state log sigma and executes it through tanh onto the action
box, which is exactly the setting the paper's "Relation to SAC" discusses; `bppo.adapters.
sb3_policy` reads it as such (head `tanh`), so the four cells say whether SAC's near-bound actions
come from its means or from its dispersion. Needs the wheel's `[sb3]` extra.
"""

import argparse

import gymnasium as gym
from stable_baselines3 import SAC

import bppo
from bppo.adapters import sb3_policy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--steps", type=int, default=20_000, help="SAC training steps")
    p.add_argument("--learning-starts", type=int, default=1_000)
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()

    model = SAC("MlpPolicy", gym.make(args.env), learning_starts=args.learning_starts, seed=args.seed,
                device="cpu", verbose=0)
    model.learn(args.steps)

    policy = sb3_policy(model)
    if policy.head != "tanh":
        raise SystemExit(f"SB3's SAC should be read through the tanh head, got {policy.head!r}")
    diagnosis = bppo.diagnose(policy, args.env, episodes=args.episodes, seed=args.seed)
    print(diagnosis)


if __name__ == "__main__":
    main()
