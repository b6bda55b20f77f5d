"""Stable-Baselines3's PPO with executed-action entropy H(a), logged to TensorBoard.

    python examples/sb3_executed_entropy.py [--env bppo/DogStand-v0] [--entropy executed] [--steps 1000000] [--log-dir tb]
    tensorboard --logdir tb

`bppo.sb3.PPO` is SB3's PPO with the entropy measured in the latent space (`entropy="latent"`,
SB3's own), in the executed action space (`"executed"`: H(a), the paper's antithetic estimator
through the tanh map) or not at all (`"none"`, optionally with `mean_penalty="tanh2"` or `"l2"`).
`TanhLatentAction` gives SB3 an unbounded latent action space that the environment executes
through tanh. Besides SB3's own scalars, TensorBoard shows `bppo/latent_entropy`,
`bppo/executed_entropy` and `bppo/mean_penalty`, and under `policy/` the geometry the bppo trainer
writes every iteration (`bppo.sb3.GeometryCallback`, added by `bppo.sb3.PPO`: P11 / P10 / P01 at
5%, mean log sigma, E|mu|, |mu| p95, the realized near-boundary share). A mean penalty is its own
condition, so `--mean-penalty` trains without entropy (`--entropy none`). At the end the model is
diagnosed with the canonical evaluator. Needs the wheel's `[sb3]` and `[cleanrl]` extras (PyTorch, TensorBoard).
"""

import argparse

import gymnasium as gym

import bppo
import bppo.sb3
from bppo.adapters import sb3_policy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="bppo/DogStand-v0")
    p.add_argument("--entropy", choices=["latent", "executed", "none"],
                   help="default: executed, or none with --mean-penalty")
    p.add_argument("--mean-penalty", choices=["tanh2", "l2"])
    p.add_argument("--steps", type=int, default=1_000_000)
    p.add_argument("--n-steps", type=int, default=2048, help="steps per rollout")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--log-dir", default="tb", help="TensorBoard directory")
    args = p.parse_args()
    if args.entropy is None:
        args.entropy = "none" if args.mean_penalty else "executed"

    env = bppo.sb3.TanhLatentAction(gym.make(args.env), latent_bound=None)
    model = bppo.sb3.PPO("MlpPolicy", env, entropy=args.entropy, ent_coef=1e-3, mean_penalty=args.mean_penalty,
                         n_steps=args.n_steps, batch_size=64, seed=args.seed, device="cpu",
                         tensorboard_log=args.log_dir, verbose=0)
    model.learn(args.steps)
    print(bppo.diagnose(sb3_policy(model), args.env, episodes=args.episodes, seed=args.seed))


if __name__ == "__main__":
    main()
