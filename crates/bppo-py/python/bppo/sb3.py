"""Stable-Baselines3's PPO with the paper's entropy conditions and mean penalties.

    from bppo.sb3 import PPO, TanhLatentAction
    env = TanhLatentAction(gym.make("bppo/MyoLegWalk-v0"), latent_bound=10.0)
    model = PPO("MlpPolicy", env, entropy="executed", ent_coef=1e-3, **bppo.sb3.myoleg_hyperparameters())

``entropy`` is ``"latent"`` (SB3's own term, c_ent H(u)), ``"executed"`` (c_ent H(a), the
appendix's K-sample antithetic estimator, ``bppo.torch.executed_entropy``) or ``"none"``;
``mean_penalty`` adds ``(lambda / 2) E_s sum_i tanh^2 mu_i`` (``"tanh2"``) or ``mu_i^2``
(``"l2"``), with ``penalty_coef`` = bppo's matched lambda for ``ent_coef`` by default. Nothing
else of SB3's PPO changes: the policy returns that regulariser where SB3's loss reads the entropy
(``evaluate_actions``), and SB3 multiplies it by its own ``ent_coef``, which this class fixes at
1 (the conditions' coefficients are inside the term). SB3's ``train/entropy_loss`` is therefore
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
from stable_baselines3.common.policies import ActorCriticPolicy

from . import envs as bppo_envs
from . import torch as bt

ENTROPIES = ("latent", "executed", "none")
PENALTIES = ("tanh2", "l2")


#: The latent bound SB3 gets for an unbounded latent (module docs).
UNBOUNDED_LATENT = 100.0


class TanhLatentAction(bppo_envs.TanhLatentAction):
    """:class:`bppo.envs.TanhLatentAction` for SB3: an unbounded latent (``latent_bound=None``)
    becomes the finite box +-``UNBOUNDED_LATENT`` that SB3 needs (module docs)."""

    def __init__(self, env: gym.Env, latent_bound: Optional[float] = None):
        super().__init__(env, UNBOUNDED_LATENT if latent_bound is None else latent_bound)


def _squash_of(env) -> str:
    """The map of the outermost :class:`TanhLatentAction` of ``env`` (a VecEnv or an Env)."""
    probe = env
    if hasattr(env, "envs"):  # DummyVecEnv and its wrappers' venv chain
        probe = env.envs[0]
    elif hasattr(env, "venv"):
        return _squash_of(env.venv)
    while isinstance(probe, gym.Wrapper):
        if isinstance(probe, bppo_envs.TanhLatentAction):
            return probe.squash
        probe = probe.env
    return "tanh11"


class BoundedActorCriticPolicy(ActorCriticPolicy):
    """SB3's ``MlpPolicy`` whose ``evaluate_actions`` returns the condition's regulariser per
    sample (``c_ent H - lambda P``) where SB3 returns the latent entropy."""

    def __init__(
        self,
        *args,
        entropy: str = "latent",
        entropy_coef: float = 0.0,
        ent_samples: int = 4,
        mean_penalty: Optional[str] = None,
        penalty_coef: float = 0.0,
        squash: str = "tanh11",
        noise_seed: int = 0,
        **kwargs,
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
        self._generators: dict = {}
        self._last_distribution = None
        self.terms: dict[str, list[float]] = {}

    def _generator(self, device: torch.device) -> torch.Generator:
        g = self._generators.get(str(device))
        if g is None:
            g = torch.Generator(device=device).manual_seed(self.noise_seed)
            self._generators[str(device)] = g
        return g

    def _get_action_dist_from_latent(self, latent_pi):
        self._last_distribution = super()._get_action_dist_from_latent(latent_pi)
        return self._last_distribution

    def evaluate_actions(self, obs, actions):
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
    (module docs). ``ent_coef`` is the condition's c_ent; every other argument is SB3's."""

    def __init__(
        self,
        policy,
        env,
        entropy: str = "latent",
        ent_coef: float = 0.0,
        ent_samples: int = 4,
        mean_penalty: Optional[str] = None,
        penalty_coef: Optional[float] = None,
        policy_kwargs: Optional[dict[str, Any]] = None,
        **kwargs,
    ):
        if entropy not in ENTROPIES:
            raise ValueError(f"entropy: got {entropy!r}, expected one of {list(ENTROPIES)}")
        if mean_penalty is not None and mean_penalty not in PENALTIES:
            raise ValueError(f"mean_penalty: got {mean_penalty!r}, expected None or one of {list(PENALTIES)}")
        if not (isinstance(ent_samples, int) and ent_samples >= 2 and ent_samples % 2 == 0):
            raise ValueError(f"ent_samples: got {ent_samples!r}, expected an even number >= 2 (antithetic pairs)")
        if not (np.isfinite(ent_coef) and ent_coef >= 0):
            raise ValueError(f"ent_coef: got {ent_coef}, expected a finite value >= 0")
        if penalty_coef is None:
            penalty_coef = bt.matched_lambda(mean_penalty, ent_coef or 1e-3) if mean_penalty else 0.0
        if policy == "MlpPolicy":
            policy = BoundedActorCriticPolicy
        if isinstance(policy, str) or not issubclass(policy, BoundedActorCriticPolicy):
            raise ValueError(f"policy: got {policy!r}, expected 'MlpPolicy' or a BoundedActorCriticPolicy subclass")
        policy_kwargs = dict(policy_kwargs or {})
        squash = _squash_of(env) if env is not None else "tanh11"
        policy_kwargs.update(
            entropy=entropy,
            entropy_coef=float(ent_coef),
            ent_samples=ent_samples,
            mean_penalty=mean_penalty,
            penalty_coef=float(penalty_coef),
            squash=policy_kwargs.get("squash", squash),
            noise_seed=int(kwargs.get("seed") or 0),
        )
        # SB3 multiplies the policy's term by its ent_coef; the term already carries c_ent.
        super().__init__(policy, env, ent_coef=1.0, policy_kwargs=policy_kwargs, **kwargs)

    @property
    def condition(self) -> dict:
        """The condition this model trains with (from its policy's settings)."""
        k = self.policy_kwargs
        return {key: k[key] for key in ("entropy", "entropy_coef", "ent_samples", "mean_penalty", "penalty_coef", "squash")}

    def train(self) -> None:
        self.policy.terms = {}
        super().train()
        for name, values in self.policy.terms.items():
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


__all__ = ["PPO", "BoundedActorCriticPolicy", "TanhLatentAction", "myoleg_hyperparameters"]
