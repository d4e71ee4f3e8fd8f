"""Acceptance criteria: what a scenario's runs must show, as data, and the verdict on a run.

A criterion is a line of text, declared with the scenario (``Scenario.criteria``), in a user's
scenario file, or given on the command line (``check --expect``)::

    [VARIANT:]PHASE.METRIC OP NUMBER                      ABC.rms_settled < 0.05
    [VARIANT:]PHASE.METRIC OP [FACTOR*][VARIANT:]PHASE.METRIC
                          tracking-4096:ABC.rms_settled <= 2*tracking-exact:ABC.rms_settled
    [VARIANT:]diverges | [VARIANT:]completes              diverges

with OP one of ``<``, ``<=``, ``>``, ``>=``, ``==``, METRIC one of
:data:`scenarios.report.metrics.METRIC_NAMES` and PHASE one of the scenario's phases. Without a
variant a criterion applies to every variant. Every run must complete (no divergence, no FMU
refusal) unless the scenario expects it to diverge.
"""

from __future__ import annotations

import math
import operator
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from .report.metrics import METRIC_NAMES, PhaseMetrics

OPERATORS: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le, ">=": operator.ge, "==": operator.eq, "<": operator.lt, ">": operator.gt}
OUTCOMES = ("completes", "diverges")
#: The unit of each metric, for the verdict's line.
UNITS = {"iae": "rad", "rms_error": "rad/s", "peak_to_peak": "rad/s", "max_abs_u": "V", "theta1_hat": "rad",
         "theta2_hat": "rad/s2", "settling_time": "s", "rms_settled": "rad/s", "saturated": "%",
         "recovery": "s", "floor": "rad/s"}
_METRIC = r"(?:(?P<{p}variant>[^\s:*<>=]+):)?(?P<{p}phase>[A-Za-z_][\w-]*)\.(?P<{p}metric>\w+)"
_FORM = re.compile(r"^\s*" + _METRIC.format(p="") + r"\s*(?P<op><=|>=|==|<|>)\s*(?P<rhs>\S.*?)\s*$")
_REF = re.compile(r"^(?:(?P<factor>[-+0-9.eE]+)\s*\*\s*)?" + _METRIC.format(p="r") + "$")
_OUTCOME = re.compile(r"^\s*(?:(?P<variant>[^\s:]+):)?(?P<outcome>completes|diverges)\s*$")


class CriterionError(ValueError):
    """A criterion that cannot be read, or that names what the scenario does not have."""


@dataclass(frozen=True)
class Metric:
    """``variant:phase.metric`` (variant None: the criterion's own)."""

    variant: str | None
    phase: str
    metric: str

    def text(self) -> str:
        return (f"{self.variant}:" if self.variant else "") + f"{self.phase}.{self.metric}"


@dataclass(frozen=True)
class Criterion:
    """One criterion: a metric against a number or another metric (times a factor), or an outcome."""

    text: str
    variant: str | None = None  # None: every variant
    outcome: str | None = None  # "completes" or "diverges"
    metric: Metric | None = None
    op: str = ""
    limit: float | None = None
    reference: Metric | None = None
    factor: float = 1.0


def parse(text: str, phases: Sequence[str], variants: Sequence[str]) -> Criterion:
    """The criterion ``text`` for a scenario with these phases and variants; CriterionError if it cannot be."""
    if (m := _OUTCOME.match(text)) is not None:
        variant = _variant(m["variant"], variants, text)
        return Criterion(text.strip(), variant, outcome=m["outcome"])
    m = _FORM.match(text)
    if m is None:
        raise CriterionError(f"'{text}' is not a criterion (PHASE.METRIC OP NUMBER, e.g. 'ABC.rms_settled < 0.05', "
                             f"or 'diverges')")
    metric = _metric(m["variant"], m["phase"], m["metric"], phases, variants, text)
    rhs = m["rhs"]
    try:
        limit = float(rhs)
    except ValueError:
        limit = None
    if limit is not None:
        if math.isnan(limit):
            raise CriterionError(f"'{text}': the limit is not a number")
        return Criterion(text.strip(), metric.variant, metric=metric, op=m["op"], limit=limit)
    r = _REF.match(rhs)
    if r is None:
        raise CriterionError(f"'{text}': '{rhs}' is neither a number nor [FACTOR*][VARIANT:]PHASE.METRIC")
    reference = _metric(r["rvariant"], r["rphase"], r["rmetric"], phases, variants, text)
    try:
        factor = float(r["factor"]) if r["factor"] else 1.0
    except ValueError:
        raise CriterionError(f"'{text}': the factor '{r['factor']}' is not a number") from None
    return Criterion(text.strip(), metric.variant, metric=metric, op=m["op"], reference=reference, factor=factor)


