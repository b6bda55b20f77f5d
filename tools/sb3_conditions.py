"""SB3's PPO under the paper's three conditions on the same seed and budget, each diagnosed with
``bppo.diagnose``: whether SB3 with ``bppo.sb3`` shows the P11 / P10 ordering of bppo's trainer.

    .venv/bin/python tools/sb3_conditions.py --out DIR [--env bppo/DogStand-v0] [--steps 245760] [--episodes 30]

``bppo.sb3.PPO`` with CleanRL's Dog-Stand settings (2048 steps per rollout, minibatches of 64, 10
epochs, lr 3e-4, GAE lambda 0.95, 64-64 tanh networks, log sigma from 0, c_ent 1e-3), the tanh
map on an unbounded latent (``TanhLatentAction(latent_bound=None)``), SB3's ``VecNormalize`` for
observations and rewards (CleanRL's normalising wrappers' counterpart), seed 0; ``entropy`` latent,
executed and none in turn. Each model (and its VecNormalize statistics) is saved in DIR and
diagnosed with the canonical protocol (``--episodes`` stochastic + deterministic episodes, frozen
observation statistics); the table is printed, and DIR/conditions.json holds, per condition, the
training time and ``Diagnosis.to_dict()`` (``bppo.eval/2``'s fields: the evaluator's own result,
less ``trace``, the first episode's 300 x d executed actions, kept out to keep the file small),
which ``tools/results_tables.py`` renders. A condition whose model is already saved is
not trained again (its training time is then read back from an earlier conditions.json, if any).
"""

import argparse
import json
import os
import time

import gymnasium as gym
import stable_baselines3
import torch

import bppo
import bppo.sb3
from bppo.adapters import sb3_policy


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--env", default="bppo/DogStand-v0")
    p.add_argument("--steps", type=int, default=245_760)
    p.add_argument("--episodes", type=int, default=30)
    args = p.parse_args()
    torch.set_num_threads(1)
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    os.makedirs(args.out, exist_ok=True)
    out_path = os.path.join(args.out, "conditions.json")
    earlier = {}
    if os.path.exists(out_path):
        with open(out_path) as f:
            earlier = json.load(f).get("conditions", {})
    rows = {}
    diagnoses = {}
    for entropy in ("latent", "none", "executed"):
        zip_path = os.path.join(args.out, f"sb3-{entropy}.zip")
        norm_path = os.path.join(args.out, f"sb3-{entropy}.vecnormalize.pkl")
        seconds = None
        if not os.path.exists(zip_path):
            venv = VecNormalize(
                DummyVecEnv([lambda: bppo.sb3.TanhLatentAction(gym.make(args.env), latent_bound=None)]),
                norm_obs=True, norm_reward=True, clip_obs=10.0, clip_reward=10.0, gamma=0.99,
            )
            model = bppo.sb3.PPO(
                "MlpPolicy", venv, entropy=entropy, ent_coef=1e-3, n_steps=2048, batch_size=64, n_epochs=10,
                learning_rate=3e-4, gamma=0.99, gae_lambda=0.95, clip_range=0.2, vf_coef=0.5, max_grad_norm=0.5,
                seed=0, device="cpu",
                policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": torch.nn.Tanh,
                               "log_std_init": 0.0},
            )
            start = time.perf_counter()
            model.learn(args.steps)
            seconds = time.perf_counter() - start
            model.save(zip_path)
            venv.save(norm_path)
            print(f"{entropy}: {args.steps} steps in {seconds:.0f} s ({args.steps / seconds:.0f} steps/s)", flush=True)
        elif entropy in earlier:
            seconds = earlier[entropy].get("train_seconds")
        model = bppo.sb3.PPO.load(zip_path, device="cpu")
        env = gym.make(args.env)
        norm = VecNormalize.load(norm_path, DummyVecEnv([lambda: gym.make(args.env)]))
        norm.training = False
        d = bppo.diagnose(sb3_policy(model, vec_normalize=norm), env, episodes=args.episodes, seed=0)
        c = d.geometry.cells
        rows[entropy] = {
            "steps": args.steps, "train_seconds": seconds, "head": d.head,
            "mean_log_std": d.geometry.mean_log_std, "mean_abs_mu": d.geometry.mean_abs_mu,
            "p11": c.p11, "p10": c.p10, "p01": c.p01, "p00": c.p00,
            "return_stochastic": float(d.stochastic_returns.mean()), "return_deterministic": float(d.deterministic_returns.mean()),
        }
        diagnosis = d.to_dict()
        diagnosis.pop("trace", None)
        diagnoses[entropy] = {"train_seconds": seconds, "diagnosis": diagnosis}
        print(entropy, json.dumps(rows[entropy]), flush=True)
    result = {
        "schema": "bppo.sb3_conditions/1",
        "trainer": f"stable-baselines3 {stable_baselines3.__version__} (bppo.sb3.PPO)",
        "env": args.env, "steps": args.steps, "episodes": args.episodes, "seed": 0,
        "conditions": diagnoses,
    }
    tmp = out_path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(result, f, indent=1, sort_keys=True)
        f.write("\n")
    os.replace(tmp, out_path)
    print("| condition | P11 | P10 | P01 | mean log σ | return (stoch.) | return (det.) |")
    print("|---|---|---|---|---|---|---|")
    for k, r in rows.items():
        ls = f"{r['mean_log_std']:+.3f}"
        print(f"| {k} | {100 * r['p11']:.2f} | {100 * r['p10']:.2f} | {100 * r['p01']:.2f} | {ls} | "
              f"{r['return_stochastic']:.1f} | {r['return_deterministic']:.1f} |")


if __name__ == "__main__":
    main()
