"""The paper's practical diagnostic for any Gaussian policy (section "Practical diagnostic").

``diagnose(policy, env)`` runs the canonical evaluator of ``bppo eval`` (Rust, protocol
``canonical-v1``) with the user's policy and Gymnasium environment: for episode i of evaluation
seed s, a stochastic episode (latent sample u = mu + sigma * eps from the protocol's noise
stream, executed through the head's map) and a deterministic one (the map of mu) from the same
reset, raw returns; on the states the stochastic policy visits, the four cells at the evaluation
margin and at a sweep of margins, atoms (clip heads), mean statistics, realized occupancy and its
binomial check, temporal metrics and the action trace. Every margin is read in the head's
convention, the evaluator's (``HeadKind::margin``): a fraction of the range for tanh heads, an
absolute distance from either bound for clip heads. Python only carries observations, actions
and the policy's Gaussian; the loop and every number are the evaluator's.
"""

from __future__ import annotations

import html
import json
from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np
import numpy.typing as npt

from . import _native
from ._geometry import FourCells, GeometryReport, report_from_json

#: The margins of the sweep (each read in the head's convention).
SWEEP = (0.01, 0.025, 0.05, 0.10)

PolicyCallable = Callable[[npt.NDArray[np.float64]], tuple[Any, Any]]


@dataclass(frozen=True)
class Temporal:
    """Temporal metrics of the executed actions at the paper's |y| >= 0.9 boundary sets."""

    flip_rate_hz: float
    mean_dwell_s: Optional[float]
    mean_abs_diff: float
    flips: int
    transitions: int

    @classmethod
    def _from(cls, d: dict[str, Any]) -> "Temporal":
        return cls(d["flip_rate_hz"], d.get("mean_dwell_s"), d["mean_abs_diff"], d["flips"], d["transitions"])


@dataclass(frozen=True)
class Episodes:
    """One mode's episodes: raw returns, lengths, unstable episodes."""

    returns: npt.NDArray[np.float64]
    lengths: list[int]
    return_mean: float
    return_sd: float
    unstable_episodes: int

    @classmethod
    def _from(cls, d: dict[str, Any]) -> "Episodes":
        return cls(np.asarray(d["returns"], np.float64), list(d["lengths"]), d["return_mean"], d["return_sd"],
                   d["unstable_episodes"])


@dataclass(frozen=True)
class ActionTrace:
    """The first stochastic episode's executed actions over its first steps, y in [-1, 1]."""

    steps: int
    action_dim: int
    y: npt.NDArray[np.float64]  # [steps, action_dim]
    near_boundary: float


@dataclass(frozen=True)
class PerDimension:
    """Each action dimension's four cells at the evaluation margin, and the histogram of |mu| over
    every visited state and dimension (``abs_mu_edges``: bin edges, ``abs_mu_counts``: counts), in
    the coordinates the cells are computed in."""

    cells: list[FourCells]
    abs_mu_edges: npt.NDArray[np.float64]
    abs_mu_counts: npt.NDArray[np.int64]

    @classmethod
    def _from(cls, d: dict[str, Any]) -> "PerDimension":
        return cls([FourCells._from(c) for c in d["cells"]], np.asarray(d["abs_mu_edges"], np.float64),
                   np.asarray(d["abs_mu_counts"], np.int64))


