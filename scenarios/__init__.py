"""Scenarios of the drive FMUs: run, judge, sweep and export closed loops of the project's FMUs.

The public API (what ``python -m scenarios`` itself uses)::

    from scenarios import SCENARIOS, RunSettings, check, load_scenario, run_scenario

    report = run_scenario(SCENARIOS["paper"], settings=RunSettings(stop_time=20.0))
    result = check([(load_scenario("my.toml"), "my.toml")], junit=Path("check.xml"))

* :class:`Scenario`, :class:`Phase` and :data:`SCENARIOS` (:mod:`scenarios.catalog`): a closed-loop
  experiment as data, with its criteria;
* :func:`load_scenario` (:mod:`scenarios.scenario_file`): a user's scenario from a TOML file or a
  Python script;
* :class:`RunSettings` and :func:`run_scenario` (:mod:`scenarios.run`): one scenario run, its
  files streamed to disk, its metrics and verdicts;
* :func:`check` (:mod:`scenarios.acceptance`): scenarios judged, with JUnit XML and a JSON summary.

The names load on first use, so that ``import scenarios`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Scenario": "catalog", "Phase": "catalog", "SCENARIOS": "catalog",
    "load_scenario": "scenario_file", "RunSettings": "run", "run_scenario": "run", "Report": "run",
    "check": "acceptance", "CheckResult": "acceptance", "ScenarioError": "validate",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'scenarios' has no attribute '{name}'")
    return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
