"""Reference and disturbance signals of the scenarios: y_d with three derivatives, and a load torque.

``y_d(t) = y0 + A·sin(ω·(t − t_ref))`` for t ≥ t_ref (``y0`` before), ω = 2π/T, with its
derivatives in closed form, so the backstepping controller gets exact dy_d, d²y_d, d³y_d.
With a ``profile`` (the path of a CSV file, :mod:`reference_fmu.profile`), y_d is instead the
natural cubic spline through the file's points, with its exact derivatives, alone: ``y0`` is not
added, and ``amplitude``, ``period`` and ``t_ref`` are not used.
The load torque is a square wave: ``M_step`` during the first half of each ``load_period``
from ``t_load`` on (``load_period = 0``: a single step at ``t_load``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fmu_common import rules

from .profile import ProfileError, load_profile, profile_signals


@dataclass(frozen=True)
class ReferenceParameters:
    """Signal parameters (SI units)."""

    y0: float = 10.0  # rad/s, constant part of y_d
    amplitude: float = 0.0  # rad/s
    period: float = 20.0  # s
    t_ref: float = 0.0  # s, start of the sine
    M_step: float = 0.0  # N·m
    t_load: float = 0.0  # s
    load_period: float = 0.0  # s, 0: a single step
    profile: str = ""  # path of a CSV speed profile (time [s], y_d [rad/s]); empty: the sine


#: The rules of each parameter (checked by :func:`reference_problems` and, in the FMU, at every set).
LIMITS: dict[str, rules.Range] = {
    "y0": rules.ANY, "amplitude": rules.ANY, "period": rules.POSITIVE, "t_ref": rules.ANY,
    "M_step": rules.ANY, "t_load": rules.ANY, "load_period": rules.NON_NEGATIVE,
}


def reference_problems(p: ReferenceParameters) -> list[str]:
    """One message per invalid parameter (a profile file that cannot be used is one, naming its line)."""
    found = rules.problems(p, LIMITS)
    if p.profile:
        try:
            load_profile(p.profile)
        except ProfileError as exc:
            found.append(str(exc))
    return found


def reference_signals(t: float, p: ReferenceParameters) -> tuple[float, float, float, float]:
    """y_d [rad/s], dy_d [rad/s²], d²y_d [rad/s³], d³y_d [rad/s⁴] at time t [s].

    With ``p.profile``: the profile's spline (:func:`reference_fmu.profile.profile_signals`; the
    file is read once per version, :func:`~reference_fmu.profile.load_profile`, which raises
    :class:`~reference_fmu.profile.ProfileError` for a file that cannot be used).
    """
    if p.profile:
        return profile_signals(t, load_profile(p.profile))
    if t < p.t_ref or p.amplitude == 0.0:
        return p.y0, 0.0, 0.0, 0.0
    w = 2.0 * math.pi / p.period
    s, c = math.sin(w * (t - p.t_ref)), math.cos(w * (t - p.t_ref))
    A = p.amplitude
    return p.y0 + A * s, A * w * c, -A * w * w * s, -A * w**3 * c


def load_torque(t: float, p: ReferenceParameters) -> float:
    """Load torque M_load [N·m] at time t [s]."""
    if p.M_step == 0.0 or t < p.t_load:
        return 0.0
    if p.load_period == 0.0:
        return p.M_step
    phase = math.fmod(t - p.t_load, p.load_period)
    return p.M_step if phase < 0.5 * p.load_period else 0.0
