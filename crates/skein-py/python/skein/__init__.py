"""skein from Python: safe formation flight of UAV swarms.

The same Rust engine as the ``skein`` command, with numpy arrays in and out:

- :class:`Scenario` — load, build and validate scenarios (``Scenario.builtin("paper")``,
  ``Scenario.load(path)``, ``Scenario.from_toml(text)``, ``Scenario.from_dict(d)``); a bad
  one raises :class:`ScenarioError` with the key path and the message ``skein validate`` prints.
- :func:`run` — run a scenario: arrays of shape (steps, N, 3) and the summary.json dict.
- :func:`analyze` — the stability analysis (``skein analyze --json``), certificates as arrays.
- :class:`SafetyFilter` — the CBF-QP safety filter as a plain function for your own simulator.

Units: metres, seconds, m/s, m/s². Agents are 0-based here (scenario files and reports
number them from 1).
"""

from __future__ import annotations

import os
import tomllib
from typing import Any

from ._skein import (
    DivergedError,
    FilterInfo,
    InternalError,
    Run,
    SafetyFilter,
    Scenario,
    ScenarioError,
    __version__,
    analyze,
    builtin_names,
)
from ._skein import run as _run

__all__ = [
    "DivergedError",
    "FilterInfo",
    "InternalError",
    "Run",
    "SafetyFilter",
    "Scenario",
    "ScenarioError",
    "__version__",
    "analyze",
    "builtin_names",
    "run",
    "scenario_dict",
]


def _as_scenario(scenario: Scenario | str | os.PathLike[str]) -> Scenario:
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, (str, os.PathLike)):
        path = os.fspath(scenario)
        if os.path.exists(path):
            return Scenario.load(path)
        if path in builtin_names():
            return Scenario.builtin(path)
        raise FileNotFoundError(
            f"{path}: no such scenario file, and not a built-in scenario (built-ins: {', '.join(builtin_names())})"
        )
    raise TypeError(f"expected a Scenario, a path or a built-in name, found {type(scenario).__name__}")


def run(
    scenario: Scenario | str | os.PathLike[str],
    cbf: bool = True,
    duration: float | None = None,
    check: bool = True,
    record: bool = True,
) -> Run:
    return _run(_as_scenario(scenario), cbf=cbf, duration=duration, check=check, record=record)


run.__doc__ = (_run.__doc__ or "") + "\n\n``scenario`` may also be a file path or a built-in name."


def scenario_dict(scenario: Scenario) -> dict[str, Any]:
    """The scenario as a dict of its TOML tables, every setting written out:
    ``Scenario.from_dict(scenario_dict(s))`` is the same scenario."""
    return tomllib.loads(scenario.to_toml())
