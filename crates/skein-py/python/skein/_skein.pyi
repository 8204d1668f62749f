"""Type stubs of skein's native module (units: m, s, m/s, m/s²; agents 0-based)."""

from __future__ import annotations

import os
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

__version__: str

class ScenarioError(ValueError):
    """A scenario that does not validate: the message `skein validate` prints."""

    key_path: str
    """The first error's key path, e.g. 'safety.gamma' ('' when the file itself is at fault)."""
    errors: list[dict[str, Any]]
    """Every error: path, line, column (None where unknown), detail, origin."""

class DivergedError(RuntimeError):
    """A run whose state or input stopped being finite."""

    run: Run
    """The run up to the step it diverged at."""

class InternalError(RuntimeError):
    """A bug in skein (a Rust panic), with the panic's message."""

class Scenario:
    """A validated scenario (immutable)."""

    @staticmethod
    def load(path: str | os.PathLike[str]) -> Scenario:
        """Reads and validates a TOML scenario file."""
    @staticmethod
    def from_toml(text: str, origin: str = "<string>") -> Scenario:
        """Validates TOML text; `origin` names it in messages."""
    @staticmethod
    def from_dict(d: dict[str, Any]) -> Scenario:
        """Validates a dict of the scenario's tables."""
    @staticmethod
    def builtin(name: str, agents: int | None = None) -> Scenario:
        """A built-in scenario; `agents` sizes a generated one (sphere-swap)."""
    def to_toml(self) -> str:
        """The scenario as TOML, every setting written out."""
    @property
    def name(self) -> str: ...
    @property
    def agents(self) -> int:
        """Number of agents N."""
    @property
    def dt(self) -> float:
        """Time step (s)."""
    @property
    def duration(self) -> float:
        """Duration of a run (s)."""
    @property
    def steps(self) -> int:
        """Steps of a run."""
    @property
    def dwell_time(self) -> float | None:
        """Dwell time τ_d of the switching signal (s); None when it never switches."""
    @property
    def origin(self) -> str:
        """A file path, '<string>', '<dict>' or '<built-in NAME>'."""
    @property
    def warnings(self) -> list[str]:
        """Validation warnings, as `skein validate` prints them."""

class Run:
    """One run: samples as read-only numpy arrays, S samples of N agents."""

    t: npt.NDArray[np.float64]
    """Sample times (s), (S,)."""
    step: npt.NDArray[np.uint64]
    """Step index of each sample, (S,)."""
    p: npt.NDArray[np.float64]
    """Positions (m), (S, N, 3)."""
    v: npt.NDArray[np.float64]
    """Velocities (m/s), (S, N, 3)."""
    u: npt.NDArray[np.float64]
    """Applied inputs after the safety filter (m/s²), (S, N, 3)."""
    u_nominal: npt.NDArray[np.float64]
    """Nominal inputs before the filter (m/s²), (S, N, 3)."""
    r: npt.NDArray[np.float64]
    """Reference positions (m), (S, N, 3)."""
    topology: npt.NDArray[np.int64]
    """Active topology, 0-based index into `topology_names`, (S,)."""
    topology_names: list[str]
    summary: dict[str, Any]
    """The dict summary.json holds."""
    timing: dict[str, float]
    """wall_time_s, mean_solve_us, max_solve_us (timing.json)."""
    scenario_toml: str
    """The scenario as it ran, as TOML."""
    @property
    def agents(self) -> int: ...
    @property
    def status(self) -> Literal["completed", "diverged"]: ...

class FilterInfo:
    """What the filter did in one call."""

    @property
    def active(self) -> bool:
        """Whether any input was changed (by more than 1e-9 m/s²)."""
    @property
    def infeasible(self) -> bool:
        """Whether a QP was infeasible and relaxed."""
    @property
    def failed(self) -> bool:
        """Whether a solver failed outright."""
    @property
    def max_slack(self) -> float:
        """The largest slack used when relaxed, 0 otherwise."""
    @property
    def solves(self) -> int:
        """QPs solved."""
    @property
    def solve_time_s(self) -> float:
        """Solver time (s)."""
    @property
    def relaxed(self) -> list[int]:
        """Agents whose QP was relaxed or failed."""
    @property
    def modification(self) -> npt.NDArray[np.float64]:
        """‖u_i − û_i‖ per agent (m/s²), (N,)."""
    @property
    def active_constraints(self) -> list[dict[str, Any]]:
        """Per held agent: agent, kind, index (if any), towards."""
    @property
    def qps(self) -> list[dict[str, Any]]:
        """With capture=True: the QPs solved (agent, G, h, target, weights, lower, upper)."""

class SafetyFilter:
    """The CBF-QP safety filter for a swarm of `n_agents` double integrators (1 to 100 000, the
    limit a scenario's validation sets; more raises ValueError).

    A filter may be shared by threads: its calls take turns (a lock taken with the GIL
    released), each seeing the warm starts the one before left. Give each simulation its own
    filter."""

    def __init__(self, n_agents: int, dt: float = 0.01, capture: bool = False, **settings: Any) -> None: ...
    @staticmethod
    def from_scenario(scenario: Scenario, capture: bool = False) -> SafetyFilter:
        """The engine's own filter for `scenario`."""
    def filter(
        self,
        p: npt.ArrayLike,
        v: npt.ArrayLike,
        u_nominal: npt.ArrayLike,
        out: npt.NDArray[np.float64] | None = None,
    ) -> tuple[npt.NDArray[np.float64], FilterInfo]:
        """Safe inputs u (m/s², (N, 3)) for positions p (m) and velocities v (m/s)."""
    def reset(self) -> None:
        """Forgets warm starts and blockers."""
    @property
    def n_agents(self) -> int: ...
    @property
    def dt(self) -> float:
        """Hold time of an input (s)."""
    @property
    def mode(self) -> Literal["centralized", "decentralized"]: ...
    @property
    def settings(self) -> dict[str, Any]: ...
    @property
    def solver(self) -> str: ...

def run(
    scenario: Scenario, cbf: bool = True, duration: float | None = None, check: bool = True, record: bool = True
) -> Run:
    """Runs `scenario` on the engine, as `skein run` does."""

def analyze(scenario: Scenario) -> dict[str, Any]:
    """The stability analysis, as `skein analyze --json`, with P_h as numpy arrays."""

def builtin_names() -> list[str]:
    """The built-in scenarios' names."""

def _panic(message: str) -> None: ...
