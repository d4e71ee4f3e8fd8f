"""Run a scenario end to end: check it, simulate each variant, stream its results, judge and plot them.

:func:`run_scenario` is what ``python -m scenarios run`` does, and what a user's script calls:

    from scenarios import SCENARIOS, RunSettings, run_scenario
    report = run_scenario(SCENARIOS["paper"], settings=RunSettings(stop_time=20.0))
    assert report.passed, report.lines()

Each variant's rows go to its CSV (and Parquet file) as the run goes
(:class:`~scenarios.streaming.StreamRecorder`); the metrics are computed online from every
step, whatever the output interval; the figure is drawn from a bounded envelope of the plotted
signals. So a run's memory does not grow with its length.
"""

from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .catalog import Scenario, true_theta
from .criteria import Verdict, judge
from .criteria import parse as parse_criterion
from .recording import stride_of
from .report.metrics import READ, PhaseMetrics, as_dict, format_table
from .results import RunResult
from .validate import Checker, ScenarioError, check_scenario

ENGINES = ("master", "libcosim")
ORDERINGS = ("gauss-seidel", "jacobi")
FORMATS = ("csv", "parquet")


@dataclass(frozen=True)
class RunSettings:
    """How a scenario is run: the options ``run``, ``check`` and ``sweep`` share.

    Attributes
    ----------
    stop_time : float, optional
        Run length [s] (default: the scenario's); the switch instant and the phases scale with it.
    step : float, optional
        Communication step [s] (default: the scenario's).
    overrides : mapping
        Start values ``comp.param -> value`` over the scenario's, for every variant that has the
        component (a component that no variant has is an error).
    ordering : str
        The master's ordering, ``gauss-seidel`` or ``jacobi``.
    engine : str
        ``master`` (the project's) or ``libcosim`` (its fixed-step algorithm, a Jacobi scheme).
    delays : mapping
        Extra steps of transport delay ``comp.input -> N`` (the master's; see
        :class:`~scenarios.master.Master`).
    variants : tuple of str, optional
        The variants to run (default: all).
    record : tuple of str, optional
        The signals written to the files (default: the scenario's); the metrics read what they
        need whatever this is.
    output_interval : float, optional
        Time between written rows [s], a whole multiple of the step (default: every step).
    formats : tuple of str
        Files of the rows: ``csv`` and/or ``parquet``.
    expect : tuple of str
        Criteria added to the scenario's (``--expect``).
    """

    stop_time: float | None = None
    step: float | None = None
    overrides: Mapping[str, Any] = field(default_factory=dict)
    ordering: str = "gauss-seidel"
    engine: str = "master"
    delays: Mapping[str, int] = field(default_factory=dict)
    variants: tuple[str, ...] | None = None
    record: tuple[str, ...] | None = None
    output_interval: float | None = None
    formats: tuple[str, ...] = ("csv",)
    expect: tuple[str, ...] = ()

    def folder(self, scenario: Scenario) -> str:
        """The output folder's name: the scenario's, with a suffix for each setting that changes its results.

        A shortened, Jacobi or libcosim run, or one with other start values, thus never replaces
        the results of the scenario as it is (``out/paper``).
        """
        parts = []
        if self.stop_time is not None and self.stop_time != scenario.stop_time:
            parts.append(f"T{self.stop_time:g}")
        if self.step is not None and self.step != scenario.step:
            parts.append(f"h{self.step:g}")
        if self.engine != "master":
            parts.append(self.engine)
        elif self.ordering != "gauss-seidel":
            parts.append(self.ordering)
        if self.output_interval is not None:
            parts.append(f"dt{self.output_interval:g}")
        changed = {k: v for k, v in (("set", dict(self.overrides)), ("delay", dict(self.delays)),
                                     ("record", list(self.record or ()))) if v}
        if changed:
            text = json.dumps(changed, sort_keys=True, default=str)
            parts.append("+".join(changed) + "-" + hashlib.sha256(text.encode()).hexdigest()[:8])
        return "-".join([scenario.name, *parts])

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly form (``settings.json`` of a run's folder)."""
        return {"stop_time": self.stop_time, "step": self.step, "overrides": dict(self.overrides),
                "ordering": self.ordering, "engine": self.engine, "delays": dict(self.delays),
                "variants": self.variants, "record": self.record, "output_interval": self.output_interval,
                "formats": list(self.formats), "expect": list(self.expect)}


@dataclass
class Report:
    """What a scenario run produced.

    ``results`` hold, per variant, the plotted signals as the figure's envelope (every row up
    to :data:`scenarios.streaming.KEEP` of them, min/max buckets beyond) and, in ``extra``,
    the metrics, the number of rows written and the files.
    """

    scenario: Scenario
    settings: RunSettings
    out_dir: Path
    results: dict[str, RunResult]
    metrics: list[tuple[str, PhaseMetrics]]
    verdicts: list[Verdict]
    files: dict[str, list[Path]]  # "csv", "parquet", "ssp" -> one per variant
    figure: Path | None
    table: str
    notes: list[str] = field(default_factory=list)  # what the run says besides (the rig's encoder floor)

    @property
    def passed(self) -> bool:
        """Every criterion judged holds (a skipped one does not fail)."""
        return all(v.passed is not False for v in self.verdicts)

    def lines(self) -> list[str]:
        """The verdicts, one line each."""
        return [v.line(self.scenario.name) for v in self.verdicts]


def prepare(scenario: Scenario, settings: RunSettings, source: str | None = None) -> tuple[Scenario, Checker]:
    """The scenario as it will run (shortened), checked with the settings; ScenarioError with one line if not."""
    if settings.engine not in ENGINES:
        raise ScenarioError(f"--engine: '{settings.engine}' is not one of {', '.join(ENGINES)}")
    if settings.ordering not in ORDERINGS:
        raise ScenarioError(f"--ordering: '{settings.ordering}' is not one of {', '.join(ORDERINGS)}")
    bad = set(settings.formats) - set(FORMATS) or (not settings.formats and {"(none)"})
    if bad:
        raise ScenarioError(f"--format: {', '.join(sorted(bad))} (formats: {', '.join(FORMATS)})")
    if settings.engine == "libcosim" and settings.delays:
        raise ScenarioError("--delay: the delays are the master's; libcosim has none (use --engine master)")
    if settings.variants is not None:
        unknown = [v for v in settings.variants if v not in scenario.labels]
        if unknown:
            have = ", ".join(v for v in scenario.labels if v) or "none: it has one unnamed variant, run it without"
            raise ScenarioError(f"--variant: {scenario.name} has no variant {', '.join(unknown)} (variants: {have})")
    if settings.stop_time is not None:
        scenario = scenario.shortened(settings.stop_time)
    if settings.step is not None:
        scenario = replace(scenario, step=settings.step)
    from . import build

    missing = [m for m in set(scenario.components.values()) if m in build.missing_fmus()]
    if missing:
        build.build_all(names=missing)
    checker = check_scenario(scenario, source, overrides=settings.overrides, record=settings.record,
                             delays=settings.delays, expect=settings.expect)
    if settings.output_interval is not None:
        try:
            stride_of(settings.output_interval, scenario.step)
        except ValueError as exc:
            raise ScenarioError(f"--output-interval: {exc}") from None
    return scenario, checker


def run_scenario(scenario: Scenario, out_dir: Path | None = None, settings: RunSettings | None = None,
                 plot: bool = True, progress: bool | None = None, source: str | None = None) -> Report:
    """Simulate the variants of ``scenario``, write their results into ``out_dir`` and judge them.

    Parameters
    ----------
    scenario : Scenario
        A scenario of :data:`~scenarios.catalog.SCENARIOS`, of a user's file
        (:func:`~scenarios.scenario_file.load_scenario`) or built in a script.
    out_dir : Path, optional
        Where the files go (default: ``out/<RunSettings.folder>``): per variant a CSV (and
        Parquet file) of the rows and an SSP of the system; ``<name>_metrics.txt``/``.json``
        (with the verdicts), ``settings.json`` and the figure ``<name>.png``.
    settings : RunSettings, optional
        How to run it (default: as the scenario says).
    plot : bool
        Draw the figure.
    progress : bool, optional
        A progress bar on stderr (default: only on a terminal, never in a CI log).
    source : str, optional
        Where the scenario comes from (a file), for the messages.

    Returns
    -------
    Report
        Raises :class:`~scenarios.validate.ScenarioError` (one line) for a scenario or a
        setting that cannot run; a run that an FMU refuses or that diverges ends early and says so
        in ``Report.results[variant].stopped``.
    """
    settings = settings or RunSettings()
    out_dir = Path(out_dir) if out_dir is not None else Path("out") / settings.folder(scenario)
    scenario, checker = prepare(scenario, settings, source)
    labels = [v for v in scenario.labels if settings.variants is None or v in settings.variants]
    phases = [p.label for p in scenario.phases]
    criteria = [parse_criterion(t, phases, scenario.labels) for t in (*scenario.criteria, *settings.expect)]
    bar = _progress(scenario, labels, progress)
    results: dict[str, RunResult] = {}
    files: dict[str, list[Path]] = {"csv": [], "parquet": [], "ssp": []}
    try:
        for label in labels:
            results[label] = _run_variant(scenario, label, settings, checker, out_dir, bar)
            for kind, path in results[label].extra["files"].items():
                files[kind].append(path)
    finally:
        if bar is not None:
            bar.close()
    from .interop.ssp import export_ssp

    for label in labels:
        one = scenario.variant(label)
        params = one.variant_parameters(label, one.applicable(settings.overrides))
        files["ssp"].append(export_ssp(one, out_dir / f"{_stem(scenario, label)}.ssp", params, step=scenario.step))
    metrics = [(label, m) for label in labels for m in results[label].extra["metrics"]]
    verdicts = judge(criteria, {label: (results[label].stopped, results[label].extra["metrics"]) for label in labels})
    table = format_table(metrics)
    notes = []
    if scenario.report == "rig":
        from .report.rig import floor_lines

        notes = floor_lines(dict(metrics_by_variant(metrics)))
    _write_summary(scenario, settings, out_dir, results, metrics, verdicts, table, notes)
    figure = _figure(scenario, settings, results, out_dir) if plot and results else None
    return Report(scenario, settings, out_dir, results, metrics, verdicts, files, figure, table, notes)


def metrics_by_variant(metrics: list[tuple[str, PhaseMetrics]]) -> dict[str, dict[str, PhaseMetrics]]:
    """Metrics as ``[variant][phase]``."""
    out: dict[str, dict[str, PhaseMetrics]] = {}
    for variant, m in metrics:
        out.setdefault(variant, {})[m.phase] = m
    return out


def _stem(scenario: Scenario, label: str) -> str:
    return scenario.name + (f"_{label}" if label else "")


def _signals(checker: Checker, one: Scenario, settings: RunSettings, plotted: tuple[str, ...]) -> tuple[list[str],
                                                                                                     list[str]]:
    """What the master records (the files' columns, the metrics' and the figure's signals) and what is written."""
    def there(ref: str) -> bool:
        comp, _, name = ref.partition(".")
        return comp in one.components and name in checker.variables.get(comp, {})

    written = [r for r in (settings.record or one.record) if there(r)]
    if settings.engine == "libcosim":  # libcosim records Real and Integer variables
        written = [r for r in written if checker.variable(r, "record").type != "Boolean"]
    needed = [r for r in (*READ, *plotted) if there(r)]
    return list(dict.fromkeys([*written, *needed])), written


def _run_variant(scenario: Scenario, label: str, settings: RunSettings, checker: Checker, out_dir: Path,
                 bar: Any) -> RunResult:
    from .report.plots import PLOTTED
    from .streaming import StreamRecorder

    one = scenario.variant(label)
    params = one.variant_parameters(label, one.applicable(settings.overrides))
    recorded, written = _signals(checker, one, settings, PLOTTED[scenario.report])
    stem = _stem(scenario, label)
    stride = stride_of(settings.output_interval, one.step) if settings.output_interval is not None else 1
    done = bar.n if bar is not None else 0.0

    def advanced(t: float) -> None:
        bar.update(round(done + t, 3) - bar.n)

    recorder = StreamRecorder(
        csv=out_dir / f"{stem}.csv" if "csv" in settings.formats else None,
        parquet=out_dir / f"{stem}.parquet" if "parquet" in settings.formats else None,
        phases=one.phases, columns=written, stride=stride, plot=PLOTTED[scenario.report],
        progress=advanced if bar is not None else None)
    if bar is not None:
        bar.set_description(f"{scenario.name}{' ' + label if label else ''}")
    if settings.engine == "libcosim":
        from .interop.libcosim import run_libcosim
        from .streaming import replay

        result = replay(run_libcosim(one, step=one.step, record=recorded, parameters=params), recorder)
    else:
        from .master import Master

        with Master(one.components, list(one.connections), params, ordering=settings.ordering,
                    delays=one.applicable(settings.delays)) as master:
            result = master.run(one.stop_time, one.step, record=recorded, recorder=recorder)
    result.extra["parameters"] = params
    result.extra["truth"] = true_theta(params)
    return result


def _progress(scenario: Scenario, labels: list[str], progress: bool | None) -> Any:
    if progress is False or (progress is None and not sys.stderr.isatty()):
        return None
    from tqdm import tqdm

    return tqdm(total=round(scenario.stop_time * len(labels), 3), unit="s", unit_scale=False, leave=False,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s simulated [{elapsed}<{remaining}]")


def _write_summary(scenario: Scenario, settings: RunSettings, out_dir: Path, results: dict[str, RunResult],
                   metrics: list[tuple[str, PhaseMetrics]], verdicts: list[Verdict], table: str,
                   notes: list[str]) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{scenario.name}_metrics.txt").write_text(table + "\n" + "".join(f"{n}\n" for n in notes))
    (out_dir / "settings.json").write_text(json.dumps(settings.as_dict(), indent=2, default=str) + "\n")
    (out_dir / f"{scenario.name}_metrics.json").write_text(json.dumps(
        {"scenario": scenario.name, "description": scenario.description, "step": scenario.step,
         "ordering": settings.ordering, "engine": settings.engine,
         "stopped": {k: r.stopped for k, r in results.items()},
         "rows": {k: r.extra["rows"] for k, r in results.items()},
         "metrics": [{"variant": v, **as_dict(m)} for v, m in metrics],
         "verdicts": [verdict_dict(scenario.name, v) for v in verdicts],
         "passed": all(v.passed is not False for v in verdicts)}, indent=2) + "\n")


def verdict_dict(scenario: str, v: Verdict) -> dict[str, Any]:
    """JSON-friendly form of a verdict."""
    def number(x: float | str) -> float | str | None:
        return x if isinstance(x, str) else (None if x != x else (str(x) if abs(x) == float("inf") else x))

    return {"scenario": scenario, "variant": v.variant, "criterion": v.criterion.text, "status": v.status,
            "figure": number(v.figure), "limit": number(v.limit), "line": v.line(scenario)}


def _figure(scenario: Scenario, settings: RunSettings, results: dict[str, RunResult], out_dir: Path) -> Path:
    path = out_dir / f"{scenario.name}.png"
    if scenario.report == "rig":
        from .report.rig import plot_rig

        return plot_rig(scenario, results, path)
    from .report.plots import plot_run

    return plot_run(scenario, results, path, {k: r.extra["truth"] for k, r in results.items()})
