"""Policies of other libraries as ``bppo.diagnose`` callables: ``obs [B, obs_dim] -> (mu, log_std)``.

Every adapter reads the Gaussian the library samples from, in its latent coordinate, and names
the head it executes through: SB3's and CleanRL's PPO sample u ~ N(mu, sigma^2) and clip u to the
box (head ``"clip"``); SB3 with ``squash_output`` (gSDE) squashes with tanh (head ``"tanh"``); SAC
(SB3's and CleanRL's) samples a state-dependent Gaussian and executes ``tanh u`` scaled onto the
box (head ``"tanh"``, log sigma per state), which is how the paper's "Relation to SAC" is measured
on real SAC policies.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np


@dataclass
class AdaptedPolicy:
    """A policy callable plus what ``diagnose`` needs to run it as its library does."""

    policy: Callable[[np.ndarray], tuple[Any, Any]]
    head: str
    obs_transform: Optional[Callable[[np.ndarray], Any]] = None


def _obs_rms_transform(obs_rms: Any, clip_obs: float) -> Optional[Callable[[np.ndarray], Any]]:
    """Gymnasium's ``NormalizeObservation`` statistics, frozen, with CleanRL's clip."""
    if obs_rms is None:
        return None
    mean, var = np.asarray(obs_rms.mean), np.asarray(obs_rms.var)

    def transform(o: np.ndarray) -> Any:
        return np.clip((o - mean) / np.sqrt(var + 1e-8), -clip_obs, clip_obs)

    return transform


def _vec_normalize_transform(vec_normalize: Any) -> Optional[Callable[[np.ndarray], Any]]:
    if vec_normalize is None or not vec_normalize.norm_obs:
        return None

    def transform(o: np.ndarray) -> Any:
        return vec_normalize.normalize_obs(o)

    return transform


def sb3_policy(model: Any, vec_normalize: Any = None) -> AdaptedPolicy:
    """An SB3 model with a diagonal Gaussian: on-policy (``PPO("MlpPolicy", ...)``, A2C) or SAC
    (its squashed Gaussian with a state-dependent log sigma, clamped to SB3's [-20, 2]).

    ``vec_normalize``: the ``VecNormalize`` the model was trained with (loaded from its pickle);
    its frozen observation statistics are applied before the policy, returns stay raw."""
    import torch
    from stable_baselines3.common.distributions import DiagGaussianDistribution, StateDependentNoiseDistribution

    from stable_baselines3.sac.policies import SACPolicy

    if isinstance(model.policy, SACPolicy):
        actor = model.policy.actor
        if actor.use_sde:
            raise ValueError("model: a SAC policy with gSDE (use_sde=True); expected SAC's per-state Gaussian")

        def call_sac(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            with torch.no_grad():
                x, _ = model.policy.obs_to_tensor(obs)
                mean, log_std, _ = actor.get_action_dist_params(x)
            return mean.detach().double().cpu().numpy(), log_std.detach().double().cpu().numpy()

        return AdaptedPolicy(call_sac, "tanh", _vec_normalize_transform(vec_normalize))

    policy = model.policy
    if not isinstance(policy.action_dist, (DiagGaussianDistribution, StateDependentNoiseDistribution)):
        raise ValueError(
            f"model: action distribution {type(policy.action_dist).__name__}; expected a diagonal Gaussian policy"
        )

    def call(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            x, _ = policy.obs_to_tensor(obs)
            dist = policy.get_distribution(x).distribution
            mu = dist.mean.detach().double().cpu().numpy()
            log_std = torch.log(dist.stddev).detach().double().cpu().numpy()
        return mu, log_std

    from bppo.sb3 import BoundedActorCriticPolicy

    # bppo.sb3's policy acts in the latent space and its environment executes the tanh map.
    head = "tanh" if isinstance(policy, BoundedActorCriticPolicy) or getattr(policy, "squash_output", False) else "clip"
    return AdaptedPolicy(call, head, _vec_normalize_transform(vec_normalize))


def cleanrl_policy(agent: Any, obs_rms: Any = None, clip_obs: float = 10.0, head: str = "clip") -> AdaptedPolicy:
    """A CleanRL ``ppo_continuous_action.py`` ``Agent`` (``actor_mean``, ``actor_logstd``).

    ``obs_rms``: the ``NormalizeObservation`` wrapper's running statistics the agent was trained
    with (``env.obs_rms``, or anything with ``mean`` and ``var``), applied with the script's clip to
    +-``clip_obs``. ``head``: ``"clip"`` (CleanRL's ``ClipAction``) or ``"tanh"`` (the tanh map of
    ``bppo.cleanrl_ppo --action-map tanh``)."""
    import torch

    if head not in ("clip", "tanh"):
        raise ValueError(f"head: got {head!r}, expected 'clip' or 'tanh'")

    for name in ("actor_mean", "actor_logstd"):
        if not hasattr(agent, name):
            raise ValueError(f"agent: has no {name}; expected a CleanRL ppo_continuous_action Agent")
    param = next(agent.parameters())

    def call(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            x = torch.as_tensor(obs, dtype=param.dtype, device=param.device)
            mu = agent.actor_mean(x)
            log_std = agent.actor_logstd.expand_as(mu)
        return mu.detach().double().cpu().numpy(), log_std.detach().double().cpu().numpy()

    return AdaptedPolicy(call, head, _obs_rms_transform(obs_rms, clip_obs))


def cleanrl_sac_policy(actor: Any, obs_rms: Any = None, clip_obs: float = 10.0) -> AdaptedPolicy:
    """CleanRL's SAC ``Actor`` (``sac_continuous_action.py``): ``actor(x)`` gives the mean and the
    state's log sigma (tanh-rescaled into [-5, 2]); the action is ``tanh u`` scaled onto the box."""
    import torch

    for name in ("fc_mean", "fc_logstd"):
        if not hasattr(actor, name):
            raise ValueError(f"actor: has no {name}; expected a CleanRL sac_continuous_action Actor")
    param = next(actor.parameters())

    def call(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            mean, log_std = actor(torch.as_tensor(obs, dtype=param.dtype, device=param.device))
        return mean.detach().double().cpu().numpy(), log_std.detach().double().cpu().numpy()

    return AdaptedPolicy(call, "tanh", _obs_rms_transform(obs_rms, clip_obs))


def cleanrl_agent(state: dict[str, Any]) -> Any:
    """A CleanRL continuous-action ``Agent`` rebuilt from its state dict (a ``.cleanrl_model``
    file): the layer sizes are read from the tensors (``actor_mean.{0,2,...}.weight``), the hidden
    activation is CleanRL's tanh."""
    import torch

    keys = sorted(
        (int(k.split(".")[1]), k) for k in state if k.startswith("actor_mean.") and k.endswith(".weight")
    )
    if not keys or "actor_logstd" not in state:
        raise ValueError("model: not a CleanRL continuous-action state dict (no actor_mean.*.weight / actor_logstd)")
    layers: list[torch.nn.Module] = []
    for i, (index, key) in enumerate(keys):
        if index != 2 * i:
            raise ValueError(f"model: {key}: expected linear layers at actor_mean.0, .2, .4, ... with tanh between")
        out_dim, in_dim = state[key].shape
        if i:
            layers.append(torch.nn.Tanh())
        layers.append(torch.nn.Linear(in_dim, out_dim))
    actor_mean = torch.nn.Sequential(*layers)
    actor_mean.load_state_dict({k[len("actor_mean.") :]: v for k, v in state.items() if k.startswith("actor_mean.")})
    agent = torch.nn.Module()
    agent.actor_mean = actor_mean
    agent.actor_logstd = torch.nn.Parameter(state["actor_logstd"].clone())
    if agent.actor_logstd.shape[-1] != layers[-1].out_features:
        raise ValueError(f"model: actor_logstd has {agent.actor_logstd.shape[-1]} values for {layers[-1].out_features} actions")
    return agent
