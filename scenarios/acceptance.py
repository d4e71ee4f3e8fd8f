"""Scenarios judged against their criteria, for a user's CI: ``python -m scenarios check``.

    from scenarios import SCENARIOS, RunSettings, check
    result = check([(SCENARIOS["paper"], None)], RunSettings(stop_time=20.0), junit=Path("check.xml"))
    assert result.passed

Each scenario runs as :func:`~scenarios.run.run_scenario` runs it (its files, metrics and
figure in its folder); each criterion (:mod:`scenarios.criteria`) gives one verdict per variant.
The verdicts go to a JUnit XML file (one test suite per scenario, one test case per criterion
and variant; a failed criterion is a ``<failure>``, one that could not be judged a
``<skipped>``), which CI dashboards show, and to a JSON summary.
"""

from __future__ import annotations

import json
import time
import xml.etree.ElementTree as ET
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .catalog import Scenario
from .run import Report, RunSettings, run_scenario, verdict_dict


@dataclass
class CheckResult:
    """The reports of the scenarios checked, and how long each took [s]."""

    reports: list[Report]
    durations: list[float]

    @property
    def passed(self) -> bool:
        """Every criterion of every scenario holds (skipped ones do not fail)."""
        return all(r.passed for r in self.reports)

    def counts(self) -> Counter[str]:
        """Verdicts by status: ``PASS``, ``FAIL``, ``SKIP``."""
        counts = Counter({"PASS": 0, "FAIL": 0, "SKIP": 0})
        counts.update(v.status for r in self.reports for v in r.verdicts)
        return counts


def check(scenarios: Sequence[tuple[Scenario, str | None]], settings: RunSettings | None = None,
          out_root: Path | None = None, plot: bool = True, progress: bool | None = None,
          junit: Path | None = None, summary: Path | None = None) -> CheckResult:
    """Run each scenario and judge it; write the verdicts as JUnit XML and JSON where asked.

    Parameters
    ----------
    scenarios : sequence of (Scenario, source)
        The scenarios, each with where it comes from (a file, for the messages; None for the catalog's).
    settings : RunSettings, optional
        How every scenario runs (the host and ordering a user deploys with); its ``expect``
        criteria are added to each scenario's.
    out_root : Path, optional
        The folder of the scenarios' folders (default ``out/``); each is named as
        :meth:`RunSettings.folder` says.
    plot, progress : bool
        As for :func:`~scenarios.run.run_scenario`.
    junit, summary : Path, optional
        Where to write the JUnit XML and the JSON summary.

    Returns
    -------
    CheckResult
        ``passed`` is what the command's exit code says. A scenario or setting that cannot run
        raises :class:`~scenarios.validate.ScenarioError` before any scenario runs.
    """
    from .run import prepare

    settings = settings or RunSettings()
    for scenario, source in scenarios:  # every mistake is found before the first run
        prepare(scenario, settings, source)
    root = Path(out_root) if out_root is not None else Path("out")
    reports, durations = [], []
    for scenario, source in scenarios:
        started = time.perf_counter()
        reports.append(run_scenario(scenario, root / settings.folder(scenario), settings, plot=plot,
                                    progress=progress, source=source))
        durations.append(time.perf_counter() - started)
    result = CheckResult(reports, durations)
    if junit is not None:
        write_junit(result, Path(junit))
    if summary is not None:
        write_summary(result, settings, Path(summary))
    return result


def write_junit(result: CheckResult, path: Path) -> Path:
    """The verdicts as JUnit XML: a test suite per scenario, a test case per criterion and variant."""
    counts = result.counts()
    suites = ET.Element("testsuites", name="drive-fmus check", tests=str(sum(counts.values())),
                        failures=str(counts["FAIL"]), skipped=str(counts["SKIP"]),
                        time=f"{sum(result.durations):.3f}")
    for report, duration in zip(result.reports, result.durations, strict=True):
        name = report.scenario.name
        mine = Counter(v.status for v in report.verdicts)
        suite = ET.SubElement(suites, "testsuite", name=name, tests=str(len(report.verdicts)),
                              failures=str(mine["FAIL"]), skipped=str(mine["SKIP"]), errors="0",
                              time=f"{duration:.3f}")
        props = ET.SubElement(suite, "properties")
        for key, value in (("description", report.scenario.description), ("out_dir", str(report.out_dir)),
                           ("figure", str(report.figure or ""))):
            ET.SubElement(props, "property", name=key, value=value)
        for v in report.verdicts:
            case = ET.SubElement(suite, "testcase", classname=f"{name}.{v.variant}" if v.variant else name,
                                 name=v.criterion.text, time="0")
            if v.passed is None:
                ET.SubElement(case, "skipped", message=v.said())
            elif not v.passed:
                failure = ET.SubElement(case, "failure", message=v.said(), type="criterion")
                failure.text = v.line(name)
        ET.SubElement(suite, "system-out").text = "\n".join([report.table, *report.notes])
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(suites).write(path, encoding="utf-8", xml_declaration=True)
    return path


def write_summary(result: CheckResult, settings: RunSettings, path: Path) -> Path:
    """The verdicts as JSON: ``passed``, the counts, the settings and every verdict with its figure and limit."""
    data = {"passed": result.passed, "counts": dict(result.counts()), "settings": settings.as_dict(),
            "scenarios": [{"scenario": r.scenario.name, "passed": r.passed, "out_dir": str(r.out_dir),
                           "figure": str(r.figure) if r.figure else None, "seconds": round(d, 3),
                           "stopped": {k: res.stopped for k, res in r.results.items()},
                           "verdicts": [verdict_dict(r.scenario.name, v) for v in r.verdicts]}
                          for r, d in zip(result.reports, result.durations, strict=True)]}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=str) + "\n")
    return path
