"""The rig scenario's report: the encoders' floor under its first bar, and its figure.

The rig's bars are its criteria (:data:`scenarios.catalog.RIG_BARS`), judged as every
scenario's are (``python -m scenarios check rig``; ``bars`` runs only the variants they read).
Under bar 1 the report prints, for information, the floor the encoders set in each of bar 1's
windows (the last ``WINDOW`` s of each phase of ``paper-4096``): the metric ``floor``, the p-p
of the observer's speed-estimate error ``observer.omega2 − plant.omega2``, which both
controllers pass on to ω2.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..catalog import BAR_CPR, COMMAND, REFERENCE, RIG_LINES, SPEED, Phase, Scenario
from ..results import RunResult
from .metrics import WINDOW, PhaseMetrics
from .plots import save_figure


def floor_lines(metrics: dict[str, dict[str, PhaseMetrics]], cpr: int = BAR_CPR) -> list[str]:
    """The encoders' floor of bar 1's windows, from the metrics ``[variant][phase]`` of ``paper-CPR``.

    Informative, no criterion: p-p(ω2) / floor is about 1 when a controller passes the
    estimate's error on whole. Empty when ``paper-CPR`` did not run.
    """
    lines = []
    for phase, m in metrics.get(f"paper-{cpr}", {}).items():
        ratio = m.peak_to_peak / m.floor if m.floor > 0 else math.nan
        lines.append(f"encoder floor, paper-{cpr} {phase} window: p-p of observer.omega2 - plant.omega2 "
                     f"{m.floor:.3g} rad/s, p-p omega2 / floor {ratio:.3g} (informative)")
    return lines


# ---------------------------------------------------------------------------------------- figure
_STYLE = {"exact": ("k", 1.2), **{str(n): (c, 0.8) for n, c in zip(RIG_LINES, ("tab:blue", "tab:orange"), strict=True)}}


def plot_rig(scenario: Scenario, results: dict[str, RunResult], path: Path) -> Path:
    """The rig's figure: per reference (columns), ω2 − y_d over the run and zoomed on each phase, and u_a."""
    refs = [r for r in ("paper", "tracking") if any(k.startswith(r + "-") for k in results)]
    fig = Figure(figsize=(7 * len(refs), 12))
    axes = fig.subplots(4, len(refs), squeeze=False)
    t_switch = scenario.phases[1].start if len(scenario.phases) > 1 else None
    for col, ref in enumerate(refs):
        runs = {k.split("-", 1)[1]: v for k, v in results.items() if k.startswith(ref + "-")}
        ax_all, ax_pid, ax_abc, ax_u = axes[:, col]
        for sensors, res in sorted(runs.items(), key=lambda kv: list(_STYLE).index(kv[0]) if kv[0] in _STYLE else 9):
            color, lw = _STYLE.get(sensors, (None, 0.8))
            label = "exact state" if sensors == "exact" else f"{sensors} lines"
            t, err = res.time, res.data[SPEED] - res.data[REFERENCE]
            if ref == "paper":  # constant speed: the error over its orders of magnitude
                ax_all.semilogy(t, np.maximum(np.abs(err), 1e-13), color=color, lw=lw, label=label)
            else:
                ax_all.plot(t, err, color=color, lw=lw, label=label)
            for ax, phase in ((ax_pid, scenario.phases[0]), (ax_abc, scenario.phases[-1])):
                window = _window(t, phase)
                deviation = err[window] - (np.mean(err[window]) if ref == "paper" else 0.0)
                ax.plot(t[window], deviation, color=color, lw=lw, label=label)
            ax_u.plot(t, res.data[COMMAND], color=color, lw=lw, label=label)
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


def _window(t: np.ndarray, phase: Phase) -> np.ndarray:
    """The metrics' window: the last WINDOW seconds of the phase, clipped at its start."""
    return (t >= max(phase.start, phase.end - WINDOW) - 1e-12) & (t <= phase.end + 1e-12)


def _window_values(runs: dict[str, RunResult], scenario: Scenario, index: int) -> np.ndarray:
    phase = scenario.phases[index]
    values = []
    for res in runs.values():
        window = _window(res.time, phase)
        e = res.data[SPEED][window] - res.data[REFERENCE][window]
        values.append(e - np.mean(e) if e.size else np.zeros(1))
    return np.concatenate(values) if values else np.zeros(1)
