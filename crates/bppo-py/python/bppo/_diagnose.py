"""The paper's practical diagnostic for any Gaussian policy (section "Practical diagnostic").

``diagnose(policy, env)`` runs the canonical evaluator's protocol (``canonical-v1``, the seeds of
``bppo eval``): for episode i of evaluation seed s, a stochastic episode (latent sample
u = mu + sigma * eps with the protocol's noise stream, executed through the head's map) and a
deterministic one (the map of mu) from the same reset; raw (unnormalised) returns. On the states
the stochastic policy visits it computes the four cells at the paper's margins, the margin sweep
and the mean statistics, with the same Rust code as ``bppo eval``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from . import _native
from ._geometry import GeometryReport, as_f64, four_cells

SWEEP = (0.01, 0.025, 0.05, 0.10)


@dataclass
class Diagnosis:
    head: str
    box: tuple
    episodes: int
    eval_seed: int
    states: int
    stochastic_returns: np.ndarray
    deterministic_returns: np.ndarray
    geometry: GeometryReport  # at SWEEP, on the stochastic states
    realized_near_bound: float  # fraction of executed stochastic action components within 5% of a bound
    notes: list = field(default_factory=list)

    def reading(self) -> str:
        """The paper's practical diagnostic, read off P10 and P01 at the 5% margin: a large P01
        with a small P10 means the near-boundary actions come mainly from dispersion (variance
        tuning may be sufficient); a large P10 means the means already sit beyond the margin
        threshold, and reducing variance alone cannot produce an interior mean."""
        c = self.geometry.margins[SWEEP.index(0.05)].cells
        p10, p01, p11 = 100 * c.p10, 100 * c.p01, 100 * c.p11
        head = f"At the 5% margin P10 = {p10:.2f}%, P01 = {p01:.2f}%, P11 = {p11:.2f}%. "
        if p10 >= p01 and p10 > 0:
            return head + (
                "P10 dominates: means already sit beyond the margin threshold, so reducing variance alone cannot "
                "produce an interior mean; the policy needs a geometric term in the executed action space "
                "(executed-action entropy H(a)) or an explicit mean regularizer."
            )
        if p01 > p10:
            return head + (
                "P01 dominates: near-boundary actions come mainly from dispersion around interior means; "
                "variance tuning may be sufficient."
            )
        return head + "No state-dimension pair is near the boundary at this margin."

    def __str__(self) -> str:
        g = self.geometry
        lines = [
            f"bppo diagnose: head {self.head} box [{self.box[0]}, {self.box[1]}], {self.episodes} stochastic + "
            f"{self.episodes} deterministic episodes (eval seed {self.eval_seed}), {self.states} states",
            f"return stochastic {self.stochastic_returns.mean():.2f} +- {self.stochastic_returns.std(ddof=1) if self.episodes > 1 else 0:.2f}"
            f"   deterministic {self.deterministic_returns.mean():.2f}",
            f"{'margin':<10} {'P11':>8} {'P10':>8} {'P01':>8} {'P00':>8} {'I':>9}",
        ]
        for m, row in zip(SWEEP, g.margins):
            c = row.cells
            lines.append(
                f"{m:<10} {100 * c.p11:>7.2f}% {100 * c.p10:>7.2f}% {100 * c.p01:>7.2f}% {100 * c.p00:>7.2f}% "
                f"{100 * c.interaction:>8.3f}%"
            )
        if g.atoms is not None:
            a = g.atoms
            lines.append(f"{'atoms':<10} {100 * a.p11:>7.2f}% {100 * a.p10:>7.2f}% {100 * a.p01:>7.2f}% {100 * a.p00:>7.2f}%")
        q = g.abs_mu_quantiles
        lines.append(
            f"E|mu| {g.mean_abs_mu:.4f}  |mu| p90 {q.p90:.4f} p95 {q.p95:.4f} p99 {q.p99:.4f}  "
            f"mu outside [{g.outside_box[0]}, {g.outside_box[1]}] {100 * g.frac_mu_outside:.2f}%  "
            f"mean log sigma {g.mean_log_std:.4f}"
        )
        lines.append(f"realized near-bound (stochastic, 5%) {100 * self.realized_near_bound:.2f}%")
        lines.append(self.reading())
        lines.extend(self.notes)
        return "\n".join(lines)


def _box(env) -> tuple:
    """The action box per dimension, ``(lo [d], hi [d])``, finite."""
    space = env.action_space
    lo, hi = np.asarray(space.low, np.float64).ravel(), np.asarray(space.high, np.float64).ravel()
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        bad = int(np.argmax(~(np.isfinite(lo) & np.isfinite(hi))))
        raise ValueError(f"env: action bound of dimension {bad} is not finite ([{lo[bad]}, {hi[bad]}])")
    if not np.all(hi > lo):
        bad = int(np.argmax(~(hi > lo)))
        raise ValueError(f"env: action box of dimension {bad} is empty ([{lo[bad]}, {hi[bad]}])")
    return lo, hi


class _UnitBox:
    """A box ``[lo_i, hi_i]`` as the affine image of [0, 1]^d (or the box itself when it is
    [-1, 1]^d or [0, 1]^d, the paper's, which need no change): a clipped or squashed Gaussian on
    the box is the same geometry as on the unit box after ``a -> (a - lo) / (hi - lo)``, with
    every margin a fraction of each dimension's range."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray):
        self.lo, self.hi = lo, hi
        uniform = {(-1.0, 1.0): "11", (0.0, 1.0): "01"}.get((float(lo[0]), float(hi[0])))
        self.native = uniform if uniform is not None and np.all(lo == lo[0]) and np.all(hi == hi[0]) else None
        self.range = hi - lo

    def execute(self, head: str, u: np.ndarray) -> np.ndarray:
        """The executed action of latent ``u`` (the head's rule, applied on the unit box)."""
        if self.native is not None:
            return _native.execute(head, np.ascontiguousarray(u), float(self.lo[0]), float(self.hi[0]))
        # clip: a = clip(u) on the box is lo + range * clip((u - lo) / range) on [0, 1]; tanh: the
        # squashed latent is unchanged and only its image is rescaled.
        unit_u = (u - self.lo) / self.range if head == "clip" else u
        return self.lo + self.range * _native.execute(head, np.ascontiguousarray(unit_u), 0.0, 1.0)

    def geometry_inputs(self, head: str, mu: np.ndarray, log_std: np.ndarray) -> tuple:
        """(map name, mu, log sigma) on the unit box."""
        if self.native is not None:
            return head + self.native, mu, log_std
        if head == "clip":
            return "clip01", (mu - self.lo) / self.range, log_std - np.log(self.range)
        return "tanh01", mu, log_std


def diagnose(
    policy: Callable,
    env,
    episodes: int = 30,
    seed: int = 0,
    head: str = "clip",  # ignored for an AdaptedPolicy, which names its own
    max_steps: Optional[int] = None,
    obs_transform: Optional[Callable] = None,
) -> Diagnosis:
    """Runs the diagnostic. ``policy(obs_batch [B, obs_dim]) -> (mu [B, d], log_std [B, d] or [d])``
    in the latent coordinate, or an ``AdaptedPolicy`` from ``bppo.adapters`` (which also gives the
    head and the observation normaliser); ``head``: ``"clip"`` (SB3's and CleanRL's Gaussian,
    clipped to the box) or ``"tanh"`` (a squashed Gaussian onto the box); ``obs_transform``: a
    frozen observation normaliser applied before the policy (returns stay raw)."""
    from .adapters import AdaptedPolicy

    if isinstance(policy, AdaptedPolicy):
        head = policy.head
        obs_transform = obs_transform or policy.obs_transform
        policy = policy.policy
    if head not in ("clip", "tanh"):
        raise ValueError(f"head: got {head!r}, expected 'clip' or 'tanh'")
    if episodes < 1:
        raise ValueError(f"episodes: got {episodes}, expected at least 1")
    if seed < 0:
        raise ValueError(f"seed: got {seed}, expected a non-negative integer")
    lo, hi = _box(env)
    d = lo.shape[0]
    unit = _UnitBox(lo, hi)
    mus, lss, actions = [], [], []
    ret_s, ret_d = [], []
    for i in range(episodes):
        reset_seed = _native.reset_seed(seed, i)
        for stochastic in (True, False):
            noise = _native.NormalStream(seed, i)
            obs, _ = env.reset(seed=reset_seed)
            total, t = 0.0, 0
            while True:
                x = obs_transform(obs) if obs_transform is not None else obs
                mu, ls = policy(np.asarray(x, np.float64)[None, :])
                mu = as_f64("mu", mu).reshape(1, d)
                ls = np.broadcast_to(as_f64("log_std", ls), (1, d))
                if stochastic:
                    eps = noise.normals(d)
                    u = mu[0] + np.exp(ls[0]) * eps
                    mus.append(mu[0])
                    lss.append(ls[0])
                else:
                    u = mu[0]
                a = unit.execute(head, np.asarray(u, np.float64))
                if stochastic:
                    actions.append(a)
                obs, r, term, trunc, _ = env.step(a.astype(env.action_space.dtype))
                total += float(r)
                t += 1
                if term or trunc or (max_steps is not None and t >= max_steps):
                    break
            (ret_s if stochastic else ret_d).append(total)
    mu_arr = np.ascontiguousarray(np.stack(mus))
    ls_arr = np.ascontiguousarray(np.stack(lss))
    map_name, mu_unit, ls_unit = unit.geometry_inputs(head, mu_arr, ls_arr)
    report = four_cells(np.ascontiguousarray(mu_unit), np.ascontiguousarray(ls_unit), map=map_name, margins=list(SWEEP))
    acts = np.stack(actions)
    band = 0.05 * (hi - lo)
    near = float(np.mean((acts <= lo + band) | (acts >= hi - band)))
    return Diagnosis(
        head=head,
        box=(float(lo[0]), float(hi[0])) if unit.native is not None else (lo.tolist(), hi.tolist()),
        episodes=episodes,
        eval_seed=seed,
        states=mu_arr.shape[0],
        stochastic_returns=np.asarray(ret_s),
        deterministic_returns=np.asarray(ret_d),
        geometry=report,
        realized_near_bound=near,
        notes=[] if unit.native is not None else [
            "the action box differs from [-1, 1]^d and [0, 1]^d: the cells are computed on [0, 1]^d after the affine map "
            "a -> (a - low) / (high - low) per dimension (the same geometry; margins are fractions of each range)"
        ],
    )
