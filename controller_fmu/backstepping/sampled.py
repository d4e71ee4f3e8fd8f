"""The BacksteppingController FMU's sampled-data block: output now, estimates over a step.

:mod:`controller_fmu.backstepping.law` holds the continuous-time control laws; this module
applies them the way the FMU (:mod:`controller_fmu.backstepping.fmu`) and the project's
monolithic reference loop do:

* the output ``u_a`` is the law at the current inputs and estimates, limited to ±u_max
  (direct feedthrough);
* over a step the inputs are held and the estimates follow the adaptation law, integrated
  with classical RK4 in substeps of at most ``MAX_SUBSTEP``;
* ``corrected``: projected rates (θ̂1 in [0, θ1_max], θ̂2 >= 0), frozen while |u| > u_max;
  ``paper``: the printed law (41) as it stands, no projection and no freeze;
* disabled (another controller drives the plant): the estimates do not move;
* disabled, with ``track = True`` (default): the estimates *track* the values that make
  the design model consistent with the measured state and the voltage actually applied by
  the other controller (:meth:`BacksteppingLaw.tracked_estimates`), like a PID integrator
  tracking the applied output. The hand-over then starts from estimates one step old, and
  the first command equals the applied voltage at an equilibrium (bumpless).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from fmu_common import rig, rules

from . import law as bs

CORRECTED, PAPER = 0, 1
MAX_SUBSTEP = 1e-3  # s

#: The rules of the block's options and initial estimates (the gains' are in :mod:`.law`).
LIMITS: dict[str, rules.Range | frozenset[int]] = {
    "variant": frozenset({CORRECTED, PAPER}), "paper_reading": rules.Range(0, 1), "u_max": rules.POSITIVE,
    "theta1_0": rules.ANY, "theta2_0": rules.ANY,
}
#: The corrected variant keeps θ̂1 in [0, θ1_max] and θ̂2 >= 0: it must start there.
CONSTRAINTS = (
    rules.Constraint(("variant", "theta1_0", "theta1_max"), "0 <= theta1_0 <= theta1_max (corrected variant)",
                     lambda v: v.variant != CORRECTED or 0.0 <= v.theta1_0 <= v.theta1_max),
    rules.Constraint(("variant", "theta2_0"), "theta2_0 >= 0 (corrected variant)",
                     lambda v: v.variant != CORRECTED or v.theta2_0 >= 0.0),
)


class Reference(NamedTuple):
    """Reference y_d [rad/s] and its derivatives [rad/s², rad/s³, rad/s⁴]."""

    yd: float
    dyd: float = 0.0
    d2yd: float = 0.0
    d3yd: float = 0.0


@dataclass(frozen=True)
class BacksteppingLaw:
    """Known coefficients, gains and options of one controller."""

    coeffs: bs.KnownCoefficients
    gains: bs.BacksteppingGains
    variant: int = CORRECTED
    reading: int = 0  # sub-option of the paper variant, see README.md
    u_max: float = rig.U_A_MAX

    def evaluate(self, x: tuple[float, float, float], theta: tuple[float, float], ref: Reference) -> bs.ControlOutput:
        """The law at state ``x = (x1, x2, x3)`` and estimates ``theta``, unsaturated."""
        if self.variant == PAPER:
            return bs.paper_law(*x, *theta, ref.yd, self.coeffs, self.gains, reading=self.reading)
        return bs.corrected_law(*x, *theta, *ref, self.coeffs, self.gains, projection=True)

    def command(self, out: bs.ControlOutput) -> float:
        """The applied command: ``u`` limited to ±u_max [V]."""
        return min(max(float(out.u), -self.u_max), self.u_max)

    def rates(self, x: tuple[float, float, float], theta: tuple[float, float], ref: Reference) -> tuple[float, float]:
        """dθ̂/dt as applied."""
        out = self.evaluate(x, theta, ref)
        if self.variant == PAPER:
            return float(out.dtheta1), float(out.dtheta2)
        return bs.adaptation_rates(out, *theta, self.gains, self.u_max)

    def tracked_estimates(self, x: tuple[float, float, float], theta: tuple[float, float], ref: Reference,
                          u_applied: float) -> tuple[float, float]:
        """Estimates under which model (10) holds at ``x`` with the applied voltage, at an equilibrium.

        With S = x2 − θ̂1·tanh(a·x2): ẋ1 = a1·S − θ̂2·tanh(b·x1) = dy_d and ẋ3 = 0 give
        S = (dy_d + a3·(x1 + x3) − a4·u) / (a1 + a2), then θ̂1 = (x2 − S)/tanh(a·x2) and
        θ̂2 = (a1·S − dy_d)/tanh(b·x1). A component stays as it was where its tanh is below 0.5
        (shaft inside the gap, load near rest: that parameter does not show); the corrected
        variant projects the result onto its bounds.
        """
        c, a, b = self.coeffs, self.gains.a, self.gains.b
        x1, x2, x3 = x
        S = (ref.dyd + c.a3 * (x1 + x3) - c.a4 * u_applied) / (c.a1 + c.a2)
        ta, tb = math.tanh(a * x2), math.tanh(b * x1)
        t1, t2 = theta
        if abs(ta) >= 0.5:
            t1 = (x2 - S) / ta
        if abs(tb) >= 0.5:
            t2 = (c.a1 * S - ref.dyd) / tb
        if self.variant == CORRECTED:
            t1, t2 = bs.clamp(t1, 0.0, self.gains.theta1_max), max(t2, 0.0)
        return t1, t2

    def advance(self, x: tuple[float, float, float], theta: tuple[float, float], ref: Reference,
                h: float) -> tuple[float, float]:
        """Estimates after ``h`` seconds with ``x`` and ``ref`` held."""
        n = max(1, math.ceil(h / MAX_SUBSTEP - 1e-9))
        dt = h / n
        t1, t2 = theta
        for _ in range(n):
            k1 = self.rates(x, (t1, t2), ref)
            k2 = self.rates(x, (t1 + 0.5 * dt * k1[0], t2 + 0.5 * dt * k1[1]), ref)
            k3 = self.rates(x, (t1 + 0.5 * dt * k2[0], t2 + 0.5 * dt * k2[1]), ref)
            k4 = self.rates(x, (t1 + dt * k3[0], t2 + dt * k3[1]), ref)
            t1 += dt / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            t2 += dt / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            if self.variant == CORRECTED:
                # a projected rate can still overshoot a bound within one RK step
                t1 = bs.clamp(t1, 0.0, self.gains.theta1_max)
                t2 = max(t2, 0.0)
        if not (math.isfinite(t1) and math.isfinite(t2)):
            raise ValueError(f"the estimates became non-finite (theta1_hat = {t1!r}, theta2_hat = {t2!r})")
        return t1, t2
