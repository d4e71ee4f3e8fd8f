"""The drive's physics that several FMUs share: its coefficients, the amplifier's limit, the backlash's dead zone,
the encoders' quantum.

The plant (:mod:`plant_fmu.law`) is the drive; the observer's model
(:mod:`observer_fmu.law`) and the sensors (:mod:`sensors_fmu.law`) describe the same
hardware, so they use these definitions rather than their own copies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fmu_common import rig, rules


@dataclass(frozen=True)
class DriveCoefficients:
    """The drive's physical coefficients, SI units (defaults: the rig of :mod:`fmu_common.rig`).

    The plant's parameters (:class:`plant_fmu.law.DriveParameters`) and the observer's model
    (:class:`observer_fmu.law.ObserverParameters`, where δ and α are nominal values) extend them.

    Attributes
    ----------
    J1, J2 : float
        Motor and load inertia [kg·m²].
    C : float
        Shaft stiffness [N·m/rad].
    delta : float
        Half of the backlash gap 2δ [rad].
    alpha : float
        Coulomb friction torque of the load [N·m].
    km : float
        Torque constant [N·m/A].
    ke : float
        Back-EMF constant [V·s/rad].
    R : float
        Armature resistance [Ω].
    ka : float
        Amplifier gain [V/V].
    u_max : float
        Amplifier output limit on the motor voltage u_r = ka·u_a [V].
    """

    J1: float = rig.J1
    J2: float = rig.J2
    C: float = rig.C
    delta: float = rig.DELTA
    alpha: float = rig.ALPHA
    km: float = rig.KM
    ke: float = rig.KE
    R: float = rig.R
    ka: float = rig.KA
    u_max: float = rig.U_R_MAX


#: The rules of the coefficients (for :func:`fmu_common.rules.problems` and the FMUs' ranges).
LIMITS: dict[str, rules.Range] = {
    **{n: rules.POSITIVE for n in ("J1", "J2", "C", "km", "ke", "R", "ka", "u_max")},
    **{n: rules.NON_NEGATIVE for n in ("delta", "alpha")},
}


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
