"""Diagnostics on arrays: thin wrappers over ``bppo._native`` that check arguments and build dataclasses."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

from . import _native

_MAPS = ("tanh01", "tanh11", "clip01", "clip11")
_SQUASH_MAPS = ("tanh01", "tanh11")

F64 = npt.NDArray[np.float64]


def as_f64(name: str, x: Any) -> F64:
    """``x`` as a float64 array: float64 arrays pass through uncopied; float32/float16 arrays and
    lists of numbers are widened (exactly); anything else raises ``ValueError`` naming ``name``."""
    if isinstance(x, np.ndarray):
        if x.dtype == np.float64:
            return x
        if x.dtype in (np.float32, np.float16):
            return x.astype(np.float64)
        raise ValueError(f"{name}: expected a float array, got dtype {x.dtype}")
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: expected an array of numbers ({e})") from None
    return arr


def _check_map(name: str, value: str, allowed: Sequence[str]) -> str:
    if value not in allowed:
        raise ValueError(f"{name}: got {value!r}, expected one of {', '.join(allowed)}")
    return value


@dataclass(frozen=True)
class FourCells:
    """The same-state four-cell decomposition (``eq:p11`` gives P11 for tanh maps): P11 = the mean beyond the margin threshold and the
    executed action near the bound; P10 = mean beyond, action not near; P01 = mean inside, action
    near; P00 = neither (fractions of state-dimension pairs); ``interaction`` I = P11 - P10 - P01 + P00."""

    p11: float
    p10: float
    p01: float
    p00: float
    interaction: float

    @classmethod
    def _from(cls, d: dict[str, Any]) -> "FourCells":
        return cls(**{k: d[k] for k in ("p11", "p10", "p01", "p00", "interaction")})


@dataclass(frozen=True)
class CellsAtMargin:
    """The four cells at one margin: ``margin`` (fraction of the range) or ``absolute_margin``,
    with the thresholds they were computed at (``latent_threshold`` u* for tanh maps,
    ``thresholds`` [lo, hi] for clipping, ``range_fraction`` for an absolute margin on tanh)."""

    margin: Optional[float]
    absolute_margin: Optional[float]
    range_fraction: Optional[float]
    latent_threshold: Optional[float]
    thresholds: Optional[list[float]]
    cells: FourCells

    @classmethod
    def _from(cls, d: dict[str, Any]) -> "CellsAtMargin":
        return cls(
            d.get("margin"),
            d.get("absolute_margin"),
            d.get("range_fraction"),
            d.get("latent_threshold"),
            d.get("thresholds"),
            FourCells._from(d),
        )


@dataclass(frozen=True)
class AbsMuQuantiles:
    p90: float
    p95: float
    p99: float


@dataclass(frozen=True)
class GeometryReport:
    """Everything the paper reads off one batch of states (the JSON of ``bppo geometry --json``)."""

    map: str
    n_states: int
    action_dim: int
    log_std_shape: list[int]
    margins: list[CellsAtMargin]  # in request order
    atoms: Optional[FourCells]  # clip maps only: the masses exactly at the bounds
    mean_abs_mu: float
    abs_mu_quantiles: AbsMuQuantiles
    mean_log_std: float
    frac_mu_outside: float
    outside_box: list[float]
    raw: dict[str, Any]  # the JSON object itself, key for key what the CLI prints

    @property
    def cells(self) -> FourCells:
        """The cells at the paper's 5% margin (every headline of the paper is at 5%; a fraction of
        the range, or for a clip head's report an absolute distance of 0.05), or at the one margin
        the report has; otherwise ``ValueError`` (use :meth:`at`)."""
        if len(self.margins) == 1:
            return self.margins[0].cells
        try:
            return self.at(0.05)
        except ValueError:
            have = [r.margin if r.margin is not None else r.absolute_margin for r in self.margins]
            raise ValueError(f"cells: the report has margins {have} and no 5% row; use .at(margin)") from None

    def at(self, margin: float) -> FourCells:
        """The cells at ``margin`` (one of the report's margins, as a fraction of the range or, in
        a report with absolute margins, as a distance)."""
        for row in self.margins:
            value = row.margin if row.margin is not None else row.absolute_margin
            if value is not None and abs(value - margin) < 1e-12:
                return row.cells
        have = [r.margin if r.margin is not None else r.absolute_margin for r in self.margins]
        raise ValueError(f"margin: got {margin}, expected one of {have}")


def four_cells(
    mu: npt.ArrayLike,
    log_std: npt.ArrayLike,
    map: str = "tanh11",
    margins: Optional[Sequence[float]] = None,
    absolute_margin: Optional[float] = None,
    box: Optional[tuple[npt.ArrayLike, npt.ArrayLike]] = None,
) -> GeometryReport:
    """Four cells, atoms (clip), E|mu| quantiles and the fraction of means outside the box.

    ``mu``: [N, d] latent means; ``log_std``: [d] (state-independent) or [N, d]; ``map``: tanh01,
    tanh11, clip01 or clip11; ``margins``: fractions of the range in (0, 0.5) (default the paper's
    0.05); ``absolute_margin``: a distance D from either bound instead (clip maps).
    ``box``: ``(low, high)``, each ``[d]``, for a clip map onto a box that differs per dimension:
    each dimension is mapped onto [0, 1] (clipping commutes with that affine map), so a margin is a
    fraction of each dimension's range and the report is on clip01's coordinates.
    """
    _check_map("map", map, _MAPS)
    mu = as_f64("mu", mu)
    log_std = as_f64("log_std", log_std)
    bounds = None
    if box is not None:
        low, high = (np.asarray(b, dtype=np.float64) for b in box)
        if low.ndim != 1 or high.ndim != 1:
            raise ValueError(f"box: bounds of shapes {low.shape} and {high.shape}, expected 1-D arrays [d]")
        bounds = (low.tolist(), high.tolist())
    ms = None if margins is None else [float(m) for m in margins]
    raw = json.loads(_native.geometry_report(mu, log_std, map, ms, absolute_margin, bounds))
    raw["log_std_shape"] = list(log_std.shape)
    return report_from_json(raw, raw["map"])


def report_from_json(raw: dict[str, Any], map_name: str) -> GeometryReport:
    """A :class:`GeometryReport` of the JSON of a Rust ``GeometryReport`` (``bppo geometry --json``,
    the ``geometry`` of ``bppo eval``), reported under ``map_name``."""
    raw = dict(raw)
    raw.setdefault("map", map_name)
    return GeometryReport(
        map=raw["map"],
        n_states=raw["n_states"],
        action_dim=raw["action_dim"],
        log_std_shape=raw.get("log_std_shape", []),
        margins=[CellsAtMargin._from(r) for r in raw["margins"]],
        atoms=FourCells._from(raw["atoms"]) if raw.get("atoms") else None,
        mean_abs_mu=raw["mean_abs_mu"],
        abs_mu_quantiles=AbsMuQuantiles(**raw["abs_mu_quantiles"]),
        mean_log_std=raw["mean_log_std"],
        frac_mu_outside=raw["frac_mu_outside"],
        outside_box=raw["outside_box"],
        raw=raw,
    )


@dataclass(frozen=True)
class EntropySummary:
    """Batch means of H(u), H(a) and dH(a)/d(mu, log sigma) (the JSON of ``bppo entropy --json``).

    H(a) = H(u) + E[log |det J(u)|] (``eq:ha``) by adaptive quadrature and by the K-sample
    estimator with the stable log-Jacobian (the paper's four-sample antithetic estimator appendix)."""

    map: str
    n_states: int
    action_dim: int
    samples: int
    seed: int
    latent_entropy: float
    executed_entropy_quadrature: float
    executed_entropy_estimate: float
    grad_mu_quadrature: F64
    grad_mu_estimate: F64
    grad_log_std_quadrature: F64
    grad_log_std_estimate: F64
    raw: dict[str, Any]


def entropy(
    mu: npt.ArrayLike, log_std: npt.ArrayLike, map: str = "tanh11", samples: int = 4, seed: int = 0
) -> EntropySummary:
    """Latent and executed entropy with gradients, by quadrature and by the estimator.

    ``samples``: 1 (one plain draw) or an even K (K/2 antithetic pairs); ``seed``: the estimator's
    ChaCha8 noise, drawn in state order (the CLI's ``--seed``)."""
    _check_map("map", map, _SQUASH_MAPS)
    if not (samples == 1 or (samples >= 2 and samples % 2 == 0)):
        raise ValueError(f"samples: got {samples}, expected 1 or an even number >= 2 (antithetic pairs)")
    if seed < 0:
        raise ValueError(f"seed: got {seed}, expected a non-negative integer")
    mu = as_f64("mu", mu)
    log_std = as_f64("log_std", log_std)
    raw = json.loads(_native.entropy(mu, log_std, map, samples, seed))

    def vec(k: str) -> F64:
        return np.asarray(raw[k], dtype=np.float64)

    return EntropySummary(
        map=raw["map"],
        n_states=raw["n_states"],
        action_dim=raw["action_dim"],
        samples=raw["samples"],
        seed=raw["seed"],
        latent_entropy=raw["latent_entropy"],
        executed_entropy_quadrature=raw["executed_entropy_quadrature"],
        executed_entropy_estimate=raw["executed_entropy_estimate"],
        grad_mu_quadrature=vec("grad_mu_quadrature"),
        grad_mu_estimate=vec("grad_mu_estimate"),
        grad_log_std_quadrature=vec("grad_log_std_quadrature"),
        grad_log_std_estimate=vec("grad_log_std_estimate"),
        raw=raw,
    )


def executed_entropy_estimate(
    mu: npt.ArrayLike, log_std: npt.ArrayLike, noise: npt.ArrayLike, map: str = "tanh11"
) -> tuple[F64, F64, F64]:
    """The antithetic estimator of H(a) (``eq:hamean``) per state on given noise, in Rust:
    ``mu`` [N, d], ``log_std`` [d] or [N, d], ``noise`` [N, K/2, d] standard normals. Returns
    ``(values [N], grad_mu [N, d], grad_log_std [N, d])``, the gradients of H(a) itself."""
    _check_map("map", map, _SQUASH_MAPS)
    return _native.executed_entropy_estimate(as_f64("mu", mu), as_f64("log_std", log_std), as_f64("noise", noise), map)


def matched_lambdas(c_ent: float, margin: float = 0.05) -> dict[str, float]:
    """The mean-penalty coefficients matched to ``c_ent`` at ``margin``: ``{"tanh2": ..., "l2": ...}``
    (their mean force equals H(a)'s, ``eq:hamean``, at the margin's latent threshold ``eq:ustar``; 0.0105263158 and 0.0012226438 for c_ent = 1e-3 at the 5% margin)."""
    tanh2, l2 = _native.matched_lambdas(float(c_ent), float(margin))
    return {"tanh2": tanh2, "l2": l2}


@dataclass(frozen=True)
class TemporalMetrics:
    """Flip rate between the margin bands (Hz), mean dwell time in a band (s, None without a
    completed dwell), mean |first difference| of the action, and the counts."""

    flip_rate_hz: float
    mean_dwell_s: Optional[float]
    mean_abs_first_difference: float
    flips: int
    dwell_runs: int
    transitions: int


def temporal_metrics(
    episodes: Union[F64, Sequence[npt.ArrayLike]], control_period_s: float, margin: float = 0.05
) -> TemporalMetrics:
    """Temporal metrics of executed actions in [-1, 1]: ``episodes`` is one [T, d] array
    or a list of them (one per episode); ``control_period_s`` the seconds per step."""
    if isinstance(episodes, np.ndarray) and episodes.ndim == 2:
        episodes = [episodes]
    eps = [as_f64(f"episodes[{i}]", e) for i, e in enumerate(episodes)]
    if not (np.isfinite(control_period_s) and control_period_s > 0):
        raise ValueError(f"control_period_s: got {control_period_s}, expected a positive number of seconds")
    raw = json.loads(_native.temporal_metrics(eps, float(control_period_s), float(margin)))
    return TemporalMetrics(**raw)


#: The per-iteration geometry scalars of ``bppo train``, logged under ``policy/`` by
#: ``bppo.sb3.GeometryCallback`` and ``bppo.cleanrl_ppo`` too.
GEOMETRY_SCALARS = ("p11", "p10", "p01", "mean_log_std", "mean_abs_mu", "abs_mu_p95", "realized_near_boundary")


def rollout_geometry(
    head: str,
    mu: npt.ArrayLike,
    log_std: npt.ArrayLike,
    low: npt.ArrayLike,
    high: npt.ArrayLike,
    executed: Optional[npt.ArrayLike] = None,
) -> dict[str, float]:
    """The geometry ``bppo train`` records every iteration, of a batch of states (Rust:
    ``ppo::metrics::RolloutGeometry``, the trainer's own function): P11 / P10 / P01 at the 5%
    margin in the head's convention (``clip``: absolute distance, ``tanh``: fraction of the
    range), E|mu|, mean log sigma, the |mu| 95th percentile and, given the ``executed`` actions
    [N, d] inside the box ``low``, ``high``, their realized near-boundary share at that margin
    (NaN without them). ``mu``: [..., d]; ``log_std``: [d] or the shape of ``mu``."""
    mu = np.asarray(as_f64("mu", mu))
    mu = np.ascontiguousarray(mu.reshape(-1, mu.shape[-1]))
    ls = np.asarray(as_f64("log_std", log_std))
    ls = np.ascontiguousarray(ls.reshape(-1) if ls.size == mu.shape[1] else ls.reshape(mu.shape))
    lo = [float(x) for x in np.asarray(low, np.float64).reshape(-1)]
    hi = [float(x) for x in np.asarray(high, np.float64).reshape(-1)]
    a = None if executed is None else np.ascontiguousarray(np.asarray(as_f64("executed", executed)).reshape(mu.shape))
    return dict(_native.rollout_geometry(head, mu, ls, lo, hi, a))
