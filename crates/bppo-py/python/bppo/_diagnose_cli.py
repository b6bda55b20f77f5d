"""``python -m bppo diagnose MODEL --env ID`` (and ``bppo diagnose``): the paper's diagnostic of a saved model.

MODEL is an SB3 zip (PPO, A2C, SAC) or a CleanRL ``.cleanrl_model`` state dict (the architecture read
from its tensors; its observation statistics and action map from ``--obs-rms``, else from the
``MODEL.obs_rms.npz`` that ``bppo.cleanrl_ppo`` writes beside it; without either, raw
observations and CleanRL's clip).

Runs ``bppo eval``'s canonical evaluator on it (``bppo.diagnose``) and prints the four cells, the
margin sweep, the mean statistics and the reading of P10 against P01; ``--json FILE`` also writes
``Diagnosis.to_dict()`` (``bppo.eval/2``'s fields, its schema as ``evaluation_schema``) under the
schema ``bppo.diagnose/2``, with ``model`` and ``env``.
Exit status: 0 done, 2 bad input (one line on stderr naming the value).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import TYPE_CHECKING, Any, Optional, Sequence

if TYPE_CHECKING:
    from bppo._diagnose import Diagnosis
    from bppo.adapters import AdaptedPolicy


def _parse(argv: Sequence[str]) -> argparse.Namespace:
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


def _kwargs(pairs: Sequence[str]) -> dict[str, str]:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--env-kwarg {pair!r}: expected KEY=VALUE")
        out[key] = value
    return out


def diagnose_main(args: argparse.Namespace) -> int:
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


def _cleanrl(args: argparse.Namespace) -> AdaptedPolicy:
    import numpy as np
    import torch

    from bppo.adapters import cleanrl_agent, cleanrl_policy

    try:
        state = torch.load(args.model, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001  (any unreadable file is bad input)
        raise ValueError(f"model {args.model!r}: not a readable torch state dict ({_one_line(e)})") from None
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


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _sb3(args: argparse.Namespace, env: Any) -> AdaptedPolicy:
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.save_util import load_from_zip_file
    from stable_baselines3.sac.policies import SACPolicy

    from bppo.adapters import sb3_policy

    # The zip names its policy class; the algorithm follows from it (PPO and A2C share SB3's
    # ActorCriticPolicy, and only the policy is read), so the loader's own error is the one shown.
    try:
        data, _, _ = load_from_zip_file(args.model, device="cpu")
    except Exception as e:  # noqa: BLE001  (an unreadable zip is bad input; its error is shown)
        raise ValueError(f"model {args.model!r}: not a readable SB3 zip ({_one_line(e)})") from None
    policy_class = (data or {}).get("policy_class")
    if not isinstance(policy_class, type):
        raise ValueError(f"model {args.model!r}: the zip names no policy class; expected an SB3 PPO, A2C or SAC model")
    cls = SAC if issubclass(policy_class, SACPolicy) else PPO
    try:
        model = cls.load(args.model, device="cpu")
    except Exception as e:  # noqa: BLE001  (the loader's error is bad input, shown as it is)
        raise ValueError(f"model {args.model!r}: {cls.__name__}.load failed ({_one_line(e)})") from None
    vec_norm = None
    if args.vecnormalize:
        from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

        vec_norm = VecNormalize.load(args.vecnormalize, DummyVecEnv([lambda: env]))
        vec_norm.training = False
    return sb3_policy(model, vec_normalize=vec_norm)


def _env(args: argparse.Namespace) -> Any:
    import gymnasium as gym

    if args.env.split(":")[-1].startswith("bppo/"):
        import bppo.envs  # noqa: F401  (registers bppo's ids)
    if args.env.split(":")[-1].startswith("dm_control/"):
        import shimmy

        gym.register_envs(shimmy)
    kwargs: dict[str, Any] = _kwargs(args.env_kwarg)
    env = gym.make(args.env, **kwargs)
    if isinstance(env.observation_space, gym.spaces.Dict):
        env = gym.wrappers.FlattenObservation(env)
    return env


def _report(args: argparse.Namespace, result: Diagnosis) -> None:
    print(result)
    if args.json_out:
        # The diagnosis's own JSON (bppo.eval/2's fields), under this file's schema.
        out = result.to_dict()
        out["evaluation_schema"] = out.pop("schema")
        out.update({"schema": "bppo.diagnose/2", "model": os.path.abspath(args.model), "env": args.env})
        tmp = args.json_out + ".tmp"
        with open(tmp, "x") as f:
            json.dump(out, f, indent=1, sort_keys=True)
        os.replace(tmp, args.json_out)


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = _parse(sys.argv[1:] if argv is None else argv)
    try:
        return diagnose_main(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
