"""Runs CleanRL's own script file (written for Gymnasium 0.29) on Gymnasium 1.x, unmodified:
``python -m bppo.cleanrl ppo_continuous_action.py --env-id bppo:bppo/DogStand-v0 ...``. (The
project's own CleanRL-style PPO with the paper's options is :mod:`bppo.cleanrl_ppo`.)

Gymnasium 1.0 changed two things such scripts rely on, and this runner restores the 0.29
behaviour for the script's process only (the script file is not touched):

* ``TransformObservation(env, func)``: 1.x made ``observation_space`` a required argument; here
  it defaults to ``None`` (1.x's own meaning: the wrapped env's space), which is what 0.29 did.
  ``TransformReward(env, func)`` is not patched: its 1.x signature takes the script's call as it is.
* ``SyncVectorEnv`` / ``AsyncVectorEnv`` autoreset: 1.x defaults to next-step autoreset, which
  puts one reset transition (action ignored, reward 0) per episode into a rollout that a 0.29
  script treats as real, and never reports ``final_info``; here the default is same-step
  autoreset, 0.29's semantics, with 0.29's info layout: ``infos["final_info"]`` an object
  array of one dict (or ``None``) per environment and ``infos["final_observation"]``.
"""

from __future__ import annotations

import runpy
import sys
from typing import Any, Callable, Optional, Sequence


def install_gymnasium_029_defaults() -> None:
    """Gymnasium 0.29's defaults in this process (module docs)."""
    import gymnasium as gym

    transform_init = gym.wrappers.TransformObservation.__init__

    def transform_observation(self: Any, env: Any, func: Callable[[Any], Any], observation_space: Any = None) -> None:
        transform_init(self, env, func, observation_space)

    # Patching the classes is the runner's whole purpose (module docs).
    gym.wrappers.TransformObservation.__init__ = transform_observation  # type: ignore[method-assign]

    for cls in (gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv):
        init, step = cls.__init__, cls.step

        def vector_init(
            self: Any,
            env_fns: Any,
            *args: Any,
            _init: Any = init,
            autoreset_mode: Any = gym.vector.AutoresetMode.SAME_STEP,
            **kw: Any,
        ) -> None:
            _init(self, env_fns, *args, autoreset_mode=autoreset_mode, **kw)

        def vector_step(self: Any, actions: Any, _step: Any = step) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
            obs, rew, term, trunc, infos = _step(self, actions)
            return obs, rew, term, trunc, _infos_029(infos, self.num_envs)

        cls.__init__ = vector_init  # type: ignore[method-assign]
        cls.step = vector_step  # type: ignore[method-assign]


def _one_env(info: dict[str, Any], i: int) -> dict[str, Any]:
    """Environment i's entries of a 1.x vector info dict (keys ``_k`` are 1.x's presence masks)."""
    out: dict[str, Any] = {}
    for k, v in info.items():
        if k.startswith("_"):
            continue
        mask = info.get("_" + k)
        if mask is not None and not mask[i]:
            continue
        out[k] = _one_env(v, i) if isinstance(v, dict) else v[i]
    return out


def _infos_029(infos: dict[str, Any], n: int) -> dict[str, Any]:
    import numpy as np

    final = infos.get("final_info")
    if isinstance(final, dict):
        mask = np.asarray(infos.get("_final_info", np.zeros(n, bool)))
        per_env = np.empty(n, dtype=object)
        for i in range(n):
            per_env[i] = _one_env(final, i) if mask[i] else None
        infos = dict(infos)
        infos["final_info"] = per_env
        if "final_obs" in infos:
            infos["final_observation"] = infos["final_obs"]
    return infos


def main(argv: Optional[Sequence[str]] = None) -> None:
    """``python -m bppo.cleanrl SCRIPT [ARGS...]``: runs SCRIPT as ``__main__`` with ARGS."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        raise SystemExit(0 if argv else 2)
    script, args = argv[0], argv[1:]
    install_gymnasium_029_defaults()
    import bppo  # noqa: F401  (registers bppo/... ids)

    sys.argv = [script, *args]
    runpy.run_path(script, run_name="__main__")


if __name__ == "__main__":
    main()