@dataclass(frozen=True)
class Diagnosis:
    """The canonical evaluation of a policy (the fields of ``bppo eval``'s ``bppo.eval/2``).

    ``stochastic`` / ``deterministic``: each mode's :class:`Episodes`; ``near_boundary_realized``:
    the share of executed stochastic components within the margin (which estimates P11 by
    sampling), ``realized_minus_p11`` and ``realized_se`` its binomial check;
    ``near_boundary_realized_range`` (clip heads) the same share at the margin read as a fraction
    of the range; ``geometry``: the report at the evaluation margin, ``sweep``: at :data:`SWEEP`;
    ``checkpoint`` / ``run``: the checkpoint's provenance for a loaded bppo policy (else None);
    ``raw``: the JSON object itself."""

    head: str
    box: tuple[list[float], list[float]]
    episodes: int
    eval_seed: int
    margin: float
    control_dt: float
    states: int
    stochastic: Episodes
    deterministic: Episodes
    near_boundary_realized: float
    realized_minus_p11: Optional[float]
    realized_se: Optional[float]
    near_boundary_realized_range: Optional[float]
    deterministic_near_boundary: float
    stochastic_temporal: Temporal
    deterministic_temporal: Temporal
    latent_clip: Optional[dict[str, Any]]
    beta_edge_clamps: int
    geometry: Optional[GeometryReport]
    sweep: Optional[GeometryReport]
    beta_log_dispersion: Optional[float]
    trace: Optional[ActionTrace]
    per_dimension: Optional[PerDimension]
    checkpoint: Optional[dict[str, Any]]
    run: Optional[dict[str, Any]]
    raw: dict[str, Any]

    @property
    def stochastic_returns(self) -> npt.NDArray[np.float64]:
        """The stochastic episodes' raw returns, in episode order."""
        return self.stochastic.returns

    @property
    def deterministic_returns(self) -> npt.NDArray[np.float64]:
        """The deterministic episodes' raw returns, in episode order."""
        return self.deterministic.returns

    @property
    def realized_near_bound(self) -> float:
        """Alias of :attr:`near_boundary_realized`."""
        return self.near_boundary_realized

    def to_dict(self) -> dict[str, Any]:
        """The result as JSON-ready data: ``bppo.eval/2``'s fields, with ``head``, ``box``,
        ``n_states`` and ``sweep``, and ``reading``."""
        out: dict[str, Any] = json.loads(json.dumps(self.raw))
        out["reading"] = self.reading()
        return out

    def to_json(self, indent: Optional[int] = 1) -> str:
        """:meth:`to_dict` as JSON text (keys sorted)."""
        return json.dumps(self.to_dict(), indent=indent, sort_keys=True)

    def reading(self) -> str:
        """The paper's practical diagnostic, read off P10 and P01 at the evaluation margin: a large
        P01 with a small P10 means the near-boundary actions come mainly from dispersion (variance
        tuning may be sufficient); a large P10 means the means already sit beyond the margin
        threshold, and reducing variance alone cannot produce an interior mean."""
        if self.geometry is None:
            return "The policy has no latent Gaussian (Beta head): the four cells are not defined."
        c = self.geometry.margins[0].cells
        p10, p01, p11 = 100 * c.p10, 100 * c.p01, 100 * c.p11
        head = f"At the {_margin_words(self.head, self.margin)} P10 = {p10:.2f}%, P01 = {p01:.2f}%, P11 = {p11:.2f}%. "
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

    def plot(self) -> Any:
        """The picture to look at first (needs matplotlib): each dimension's P11 / P10 / P01 at the
        evaluation margin, and the distribution of |mu| against the margin's band (the |mean|
        beyond which a state-dimension pair counts in P10). Returns a ``matplotlib.figure.Figure``
        (not shown; ``fig.savefig(...)``, or the last expression of a notebook cell)."""
        try:
            from matplotlib.figure import Figure
        except ImportError:
            raise ImportError("Diagnosis.plot needs matplotlib (pip install matplotlib)") from None
        if self.per_dimension is None or self.geometry is None:
            raise ValueError("plot: the policy has no latent Gaussian (Beta head); there are no cells to draw")
        per = self.per_dimension
        fig = Figure(figsize=(10.0, 6.5), layout="constrained")
        cells_ax, mu_ax = fig.subplots(2, 1)
        dims = np.arange(len(per.cells))
        for k, (name, colour) in enumerate((("P11", "tab:red"), ("P10", "tab:orange"), ("P01", "tab:blue"))):
            values = [100 * getattr(c, name.lower()) for c in per.cells]
            cells_ax.bar(dims + (k - 1) * 0.27, values, width=0.27, label=name, color=colour)
        cells_ax.set_xlabel("action dimension")
        cells_ax.set_ylabel("% of visited states")
        cells_ax.set_title(f"Four cells per dimension, {_margin_words(self.head, self.margin)}")
        cells_ax.legend()
        edges, counts = per.abs_mu_edges, per.abs_mu_counts
        mu_ax.bar(edges[:-1], counts / max(1, counts.sum()), width=np.diff(edges), align="edge", color="tab:gray")
        row = self.geometry.margins[0]
        band = row.latent_threshold
        if band is None and row.thresholds is not None and row.thresholds[0] == -row.thresholds[1]:
            band = row.thresholds[1]
        if band is not None:
            mu_ax.axvline(band, color="tab:orange", linestyle="--", label=f"band edge |mu| = {band:.3g}")
            mu_ax.legend()
        mu_ax.set_xlabel("|mu| (the cells' coordinates)")
        mu_ax.set_ylabel("share of state-dimension pairs")
        mu_ax.set_title("Where the means sit")
        return fig

    def _rows(self) -> list[tuple[str, Optional[list[float]]]]:
        rows: list[tuple[str, Optional[list[float]]]] = []
        if self.sweep is not None:
            for m, row in zip(SWEEP, self.sweep.margins):
                c = row.cells
                rows.append((f"{m:g}", [c.p11, c.p10, c.p01, c.p00, c.interaction]))
        if self.geometry is not None and self.geometry.atoms is not None:
            a = self.geometry.atoms
            rows.append(("atoms", [a.p11, a.p10, a.p01, a.p00, a.interaction]))
        return rows

    def __str__(self) -> str:
        s, d = self.stochastic, self.deterministic
        lines = [
            f"bppo diagnose: head {self.head}, {self.episodes} stochastic + {self.episodes} deterministic episodes "
            f"(eval seed {self.eval_seed}), {self.states} states; margins {_margin_words(self.head, None)}",
            f"return stochastic {s.return_mean:.2f} +- {s.return_sd:.2f}   deterministic {d.return_mean:.2f} +- "
            f"{d.return_sd:.2f}",
            f"{'margin':<10} {'P11':>8} {'P10':>8} {'P01':>8} {'P00':>8} {'I':>9}",
        ]
        for name, v in self._rows():
            assert v is not None
            lines.append(f"{name:<10} " + " ".join(f"{100 * x:>7.2f}%" for x in v[:4]) + f" {100 * v[4]:>8.3f}%")
        g = self.geometry
        if g is not None:
            q = g.abs_mu_quantiles
            lines.append(
                f"E|mu| {g.mean_abs_mu:.4f}  |mu| p90 {q.p90:.4f} p95 {q.p95:.4f} p99 {q.p99:.4f}  "
                f"mu outside [{g.outside_box[0]}, {g.outside_box[1]}] {100 * g.frac_mu_outside:.2f}%  "
                f"mean log sigma {g.mean_log_std:.4f}"
            )
        check = ""
        if self.realized_minus_p11 is not None and self.realized_se is not None:
            check = f" (minus P11 {100 * self.realized_minus_p11:+.3f} pp, binomial se {100 * self.realized_se:.3f} pp)"
        lines.append(f"realized near-bound (stochastic, margin {self.margin:g}) {100 * self.near_boundary_realized:.2f}%{check}")
        lines.append(f"flips/s stochastic {self.stochastic_temporal.flip_rate_hz:.3f} "
                     f"deterministic {self.deterministic_temporal.flip_rate_hz:.3f}")
        lines.append(self.reading())
        return "\n".join(lines)

    def __repr__(self) -> str:
        cells = ""
        if self.geometry is not None:
            c = self.geometry.margins[0].cells
            cells = f", P11={100 * c.p11:.2f}%, P10={100 * c.p10:.2f}%, P01={100 * c.p01:.2f}%"
        return (f"Diagnosis(head={self.head!r}, episodes={self.episodes}, states={self.states}, "
                f"R_stoch={self.stochastic.return_mean:.2f}, R_det={self.deterministic.return_mean:.2f}{cells}, "
                f"realized={100 * self.near_boundary_realized:.2f}%)")

    def _repr_html_(self) -> str:
        e = html.escape
        head = "".join(f"<th>{h}</th>" for h in ("margin", "P11", "P10", "P01", "P00", "I"))
        body = "".join(
            f"<tr><td>{e(name)}</td>" + "".join(f"<td>{100 * x:.2f}%</td>" for x in (v or [])) + "</tr>"
            for name, v in self._rows()
        )
        s, d = self.stochastic, self.deterministic
        return (
            f"<div><b>bppo diagnose</b>: head {e(self.head)}, {self.episodes} + {self.episodes} episodes, "
            f"{self.states} states; R_stoch {s.return_mean:.2f} &plusmn; {s.return_sd:.2f}, "
            f"R_det {d.return_mean:.2f} &plusmn; {d.return_sd:.2f}"
            f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
            f"<p>{e(self.reading())}</p></div>"
        )


