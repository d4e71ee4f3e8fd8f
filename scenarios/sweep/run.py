"""A study end to end: plan its runs, skip those already stored, run the rest, summarize.

Resuming is the same command again: the plan's ids are stable (:mod:`scenarios.sweep.plan`),
so the runs that have a row in the store are skipped and the others run; no run is lost or
done twice, even after a SIGKILL (a run in flight then has no row and runs again).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from .. import build
from ..recording import stride_of
from ..validate import ScenarioError, check_scenario
from . import summary
from .execute import Counts, connect, execute, stop_requests
from .plan import RunSpec, plan
from .store import ResultStore, write_atomic
from .studies import Study


@dataclass
class SweepReport:
    """What a sweep produced.

    Attributes
    ----------
    specs : list of RunSpec
        The study's runs, in plan order.
    rows : list of dict
        Their rows (one per run that has finished, in plan order).
    resumed : int
        Runs found in the store at the start.
    counts : Counts
        Runs done by this call, by status.
    """

    study: Study
    specs: list[RunSpec]
    rows: list[dict[str, Any]]
    resumed: int
    counts: Counts
    summary: str
    table: Path | None
    figure: Path | None


def check_study(study: Study, overrides: dict[str, Any], record: tuple[str, ...] | None) -> None:
    """Refuse, in one line, a ``--set``, varied parameter or ``--record`` name that a scenario of the
    study does not have, before a whole sweep fails on it."""
    for scenario in study.resolved():
        checker = check_scenario(scenario, overrides=overrides, record=record)
        for name, values in study.grid.items():
            checker.start_value(name, float(values[0]), "--grid")
        for name in study.samples:
            checker.start_value(name, 0.0, "--sample")


def _with_signals(spec: RunSpec, out_dir: Path, record: tuple[str, ...] | None,
                  output_interval: float | None) -> RunSpec:
    try:
        stride = stride_of(output_interval, spec.step) if output_interval is not None else 1
    except ValueError as exc:
        raise ScenarioError(f"--output-interval: {exc}") from None
    present = tuple(r for r in record if r.split(".", 1)[0] in spec.scenario.components) if record else None
    path = (out_dir / "signals" / f"{spec.run_id}.csv").resolve()
    return replace(spec, record=present, stride=stride, signals=str(path))


def status_counts(rows: list[dict[str, Any]]) -> Counts:
    """Rows by status."""
    counts = Counts()
    for r in rows:
        counts.add(r["status"])
    return counts


def run_sweep(study: Study, out_dir: Path, stop_time: float | None = None, step: float | None = None,
              overrides: dict[str, Any] | None = None, ordering: str = "gauss-seidel", workers: int | None = None,
              scheduler: str | None = None, progress: bool | None = None, plot: bool = True,
              record: tuple[str, ...] | None = None, output_interval: float | None = None) -> SweepReport:
    """Run (or resume) ``study`` into ``out_dir`` and write its table, summary and figure.

    Parameters
    ----------
    study : Study
    out_dir : Path
        The sweep's folder: ``parts/`` (the store), ``results.parquet`` (this plan's rows, in
        plan order), ``summary.txt`` and ``<study>.png``.
    stop_time, step : float, optional
        Run length and communication step [s] (default: the scenarios').
    overrides : dict, optional
        ``--set`` values for every run.
    ordering : str
        The master's ordering.
    workers : int, optional
        Worker processes of the local cluster (default: one per core).
    scheduler : str, optional
        ``tcp://host:port`` of an existing cluster, instead of a local one.
    progress : bool or None
        Progress bar (None: on a terminal only).
    plot : bool
        Write the figure.
    record : tuple of str, optional
        With it (or ``output_interval``), each run writes these signals (default: the
        scenario's) to ``signals/<run_id>.csv`` in ``out_dir`` (on a remote cluster, a folder
        the workers share).
    output_interval : float, optional
        Time between the written rows [s], a whole multiple of the step.
    """
    if build.missing_fmus():
        build.build_all()
    check_study(study, dict(overrides or {}), record)
    specs = plan(study, stop_time, step, ordering, overrides)
    if record is not None or output_interval is not None:
        specs = [_with_signals(s, Path(out_dir), record, output_interval) for s in specs]
    with ResultStore(out_dir) as store:
        done = store.done()
        todo = [s for s in specs if s.run_id not in done]
        ids = [s.run_id for s in specs]
        before = status_counts(store.rows(ids))
        counts = Counts()
        try:
            if todo:  # Ctrl-C from here on only requests the stop: the cluster is always closed
                with stop_requests() as stop, connect(workers, scheduler) as client:
                    counts = execute(todo, store, client, progress=progress, done=before, total=len(specs),
                                     stop=stop)
        finally:
            store.compact()  # also after Ctrl-C: what finished is merged and kept
        table = store.table(ids)
        rows = [] if table is None else table.to_pylist()
        table_path = write_atomic(table, Path(out_dir) / "results.parquet") if table is not None else None
    text = summary.text(study, rows)
    (Path(out_dir) / "summary.txt").write_text(text + "\n")
    figure = summary.figure(study, rows, Path(out_dir) / f"{study.name}.png") if plot else None
    return SweepReport(study, specs, rows, before.total, counts, text, table_path, figure)
