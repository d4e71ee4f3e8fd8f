"""Figures of a scenario run (matplotlib's object API: no pyplot, no backend, no screen needed)."""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

from ..catalog import COMMAND, ESTIMATES, LOAD_POSITION, MOTOR_SPEED, REFERENCE, SPEED, Scenario
from ..results import RunResult

PANELS = (
    (MOTOR_SPEED, "motor speed ω1 [rad/s]", "Motor speed (paper Fig. 3c)"),
    (LOAD_POSITION, "load position q2 [rad]", "Load position (paper Fig. 3d)"),
    (SPEED, "load speed ω2 [rad/s]", "Load speed and reference"),
    (COMMAND, "command u_a [V]", "Applied command"),
    (ESTIMATES[0], "θ̂1 [rad]", "Backlash estimate θ̂1 (true: δ)"),
    (ESTIMATES[1], "θ̂2 [rad/s²]", "Friction estimate θ̂2 (true: α/J2)"),
)
#: The signals each kind of report draws (``Scenario.report``): what a run keeps for its figure.
PLOTTED: dict[str, tuple[str, ...]] = {
    "": (*(signal for signal, _, _ in PANELS), REFERENCE),
    "rig": (SPEED, REFERENCE, COMMAND),
}


def save_figure(fig: Figure, path: Path, dpi: int = 110, tight: bool = True) -> Path:
    """Write ``fig`` to ``path`` (its folder made) and return ``path``."""
    if tight:
        fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


def plot_run(scenario: Scenario, results: dict[str, RunResult], path: Path,
             truths: dict[str, tuple[float, float]] | None = None) -> Path:
    """Save the scenario's figure to ``path``: one panel per signal, one line per variant.

    A panel whose signal the scenario does not have (a user's wiring) says so.
    """
    fig = Figure(figsize=(13, 10))
    axes = fig.subplots(3, 2, sharex=True)
    switch_times = {p.start for p in scenario.phases[1:]}
    for ax, (signal, ylabel, title) in zip(axes.flat, PANELS, strict=True):
        for label, res in results.items():
            if signal not in res.data:
                continue
            name = label or scenario.name
            ax.plot(res.time, res.data[signal], lw=1.0, label=name)
            if signal == SPEED and REFERENCE in res.data:
                ax.plot(res.time, res.data[REFERENCE], "k--", lw=0.8, label=f"y_d ({name})" if label else "y_d")
            if truths and signal in ESTIMATES:
                value = truths[label][ESTIMATES.index(signal)]
                ax.axhline(value, color=ax.lines[-1].get_color(), ls=":", lw=0.8, label=f"true ({name})")
        if not ax.lines:
            ax.text(0.5, 0.5, f"{signal}: not in this scenario", ha="center", va="center", transform=ax.transAxes)
        for ts in switch_times:
            ax.axvline(ts, color="red", ls="--", lw=0.9, label=f"switch at {ts:g} s")
        ax.set_title(title, fontsize=10)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]")
    stopped = [f"{k or scenario.name}: {r.stopped}" for k, r in results.items() if r.stopped]
    fig.suptitle(f"{scenario.name}: {scenario.description}" + ("\n" + "; ".join(stopped) if stopped else ""),
                 fontsize=10)
    return save_figure(fig, path)
