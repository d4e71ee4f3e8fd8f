"""Physics of the two-mass DC drive with an elastic, backlashed shaft and load friction.

Plain functions, testable without FMI (paper eqs. 1-9). State vector
``y = [q1, omega1, q2, omega2]``: motor angle [rad], motor speed [rad/s], load
angle [rad], load speed [rad/s]. Equations::

    J1*dω1/dt = Mm - Ts                Mm = km*Ir,  Ir = (u_r - ke*ω1)/R
    J2*dω2/dt = Ts - Mf - M_load       u_r = clip(ka*u_a, -u_max, u_max)

The shaft torque ``Ts`` acts on the twist ``x2 = q1 - q2``; the friction torque
``Mf`` on the load speed ``ω2``. Each has a non-smooth default (dead zone of
eq. 2, Coulomb friction of eq. 3 with a real stick phase) and the paper's
smooth form (eqs. 7 and 8).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from fmu_common import drive, rig, rules
from fmu_common.drive import DriveCoefficients, amplifier_output, dead_zone

DEAD_ZONE, SMOOTH_SHAFT = 1, 2
COULOMB, SMOOTH_FRICTION = 1, 2


@dataclass(frozen=True)
class DriveParameters(DriveCoefficients):
    """Physical parameters of the drive: its coefficients, damping, and the models of its nonlinearities.

    The coefficients J1, J2, C, delta, alpha, km, ke, R, ka and u_max are those of
    :class:`~fmu_common.drive.DriveCoefficients` (defaults: the rig of :mod:`fmu_common.rig`).

    Attributes
    ----------
    d_shaft : float
        Viscous shaft damping, acting only in contact [N·m·s/rad].
    d_load : float
        Viscous load friction [N·m·s/rad].
    a : float
        Smoothing of the dead zone, eq. (7) [1/rad].
    b : float
        Smoothing of the Coulomb friction, eq. (8) [s/rad].
    shaft_model : int
        ``DEAD_ZONE`` (eq. 2, default) or ``SMOOTH_SHAFT`` (eq. 7).
    friction_model : int
        ``COULOMB`` (eq. 3 with stiction, default) or ``SMOOTH_FRICTION`` (eq. 8).
    """

    d_shaft: float = 0.0
    d_load: float = 0.0
    a: float = rig.SMOOTH_A
    b: float = rig.SMOOTH_B
    shaft_model: int = DEAD_ZONE
    friction_model: int = COULOMB

    @property
    def affine(self) -> bool:
        """True when both nonlinearities are the piecewise-affine defaults."""
        return self.shaft_model == DEAD_ZONE and self.friction_model == COULOMB


#: The rules of each parameter (checked by :func:`parameter_problems` and, in the FMU, at every set).
LIMITS: dict[str, rules.Range | frozenset[int]] = {
    **drive.LIMITS,
    **{n: rules.POSITIVE for n in ("a", "b")},
    **{n: rules.NON_NEGATIVE for n in ("d_shaft", "d_load")},
    "shaft_model": frozenset({DEAD_ZONE, SMOOTH_SHAFT}),
    "friction_model": frozenset({COULOMB, SMOOTH_FRICTION}),
}
#: The smooth dead zone C·[x2 − δ·tanh(a·x2)] has slope C·(1 − a·δ) at x2 = 0: with a·δ >= 1 the
#: "spring" pushes the twist away from zero (three equilibria instead of a gap).
CONSTRAINTS = (
    rules.Constraint(("shaft_model", "a", "delta"), "a*delta < 1 with the smooth shaft",
                     lambda p: p.shaft_model != SMOOTH_SHAFT or p.a * p.delta < 1.0),
)


def parameter_problems(p: DriveParameters) -> list[str]:
    """Return one message per non-physical parameter of ``p`` (empty if all are valid)."""
    return rules.problems(p, LIMITS, CONSTRAINTS)


def motor_voltage(u_a: float, p: DriveParameters) -> float:
    """Armature voltage u_r = ka·u_a limited to ±u_max [V]."""
    return amplifier_output(u_a, p.ka, p.u_max)


def armature_current(u_a: float, omega1: float, p: DriveParameters) -> float:
    """Static armature current Ir = (u_r − ke·ω1)/R [A] (eq. 1: inductance neglected)."""
    return (motor_voltage(u_a, p) - p.ke * omega1) / p.R


def shaft_torque(x2: float, x3: float, p: DriveParameters) -> float:
    """Torque transmitted by the shaft [N·m] at twist x2 [rad] and twist rate x3 [rad/s].

    Dead zone (eq. 2): ``C·(x2 − δ·sign(x2))`` outside the gap, 0 inside. The
    optional damping ``d_shaft·x3`` acts only in contact and the torque is
    clamped at zero so that the shaft never pulls the masses together (the
    impact pitfall of Modelica's ElastoBacklash). Smooth (eq. 7):
    ``C·[x2 − δ·tanh(a·x2)] + d_shaft·x3``.
    """
    if p.shaft_model == SMOOTH_SHAFT:
        return p.C * (x2 - p.delta * math.tanh(p.a * x2)) + p.d_shaft * x3
    beyond = dead_zone(x2, p.delta)
    if beyond > 0.0:
        return max(p.C * beyond + p.d_shaft * x3, 0.0)
    if beyond < 0.0:
        return min(p.C * beyond + p.d_shaft * x3, 0.0)
    return 0.0


def slip_friction_torque(omega2: float, p: DriveParameters) -> float:
    """Friction torque on the sliding load [N·m]: α·sign(ω2) (eq. 3) or α·tanh(b·ω2) (eq. 8), plus viscous.

    At ω2 = 0 the Coulomb model's torque is the static reaction, see
    :func:`stick_friction_torque`.
    """
    if p.friction_model == SMOOTH_FRICTION:
        return p.alpha * math.tanh(p.b * omega2) + p.d_load * omega2
    sign = 1.0 if omega2 > 0.0 else (-1.0 if omega2 < 0.0 else 0.0)
    return p.alpha * sign + p.d_load * omega2


def stick_friction_torque(Ts: float, M_load: float, p: DriveParameters) -> float:
    """Static friction torque holding the load at rest [N·m]: it balances Ts − M_load, up to ±α."""
    return min(max(Ts - M_load, -p.alpha), p.alpha)


def energy(y: Sequence[float], p: DriveParameters) -> float:
    """Stored energy [J] at ``y = (q1, ω1, q2, ω2)``: kinetic energy of both masses plus the shaft's spring energy."""
    q1, w1, q2, w2 = y
    x2 = q1 - q2
    if p.shaft_model == SMOOTH_SHAFT:
        # ∫ C·[x − δ·tanh(a·x)] dx, written with logaddexp for large |a·x|
        ax = abs(p.a * x2)
        log_cosh = ax + math.log1p(math.exp(-2.0 * ax)) - math.log(2.0)
        spring = p.C * (0.5 * x2 * x2 - p.delta / p.a * log_cosh)
    else:
        spring = 0.5 * p.C * max(abs(x2) - p.delta, 0.0) ** 2
    return 0.5 * p.J1 * w1 * w1 + 0.5 * p.J2 * w2 * w2 + spring

