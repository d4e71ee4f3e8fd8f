"""A study end to end: plan its runs, skip those already stored, run the rest, summarize.

Resuming is the same command again: the plan's ids are stable (:mod:`scenarios.sweep.plan`),
so the runs that have a row in the store are skipped and the others run; no run is lost or
done twice, even after a SIGKILL (a run in flight then has no row and runs again).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fmpy import read_model_description

from .. import build
from ..paths import FMU_DIR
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


def check_names(specs: list[RunSpec], names: list[str], fmu_dir: Path = FMU_DIR) -> None:
    """Refuse a ``comp.param`` that no FMU of the runs has, before a whole sweep fails on it."""
    variables: dict[str, set[str]] = {}
    for spec in specs:
        for comp, model in spec.scenario.components.items():
            if comp not in variables:
                md = read_model_description(str(Path(fmu_dir) / f"{model}.fmu"))
                variables[comp] = {v.name for v in md.modelVariables}
    for name in names:
        comp, _, var = name.partition(".")
        if comp not in variables:
            raise ValueError(f"'{name}': no component '{comp}' (have {', '.join(variables)})")
        if var not in variables[comp]:
            raise ValueError(f"'{name}': {comp} has no variable '{var}'")


def status_counts(rows: list[dict[str, Any]]) -> Counts:
    """Rows by status."""
    counts = Counts()
    for r in rows:
        counts.add(r["status"])
    return counts


def run_sweep(study: Study, out_dir: Path, stop_time: float | None = None, step: float | None = None,
              overrides: dict[str, Any] | None = None, ordering: str = "gauss-seidel", workers: int | None = None,
              scheduler: str | None = None, progress: bool | None = None, plot: bool = True) -> SweepReport:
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
    """
    if build.missing_fmus():
        build.build_all()
    specs = plan(study, stop_time, step, ordering, overrides)
    check_names(specs, [*(overrides or {}), *study.varied()])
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