def _margin_words(head: str, margin: Optional[float]) -> str:
    what = "absolute distance from a bound" if head == "clip" else "fraction of the range"
    return f"margin {margin:g} ({what})" if margin is not None else f"as {what}"


def _map_label(head: str, lo: list[float], hi: list[float]) -> str:
    """A report's map name: the paper's for [-1, 1]^d and [0, 1]^d, else the head."""
    if all(x == -1.0 for x in lo) and all(x == 1.0 for x in hi):
        return head + "11"
    if all(x == 0.0 for x in lo) and all(x == 1.0 for x in hi):
        return head + "01"
    return head


def _spec(env: Any, max_steps: Optional[int]) -> tuple[str, int, list[float], list[float], float, int]:
    """(name, obs_dim, low, high, control_dt, max_episode_steps) of a Gymnasium environment."""
    import gymnasium as gym

    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"env.action_space: {space}, expected a 1-D Box")
    lo, hi = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        bad = int(np.argmax(~(np.isfinite(lo) & np.isfinite(hi))))
        raise ValueError(f"env: action bound of dimension {bad} is not finite ([{lo[bad]}, {hi[bad]}])")
    if not np.all(hi > lo):
        bad = int(np.argmax(~(hi > lo)))
        raise ValueError(f"env: action box of dimension {bad} is empty ([{lo[bad]}, {hi[bad]}])")
    obs_space = env.observation_space
    if not isinstance(obs_space, gym.spaces.Box):
        raise ValueError(f"env.observation_space: {obs_space}, expected a Box (flatten a Dict with FlattenObservation)")
    obs_dim = int(np.prod(obs_space.shape))
    dt = None
    for name in ("control_dt", "dt"):
        try:
            dt = env.get_wrapper_attr(name)
            break
        except AttributeError:
            continue
    if dt is None or not np.isfinite(float(dt)) or float(dt) <= 0:
        raise ValueError(f"env: no control period found (attribute control_dt or dt: {dt!r}); expected seconds > 0")
    limit = getattr(env.spec, "max_episode_steps", None) if env.spec is not None else None
    if limit is None:
        try:
            limit = env.get_wrapper_attr("max_episode_steps")
        except AttributeError:
            limit = None
    steps = int(limit) if isinstance(limit, (int, np.integer)) and limit > 0 else 2**64 - 1
    if max_steps is not None:
        steps = min(steps, max_steps)
    name = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
    return name, obs_dim, lo.tolist(), hi.tolist(), float(dt), steps


