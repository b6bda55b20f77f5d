"""The native bppo tasks as Gymnasium environments.

``bppo/DogStand-v0`` is DeepMind Control's dog-stand (38 actuators, 223 observations, 1000-step
episodes), ``bppo/MyoLegWalk-v0`` the MyoLeg walking task (80 muscles; keyword arguments
``actuation="muscle"|"motor"``, ``muscle_dynamics``, ``velocity_reward``, ``cycle_period``,
``reset_pose``), ``bppo/BoundedReach-v0`` the pure-Rust bounded-reach task (``action_dim``,
``bound_dims``, ``box``, ``max_steps``, ``rate``). Keyword arguments are the task options of
``bppo env info`` with ``-`` written as ``_``.

Seeds: ``reset(seed=s)`` starts the episode the Rust task starts for seed ``s`` (the episode is a
pure function of it); ``reset()`` without a seed uses the next integer drawn from the
environment's ``np_random``. The task truncates its own episodes (``truncated=True`` at its step
limit), so no ``TimeLimit`` wrapper is added.
"""

from __future__ import annotations

from typing import Any, Callable, Optional

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from . import _native

#: Gymnasium id -> native task name.
TASKS = {
    "bppo/DogStand-v0": "dog-stand",
    "bppo/MyoLegWalk-v0": "myoleg-walk",
    "bppo/BoundedReach-v0": "bounded-reach",
}


def _options(kwargs: dict[str, Any]) -> dict[str, str]:
    out = {}
    for k, v in kwargs.items():
        if isinstance(v, bool):
            v = "on" if v else "off"
        out[k.replace("_", "-")] = str(v)
    return out


def _spaces(task: _native.Task) -> tuple[spaces.Box, spaces.Box, np.ndarray, np.ndarray, float, int]:
    obs_dim, action_dim, low, high, dt, max_steps = task.spec
    obs_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float64)
    act_space = spaces.Box(np.asarray(low, np.float32), np.asarray(high, np.float32), dtype=np.float32)
    return obs_space, act_space, np.asarray(low), np.asarray(high), dt, max_steps


class BppoEnv(gym.Env[np.ndarray, np.ndarray]):
    """One native task instance. Actions are executed actions inside the task's box (float32 or
    float64; they are clipped to the box only to absorb float32 rounding, never more than 1e-6)."""

    metadata = {"render_modes": []}

    def __init__(self, task: str, render_mode: Optional[str] = None, **options: Any):
        # Rendering is not offered; the argument is accepted because wrappers (SB3's make_vec_env)
        # pass one.
        self.render_mode = render_mode
        self._task = _native.Task(task, _options(options))
        (self.observation_space, self.action_space, self._low, self._high, self.control_dt, self.max_episode_steps) = (
            _spaces(self._task)
        )
        self.task_name = task
        self.task_options = _options(options)
        self._needs_reset = True

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict[str, Any]] = None) -> tuple[np.ndarray, dict[str, Any]]:
        """The first observation of the episode of ``seed`` (module docs)."""
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**63 - 1))
        elif seed < 0:
            raise ValueError(f"seed: got {seed}, expected a non-negative integer")
        self._needs_reset = False
        return self._task.reset(int(seed)), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One control period with the executed ``action``; ``info["unstable"]``: the physics diverged."""
        if self._needs_reset:
            raise RuntimeError("step() called before reset() or after the episode ended; call reset()")
        a = _executed(action, self._low, self._high, "action")
        obs, reward, terminated, truncated, unstable = self._task.step(a)
        self._needs_reset = terminated or truncated
        return obs, reward, terminated, truncated, {"unstable": unstable}

    # MuJoCo tasks: the simulator state, for parity checks against dm_control.
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The MuJoCo state (qpos, qvel, act)."""
        return self._task.state()

    def reset_to_state(self, qpos: npt.ArrayLike, qvel: npt.ArrayLike, act: npt.ArrayLike) -> np.ndarray:
        """Starts an episode from a MuJoCo state; returns its observation."""
        self._needs_reset = False
        return self._task.reset_to_state(np.asarray(qpos, np.float64), np.asarray(qvel, np.float64),
                                         np.asarray(act, np.float64))


