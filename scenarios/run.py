"""Run a scenario end to end: build missing FMUs, simulate each variant, write CSV, metrics and figure."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import build
from .catalog import Scenario, true_theta
from .interop.ssp import export_ssp
from .master import Master
from .report.metrics import PhaseMetrics, as_dict, format_table, phase_metrics
from .report.plots import plot_run
from .report.rig import BAR_CPR, BAR_VARIANTS, Bar, Floor, bar_lines, bars, encoder_floor, plot_rig
from .results import RunResult, write_csv


@dataclass
class Report:
    """What a scenario run produced."""

    scenario: Scenario
    results: dict[str, RunResult]
    metrics: list[tuple[str, PhaseMetrics]]
    csv_files: list[Path]
    ssp_files: list[Path]
    figure: Path | None
    table: str
    bars: list[Bar] = field(default_factory=list)  # the rig's bars, when its variants ran
    floor: list[Floor] = field(default_factory=list)  # the encoders' floor of bar 1's windows, with the bars


def run_scenario(scenario: Scenario, out_dir: Path, stop_time: float | None = None, step: float | None = None,
                 overrides: dict[str, Any] | None = None, plot: bool = True, ordering: str = "gauss-seidel",
                 output_interval: float | None = None, variants: list[str] | None = None,
                 delays: dict[str, int] | None = None) -> Report:
    """Simulate every variant of ``scenario`` (or those in ``variants``) and write its outputs into ``out_dir``.

    ``delays`` (``{"plant.u_a": 2}``): extra steps of transport delay on connections, see
    :class:`~scenarios.master.Master`; the exported SSP files do not carry them.
    """
    if build.missing_fmus():
        build.build_all()
    if stop_time is not None:
        scenario = scenario.shortened(stop_time)
    h = step or scenario.step
    results: dict[str, RunResult] = {}
    metrics: list[tuple[str, PhaseMetrics]] = []
    csv_files: list[Path] = []
    ssp_files: list[Path] = []
    truths = {}
    for label, _ in scenario.variants:
        if variants is not None and label not in variants:
            continue
        one = scenario.variant(label)  # with its wiring
        params = one.variant_parameters(label, one.applicable(overrides))
        truths[label] = true_theta(params)
        master = Master(one.components, list(one.connections), params, ordering=ordering,
                        delays=one.applicable(delays))
        res = master.run(one.stop_time, h, record=list(one.record), output_interval=output_interval)
        results[label] = res
        stem = scenario.name + (f"_{label}" if label else "")
        csv_files.append(write_csv(out_dir / f"{stem}.csv", res))
        ssp_files.append(export_ssp(one, out_dir / f"{stem}.ssp", params, step=h))
        metrics += [(label, phase_metrics(res.time, res.data, p)) for p in scenario.phases]
    table = format_table(metrics)
    (out_dir / f"{scenario.name}_metrics.txt").write_text(table + "\n")
    (out_dir / f"{scenario.name}_metrics.json").write_text(json.dumps(
        {"scenario": scenario.name, "step": h, "ordering": ordering,
         "stopped": {k: r.stopped for k, r in results.items()},
         "metrics": [{"variant": v, **as_dict(m)} for v, m in metrics]}, indent=2) + "\n")
    figure = None
    if plot:
        if scenario.report == "rig":
            figure = plot_rig(scenario, results, out_dir / f"{scenario.name}.png")
        else:
            figure = plot_run(scenario, results, out_dir / f"{scenario.name}.png", truths)
    found = {v for v, _ in metrics}
    rig_bars = bars(metrics) if scenario.report == "rig" and set(BAR_VARIANTS) <= found else []
    floor: list[Floor] = []
    if rig_bars:
        paper = results[f"paper-{BAR_CPR}"]
        floor = encoder_floor(scenario, paper.time, paper.data)
        (out_dir / f"{scenario.name}_bars.txt").write_text("\n".join(bar_lines(rig_bars, floor)) + "\n")
    return Report(scenario, results, metrics, csv_files, ssp_files, figure, table, rig_bars, floor)