def diagnose(
    policy: Any,
    env: Any,
    episodes: int = 30,
    seed: int = 0,
    *,
    head: Optional[str] = None,
    max_steps: Optional[int] = None,
    obs_transform: Optional[Callable[[npt.NDArray[np.float64]], Any]] = None,
    margin: float = 0.05,
) -> Diagnosis:
    """Runs the canonical evaluator on ``policy`` in ``env`` (module docs).

    ``policy``: a loaded bppo checkpoint (:func:`bppo.load_policy`; its head, normaliser and
    actor are the checkpoint's, so the result is ``bppo eval``'s), an ``AdaptedPolicy`` from
    :mod:`bppo.adapters` (which names its head and observation normaliser), or a callable
    ``policy(obs [B, obs_dim]) -> (mu [B, d], log_std [B, d] or [d])`` in the latent coordinate,
    which must name its ``head``: ``"clip"`` (SB3's and CleanRL's Gaussian, clipped to the box) or
    ``"tanh"`` (a squashed Gaussian onto the box). ``env``: a Gymnasium environment (episodes run
    one after another on it, the policy called on one observation at a time), or an environment
    id or a zero-argument factory (an instance per episode; the stochastic and deterministic
    episodes run side by side, the policy called once per step on the batch of every running
    episode's observation, the instances stepped in parallel); actions are float64 arrays inside
    the box.
    ``obs_transform``: a frozen observation normaliser applied before a callable policy (returns
    stay raw); ``max_steps``: cut episodes at this length; ``margin``: the evaluation margin."""
    from .adapters import AdaptedPolicy

    if isinstance(policy, AdaptedPolicy):
        if head is not None and head != policy.head:
            raise ValueError(f"head: got {head!r}, but the adapted policy executes through {policy.head!r}")
        head = policy.head
        obs_transform = obs_transform or policy.obs_transform
        policy = policy.policy
    if isinstance(policy, _native.FrozenPolicy):
        if obs_transform is not None:
            raise ValueError("obs_transform: a loaded bppo policy applies its own frozen normaliser; leave it out")
        subject: Any = policy
    elif callable(policy):
        if head is None:
            raise ValueError("head: a policy callable must name the head it executes through: head='clip' or head='tanh'")
        if head not in ("clip", "tanh"):
            raise ValueError(f"head: got {head!r}, expected 'clip' or 'tanh'")
        subject = policy if obs_transform is None else (lambda obs: policy(obs_transform(obs)))
    else:
        raise ValueError(f"policy: got {type(policy).__name__}, expected a callable, an AdaptedPolicy or a loaded policy")
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes: got {episodes!r}, expected an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: got {seed!r}, expected a non-negative integer")
    if max_steps is not None and (not isinstance(max_steps, (int, np.integer)) or max_steps < 1):
        raise ValueError(f"max_steps: got {max_steps!r}, expected None or an integer >= 1")
    source, is_factory, probe = _environments(env)
    spec = _spec(probe, max_steps)
    raw = json.loads(_native.canonical_eval(subject, source, is_factory, spec, head, int(episodes), int(seed),
                                            float(margin), list(SWEEP)))
    raw["box"] = [spec[2], spec[3]]
    return _diagnosis(raw)


