"""The per-phase metrics from whole arrays, with numpy: an oracle for scenarios.report.metrics.

The project computes its metrics online, block by block (:class:`~scenarios.report.metrics.
PhaseAccumulator`); this is the same definition written on whole arrays, as it was before.
"""

from __future__ import annotations

import math

import numpy as np

from fmu_common import rig
from scenarios.catalog import Phase
from scenarios.report.metrics import BAND, SETTLE, WINDOW, PhaseMetrics


def phase_metrics(t: np.ndarray, data: dict[str, np.ndarray], phase: Phase,
                  u_limit: float = rig.U_A_MAX) -> PhaseMetrics:
    """Metrics of ``phase`` from recorded signals ``data`` sampled at ``t``; ``u_limit`` [V] is saturation."""
    nan = math.nan
    inside = (t >= phase.start - 1e-12) & (t <= phase.end + 1e-12)
    if inside.sum() < 2 or t[-1] < phase.end - 1e-9:
        return PhaseMetrics(phase.label, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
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
    running = BAND * np.maximum(np.maximum.accumulate(np.abs(data["ref.y_d"][inside])), 1e-12)
    recovery, start = 0.0, None
    for k in np.nonzero(settled)[0]:
        if abs(e[k]) > running[k]:
            start = tp[k] if start is None else start
        elif start is not None:
            recovery, start = max(recovery, tp[k] - start), None
    recovery = math.inf if start is not None else float(recovery)
    floor = nan
    if "observer.omega2" in data:
        floor = float(np.ptp(data["observer.omega2"][inside][last] - w2[last]))
    return PhaseMetrics(
        phase=phase.label, floor=floor, recovery=recovery,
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
