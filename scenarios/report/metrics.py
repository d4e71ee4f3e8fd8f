"""Per-phase metrics of a closed-loop run."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from fmu_common import rig

from ..catalog import Phase

#: Window at the end of each phase for the steady-state figures [s].
WINDOW = 10.0
#: Width of the settling band, relative to the largest |y_d| of the phase.
BAND = 0.01
#: What a phase's controller is given before its figures after the hand-over count [s].
SETTLE = 1.0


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


def phase_metrics(t: np.ndarray, data: dict[str, np.ndarray], phase: Phase,
                  u_limit: float = rig.U_A_MAX) -> PhaseMetrics:
    """Metrics of ``phase`` from recorded signals ``data`` sampled at ``t``; ``u_limit`` [V] is saturation."""
    nan = math.nan
    inside = (t >= phase.start - 1e-12) & (t <= phase.end + 1e-12)
    if inside.sum() < 2 or t[-1] < phase.end - 1e-9:
        return PhaseMetrics(phase.label, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    tp = t[inside]
    e = data["plant.omega2"][inside] - data["ref.y_d"][inside]
    w2 = data["plant.omega2"][inside]
    last = tp >= phase.end - WINDOW - 1e-12
    settled = tp >= phase.start + min(SETTLE, 0.5 * (phase.end - phase.start)) - 1e-12
    u = data["switch.u"][inside]
    band = BAND * max(float(np.max(np.abs(data["ref.y_d"][inside]))), 1e-12)
    outside = np.nonzero(np.abs(e) > band)[0]
    if outside.size == 0:
        settle = 0.0
    elif outside[-1] == len(e) - 1:
        settle = math.inf
    else:
        settle = float(tp[outside[-1] + 1] - phase.start)
    return PhaseMetrics(
        phase=phase.label,
        iae=float(np.trapezoid(np.abs(e), tp)),
        rms_error=float(np.sqrt(np.mean(e[last] ** 2))),
        peak_to_peak=float(np.ptp(w2[last])),
        max_abs_u=float(np.max(np.abs(u))),
        theta1_hat=float(data["abc.theta1_hat"][inside][-1]),
        theta2_hat=float(data["abc.theta2_hat"][inside][-1]),
        settling_time=settle,
        rms_settled=float(np.sqrt(np.mean(e[settled] ** 2))),
        saturated=100.0 * float(np.mean(np.abs(u[settled]) >= u_limit * (1.0 - 1e-12))),
    )


HEADER = ("variant", "phase", "IAE [rad]", "RMS err [rad/s]", "p-p w2 [rad/s]", "max|u| [V]",
          "theta1_hat [rad]", "theta2_hat [rad/s2]", "t_1% [s]", "RMS from 1 s [rad/s]", "saturated [%]")


def format_table(rows: list[tuple[str, PhaseMetrics]]) -> str:
    """A plain-text table of metrics, one line per (variant, phase)."""
    lines = [HEADER]
    for variant, m in rows:
        lines.append((variant or "-", m.phase, f"{m.iae:.4g}", f"{m.rms_error:.3g}", f"{m.peak_to_peak:.3g}",
                      f"{m.max_abs_u:.3g}", f"{m.theta1_hat:.4g}", f"{m.theta2_hat:.4g}",
                      "never" if m.settling_time == math.inf else f"{m.settling_time:.3g}",
                      f"{m.rms_settled:.3g}", f"{m.saturated:.3g}"))
    widths = [max(len(r[i]) for r in lines) for i in range(len(HEADER))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in lines)


def as_dict(m: PhaseMetrics) -> dict:
    """JSON-friendly form."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(m).items()}
