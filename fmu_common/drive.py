"""The drive's physics that several FMUs share: the amplifier's limit, the backlash's dead zone, the encoders' quantum.

The plant (:mod:`plant_fmu.law`) is the drive; the observer's model
(:mod:`observer_fmu.law`) and the sensors (:mod:`sensors_fmu.law`) describe the same
hardware, so they use these functions rather than their own copies.
"""

from __future__ import annotations

import math


def amplifier_output(u_a: float, ka: float, u_max: float) -> float:
    """The amplifier's output, the motor voltage u_r = ka·u_a limited to ±u_max [V]."""
    return min(max(ka * u_a, -u_max), u_max)


def dead_zone(x2: float, delta: float) -> float:
    """The twist beyond the backlash gap, x2 − clip(x2, −δ, δ) [rad] (eq. 2: the shaft torque is C times this)."""
    if x2 > delta:
        return x2 - delta
    if x2 < -delta:
        return x2 + delta
    return 0.0


def encoder_quantum(cpr: int) -> float:
    """Angle of one quadrature count of an encoder of ``cpr`` lines, Δ = 2π/(4·cpr) [rad]."""
    return 2.0 * math.pi / (4 * cpr)
