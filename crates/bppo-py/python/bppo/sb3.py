"""Stable-Baselines3's PPO with the paper's entropy conditions and mean penalties.

    from bppo.sb3 import PPO, TanhLatentAction
    env = TanhLatentAction(gym.make("bppo/MyoLegWalk-v0"), latent_bound=10.0)
    model = PPO("MlpPolicy", env, entropy="executed", ent_coef=1e-3, **bppo.sb3.myoleg_hyperparameters())

``entropy`` is ``"latent"`` (SB3's own term, c_ent H(u)), ``"executed"`` (c_ent H(a), the
appendix's K-sample antithetic estimator, ``bppo.torch.executed_entropy``) or ``"none"``;
``mean_penalty`` (with ``entropy="none"``, bppo's penalty conditions) adds
``(lambda / 2) E_s sum_i tanh^2 mu_i`` (``"tanh2"``) or ``mu_i^2`` (``"l2"``), with
``penalty_coef`` = bppo's matched lambda for ``ent_coef`` by default (``ent_coef=0`` needs an
explicit ``penalty_coef``). Nothing else of SB3's PPO changes: the policy returns that regulariser
where SB3's loss reads the entropy (``evaluate_actions``); ``model.ent_coef`` is c_ent, and SB3's
multiplier of the policy's term is 1 during ``train`` (the conditions' coefficients are inside
the term). SB3's ``train/entropy_loss`` is therefore
the whole regulariser, ``-c_ent H + lambda P``; the separate terms are logged as
``bppo/latent_entropy``, ``bppo/executed_entropy`` (when measured) and ``bppo/mean_penalty``.
Saving and loading, callbacks, ``VecNormalize`` and the logger are SB3's.

The policy acts in the latent space; :class:`TanhLatentAction` exposes the latent box to SB3 and
executes ``a = low + (tanh u + 1) (high - low) / 2`` on the environment's own bounds (the paper's
MyoLeg interface: latent [-10, 10]^80, ``a = (tanh u + 1) / 2``; ``latent_bound=None`` is the
unbounded latent of the Dog setting, given to SB3, which needs finite bounds, as +-100: tanh is 1
to double precision from |u| = 19.1 on, so clipping there changes no executed action). The executed entropy is measured for that map (``tanh01``
on a [0, 1] box, ``tanh11`` otherwise; on other boxes its value omits the constant
``sum_i log((high_i - low_i) / 2)``, which has no gradient).
"""

from __future__ import annotations

from typing import Any, Optional

import gymnasium as gym
import numpy as np
import stable_baselines3 as sb3
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy

from . import _native
from ._geometry import GEOMETRY_SCALARS, rollout_geometry
from . import envs as bppo_envs
from . import torch as bt

ENTROPIES = ("latent", "executed", "none")
PENALTIES = ("tanh2", "l2")


#: The latent bound SB3 gets for an unbounded latent (module docs).
UNBOUNDED_LATENT = 100.0


class TanhLatentAction(bppo_envs.TanhLatentAction):
    """:class:`bppo.envs.TanhLatentAction` for SB3: an unbounded latent (``latent_bound=None``)
    becomes the finite box +-``UNBOUNDED_LATENT`` that SB3 needs (module docs)."""

    def __init__(self, env: gym.Env[Any, Any], latent_bound: Optional[float] = None):
        super().__init__(env, UNBOUNDED_LATENT if latent_bound is None else latent_bound)


def executed_map(env: Any) -> Optional[str]:
    """The map (``tanh01`` / ``tanh11``) of the :class:`TanhLatentAction` that executes ``env``'s
    actions, or ``None`` when there is none. A ``VecEnv`` (``DummyVecEnv``, ``SubprocVecEnv``,
    ``VecNormalize``, ...) is asked through ``get_attr``, so the wrapper is found in subprocesses
    too; its environments must agree."""
    from stable_baselines3.common.vec_env import VecEnv

    if isinstance(env, VecEnv):
        try:
            maps = env.get_attr("squash")
        except AttributeError:
            return None
        if len(set(maps)) != 1:
            raise ValueError(f"env: its environments execute through different maps {sorted(set(maps))}; expected one")
        return str(maps[0])
    probe = env
    while isinstance(probe, gym.Wrapper):
        if isinstance(probe, bppo_envs.TanhLatentAction):
            return probe.squash
        probe = probe.env
    return None


