"""What a sweep shows: a text summary per scenario and phase, and a figure per study.

"Holds the ±1 % band" is the metrics table's settling figure (:mod:`scenarios.report.metrics`):
a phase holds when ω2 enters the band ±1 % of max|y_d| and stays in it to the phase's end
(a finite ``settling_time``). A run that diverged or failed before a phase ended has no
figures for that phase and does not hold it.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from ..report.metrics import BAND
from ..report.plots import save_figure
from .studies import Study

_STATUS_MARK = {"diverged": "div", "failed": "fail"}
_NUMBER = re.compile(r"[-+]?\d[\d.]*(e[-+]?\d+)?")


def phases(rows: list[dict[str, Any]]) -> list[tuple[str, str]]:
    """(scenario, phase) pairs of the rows, in their order of appearance."""
    pairs: dict[tuple[str, str], None] = {}
    for r in rows:
        for col in r:
            if col.endswith(".settling_time"):
                pairs[(r["scenario"], col.rsplit(".", 1)[0])] = None
    return list(pairs)


def holds_band(row: dict[str, Any], phase: str) -> bool:
    """Whether the run's ``phase`` ends inside the ±1 % band, having stayed in it since entering."""
    t = row.get(f"{phase}.settling_time")
    return t is not None and math.isfinite(t)


def _finite(values: list[Any]) -> list[float]:
    return [v for v in values if v is not None and math.isfinite(v)]


def text(study: Study, rows: list[dict[str, Any]]) -> str:
    """A short summary: runs by status per scenario, and per (scenario, phase) the share of runs
    that hold the ±1 % band and the median RMS error over the phase's last window."""
    if not rows:
        return f"{study.name}: no runs finished yet"
    settings = sorted({(r["stop_time"], r["step"], r["ordering"]) for r in rows})
    lines = [f"{study.name}: {len(rows)} runs ("
             + "; ".join(f"stop time {t:g} s, step {h * 1e3:g} ms, {o}" for t, h, o in settings) + ")"]
    if study.varied():
        lines.append("varied: " + ", ".join(
            f"{k} on {len(v)} values {min(v):g}..{max(v):g}" for k, v in study.grid.items())
            + (", " if study.grid and study.samples else "")
            + ", ".join(f"{k} ~ {d}" for k, d in study.samples.items())
            + (f" ({study.n_samples} draws, seed {study.seed})" if study.samples else ""))
    header = ("scenario", "phase", "runs", "ok", "diverged", "failed", f"holds ±{BAND:.0%}", "median RMS [rad/s]")
    table = [header]
    by_scenario: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_scenario.setdefault(r["scenario"], []).append(r)
    for scenario, phase in phases(rows):
        rs = by_scenario[scenario]
        status = Counter(r["status"] for r in rs)
        held = sum(holds_band(r, phase) for r in rs)
        rms = _finite([r.get(f"{phase}.rms_error") for r in rs])
        table.append((scenario, phase, str(len(rs)), str(status["ok"]), str(status["diverged"]),
                      str(status["failed"]), f"{held} ({held / len(rs):.0%})",
                      f"{np.median(rms):.3g}" if rms else "-"))
    widths = [max(len(r[i]) for r in table) for i in range(len(header))]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in table]
    for scenario, rs in by_scenario.items():  # what stopped runs, by kind, with one example each
        stopped = [r for r in rs if r["status"] != "ok"]
        kinds = Counter((r["status"], _reason_kind(r["reason"])) for r in stopped)
        for (status, kind), n in kinds.most_common():
            where = [r for r in stopped if r["status"] == status and _reason_kind(r["reason"]) == kind]
            at = ", ".join(f"{k}={where[0][k]:g}" for k in study.varied() if where[0].get(k) is not None)
            lines.append(f"{scenario}: {n} {status}, e.g. {'at ' + at + ': ' if at else ''}{where[0]['reason']}")
    return "\n".join(lines)


def _reason_kind(reason: str | None) -> str:
    # the reason without its numbers: "diverged at t = 20.3 s" and "... 20.1 s" are one kind
    return _NUMBER.sub("#", reason or "-")


def figure(study: Study, rows: list[dict[str, Any]], path: Path) -> Path | None:
    """The study's figure: heat maps of the RMS error over a two-axis grid, otherwise the RMS
    error against each varied parameter; None when the study varies nothing."""
    if not rows or not study.varied():
        return None
    panels = list(study.panels) or phases(rows)
    if len(study.grid) == 2 and not study.samples:
        fig = _heatmaps(study, rows, panels)
    else:
        fig = _scatter(study, rows, panels)
    return save_figure(fig, path, dpi=80, tight=False)


def _rms_range(rows: list[dict[str, Any]], panels: list[tuple[str, str]]) -> tuple[float, float]:
    values = _finite([r.get(f"{ph}.rms_error") for sc, ph in panels for r in rows if r["scenario"] == sc])
    positive = [v for v in values if v > 0]
    if not positive:
        return 1e-6, 1.0
    lo = max(min(positive), 1e-12)  # an exact zero error is drawn at the floor
    return lo, max(max(positive), 10 * lo)


