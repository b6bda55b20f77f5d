"""SB3's PPO steps/s with the executed entropy H(a) against the latent H(u): the estimator's cost in
PyTorch (``bppo.sb3``), measured in alternation in one process.

    .venv/bin/python tools/sb3_entropy_speed.py [--env bppo/DogStand-v0] [--rounds 3] [--steps 2048]

Two ``bppo.sb3.PPO`` models on the same environment and seed, CleanRL's Dog-Stand settings
(2048 steps per rollout, minibatches of 64, 10 epochs, 64-64 tanh networks, the tanh map on an
unbounded latent), one with ``entropy="latent"``, one with ``entropy="executed"`` (K = 4). Each
round runs one rollout and its update (``learn(steps)``) of each model in turn and times it; the
ratio of the medians is the figure.
"""

import argparse
import statistics
import time

import gymnasium as gym
import torch

import bppo.sb3


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="bppo/DogStand-v0")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=2048)
    args = p.parse_args()
    torch.set_num_threads(1)
    import bppo.envs  # noqa: F401

    models = {}
    for entropy in ("latent", "executed"):
        env = bppo.sb3.TanhLatentAction(gym.make(args.env), latent_bound=None)
        models[entropy] = bppo.sb3.PPO(
            "MlpPolicy", env, entropy=entropy, ent_coef=1e-3, n_steps=args.steps, batch_size=64, n_epochs=10,
            learning_rate=3e-4, gae_lambda=0.95, seed=0, device="cpu",
            policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": torch.nn.Tanh, "log_std_init": 0.0},
        )
    times = {k: [] for k in models}
    for r in range(args.rounds):
        for entropy, model in models.items():
            start = time.perf_counter()
            model.learn(args.steps, reset_num_timesteps=False)
            times[entropy].append(time.perf_counter() - start)
        print(f"round {r + 1}: " + ", ".join(f"{k} {args.steps / v[-1]:.0f} steps/s" for k, v in times.items()), flush=True)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"median: latent {args.steps / med['latent']:.0f} steps/s, executed {args.steps / med['executed']:.0f} steps/s, "
          f"executed / latent {med['latent'] / med['executed']:.3f} of the speed")


if __name__ == "__main__":
    main()