def _environments(env: Any) -> tuple[Any, bool, Any]:
    """(what the evaluator makes its environments from, whether that is a factory, one instance)."""
    import gymnasium as gym

    if isinstance(env, str):
        env_id = env

        def make() -> Any:
            return gym.make(env_id)

        return make, True, make()
    if isinstance(env, gym.Env):
        return env, False, env
    if callable(env):
        probe = env()
        if not isinstance(probe, gym.Env):
            raise ValueError(f"env: the factory returned {type(probe).__name__}, expected a gymnasium.Env")
        return env, True, probe
    raise ValueError(f"env: got {type(env).__name__}, expected a gymnasium.Env, an environment id or a factory")


def _diagnosis(raw: dict[str, Any]) -> Diagnosis:
    head = raw["head"]
    lo, hi = raw["box"]
    label = _map_label(head, lo, hi)
    s, d = raw["stochastic"], raw["deterministic"]
    trace = raw.get("trace")
    return Diagnosis(
        head=head,
        box=(lo, hi),
        episodes=raw["episodes"],
        eval_seed=raw["settings"]["eval_seed"],
        margin=raw["settings"]["margin"],
        control_dt=raw["control_dt"],
        states=raw["n_states"],
        stochastic=Episodes._from(s),
        deterministic=Episodes._from(d),
        near_boundary_realized=s["near_boundary_realized"],
        realized_minus_p11=s.get("realized_minus_p11"),
        realized_se=s.get("realized_se"),
        near_boundary_realized_range=s.get("near_boundary_realized_range"),
        deterministic_near_boundary=d["near_boundary"],
        stochastic_temporal=Temporal._from(s["temporal"]),
        deterministic_temporal=Temporal._from(d["temporal"]),
        latent_clip=s.get("latent_clip"),
        beta_edge_clamps=s["beta_edge_clamps"],
        geometry=report_from_json(raw["geometry"], label) if raw.get("geometry") else None,
        sweep=report_from_json(raw["sweep"], label) if raw.get("sweep") else None,
        beta_log_dispersion=raw.get("beta_log_dispersion"),
        trace=ActionTrace(trace["steps"], trace["action_dim"],
                          np.asarray(trace["y"], np.float64).reshape(trace["steps"], trace["action_dim"]),
                          trace["near_boundary"]) if trace else None,
        per_dimension=PerDimension._from(raw["per_dimension"]) if raw.get("per_dimension") else None,
        checkpoint=raw.get("checkpoint"),
        run=raw.get("run"),
        raw=raw,
    )

