"""The runs of a study, each with a stable id.

A run is one scenario variant at one point of the study (a grid point and/or a Monte Carlo
draw), with every start value resolved (:meth:`Scenario.variant_parameters`, so the
controller's monitoring truth follows the plant). Its id is a hash of what decides its
result: the scenario and variant, stop time, step, ordering, the parameters and the seed.
The same command therefore plans the same ids, which is what lets a sweep resume.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..catalog import Scenario
from .studies import Study

#: Hex digits of a run id (64 bits: no collision among any sweep's runs in practice).
ID_LENGTH = 16


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: everything a worker needs, and the identity of its row.

    Attributes
    ----------
    run_id : str
        Stable id, see :func:`run_id`.
    study : str
    scenario : Scenario
        The scenario, already shortened to the run's stop time (shipped whole to the worker,
        so a worker needs the project's code but not the same catalog).
    variant : str
        Label of the scenario's variant ("" for the default).
    values : dict
        The varied parameters of this run, ``"plant.delta" -> value``.
    parameters : dict
        Every start value of the run (scenario, variant, ``--set``, varied values, monitoring truth).
    step : float
        Communication step [s].
    ordering : str
        The master's ordering.
    seed : int or None
        The study's seed for a Monte Carlo run, None on a pure grid.
    sample : int or None
        Index of the Monte Carlo draw.
    record : tuple of str, optional
        The signals written to ``signals`` (default: the scenario's).
    stride : int
        Steps per written row (``--output-interval`` over the step).
    signals : str, optional
        The CSV the run's signals are written to (``--record``/``--output-interval``); None: none.
        Neither changes the run's id: the metrics come from every step.
    """

    run_id: str
    study: str
    scenario: Scenario
    variant: str
    values: dict[str, float]
    parameters: dict[str, Any]
    step: float
    ordering: str
    seed: int | None = None
    sample: int | None = None
    record: tuple[str, ...] | None = None
    stride: int = 1
    signals: str | None = None


def _canonical(value: Any) -> Any:
    # 1 and 1.0 start the same run: numbers hash as floats (bools stay bools)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return value
    return float(value)


def run_id(scenario: str, variant: str, stop_time: float, step: float, ordering: str,
           parameters: dict[str, Any], seed: int | None) -> str:
    """Stable id of a run: the first 16 hex digits of the SHA-256 of its canonical JSON.

    Parameters
    ----------
    scenario, variant : str
        Scenario name and variant label.
    stop_time, step : float
        Run length and communication step [s].
    ordering : str
        The master's ordering.
    parameters : dict
        Every start value of the run, ``"comp.param" -> value`` (order does not matter).
    seed : int or None
        Seed of a Monte Carlo draw.
    """
    key = {"scenario": scenario, "variant": variant, "stop_time": float(stop_time), "step": float(step),
           "ordering": ordering, "parameters": {k: _canonical(v) for k, v in sorted(parameters.items())},
           "seed": seed}
    text = json.dumps(key, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:ID_LENGTH]


def points(study: Study) -> list[tuple[int | None, dict[str, float]]]:
    """The study's points: (draw index or None, varied values), grid-major, then draw by draw."""
    grid = [dict(zip(study.grid, combo, strict=True)) for combo in itertools.product(*study.grid.values())]
    if not study.samples:
        return [(None, g) for g in grid]
    draws = []
    for i in range(study.n_samples):
        rng = np.random.default_rng([study.seed, i])  # draw i alone decides its values
        draws.append({name: dist.draw(rng) for name, dist in study.samples.items()})
    return [(i, {**g, **d}) for g in grid for i, d in enumerate(draws)]


def plan(study: Study, stop_time: float | None = None, step: float | None = None,
         ordering: str = "gauss-seidel", overrides: dict[str, Any] | None = None) -> list[RunSpec]:
    """Every run of ``study``, point by point (the study's scenarios side by side at each point).

    Parameters
    ----------
    study : Study
    stop_time : float, optional
        Run length [s] (default: each scenario's); the switch instant scales with it.
    step : float, optional
        Communication step [s] (default: each scenario's).
    ordering : str
        The master's ordering.
    overrides : dict, optional
        ``--set`` values, applied to every run; they may not name a varied parameter.
    """
    overrides = dict(overrides or {})
    clash = set(overrides) & set(study.varied())
    if clash:
        raise ValueError(f"--set {', '.join(sorted(clash))}: the study varies it")
    if stop_time is not None and not (math.isfinite(stop_time) and stop_time > 0):
        raise ValueError(f"stop time must be finite and > 0, got {stop_time}")
    scenarios = study.resolved()
    if stop_time is not None:
        scenarios = [s.shortened(stop_time) for s in scenarios]
    runs = []
    seen: set[str] = set()
    for sample, values in points(study):
        for scenario in scenarios:
            h = step or scenario.step
            for label, _ in scenario.variants:
                one = scenario.variant(label)  # with its wiring; the values apply where the component is
                params = one.variant_parameters(label, one.applicable({**overrides, **values}))
                seed = study.seed if sample is not None else None
                rid = run_id(scenario.name, label, scenario.stop_time, h, ordering, params, seed)
                if rid in seen:  # e.g. a grid axis of one value twice: the same run once
                    continue
                seen.add(rid)
                runs.append(RunSpec(rid, study.name, one, label, dict(values), params, h, ordering,
                                    seed, sample))
    return runs