class GeometryCallback(BaseCallback):
    """Records, at the end of every rollout, the policy geometry that ``bppo train`` writes every
    iteration (:data:`GEOMETRY_SCALARS` under ``policy/``, through SB3's logger: TensorBoard, CSV,
    stdout), computed by the trainer's Rust function (:func:`rollout_geometry`) from the states of
    the rollout through the policy's own mu and log sigma (``bppo.adapters.sb3_policy``).

    On-policy models (SB3's ``PPO``, ``A2C``, :class:`PPO`, which adds this callback by default):
    the rollout buffer's observations, and its actions as SB3 executes them (clipped to the action
    space; through the tanh map for :class:`PPO` on a :class:`TanhLatentAction`). SAC: the
    ``window`` most recent observations of the replay buffer, every ``window`` steps, and its
    stored actions (SAC's squashed actions on [-1, 1]). ``warn_p10``: warn once when P10 reaches
    it, with the diagnostic's reading."""

    def __init__(self, warn_p10: Optional[float] = None, window: int = 1000, verbose: int = 0):
        super().__init__(verbose)
        if warn_p10 is not None and not (0.0 <= warn_p10 <= 1.0):
            raise ValueError(f"warn_p10: got {warn_p10}, expected None or a fraction in [0, 1]")
        if not (isinstance(window, int) and window >= 1):
            raise ValueError(f"window: got {window!r}, expected an integer >= 1")
        self.warn_p10 = warn_p10
        self.window = window
        self.last: dict[str, float] = {}
        self._warned = False
        self._since = 0

    def _on_step(self) -> bool:
        self._since += 1
        return True

    def _on_rollout_end(self) -> None:
        from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

        if isinstance(self.model, OffPolicyAlgorithm):
            if self._since * self.model.n_envs < self.window:
                return
        self._since = 0
        self.last = self.geometry()
        for name, value in self.last.items():
            self.logger.record(f"policy/{name}", value)
        p10 = self.last["p10"]
        if self.warn_p10 is not None and not self._warned and p10 >= self.warn_p10:
            import warnings

            self._warned = True
            warnings.warn(
                f"bppo: P10 = {100 * p10:.2f}% reached warn_p10 = {100 * self.warn_p10:.2f}% at step "
                f"{self.num_timesteps}: means already sit beyond the margin threshold, so reducing variance alone "
                "cannot produce an interior mean (executed-action entropy H(a) or a mean penalty acts on them)",
                stacklevel=2,
            )

    def states(self) -> tuple[np.ndarray, np.ndarray]:
        """(observations [N, ...], stored actions [N, d]) the geometry is computed on."""
        from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

        model = self.model
        if isinstance(model, OffPolicyAlgorithm):
            replay = model.replay_buffer
            assert replay is not None, "an off-policy model has its replay buffer once learn() starts"
            end = replay.buffer_size if replay.full else replay.pos
            idx = (np.arange(replay.pos - min(self.window, end), replay.pos)) % replay.buffer_size
            obs, actions = replay.observations[idx], replay.actions[idx]
        else:
            rollout = getattr(model, "rollout_buffer")
            obs, actions = rollout.observations, rollout.actions
        d = actions.shape[-1]
        shape = model.observation_space.shape or ()
        return obs.reshape((-1, *shape)), actions.reshape(-1, d)

    def geometry(self) -> dict[str, float]:
        """:func:`rollout_geometry` of the current buffer (see the class docs)."""
        from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

        from .adapters import sb3_policy

        adapted = sb3_policy(self.model)
        obs, actions = self.states()
        mu, log_std = adapted.policy(obs)
        space = self.model.action_space
        assert isinstance(space, gym.spaces.Box), "a Gaussian policy acts on a Box"
        if isinstance(self.model, OffPolicyAlgorithm):
            # SAC stores its squashed actions rescaled onto [-1, 1].
            low, high, executed = -np.ones(mu.shape[1]), np.ones(mu.shape[1]), actions
        elif adapted.head == "tanh":
            # SB3 clips to the latent box the agent sees; the environment executes its tanh map.
            low, high = -np.ones(mu.shape[1]), np.ones(mu.shape[1])
            u = np.clip(np.asarray(actions, np.float64), space.low, space.high)
            executed = _native.execute("tanh", np.ascontiguousarray(u.reshape(-1)), -1.0, 1.0).reshape(u.shape)
        else:
            low, high = space.low, space.high
            executed = np.clip(np.asarray(actions, np.float64), space.low, space.high)
        return rollout_geometry(adapted.head, mu, log_std, low, high, executed)


