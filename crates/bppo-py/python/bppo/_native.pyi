"""Type stubs of the extension module (crates/bppo-py/src/lib.rs). Results documented as JSON are
the serde JSON of the same Rust structs the CLI prints; the package wraps them in dataclasses."""

from typing import Any, Optional, Union, final

import numpy as np
import numpy.typing as npt
from typing_extensions import Self

_Floats = Union[npt.NDArray[np.float64], npt.NDArray[np.float32]]

__all__ = [
    "FrozenPolicy",
    "register_host",
    "PYTHON_PACKAGES",
    "cli_main",
    "canonical_eval",
    "geometry_report",
    "entropy",
    "matched_lambdas",
    "resolve_objective",
    "rollout_geometry",
    "executed_entropy_estimate",
    "temporal_metrics",
    "task_names",
    "reset_seed",
    "execute",
    "NormalStream",
    "Task",
    "VecTask",
    "__version__",
]

__version__: str
PYTHON_PACKAGES: list[str]

def register_host(python: str, packages: dict[str, Optional[str]]) -> None: ...
def cli_main(argv: list[str], launcher: list[str]) -> int: ...

def geometry_report(
    mu: npt.NDArray[np.float64],
    log_std: npt.NDArray[np.float64],
    map: str,
    margins: Optional[list[float]] = None,
    absolute_margin: Optional[float] = None,
    box_bounds: Optional[tuple[list[float], list[float]]] = None,
) -> str: ...
def entropy(
    mu: npt.NDArray[np.float64], log_std: npt.NDArray[np.float64], map: str, samples: int = 4, seed: int = 0
) -> str: ...
def rollout_geometry(
    head: str,
    mu: _Floats,
    log_std: _Floats,
    low: list[float],
    high: list[float],
    executed: Optional[_Floats] = None,
) -> dict[str, float]: ...
def executed_entropy_estimate(
    mu: npt.NDArray[np.float64], log_std: npt.NDArray[np.float64], noise: npt.NDArray[np.float64], map: str
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
def matched_lambdas(c_ent: float, margin: float = 0.05) -> tuple[float, float]: ...
def resolve_objective(
    entropy: str,
    mean_penalty: Optional[str],
    head: str,
    ent_coef: float,
    executed_samples: int = 4,
    penalty_coef: Optional[float] = None,
) -> tuple[str, Optional[float]]: ...
def canonical_eval(
    policy: Any,
    env: Any,
    is_factory: bool,
    spec: tuple[str, int, list[float], list[float], float, int],
    head: Optional[str] = None,
    episodes: int = 30,
    eval_seed: int = 0,
    margin: float = 0.05,
    sweep: list[float] = ...,
) -> str: ...
def temporal_metrics(episodes: list[npt.NDArray[np.float64]], control_period_s: float, margin: float = 0.05) -> str: ...
def task_names() -> list[str]: ...
def reset_seed(eval_seed: int, episode: int) -> int: ...
def execute(head: str, u: npt.NDArray[np.float64], low: float, high: float) -> npt.NDArray[np.float64]: ...

@final
class NormalStream:
    def __new__(cls, eval_seed: int, episode: int) -> Self: ...
    def normals(self, d: int) -> npt.NDArray[np.float64]: ...

@final
class Task:
    def __new__(cls, name: str, options: Optional[dict[str, str]] = None) -> Self: ...
    @property
    def name(self) -> str: ...
    @property
    def spec(self) -> tuple[int, int, list[float], list[float], float, int]: ...
    def reset(self, seed: int) -> npt.NDArray[np.float64]: ...
    def step(self, action: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], float, bool, bool, bool]: ...
    def state(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
    def reset_to_state(
        self, qpos: npt.NDArray[np.float64], qvel: npt.NDArray[np.float64], act: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]: ...

@final
class VecTask:
    def __new__(cls, name: str, num_envs: int, options: Optional[dict[str, str]] = None, threads: int = 0) -> Self: ...
    @property
    def num_envs(self) -> int: ...
    def reset(self, seeds: list[int]) -> npt.NDArray[np.float64]: ...
    def step(
        self, actions: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], list[bool], list[bool]]: ...

@final
class FrozenPolicy:
    def __new__(cls, run_dir: str, step: Optional[int] = None) -> Self: ...
    @property
    def step(self) -> int: ...
    @property
    def head(self) -> str: ...
    @property
    def condition(self) -> str: ...
    @property
    def task(self) -> str: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def action_dim(self) -> int: ...
    def __call__(self, obs: _Floats) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
    def deterministic_actions(self, obs: _Floats) -> npt.NDArray[np.float64]: ...
