"""The rig scenario's bars and figure: the controllers on measured signals beside the exact-state runs.

    python -m scenarios bars [--stop-time T] [--engine master|libcosim] [--ordering gauss-seidel|jacobi]

runs the variants the bars need (``paper-4096``, ``tracking-4096``, ``tracking-exact``) and
prints them. The bars, at 4096 lines (:data:`BAR_CPR`), from the phases' metrics
(:mod:`scenarios.report.metrics`):

1. after the switch, the backstepping's peak-to-peak ω2 at constant speed (``paper``, the last
   ``WINDOW`` seconds of its phase) is no larger than the PID's (the last ``WINDOW`` seconds of
   the PID's phase, same run);
2. its RMS error on ``tracking`` (from ``SETTLE`` s after the hand-over to the end) is at most
   2× the same figure on the exact state;
3. fewer than 1 % of its samples (from ``SETTLE`` s after the hand-over) are saturated, on
   ``paper`` and on ``tracking``.

Under bar 1 it prints, for information (no bar), the floor the encoders set in each of bar 1's
windows (:func:`encoder_floor`): the p-p of the observer's speed-estimate error
``observer.omega2 − plant.omega2``, which both controllers pass on to ω2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..catalog import Scenario  # noqa: E402
from ..results import RunResult  # noqa: E402
from .metrics import WINDOW, PhaseMetrics, phase_metrics  # noqa: E402
from .plots import save_figure  # noqa: E402

BAR_CPR = 4096
#: The variants the bars read.
BAR_VARIANTS = (f"paper-{BAR_CPR}", f"tracking-{BAR_CPR}", "tracking-exact")
TRACKING_FACTOR = 2.0
SATURATED_PERCENT = 1.0


@dataclass(frozen=True)
class Bar:
    """One bar: what is compared, the figure, its limit and whether it holds."""

    name: str
    value: float
    limit: float
    holds: bool

    def line(self) -> str:
        """``name: value <= limit: holds``, for the command line."""
        verdict = "holds" if self.holds else "FAILS"
        return f"{self.name}: {self.value:.3g} (limit {self.limit:.3g}) {verdict}"


@dataclass(frozen=True)
class Floor:
    """The encoders' floor in one window of bar 1 (its last ``WINDOW`` s of ``phase``): informative, no bar.

    Attributes
    ----------
    phase : str
        The phase whose window it is (``"PID"`` or ``"ABC"``).
    error_pp : float
        Peak-to-peak of the observer's speed-estimate error ``observer.omega2 − plant.omega2`` [rad/s].
    omega2_pp : float
        Peak-to-peak of ``plant.omega2``, bar 1's figure for the phase [rad/s].
    """

    phase: str
    error_pp: float
    omega2_pp: float

    @property
    def ratio(self) -> float:
        """p-p(ω2) / p-p(error) [-]: about 1 when the controller passes the estimate's error on whole."""
        return self.omega2_pp / self.error_pp if self.error_pp > 0 else math.nan

    def line(self) -> str:
        """One line for the command line, under bar 1."""
        return (f"encoder floor, {self.phase} window: p-p of observer.omega2 - plant.omega2 "
                f"{self.error_pp:.3g} rad/s, p-p omega2 / floor {self.ratio:.3g} (informative)")


def encoder_floor(scenario: Scenario, t: np.ndarray, data: dict[str, np.ndarray]) -> list[Floor]:
    """The floor of bar 1's windows (the last ``WINDOW`` s of each phase) from a run of ``paper-CPR``.

    Parameters
    ----------
    scenario : Scenario
        The (shortened) rig scenario, for its phases.
    t : numpy.ndarray
        Sample times [s].
    data : dict of str to numpy.ndarray
        Recorded signals, with ``plant.omega2`` and ``observer.omega2`` [rad/s].

    Returns
    -------
    list of Floor
        One per phase; ``nan`` figures for a window the run did not reach.
    """
    out: list[Floor] = []
    for phase in scenario.phases:
        window = _window(t, phase)
        if t[-1] < phase.end - 1e-9 or window.sum() < 2:
            out.append(Floor(phase.label, math.nan, math.nan))
            continue
        w2 = data["plant.omega2"][window]
        out.append(Floor(phase.label, float(np.ptp(data["observer.omega2"][window] - w2)), float(np.ptp(w2))))
    return out