def _variant(name: str | None, variants: Sequence[str], text: str) -> str | None:
    if name is not None and name not in variants:
        have = ", ".join(v for v in variants if v) or "none: it has one unnamed variant"
        raise CriterionError(f"'{text}': no variant '{name}' (variants: {have})")
    return name


def _metric(variant: str | None, phase: str, metric: str, phases: Sequence[str], variants: Sequence[str],
            text: str) -> Metric:
    _variant(variant, variants, text)
    if phase not in phases:
        raise CriterionError(f"'{text}': no phase '{phase}' (phases: {', '.join(phases)})")
    if metric not in METRIC_NAMES:
        raise CriterionError(f"'{text}': no metric '{metric}' (metrics: {', '.join(METRIC_NAMES)})")
    return Metric(variant, phase, metric)


@dataclass(frozen=True)
class Verdict:
    """A criterion judged on one variant's run: the figure, the limit it was held to, and the outcome.

    ``passed`` is None when the criterion could not be judged because a variant it reads was not
    run (``--variant``); ``figure`` then says which.
    """

    criterion: Criterion
    variant: str
    figure: float | str
    limit: float | str
    passed: bool | None

    @property
    def status(self) -> str:
        """``PASS``, ``FAIL`` or ``SKIP``."""
        return "SKIP" if self.passed is None else ("PASS" if self.passed else "FAIL")

    def said(self) -> str:
        """The figure against the limit, with its unit."""
        c = self.criterion
        if c.outcome or self.passed is None:
            return f"{self.figure}"
        unit = UNITS.get(c.metric.metric, "") if c.metric else ""
        return f"{c.metric.text()} = {_number(self.figure)} {unit}, limit {c.op} {_number(self.limit)}".rstrip()

    def line(self, scenario: str) -> str:
        """``PASS  scenario[variant]: criterion: figure, limit``."""
        where = scenario + (f"[{self.variant}]" if self.variant else "")
        return f"{self.status}  {where}: {self.criterion.text}: {self.said()}"


def _number(value: float | str) -> str:
    if isinstance(value, str):
        return value
    return "inf" if value == math.inf else f"{value:.4g}"


Runs = Mapping[str, tuple[str | None, Sequence[PhaseMetrics]]]


def judge(criteria: Sequence[Criterion], runs: Runs) -> list[Verdict]:
    """Each criterion on each variant it applies to, of those that ran.

    ``runs`` maps a variant that ran to (why its run stopped early, or None; its metrics by
    phase). Every run must complete unless a criterion says ``diverges`` for it.
    """
    out: list[Verdict] = []
    expects = {v: "completes" for v in runs}
    for c in criteria:
        if c.outcome:
            for v in ([c.variant] if c.variant else runs):
                if v in runs:
                    expects[v] = c.outcome
    for variant, expected in expects.items():
        stopped = runs[variant][0]
        diverged = stopped is not None and stopped.startswith("diverged")
        passed = (stopped is None) if expected == "completes" else diverged
        text = next((c for c in criteria if c.outcome and c.variant in (None, variant)),
                    Criterion(expected, outcome=expected))
        out.append(Verdict(text, variant, stopped or "completed", expected, passed))
    for c in criteria:
        if c.outcome:
            continue
        for variant in ([c.variant] if c.variant else list(runs)):
            absent = [v for v in (c.metric.variant or variant, c.reference and (c.reference.variant or variant))
                      if v is not None and v not in runs]
            if absent:
                out.append(Verdict(c, variant, f"not judged: {', '.join(dict.fromkeys(absent))} did not run",
                                   "", None))
                continue
            figure = _value(c.metric, variant, runs)
            limit = c.limit if c.limit is not None else c.factor * _value(c.reference, variant, runs)
            passed = not (math.isnan(figure) or math.isnan(limit)) and OPERATORS[c.op](figure, limit)
            out.append(Verdict(c, variant, figure, limit, passed))
    return out


def _value(metric: Metric, variant: str, runs: Runs) -> float:
    _, metrics = runs[metric.variant or variant]
    found = next((m for m in metrics if m.phase == metric.phase), None)
    return math.nan if found is None else float(getattr(found, metric.metric))