class BoundedActorCriticPolicy(ActorCriticPolicy):
    """SB3's ``MlpPolicy`` whose ``evaluate_actions`` returns the condition's regulariser per
    sample (``c_ent H - lambda P``) where SB3 returns the latent entropy."""

    def __init__(
        self,
        *args: Any,
        entropy: str = "latent",
        entropy_coef: float = 0.0,
        ent_samples: int = 4,
        mean_penalty: Optional[str] = None,
        penalty_coef: float = 0.0,
        squash: str = "tanh11",
        noise_seed: int = 0,
        **kwargs: Any,
    ):
        super().__init__(*args, **kwargs)
        if self.use_sde:
            raise ValueError("use_sde: the bppo conditions need SB3's shared log sigma (use_sde=False)")
        self.entropy = entropy
        self.entropy_coef = float(entropy_coef)
        self.ent_samples = int(ent_samples)
        self.mean_penalty = mean_penalty
        self.penalty_coef = float(penalty_coef)
        self.squash = squash
        self.noise_seed = int(noise_seed)
        self._generators: dict[str, torch.Generator] = {}
        self._last_distribution: Any = None
        self.terms: dict[str, list[float]] = {}

    def _generator(self, device: torch.device) -> torch.Generator:
        g = self._generators.get(str(device))
        if g is None:
            g = torch.Generator(device=device).manual_seed(self.noise_seed)
            self._generators[str(device)] = g
        return g

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Any:
        self._last_distribution = super()._get_action_dist_from_latent(latent_pi)
        return self._last_distribution

    def evaluate_actions(self, obs: Any, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """SB3's values and log-probabilities, and the condition's regulariser per sample in
        place of the entropy."""
        values, log_prob, _ = super().evaluate_actions(obs, actions)
        mu = self._last_distribution.distribution.mean
        log_std = torch.broadcast_to(self.log_std, mu.shape)
        term = torch.zeros(mu.shape[:-1], dtype=mu.dtype, device=mu.device)
        record = self.terms.setdefault
        h_u = bt.latent_entropy(log_std)
        record("latent_entropy", []).append(h_u.mean().item())
        if self.entropy == "latent":
            term = term + self.entropy_coef * h_u
        elif self.entropy == "executed":
            h_a = bt.executed_entropy(
                mu, log_std, map=self.squash, samples=self.ent_samples, generator=self._generator(mu.device)
            )
            record("executed_entropy", []).append(h_a.mean().item())
            term = term + self.entropy_coef * h_a
        if self.mean_penalty is not None:
            p = bt.mean_penalty(mu, self.mean_penalty, self.penalty_coef)
            record("mean_penalty", []).append(p.mean().item())
            term = term - p
        return values, log_prob, term


class PPO(sb3.PPO):
    """SB3's PPO with ``entropy`` in latent / executed / none and an optional ``mean_penalty``
    (module docs); the arguments after ``env`` are keyword-only. ``ent_coef`` is the condition's
    c_ent (``model.ent_coef``, also in the saved zip); ``penalty_coef`` is lambda, by default
    matched to ``ent_coef`` (bppo's rule; with ``ent_coef=0`` it must be given). The condition
    and its coefficients are resolved by bppo's trainer rule (``bppo._native.resolve_objective``):
    a mean penalty goes with ``entropy="none"``, as in ``bppo train`` and ``bppo.cleanrl_ppo``.
    ``entropy="executed"`` and the mean penalties need the environment's executed map, a
    :class:`TanhLatentAction` (found through ``VecEnv.get_attr``); without one they are refused.
    Every other argument is SB3's, by keyword."""

    def __init__(
        self,
        policy: Any,
        env: Any,
        *,
        entropy: str = "latent",
        ent_coef: float = 0.0,
        ent_samples: int = 4,
        mean_penalty: Optional[str] = None,
        penalty_coef: Optional[float] = None,
        policy_kwargs: Optional[dict[str, Any]] = None,
        **kwargs: Any,
    ):
        if entropy not in ENTROPIES:
            raise ValueError(f"entropy: got {entropy!r}, expected one of {list(ENTROPIES)}")
        if mean_penalty is not None and mean_penalty not in PENALTIES:
            raise ValueError(f"mean_penalty: got {mean_penalty!r}, expected None or one of {list(PENALTIES)}")
        if not (isinstance(ent_samples, int) and ent_samples >= 2 and ent_samples % 2 == 0):
            raise ValueError(f"ent_samples: got {ent_samples!r}, expected an even number >= 2 (antithetic pairs)")
        if not (np.isfinite(ent_coef) and ent_coef >= 0):
            raise ValueError(f"ent_coef: got {ent_coef}, expected a finite value >= 0")
        if policy == "MlpPolicy":
            policy = BoundedActorCriticPolicy
        if isinstance(policy, str) or not issubclass(policy, BoundedActorCriticPolicy):
            raise ValueError(f"policy: got {policy!r}, expected 'MlpPolicy' or a BoundedActorCriticPolicy subclass")
        squash = executed_map(env) if env is not None and not isinstance(env, str) else None
        if squash is None and env is not None and (entropy == "executed" or mean_penalty is not None):
            space = env if isinstance(env, str) else env.action_space
            needs = "entropy 'executed'" if entropy == "executed" else f"mean_penalty {mean_penalty!r}"
            raise ValueError(
                f"env: action space {space} has no executed map that bppo can find; {needs} needs the environment "
                "wrapped in bppo.sb3.TanhLatentAction (SB3 would clip the actions while the loss assumes tanh)"
            )
        _, lam = _native.resolve_objective(
            entropy, mean_penalty, "clip" if squash is None else "tanh", float(ent_coef), ent_samples, penalty_coef
        )
        policy_kwargs = dict(policy_kwargs or {})
        policy_kwargs.update(
            entropy=entropy,
            entropy_coef=float(ent_coef),
            ent_samples=ent_samples,
            mean_penalty=mean_penalty,
            penalty_coef=0.0 if lam is None else float(lam),
            squash=policy_kwargs.get("squash", squash or "tanh11"),
            noise_seed=int(kwargs.get("seed") or 0),
        )
        super().__init__(policy, env, ent_coef=float(ent_coef), policy_kwargs=policy_kwargs, **kwargs)

    def learn(self, total_timesteps: int, callback: Any = None, *args: Any, geometry: bool = True, **kwargs: Any) -> Any:
        """SB3's ``learn``, with a :class:`GeometryCallback` added unless one is given
        (``geometry=False`` leaves it out)."""
        from stable_baselines3.common.callbacks import CallbackList

        given = callback.callbacks if isinstance(callback, CallbackList) else [callback] if callback else []
        if geometry and not any(isinstance(c, GeometryCallback) for c in given):
            callback = CallbackList([*given, GeometryCallback()])
        return super().learn(total_timesteps, callback, *args, **kwargs)

    @property
    def condition(self) -> dict[str, Any]:
        """The condition this model trains with (from its policy's settings)."""
        k = self.policy_kwargs
        return {key: k[key] for key in ("entropy", "entropy_coef", "ent_samples", "mean_penalty", "penalty_coef", "squash")}

    def train(self) -> None:
        """SB3's update, with the condition's terms logged under ``bppo/``."""
        # The policy's term already carries c_ent (and lambda), and SB3's loss multiplies it by
        # ent_coef: the multiplier is 1 for the update only, so model.ent_coef stays the user's c_ent.
        policy = self.policy
        assert isinstance(policy, BoundedActorCriticPolicy)
        c_ent = self.ent_coef
        policy.entropy_coef = float(c_ent)
        policy.terms = {}
        self.ent_coef = 1.0
        try:
            super().train()
        finally:
            self.ent_coef = c_ent
        for name, values in policy.terms.items():
            self.logger.record(f"bppo/{name}", float(np.mean(values)))


def myoleg_hyperparameters() -> dict[str, Any]:
    """The paper's SB3 MyoLeg settings (appendix table; bppo's ``sb3-myoleg`` preset) as keyword
    arguments of :class:`PPO`, for 12 environments in a ``VecEnv``: 2048 steps each per rollout,
    minibatches of 128, 10 epochs, lr 1e-4, gamma 0.99, GAE lambda 0.99, clip 0.2, vf 0.5, grad
    norm 0.5, c_ent 1e-3, ReLU 512-512 actor and critic, log sigma starting at 0."""
    return {
        "n_steps": 2048,
        "batch_size": 128,
        "n_epochs": 10,
        "learning_rate": 1e-4,
        "gamma": 0.99,
        "gae_lambda": 0.99,
        "clip_range": 0.2,
        "vf_coef": 0.5,
        "max_grad_norm": 0.5,
        "ent_coef": 1e-3,
        "policy_kwargs": {
            "net_arch": {"pi": [512, 512], "vf": [512, 512]},
            "activation_fn": torch.nn.ReLU,
            "log_std_init": 0.0,
        },
    }


__all__ = [
    "GEOMETRY_SCALARS",
    "PPO",
    "BoundedActorCriticPolicy",
    "GeometryCallback",
    "TanhLatentAction",
    "executed_map",
    "myoleg_hyperparameters",
    "rollout_geometry",
]
