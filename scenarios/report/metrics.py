"""Per-phase metrics of a closed-loop run, computed online as the recorded rows come.

The band of ``settling_time`` is ±BAND·max|y_d| over the phase; that of ``recovery``, at each
sample, ±BAND·max|y_d| of the phase up to that sample (so that it can be known as the run goes).

A :class:`PhaseAccumulator` takes the rows block by block (as the master hands them to its
recorder, :mod:`scenarios.recording`) and keeps only running sums, extremes and, for the
settling time, the samples still outside the band; so a run's metrics cost no memory that
grows with its length. :func:`metrics_of` feeds it whole arrays (a result from libcosim,
OMSimulator). ``tests/metrics_oracle.py`` computes the same figures from whole arrays with
numpy; the tests compare the two.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields

import numpy as np

from fmu_common import rig

from ..catalog import COMMAND, ESTIMATES, OBSERVED_SPEED, REFERENCE, SPEED, Phase

#: Window at the end of each phase for the steady-state figures [s] (clipped at the phase's start).
WINDOW = 10.0
#: Width of the settling band, relative to the largest |y_d| of the phase.
BAND = 0.01
#: What a phase's controller is given before its figures after the hand-over count [s].
SETTLE = 1.0
_EDGE = 1e-12  # s: a sample this close to a phase's edge is in the phase

#: The signals the metrics read (the catalog's): speed and reference are needed; a figure whose
#: other signal the scenario does not have (``max_abs_u`` and ``saturated`` the command,
#: ``theta*_hat`` the estimates, ``floor`` the observer's speed) is ``nan``.
READ = (SPEED, REFERENCE, COMMAND, *ESTIMATES, OBSERVED_SPEED)


@dataclass(frozen=True)
class PhaseMetrics:
    """Figures of one phase; ``nan`` when undefined (e.g. the run stopped earlier)."""

    phase: str
    iae: float  # ∫|ω2 − y_d| dt over the phase [rad]
    rms_error: float  # RMS of ω2 − y_d over the last WINDOW s [rad/s]
    peak_to_peak: float  # of ω2 over the last WINDOW s [rad/s]
    max_abs_u: float  # max |u_a| over the phase [V]
    theta1_hat: float  # at the end of the phase [rad]
    theta2_hat: float  # at the end of the phase [rad/s²]
    settling_time: float  # after the phase start, into ±BAND·max|y_d| for the rest of the phase [s]
    rms_settled: float  # RMS of ω2 − y_d from SETTLE s after the phase start to its end [rad/s]
    saturated: float  # share of the samples from SETTLE s after the start with |u_a| at the limit [%]
    recovery: float = math.nan  # the longest excursion out of the band from SETTLE s on (inf: not back) [s]
    floor: float = math.nan  # p-p of observer.omega2 − plant.omega2 over the last WINDOW s, with an observer [rad/s]


#: The metrics' names, as in a criterion (``ABC.rms_settled``) and a sweep's columns.
METRIC_NAMES = tuple(f.name for f in fields(PhaseMetrics) if f.name != "phase")
UNDEFINED = {name: math.nan for name in METRIC_NAMES}


class PhaseAccumulator:
    """The metrics of one phase, from blocks of rows ``(times, rows)`` whose columns are ``names``."""

    def __init__(self, phase: Phase, names: Sequence[str], u_limit: float = rig.U_A_MAX) -> None:
        self.phase, self.u_limit = phase, u_limit
        column = {n: i for i, n in enumerate(names)}
        self.usable = SPEED in column and REFERENCE in column
        if not self.usable:
            return
        self._speed, self._reference, self._command = column[SPEED], column[REFERENCE], column.get(COMMAND)
        self._estimates = [column.get(n) for n in ESTIMATES]
        self._observed = column.get(OBSERVED_SPEED)
        self.window_start = max(phase.start, phase.end - WINDOW) - _EDGE
        self.settle_start = phase.start + min(SETTLE, 0.5 * (phase.end - phase.start)) - _EDGE
        self.count = 0
        self.last: tuple[float, float] | None = None  # (t, |e|) of the last sample in the phase, for the trapezoid
        self.iae = 0.0
        self.window_sq, self.window_n = 0.0, 0
        self.w2_lo, self.w2_hi = math.inf, -math.inf
        self.floor_lo, self.floor_hi = math.inf, -math.inf
        self.max_u = 0.0 if self._command is not None else math.nan
        self.theta = (math.nan, math.nan)
        self.settled_sq, self.settled_n, self.saturated_n = 0.0, 0, 0
        self.max_yd = 0.0
        # The samples outside the band that may still be the last one outside (their |e| decreasing),
        # with the time of the sample after each (inf: none yet): the settling time is read off it.
        self.outside_e, self.outside_next = array("d"), array("d")
        self.recovery, self.open_since = 0.0, None  # the longest excursion so far; the start of one still out

    def add(self, times: np.ndarray, rows: np.ndarray) -> None:
        if not self.usable:
            return
        p = self.phase
        inside = (times >= p.start - _EDGE) & (times <= p.end + _EDGE)
        if not inside.any():
            return
        t = times[inside]
        w2, yd = rows[inside, self._speed], rows[inside, self._reference]
        e = np.abs(w2 - yd)
        self.count += len(t)
        if self.last is not None:  # the trapezoid across the blocks' boundary
            t_all, e_all = np.concatenate([[self.last[0]], t]), np.concatenate([[self.last[1]], e])
        else:
            t_all, e_all = t, e
        if len(t_all) > 1:
            self.iae += float(np.trapezoid(e_all, t_all))
        self.last = (float(t[-1]), float(e[-1]))
        last = t >= self.window_start
        if last.any():
            self.window_sq += float(np.sum(e[last] ** 2))
            self.window_n += int(last.sum())
            self.w2_lo, self.w2_hi = min(self.w2_lo, float(w2[last].min())), max(self.w2_hi, float(w2[last].max()))
            if self._observed is not None:
                d = rows[inside, self._observed][last] - w2[last]
                self.floor_lo, self.floor_hi = min(self.floor_lo, float(d.min())), max(self.floor_hi, float(d.max()))
        last_row = np.nonzero(inside)[0][-1]
        self.theta = tuple(math.nan if c is None else float(rows[last_row, c]) for c in self._estimates)
        settled = t >= self.settle_start
        if self._command is not None:
            u = np.abs(rows[inside, self._command])
            self.max_u = max(self.max_u, float(np.max(u)))
            self.saturated_n += int(np.sum(u[settled] >= self.u_limit * (1.0 - 1e-12)))
        if settled.any():
            self.settled_sq += float(np.sum(e[settled] ** 2))
            self.settled_n += int(settled.sum())
        running = np.maximum.accumulate(np.maximum(np.abs(yd), self.max_yd))  # the largest |y_d| up to each
        self.max_yd = float(running[-1])
        self._track_outside(t, e)
        if settled.any():
            self._track_excursions(t[settled], e[settled], BAND * np.maximum(running[settled], 1e-12))

    def _track_outside(self, t: np.ndarray, e: np.ndarray) -> None:
        # Only a sample above the band of the largest |y_d| so far can be above the final band;
        # a later sample with a larger |e| makes the earlier ones irrelevant (a monotone stack).
        values, nexts = self.outside_e, self.outside_next
        if nexts and nexts[-1] == math.inf:  # the last block's last sample: its successor is this block's first
            nexts[-1] = float(t[0])
        band = BAND * max(self.max_yd, 1e-12)
        for i in np.nonzero(e > band)[0]:
            v = float(e[i])
            while values and values[-1] <= v:
                values.pop()
                nexts.pop()
            values.append(v)
            nexts.append(float(t[i + 1]) if i + 1 < len(t) else math.inf)
        while values and values[-1] <= band:
            values.pop()
            nexts.pop()

    def _track_excursions(self, t: np.ndarray, e: np.ndarray, band: np.ndarray) -> None:
        # Runs of samples out of the band (each sample against the band of the largest |y_d| of the
        # phase up to it): (start, the first sample back in or inf, kept only while open).
        out = e > band
        i, n = 0, len(t)
        if self.open_since is not None:  # a run still out at the end of the last block
            back = np.nonzero(~out)[0]
            if not len(back):
                return
            self.recovery = max(self.recovery, float(t[back[0]]) - self.open_since)
            self.open_since, i = None, int(back[0])
        while i < n:
            ahead = np.nonzero(out[i:])[0]
            if not len(ahead):
                return
            first = i + int(ahead[0])
            back = np.nonzero(~out[first:])[0]
            if not len(back):
                self.open_since = float(t[first])
                return
            stop = first + int(back[0])
            self.recovery = max(self.recovery, float(t[stop] - t[first]))
            i = stop

    def result(self, t_end: float) -> PhaseMetrics:
        """The metrics, for a run whose last sample is at ``t_end``."""
        p = self.phase
        if not self.usable or self.count < 2 or t_end < p.end - _EDGE:
            return PhaseMetrics(p.label, **UNDEFINED)
        band = BAND * max(self.max_yd, 1e-12)
        values, nexts = list(self.outside_e), list(self.outside_next)
        while values and values[-1] <= band:
            values.pop()
            nexts.pop()
        settle = 0.0 if not values else (math.inf if nexts[-1] == math.inf else nexts[-1] - p.start)
        floor = self.floor_hi - self.floor_lo if self._observed is not None and self.window_n else math.nan
        recovery = math.inf if self.open_since is not None else self.recovery
        return PhaseMetrics(
            phase=p.label, iae=self.iae, rms_error=math.sqrt(self.window_sq / self.window_n),
            peak_to_peak=self.w2_hi - self.w2_lo, max_abs_u=self.max_u, theta1_hat=self.theta[0],
            theta2_hat=self.theta[1], settling_time=settle, rms_settled=math.sqrt(self.settled_sq / self.settled_n),
            saturated=100.0 * self.saturated_n / self.settled_n if self._command is not None else math.nan,
            recovery=recovery, floor=floor)


class Metrics:
    """The accumulators of a run's phases: feed them blocks, read the metrics at the end."""

    def __init__(self, phases: Sequence[Phase], names: Sequence[str], u_limit: float = rig.U_A_MAX) -> None:
        self.phases = [PhaseAccumulator(p, names, u_limit) for p in phases]
        self.t_end = -math.inf

    def add(self, times: np.ndarray, rows: np.ndarray) -> None:
        if len(times) == 0:
            return
        for acc in self.phases:
            acc.add(times, rows)
        self.t_end = float(times[-1])

    def result(self) -> list[PhaseMetrics]:
        return [acc.result(self.t_end) for acc in self.phases]


