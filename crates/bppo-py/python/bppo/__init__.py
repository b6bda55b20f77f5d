"""bppo: policy-geometry diagnostics for bounded-action PPO, on NumPy arrays.

The numbers come from the same Rust code as the ``bppo`` command line (``bppo geometry --json``,
``bppo entropy --json``); results are dataclasses with the same fields as that JSON. Importing the
package also registers the native tasks with Gymnasium (``bppo/DogStand-v0``,
``bppo/MyoLegWalk-v0``, ``bppo/BoundedReach-v0``), so ``gymnasium.make("bppo:bppo/DogStand-v0")``
works in scripts that never import bppo themselves.

Equation labels (``eq:...``) refer to "Where Entropy Is Measured Matters: Policy Geometry in
Bounded Continuous-Control PPO".
"""

# libmujoco is the pinned wheel's; importing mujoco first loads that library for the extension.
import os

import mujoco as _mujoco  # noqa: F401

from . import _native
from ._geometry import (
    AbsMuQuantiles,
    CellsAtMargin,
    EntropySummary,
    FourCells,
    GEOMETRY_SCALARS,
    GeometryReport,
    TemporalMetrics,
    entropy,
    executed_entropy_estimate,
    four_cells,
    matched_lambdas,
    rollout_geometry,
    temporal_metrics,
)
from ._diagnose import Diagnosis, diagnose
from . import adapters  # noqa: F401  (bppo.adapters.sb3_policy after a plain `import bppo`)
from . import envs as _envs

__version__ = _native.__version__


def load_policy(run_dir: "str | os.PathLike[str]", step: "int | None" = None) -> "_native.FrozenPolicy":
    """A checkpoint of a bppo run (``bppo train``'s run directory; ``step`` default: the latest) as
    a Python callable on raw observations ``[B, obs_dim]``: ``policy(obs) -> (mu, log_std)``, each
    ``[B, d]``, the latent Gaussian after the run's frozen observation normaliser; ``.head``
    (``tanh``, ``clip``, ``beta``), ``.condition``, ``.task``, ``.step``, and
    ``.deterministic_actions(obs)``, the executed actions of ``bppo eval``'s deterministic
    episodes. ``bppo.diagnose(policy, env)`` runs ``bppo eval``'s evaluator on it in any environment
    with the run's observation and action spaces (its head is the checkpoint's)."""
    return _native.FrozenPolicy(os.fspath(run_dir), step)


def _register_host() -> None:
    """Tells the Rust side which interpreter this is and where it finds the task packages
    (``importlib.util.find_spec`` locates a package without importing it)."""
    import importlib.util
    import sys

    found: dict[str, str | None] = {}
    for name in _native.PYTHON_PACKAGES:
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            spec = None
        locations = list(spec.submodule_search_locations or []) if spec is not None else []
        found[name] = locations[0] if locations else None
    if sys.executable:
        _native.register_host(sys.executable, found)


_register_host()

_envs.register_all()

__all__ = [
    "AbsMuQuantiles",
    "CellsAtMargin",
    "Diagnosis",
    "EntropySummary",
    "FourCells",
    "GEOMETRY_SCALARS",
    "GeometryReport",
    "TemporalMetrics",
    "diagnose",
    "entropy",
    "executed_entropy_estimate",
    "four_cells",
    "load_policy",
    "matched_lambdas",
    "rollout_geometry",
    "temporal_metrics",
]