def bar_lines(found: list[Bar], floor: list[Floor]) -> list[str]:
    """The bars, one line each, with the encoders' floor (indented, informative) under bar 1."""
    lines = [b.line() for b in found]
    return lines[:1] + [f"  {f.line()}" for f in floor] + lines[1:]


def by_phase(metrics: list[tuple[str, PhaseMetrics]]) -> dict[str, dict[str, PhaseMetrics]]:
    """Metrics as ``[variant][phase]``."""
    out: dict[str, dict[str, PhaseMetrics]] = {}
    for variant, m in metrics:
        out.setdefault(variant, {})[m.phase] = m
    return out


def bars(metrics: list[tuple[str, PhaseMetrics]], cpr: int = BAR_CPR) -> list[Bar]:
    """The rig's bars from the metrics of (at least) ``paper-CPR``, ``tracking-CPR`` and ``tracking-exact``."""
    m = by_phase(metrics)
    paper, tracking, exact = m[f"paper-{cpr}"], m[f"tracking-{cpr}"], m["tracking-exact"]
    out = [
        Bar(f"paper-{cpr}: p-p of omega2 at constant speed, backstepping <= PID [rad/s]",
            paper["ABC"].peak_to_peak, paper["PID"].peak_to_peak,
            paper["ABC"].peak_to_peak <= paper["PID"].peak_to_peak),
        Bar(f"tracking-{cpr}: RMS error of the backstepping <= {TRACKING_FACTOR:g} x exact state [rad/s]",
            tracking["ABC"].rms_settled, TRACKING_FACTOR * exact["ABC"].rms_settled,
            tracking["ABC"].rms_settled <= TRACKING_FACTOR * exact["ABC"].rms_settled),
    ]
    for name, phase in ((f"paper-{cpr}", paper["ABC"]), (f"tracking-{cpr}", tracking["ABC"])):
        out.append(Bar(f"{name}: samples of the backstepping saturated [%]", phase.saturated, SATURATED_PERCENT,
                       phase.saturated < SATURATED_PERCENT))
    # a figure that is not a number (a run that stopped) holds no bar
    return [b if math.isfinite(b.value) else Bar(b.name, b.value, b.limit, False) for b in out]


def run_bars(stop_time: float | None = None, engine: str = "master", ordering: str = "gauss-seidel",
             step: float = 1e-3, overrides: dict[str, Any] | None = None,
             cpr: int = BAR_CPR) -> tuple[list[Bar], list[tuple[str, PhaseMetrics]], list[Floor]]:
    """Run the bars' variants of ``rig`` (shortened to ``stop_time``) in ``engine`` and return the bars.

    ``engine`` is ``"master"`` (with ``ordering``) or ``"libcosim"`` (its fixed-step algorithm,
    a Jacobi scheme). ``overrides`` apply to the variants that have their component. Returns the
    bars, the phases' metrics and the encoders' floor of bar 1 (:func:`encoder_floor`, ``paper-CPR``).
    """
    from ..catalog import SCENARIOS
    from ..interop.libcosim import DEFAULT_RECORD, run_libcosim
    from ..master import Master

    scenario = SCENARIOS["rig"]
    if stop_time is not None:
        scenario = scenario.shortened(stop_time)
    metrics: list[tuple[str, PhaseMetrics]] = []
    floor: list[Floor] = []
    for label in (f"paper-{cpr}", f"tracking-{cpr}", "tracking-exact"):
        one = scenario.variant(label)
        params = one.variant_parameters(label, one.applicable(overrides))
        if engine == "libcosim":
            observed = ("observer.omega2",) if "observer" in one.components else ()
            res = run_libcosim(one, step=step, parameters=params, record=(*DEFAULT_RECORD, *observed))
        elif engine == "master":
            res = Master(one.components, list(one.connections), params, ordering=ordering).run(
                one.stop_time, step, record=list(one.record))
        else:
            raise ValueError(f"unknown engine '{engine}' (master or libcosim)")
        metrics += [(label, phase_metrics(res.time, res.data, p)) for p in scenario.phases]
        if label == f"paper-{cpr}":
            floor = encoder_floor(scenario, res.time, res.data)
    return bars(metrics, cpr), metrics, floor