def _title(rows: list[dict[str, Any]], scenario: str, phase: str) -> str:
    rs = [r for r in rows if r["scenario"] == scenario]
    held = sum(holds_band(r, phase) for r in rs)
    return f"{scenario} · {phase} phase\nholds ±{BAND:.0%} in {held}/{len(rs)}"


def _heatmaps(study: Study, rows: list[dict[str, Any]], panels: list[tuple[str, str]]) -> Figure:
    (xname, xs), (yname, ys) = study.grid.items()
    lo, hi = _rms_range(rows, panels)
    norm = LogNorm(lo, hi)
    fig = Figure(figsize=(4.2 * len(panels) + 1.2, 4.0), layout="constrained")
    axes = fig.subplots(1, len(panels), squeeze=False)
    image = None
    for ax, (scenario, phase) in zip(axes[0], panels, strict=True):
        grid = np.full((len(ys), len(xs)), np.nan)
        marks = {}
        for r in rows:
            if r["scenario"] != scenario or r.get(xname) not in xs or r.get(yname) not in ys:
                continue
            i, j = ys.index(r[yname]), xs.index(r[xname])
            v = r.get(f"{phase}.rms_error")
            grid[i, j] = max(v, lo) if v is not None and math.isfinite(v) else np.nan
            if r["status"] != "ok" and not (v is not None and math.isfinite(v)):
                marks[(i, j)] = _STATUS_MARK[r["status"]]
            elif holds_band(r, phase):
                marks[(i, j)] = "✓"
        image = ax.imshow(grid, origin="lower", aspect="auto", norm=norm, cmap="viridis",
                          extent=_extent(xs, ys))
        for (i, j), m in marks.items():
            ax.text(xs[j], ys[i], m, ha="center", va="center", fontsize=7,
                    color="red" if m in _STATUS_MARK.values() else "white")
        ax.set_facecolor("0.85")  # cells without a value: diverged or failed (marked), or not run yet
        ax.set_xlabel(xname)
        ax.set_ylabel(yname)
        ax.set_title(_title(rows, scenario, phase), fontsize=9)
    fig.colorbar(image, ax=axes[0].tolist(), label="RMS error of ω2 over the phase's last 10 s [rad/s]")
    fig.suptitle(f"{study.name}: ✓ holds ±{BAND:.0%} at the phase's end; div diverged, fail an FMU refused",
                 fontsize=9)
    return fig


def _extent(xs: tuple[float, ...], ys: tuple[float, ...]) -> tuple[float, float, float, float]:
    # cells centred on the grid values
    dx = (xs[-1] - xs[0]) / (len(xs) - 1) if len(xs) > 1 else 1.0
    dy = (ys[-1] - ys[0]) / (len(ys) - 1) if len(ys) > 1 else 1.0
    return xs[0] - dx / 2, xs[-1] + dx / 2, ys[0] - dy / 2, ys[-1] + dy / 2


def _scatter(study: Study, rows: list[dict[str, Any]], panels: list[tuple[str, str]]) -> Figure:
    params = study.varied()[:4]
    scenarios = list(dict.fromkeys(sc for sc, _ in panels))
    fig = Figure(figsize=(3.2 * len(params) + 0.5, 2.8 * len(scenarios)), layout="constrained")
    axes = fig.subplots(len(scenarios), len(params), squeeze=False, sharey="row")
    for row_axes, scenario in zip(axes, scenarios, strict=True):
        rs = [r for r in rows if r["scenario"] == scenario]
        lo, hi = _rms_range(rs, [p for p in panels if p[0] == scenario])
        for ax, name in zip(row_axes, params, strict=True):
            for sc, phase in panels:
                if sc != scenario:
                    continue
                x = np.array([r[name] for r in rs], dtype=float)
                y = np.array([r.get(f"{phase}.rms_error") if r.get(f"{phase}.rms_error") is not None
                              else np.nan for r in rs], dtype=float)
                held = np.array([holds_band(r, phase) for r in rs])
                points = ax.scatter(x[~held], np.maximum(y[~held], lo), s=12, marker="o", alpha=0.8,
                                    label=f"{phase}")
                ax.scatter(x[held], np.maximum(y[held], lo), s=14, marker="s", alpha=0.8,
                           color=points.get_facecolor()[0], edgecolors="k", linewidths=0.5,
                           label=f"{phase} (holds ±{BAND:.0%})")
                bad = ~np.isfinite(y)
                if bad.any():
                    ax.scatter(x[bad], np.full(bad.sum(), hi), marker="x", color="red", s=16,
                               label=f"{phase}: diverged/failed")
            ax.set_yscale("log")
            ax.set_ylim(lo / 2, hi * 2)
            ax.set_xlabel(name)
            ax.grid(True, alpha=0.3)
        row_axes[0].set_ylabel(f"{scenario}\nRMS error [rad/s]")
        row_axes[0].legend(fontsize=6, loc="best")
    fig.suptitle(f"{study.name}: RMS error of ω2 over each phase's last 10 s, per run", fontsize=9)
    return fig
