#!/usr/bin/env python3
"""MyoLeg training throughput, bppo's `sb3-myoleg` preset against Stable-Baselines3's PPO with the same
hyperparameters on the same task, measured side by side in one invocation:

  .venv/bin/python tools/myoleg_vs_sb3.py [--rollouts 2] [--rounds 1] [--bppo target/release/bppo] [--competing-process]

bppo: `bppo bench train --preset sb3-myoleg --condition none --steps R*24576 --json` (12 envs,
2048-step rollouts per env, 512-512 ReLU actor and critic, 10 epochs of 128-sample minibatches;
its default thread counts). SB3 2.x: `PPO("MlpPolicy", SubprocVecEnv(12 x bppo/MyoLegWalk-v0))`
with n_steps 2048, batch_size 128, n_epochs 10, learning rate 1e-4, gamma 0.99, GAE lambda 0.99,
clip 0.2, no entropy, net_arch pi/vf [512, 512] ReLU, log_std_init 0, one torch thread per
process. Both use the native MyoLeg physics (bppo/MyoLegWalk-v0 is the same Rust task), so the
ratio is the trainers'.

Two timings per side: training alone (SB3: `learn(R*24576)`, rollouts and updates, after the
SubprocVecEnv and the model are built; bppo: its training run less its setup, the building of the
trainer and its environments) and with the setup (SB3: from before the SubprocVecEnv is built;
bppo: the whole training run). Prints all four and both ratios.

On a shared host one pair's ratio moves by +-15% with the neighbours' load, so `--rounds N` runs N
pairs back to back, the order alternating (bppo first in odd rounds, SB3 first in even ones), and
ends with the median ratio over the rounds and its range.

`--competing-process` runs one CPU-bound process (a Python busy loop) for the whole measurement,
started before the first round and stopped after the last, also on failure: the two sides then
share the two cores with a neighbour, as on a busy cluster node.
"""

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def sb3(rollouts: int) -> tuple[float, float]:
    """Steps per second of `learn` alone, and with building the environments and the model."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import SubprocVecEnv

    torch.set_num_threads(1)

    def make():
        import bppo  # noqa: F401  (registers the id in the worker)

        return gym.make("bppo/MyoLegWalk-v0")

    t_setup = time.perf_counter()
    venv = SubprocVecEnv([make] * 12)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=2048,
        batch_size=128,
        n_epochs=10,
        learning_rate=1e-4,
        gamma=0.99,
        gae_lambda=0.99,
        clip_range=0.2,
        ent_coef=0.0,
        policy_kwargs=dict(net_arch=dict(pi=[512, 512], vf=[512, 512]), activation_fn=torch.nn.ReLU, log_std_init=0.0),
        device="cpu",
        seed=0,
        verbose=0,
    )
    # Without a logger of its own, `learn` configures one in a new temporary folder on every call.
    model.set_logger(Logger(folder=None, output_formats=[]))
    steps = rollouts * 12 * 2048
    t0 = time.perf_counter()
    model.learn(steps)
    t1 = time.perf_counter()
    venv.close()
    return steps / (t1 - t0), steps / (t1 - t_setup)


def positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number of at least 1")
    return value


def bppo(binary: str, steps: int) -> dict:
    out = subprocess.run(
        [binary, "bench", "train", "--preset", "sb3-myoleg", "--condition", "none", "--steps", str(steps), "--json",
         "--ceiling-steps", "200"],
        check=True, capture_output=True, text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rollouts", type=positive, default=2, help="rollouts of 24576 steps each side trains")
    ap.add_argument("--rounds", type=positive, default=1, help="pairs to run, alternating which side goes first")
    ap.add_argument("--bppo", default=str(ROOT / "target" / "release" / "bppo"), help="the bppo binary to measure")
    ap.add_argument("--competing-process", action="store_true",
                    help="run one CPU-bound busy loop beside both sides for the whole measurement")
    a = ap.parse_args()
    if not os.access(a.bppo, os.X_OK):
        ap.error(f"--bppo {a.bppo!r}: expected an executable bppo binary (build it with `cargo build --release`)")
    os.environ.setdefault("MUJOCO_GL", "disable")
    steps = a.rollouts * 12 * 2048
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if a.competing_process else None
    try:
        measure(a, steps)
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()


def measure(a, steps: int) -> None:
    ratios, ratios_with_setup = [], []
    for round_ in range(1, a.rounds + 1):
        if round_ % 2:
            ours = bppo(a.bppo, steps)
            sb3_rate, sb3_with_setup = sb3(a.rollouts)
        else:
            sb3_rate, sb3_with_setup = sb3(a.rollouts)
            ours = bppo(a.bppo, steps)
        bppo_rate, bppo_with_setup = ours["after_setup_steps_per_s"], ours["train_steps_per_s"]
        ratios.append(bppo_rate / sb3_rate)
        ratios_with_setup.append(bppo_with_setup / sb3_with_setup)
        print(json.dumps({
            "round": round_, "steps": steps, "competing_process": a.competing_process,
            "bppo_steps_per_s": bppo_rate, "sb3_steps_per_s": sb3_rate, "ratio": ratios[-1],
            "bppo_setup_s": ours["setup_s"],
            "bppo_with_setup_steps_per_s": bppo_with_setup, "sb3_with_setup_steps_per_s": sb3_with_setup,
            "ratio_with_setup": ratios_with_setup[-1],
        }), flush=True)
        print(f"MyoLeg training, {steps} steps, round {round_}: bppo {bppo_rate:.1f} steps/s, "
              f"SB3 {sb3_rate:.1f} steps/s, ratio {ratios[-1]:.2f}x", flush=True)
    if a.rounds > 1:
        print(json.dumps({"rounds": a.rounds, "median_ratio": statistics.median(ratios), "min_ratio": min(ratios),
                          "max_ratio": max(ratios), "median_ratio_with_setup": statistics.median(ratios_with_setup)}))
        print(f"median over {a.rounds} rounds: {statistics.median(ratios):.2f}x (range {min(ratios):.2f}x-{max(ratios):.2f}x); "
              f"with the setup {statistics.median(ratios_with_setup):.2f}x")


if __name__ == "__main__":
    main()
