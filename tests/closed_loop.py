"""Shared helpers of the closed-loop tests: the compared signals, a master run, scaled differences."""

from __future__ import annotations

import numpy as np

from scenarios.catalog import Scenario
from scenarios.master import Master
from scenarios.results import RunResult

#: The signals compared between engines (the Fig. 3 signals, the command and the estimates).
COMPARED = ("plant.omega1", "plant.omega2", "plant.q2", "switch.u", "abc.theta1_hat", "abc.theta2_hat")


def run_master(scenario: Scenario, ordering: str = "gauss-seidel", record=COMPARED, step: float = 1e-3,
               time_grid: str = "ns", parameters: dict | None = None,
               output_interval: float | None = None) -> RunResult:
    """``scenario`` (its default variant, or ``parameters``) through the project's master.

    Recorded every ``output_interval`` (default: every step).
    """
    params = scenario.variant_parameters() if parameters is None else parameters
    master = Master(scenario.components, list(scenario.connections), params, ordering=ordering)
    master.jacobi_time_grid = time_grid
    return master.run(scenario.stop_time, step, record=list(record), output_interval=output_interval)


def max_scaled_difference(a: dict, b: dict, keys) -> float:
    """Largest |a − b| over ``keys``, each relative to max(1, max |b|)."""
    return max(float(np.max(np.abs(a[k] - b[k]))) / max(1.0, float(np.max(np.abs(b[k])))) for k in keys)
