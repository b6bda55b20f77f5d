"""The paper's entropy terms and mean penalties as differentiable PyTorch functions.

For a diagonal Gaussian latent ``u ~ N(mu, sigma^2)`` executed through a tanh map
(``"tanh11"``: ``a = tanh u`` on [-1, 1]; ``"tanh01"``: ``a = (tanh u + 1) / 2`` on [0, 1]):

- :func:`latent_entropy` is H(u) = sum_i [log sigma_i + log(2 pi e) / 2] (``eq:latentgrad``);
- :func:`executed_entropy` is the appendix's K-sample antithetic estimator of
  H(a) = H(u) + E[log |det J(u)|] (``eq:ha``, ``eq:hamean``): the Gaussian part analytic, the
  log-Jacobian averaged over ``u = mu +- sigma e`` for K/2 standard-normal draws ``e``, with the
  overflow-free ``log sech^2 u = 2 (log 2 - |u| - log(1 + exp(-2|u|)))``;
- :func:`mean_penalty` is ``(lambda / 2) sum_i tanh^2 mu_i`` (``"tanh2"``) or
  ``(lambda / 2) sum_i mu_i^2`` (``"l2"``), and :func:`matched_lambda` the coefficient whose mean
  force equals H(a)'s at the 5% margin's threshold (bppo's rule, ``bppo.matched_lambdas``).

Every function works on any batch shape ``[..., d]`` (``log_std`` either the same shape or
broadcastable, e.g. a shared ``[d]`` vector), in float32 or float64, on any device; the result
has the batch shape (one value per state, summed over dimensions). Autograd gives the pathwise
gradients of the Rust estimator (``bppo.executed_entropy_estimate`` computes the same values
and gradients on the same noise; the test suite checks them to 1e-12 in float64).
"""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import torch

from . import _native

_LOG_2PI_E_HALF = 0.5 * math.log(2.0 * math.pi * math.e)
_LOG_JACOBIAN_OFFSET = {"tanh11": 0.0, "tanh01": -math.log(2.0)}
_PENALTIES = ("tanh2", "l2")


def _check_map(map: str) -> float:
    if map not in _LOG_JACOBIAN_OFFSET:
        raise ValueError(f"map: got {map!r}, expected one of {sorted(_LOG_JACOBIAN_OFFSET)}")
    return _LOG_JACOBIAN_OFFSET[map]


def latent_entropy(log_std: torch.Tensor, action_dim: Optional[int] = None) -> torch.Tensor:
    """H(u) of each state: ``log_std`` ``[..., d]`` summed over its last axis. ``action_dim`` is
    only a check of d."""
    if action_dim is not None and log_std.shape[-1] != action_dim:
        raise ValueError(f"log_std: last axis {log_std.shape[-1]}, expected action_dim = {action_dim}")
    return (log_std + _LOG_2PI_E_HALF).sum(-1)


def log_sech2(u: torch.Tensor) -> torch.Tensor:
    """``log sech^2 u``, finite for every finite ``u`` (its derivative is ``-2 tanh u``)."""
    a = u.abs()
    return 2.0 * (math.log(2.0) - a - torch.nn.functional.softplus(-2.0 * a))


def antithetic_noise(
    batch_shape: Sequence[int],
    action_dim: int,
    samples: int = 4,
    generator: Optional[torch.Generator] = None,
    **tensor_kwargs: Any,
) -> torch.Tensor:
    """Standard normals ``[*batch_shape, samples / 2, action_dim]`` for :func:`executed_entropy`
    (state-major, then antithetic half, then dimension: the order bppo's trainer draws them in)."""
    if not (isinstance(samples, int) and samples >= 2 and samples % 2 == 0):
        raise ValueError(f"samples: got {samples!r}, expected an even number >= 2 (antithetic pairs)")
    return torch.randn(*batch_shape, samples // 2, action_dim, generator=generator, **tensor_kwargs)


def executed_entropy(
    mu: torch.Tensor,
    log_std: torch.Tensor,
    map: str = "tanh11",
    samples: int = 4,
    generator: Optional[torch.Generator] = None,
    noise: Optional[torch.Tensor] = None,
) -> torch.Tensor:
    """The K-sample antithetic estimate of H(a) per state (``eq:hamean``).

    ``mu`` ``[..., d]``; ``log_std`` broadcastable to it; ``noise`` ``[..., K/2, d]`` standard
    normals (drawn with ``generator`` when not given; then ``samples`` = K, even)."""
    offset = _check_map(map)
    if mu.ndim < 1:
        raise ValueError("mu: expected at least one axis (the action dimension)")
    d = mu.shape[-1]
    log_std = torch.broadcast_to(log_std, mu.shape)
    if noise is None:
        noise = antithetic_noise(mu.shape[:-1], d, samples, generator, dtype=mu.dtype, device=mu.device)
    elif noise.ndim != mu.ndim + 1 or noise.shape[-1] != d or noise.shape[:-2] != mu.shape[:-1]:
        raise ValueError(f"noise: shape {tuple(noise.shape)}, expected [*{tuple(mu.shape[:-1])}, K/2, {d}]")
    k = 2 * noise.shape[-2]
    sigma = log_std.exp().unsqueeze(-2)
    centre = mu.unsqueeze(-2)
    log_jacobian = log_sech2(centre + sigma * noise) + log_sech2(centre - sigma * noise)
    return latent_entropy(log_std) + log_jacobian.sum((-2, -1)) / k + d * offset


def mean_penalty(mu: torch.Tensor, kind: str, coef: float) -> torch.Tensor:
    """``(coef / 2) sum_i f(mu_i)`` per state, ``f = tanh^2`` (``"tanh2"``) or ``f = mu^2``
    (``"l2"``); the batch loss is its mean over states."""
    if kind not in _PENALTIES:
        raise ValueError(f"kind: got {kind!r}, expected one of {list(_PENALTIES)}")
    if not (math.isfinite(coef) and coef >= 0):
        raise ValueError(f"coef: got {coef}, expected a finite value >= 0")
    f = mu.tanh().square() if kind == "tanh2" else mu.square()
    return 0.5 * coef * f.sum(-1)


def matched_lambda(kind: str, ent_coef: float, margin: float = 0.05) -> float:
    """The penalty coefficient matched to the entropy coefficient ``ent_coef`` (bppo's rule:
    its mean force equals H(a)'s at the margin's latent threshold; 0.0105263158 for tanh2 and
    0.0012226438 for l2 at ``ent_coef`` = 1e-3 and the 5% margin)."""
    if kind not in _PENALTIES:
        raise ValueError(f"kind: got {kind!r}, expected one of {list(_PENALTIES)}")
    tanh2, l2 = _native.matched_lambdas(float(ent_coef), float(margin))
    return tanh2 if kind == "tanh2" else l2


__all__ = [
    "antithetic_noise",
    "executed_entropy",
    "latent_entropy",
    "log_sech2",
    "matched_lambda",
    "mean_penalty",
]