# ---------------------------------------------------------------------------------------- figure
_STYLE = {"exact": ("k", 1.2), "4096": ("tab:blue", 0.8), "1024": ("tab:orange", 0.8)}


def plot_rig(scenario: Scenario, results: dict[str, RunResult], path: Path) -> Path:
    """The rig's figure: per reference (columns), ω2 − y_d over the run and zoomed on each phase, and u_a."""
    refs = [r for r in ("paper", "tracking") if any(k.startswith(r + "-") for k in results)]
    fig, axes = plt.subplots(4, len(refs), figsize=(7 * len(refs), 12), squeeze=False)
    t_switch = scenario.phases[1].start if len(scenario.phases) > 1 else None
    for col, ref in enumerate(refs):
        runs = {k.split("-", 1)[1]: v for k, v in results.items() if k.startswith(ref + "-")}
        ax_all, ax_pid, ax_abc, ax_u = axes[:, col]
        for sensors, res in sorted(runs.items(), key=lambda kv: list(_STYLE).index(kv[0]) if kv[0] in _STYLE else 9):
            color, lw = _STYLE.get(sensors, (None, 0.8))
            label = "exact state" if sensors == "exact" else f"{sensors} lines"
            t, err = res.time, res.data["plant.omega2"] - res.data["ref.y_d"]
            if ref == "paper":  # constant speed: the error over its orders of magnitude
                ax_all.semilogy(t, np.maximum(np.abs(err), 1e-13), color=color, lw=lw, label=label)
            else:
                ax_all.plot(t, err, color=color, lw=lw, label=label)
            for ax, phase in ((ax_pid, scenario.phases[0]), (ax_abc, scenario.phases[-1])):
                window = _window(t, phase)
                deviation = err[window] - (np.mean(err[window]) if ref == "paper" else 0.0)
                ax.plot(t[window], deviation, color=color, lw=lw, label=label)
            ax_u.plot(t, res.data["switch.u"], color=color, lw=lw, label=label)
        ax_all.set_title(f"{ref}: load speed error {'|ω2 − y_d|' if ref == 'paper' else 'ω2 − y_d'}", fontsize=10)
        what = "ω2 about its mean (the p-p window)" if ref == "paper" else "ω2 − y_d"
        ax_pid.set_title(f"{ref}: the PID's last seconds (its Fig. 3 phase), {what}", fontsize=10)
        ax_abc.set_title(f"{ref}: the backstepping's last seconds, {what}", fontsize=10)
        ax_u.set_title(f"{ref}: applied command u_a", fontsize=10)
        for ax, unit in ((ax_all, "rad/s"), (ax_pid, "rad/s"), (ax_abc, "rad/s"), (ax_u, "V")):
            ax.set_ylabel(unit)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, loc="best")
            if t_switch is not None and ax in (ax_all, ax_u):
                ax.axvline(t_switch, color="red", ls="--", lw=0.8)
        if ref == "paper":
            lim = max(float(np.max(np.abs(_window_values(runs, scenario, i)))) for i in (0, -1))
            for ax in (ax_pid, ax_abc):
                ax.set_ylim(-1.1 * lim, 1.1 * lim)  # the same scale: the two phases compare at a glance
        ax_u.set_xlabel("time t [s]")
    fig.suptitle(f"{scenario.name}: the controllers on encoders through the observer, beside the exact state",
                 fontsize=11)
    return save_figure(fig, path)


def _window(t: np.ndarray, phase) -> np.ndarray:
    """The metrics' window: the last WINDOW seconds of the phase."""
    return (t >= phase.end - WINDOW - 1e-12) & (t <= phase.end + 1e-12)


def _window_values(runs: dict[str, RunResult], scenario: Scenario, index: int) -> np.ndarray:
    phase = scenario.phases[index]
    values = []
    for res in runs.values():
        window = _window(res.time, phase)
        e = res.data["plant.omega2"][window] - res.data["ref.y_d"][window]
        values.append(e - np.mean(e) if e.size else np.zeros(1))
    return np.concatenate(values) if values else np.zeros(1)
