"""``python -m bppo diagnose MODEL --env ID`` (and ``bppo diagnose``): the paper's diagnostic of a saved model.

MODEL is an SB3 zip (PPO, A2C, SAC) or a CleanRL ``.cleanrl_model`` state dict (the architecture read
from its tensors; its observation statistics and action map from ``--obs-rms``, else from the
``MODEL.obs_rms.npz`` that ``bppo.cleanrl_ppo`` writes beside it; without either, raw
observations and CleanRL's clip).

Prints the four cells, the margin sweep, the mean statistics and the reading of P10 against P01;
``--json FILE`` also writes them (the geometry object is the same JSON as ``bppo geometry``).
Exit status: 0 done, 2 bad input (one line on stderr naming the value).
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def _parse(argv):
    p = argparse.ArgumentParser(prog="bppo diagnose", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("diagnose", help="diagnose a saved Stable-Baselines3 model")
    d.add_argument("model", help="an SB3 model zip (PPO, A2C, SAC) or a CleanRL .cleanrl_model")
    d.add_argument("--env", required=True, help="a Gymnasium id, e.g. bppo/DogStand-v0 or dm_control/dog-stand-v0")
    d.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE", help="keyword for gymnasium.make")
    d.add_argument("--vecnormalize", help="the VecNormalize pickle the model was trained with")
    d.add_argument("--obs-rms", help="a .cleanrl_model's observation statistics (.npz with mean, var)")
    d.add_argument("--head", choices=["clip", "tanh"], help="a .cleanrl_model's action map (default: from its sidecar, else clip)")
    d.add_argument("--episodes", type=int, default=30)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--max-steps", type=int, default=None, help="cut episodes at this length")
    d.add_argument("--json", dest="json_out", help="write the result as JSON to this file (must not exist)")
    return p.parse_args(argv)


def _kwargs(pairs):
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--env-kwarg {pair!r}: expected KEY=VALUE")
        out[key] = value
    return out


def diagnose_main(args) -> int:
    import bppo

    if not os.path.isfile(args.model):
        raise ValueError(f"model {args.model!r}: no such file")
    if args.json_out and os.path.exists(args.json_out):
        raise ValueError(f"--json {args.json_out!r} exists; choose a new file")
    env = _env(args)
    adapted = _cleanrl(args) if args.model.endswith(".cleanrl_model") else _sb3(args, env)
    result = bppo.diagnose(adapted, env, episodes=args.episodes, seed=args.seed, max_steps=args.max_steps)
    _report(args, result)
    return 0


def _cleanrl(args):
    import numpy as np
    import torch

    from bppo.adapters import cleanrl_agent, cleanrl_policy

    try:
        state = torch.load(args.model, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001  (any unreadable file is bad input)
        raise ValueError(f"model {args.model!r}: not a readable torch state dict ({type(e).__name__})") from None
    agent = cleanrl_agent(state)
    side = args.obs_rms or (args.model + ".obs_rms.npz" if os.path.isfile(args.model + ".obs_rms.npz") else None)
    rms, head = None, args.head
    if side is not None:
        if not os.path.isfile(side):
            raise ValueError(f"--obs-rms {side!r}: no such file")
        with np.load(side) as z:
            if "mean" not in z or "var" not in z:
                raise ValueError(f"--obs-rms {side!r}: expected arrays 'mean' and 'var'")

            class _Rms:
                mean, var = z["mean"], z["var"]

            rms = _Rms
            if head is None and "action_map" in z:
                head = str(z["action_map"])
    return cleanrl_policy(agent, obs_rms=rms, head=head or "clip")


def _sb3(args, env):
    from stable_baselines3 import A2C, PPO, SAC

    from bppo.adapters import sb3_policy

    model = None
    for cls in (PPO, A2C, SAC):
        try:
            model = cls.load(args.model, device="cpu")
            break
        except Exception:  # noqa: BLE001  (the other algorithm's loader is tried next)
            continue
    if model is None:
        raise ValueError(f"model {args.model!r}: not a loadable SB3 PPO, A2C or SAC zip")
    vec_norm = None
    if args.vecnormalize:
        from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

        vec_norm = VecNormalize.load(args.vecnormalize, DummyVecEnv([lambda: env]))
        vec_norm.training = False
    return sb3_policy(model, vec_normalize=vec_norm)


def _env(args):
    import gymnasium as gym

    if args.env.split(":")[-1].startswith("bppo/"):
        import bppo.envs  # noqa: F401  (registers bppo's ids)
    if args.env.split(":")[-1].startswith("dm_control/"):
        import shimmy

        gym.register_envs(shimmy)
    env = gym.make(args.env, **_kwargs(args.env_kwarg))
    if isinstance(env.observation_space, gym.spaces.Dict):
        env = gym.wrappers.FlattenObservation(env)
    return env


def _report(args, result):
    print(result)
    if args.json_out:
        out = {
            "schema": "bppo.diagnose/1",
            "model": os.path.abspath(args.model),
            "env": args.env,
            "head": result.head,
            "box": list(result.box),
            "episodes": result.episodes,
            "eval_seed": result.eval_seed,
            "states": result.states,
            "stochastic_returns": result.stochastic_returns.tolist(),
            "deterministic_returns": result.deterministic_returns.tolist(),
            "realized_near_bound": result.realized_near_bound,
            "geometry": result.geometry.raw,
            "reading": result.reading(),
        }
        tmp = args.json_out + ".tmp"
        with open(tmp, "x") as f:
            json.dump(out, f, indent=1)
        os.replace(tmp, args.json_out)


def main(argv=None) -> int:
    args = _parse(sys.argv[1:] if argv is None else argv)
    try:
        return diagnose_main(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