def _executed(action: Any, low: np.ndarray, high: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(action, dtype=np.float64)
    if a.shape[-1:] != low.shape:
        raise ValueError(f"{name}: shape {a.shape}, expected (..., {low.shape[0]})")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains a non-finite value")
    over = np.maximum(low - a, a - high).max()
    if over > 1e-6:
        raise ValueError(f"{name}: outside the action box by {over:.3g} (executed actions must lie in the box)")
    return np.ascontiguousarray(np.clip(a, low, high))


class DogStandEnv(BppoEnv):
    """``bppo/DogStand-v0`` (module docs)."""

    def __init__(self, render_mode: Optional[str] = None, **options: Any):
        super().__init__("dog-stand", render_mode, **options)


class MyoLegWalkEnv(BppoEnv):
    """``bppo/MyoLegWalk-v0`` (module docs)."""

    def __init__(self, render_mode: Optional[str] = None, **options: Any):
        super().__init__("myoleg-walk", render_mode, **options)


class BoundedReachEnv(BppoEnv):
    """``bppo/BoundedReach-v0`` (module docs)."""

    def __init__(self, render_mode: Optional[str] = None, **options: Any):
        super().__init__("bounded-reach", render_mode, **options)


class BppoVectorEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """N native instances stepped on Rust threads with the GIL released.

    Autoreset mode: ``AutoresetMode.NEXT_STEP`` (Gymnasium's default): the step after an episode
    ends resets that instance, ignores its action and returns reward 0 with both flags false.
    ``reset(seed=s)`` seeds instance i with s + i; its later autoresets use the following
    integers of its own sequence (s + i + 1, ...), so episodes do not depend on the other instances.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, task: str, num_envs: int, threads: int = 0, **options: Any):
        self._vec = _native.VecTask(task, int(num_envs), _options(options), int(threads))
        self.num_envs = int(num_envs)
        one = _native.Task(task, _options(options))
        (self.single_observation_space, self.single_action_space, self._low, self._high, self.control_dt, _) = (
            _spaces(one)
        )
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.task_name = task

    def reset(
        self, *, seed: Optional[int | list[int]] = None, options: Optional[dict[str, Any]] = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Resets every instance (seeds in the class docs)."""
        if seed is None:
            rng = np.random.default_rng()
            seeds = [int(s) for s in rng.integers(0, 2**62, size=self.num_envs)]
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(self.num_envs)]
        else:
            seeds = [int(s) for s in seed]
        if any(s < 0 for s in seeds):
            raise ValueError(f"seed: got {seed}, expected non-negative integers")
        self._np_random_seed = seeds[0]
        return self._vec.reset(seeds), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One control period of every instance (autoreset in the class docs)."""
        a = _executed(actions, self._low, self._high, "actions")
        if a.shape != (self.num_envs, self._low.shape[0]):
            raise ValueError(f"actions: shape {a.shape}, expected ({self.num_envs}, {self._low.shape[0]})")
        obs, rew, term, trunc = self._vec.step(a)
        return obs, rew, np.asarray(term), np.asarray(trunc), {}


class TanhLatentAction(gym.ActionWrapper[Any, np.ndarray, np.ndarray]):
    """The latent action for the agent, executed as ``low + (tanh u + 1) (high - low) / 2`` on the
    environment's own (finite) box: the paper's tanh interface. ``latent_bound`` is the latent box's
    half-width the agent sees (MyoLeg's 10), or ``None`` for an unbounded latent (Dog-Stand's).
    ``squash`` names the map the executed entropy is measured for: ``tanh01`` on a [0, 1] box,
    ``tanh11`` on any other (there the measured value omits the constant
    ``sum_i log((high_i - low_i) / 2)``, which has no gradient)."""

    def __init__(self, env: gym.Env[Any, Any], latent_bound: Optional[float] = None):
        super().__init__(env)
        space = env.action_space
        if not isinstance(space, gym.spaces.Box) or not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise ValueError(f"env.action_space: {space}, expected a Box with finite bounds")
        if latent_bound is not None and not (np.isfinite(latent_bound) and latent_bound > 0):
            raise ValueError(f"latent_bound: got {latent_bound}, expected a positive number or None (unbounded)")
        self._low = space.low.astype(np.float64)
        self._range = (space.high - space.low).astype(np.float64)
        bound = np.inf if latent_bound is None else float(latent_bound)
        self.action_space = gym.spaces.Box(-bound, bound, space.shape, np.float32)
        self.squash = "tanh01" if np.all(space.low == 0) and np.all(space.high == 1) else "tanh11"

    def action(self, u: np.ndarray) -> np.ndarray:
        """The executed action of latent ``u``."""
        a: np.ndarray = self._low + 0.5 * (np.tanh(np.asarray(u, dtype=np.float64)) + 1.0) * self._range
        out: np.ndarray = a.astype(self.env.action_space.dtype)
        return out


def register_all() -> None:
    """Registers the native tasks (idempotent) and their vector entry points."""
    entry = {
        "bppo/DogStand-v0": "bppo.envs:DogStandEnv",
        "bppo/MyoLegWalk-v0": "bppo.envs:MyoLegWalkEnv",
        "bppo/BoundedReach-v0": "bppo.envs:BoundedReachEnv",
    }
    for env_id, ep in entry.items():
        if env_id in gym.registry:
            continue
        gym.register(id=env_id, entry_point=ep, vector_entry_point=_vector_entry(TASKS[env_id]),
                     disable_env_checker=False)


def _vector_entry(task: str) -> Callable[..., Any]:
    def make(num_envs: int, **kw: Any) -> BppoVectorEnv:
        return BppoVectorEnv(task, num_envs, **kw)

    return make