def metrics_of(time: np.ndarray, data: dict[str, np.ndarray], phases: Sequence[Phase],
               u_limit: float = rig.U_A_MAX) -> list[PhaseMetrics]:
    """The metrics of recorded signals ``data`` sampled at ``time`` (whole arrays), per phase."""
    names = list(data)
    metrics = Metrics(phases, names, u_limit)
    if len(time):
        metrics.add(np.asarray(time), np.column_stack([data[n] for n in names]))
    return metrics.result()


HEADER = ("variant", "phase", "IAE [rad]", "RMS err [rad/s]", "p-p w2 [rad/s]", "max|u| [V]",
          "theta1_hat [rad]", "theta2_hat [rad/s2]", "t_1% [s]", "RMS from 1 s [rad/s]", "saturated [%]",
          "recovery [s]", "floor [rad/s]")
#: The metric of each column after the first two (what ``--expect`` names).
COLUMNS = METRIC_NAMES


def _cell(value: float, digits: int) -> str:
    if math.isnan(value):
        return "-"
    return "never" if value == math.inf else f"{value:.{digits}g}"


def format_table(rows: list[tuple[str, PhaseMetrics]]) -> str:
    """A plain-text table of metrics, one line per (variant, phase); the header names the metrics' units.

    The second header line gives each column's name in a criterion (``ABC.rms_settled < 0.05``).
    """
    lines = [HEADER, ("", "", *COLUMNS)]
    digits = {"iae": 4, "theta1_hat": 4, "theta2_hat": 4}
    for variant, m in rows:
        lines.append((variant or "-", m.phase, *(_cell(getattr(m, c), digits.get(c, 3)) for c in COLUMNS)))
    widths = [max(len(r[i]) for r in lines) for i in range(len(HEADER))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in lines)


def as_dict(m: PhaseMetrics) -> dict:
    """JSON-friendly form."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(m).items()}
