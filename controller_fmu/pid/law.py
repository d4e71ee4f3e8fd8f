"""Sampled-data PID speed controller with anti-windup and bumpless transfer.

The controller is written as pure functions on an immutable state so that an
FMU can get/set its complete state as one object and so that a step can be
rejected and repeated without side effects.

Control law (continuous time, sign convention ``e = r - y``)::

    u_unsat = Kp*e + I + D
    u       = sat(u_unsat, u_min, u_max)
    D       = -Kd * (y - x_f) / Tf           # D(s) = Kd*s/(Tf*s + 1) on -y
    dx_f/dt = (y - x_f) / Tf                 # first-order derivative filter
    dI/dt   = Ki*e + (u_applied - u_unsat)/Tt   active and saturated
    dI/dt   = Ki*e                              active, not saturated
    dI/dt   = (sat(u_track) - u_unsat)/Tt       inactive (tracking)

The derivative acts on the measurement only, so a reference step gives no
derivative kick.  All quantities are in SI units: ``r``, ``y`` in rad/s,
``u`` in V, times in s.

Sampled-data choices (documented in ``README.md``):

* Inputs are held constant over a step (zero-order hold); the filter and the
  integrator ODEs are then linear with constant input and are integrated
  exactly, so the result does not depend on how the step is split.
* The saturation regime (linear / saturated / tracking) is decided once at
  the start of the step from the output the plant actually received, and is
  kept for the whole step.
* While inactive the integrator tracks without the ``Ki*e`` term, so the
  output converges exactly to ``u_track`` (with the term it would settle at
  ``u_track + Ki*e*Tt``), which makes the transfer bumpless even with a
  non-zero error.
* With ``Ki == 0`` the integrator is frozen: a P/PD controller has no reset
  to wind up, and a tracking bias would otherwise persist forever.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from fmu_common import rig, rules

#: Measurement selector values for :attr:`PidGains.measured`.
MEASURED_MOTOR_SPEED = 0
MEASURED_LOAD_SPEED = 1


@dataclass(frozen=True)
class PidGains:
    """Parameters of the PID speed controller.

    Defaults are the PI design of ``derivation/tune_pid.py`` for the default
    rig (linearised two-mass model, backlash closed): phase margin 89.0 deg at
    a crossover of 15.5 rad/s on the motor speed.

    Attributes
    ----------
    Kp : float
        Proportional gain [V·s/rad].
    Ki : float
        Integral gain [V/rad].
    Kd : float
        Derivative gain [V·s²/rad] (acts on the measurement only).
    Tf : float
        Derivative filter time constant [s]; must be > 0 when ``Kd > 0``.
    u_min, u_max : float
        Output (command ``u_a``) limits [V].
    Tt : float
        Anti-windup back-calculation / tracking time constant [s].
    measured : int
        Which speed is fed back: 0 = motor speed ω1, 1 = load speed ω2.
    """

    Kp: float = 0.47
    Ki: float = 0.78
    Kd: float = 0.0
    Tf: float = 0.01
    u_min: float = -rig.U_A_MAX
    u_max: float = rig.U_A_MAX
    Tt: float = 0.1
    measured: int = MEASURED_MOTOR_SPEED


class PidState(NamedTuple):
    """Complete internal state of the PID controller.

    Attributes
    ----------
    integrator : float
        Integrator value I [V].
    filter_state : float
        Derivative filter state x_f, a low-pass filtered copy of the
        measurement [rad/s].
    """

    integrator: float = 0.0
    filter_state: float = 0.0


#: The rules of each parameter (checked by :func:`validate_pid_gains` and, in the FMU, at every set).
LIMITS: dict[str, rules.Range | frozenset[int]] = {
    "Kp": rules.NON_NEGATIVE, "Ki": rules.NON_NEGATIVE, "Kd": rules.NON_NEGATIVE, "Tf": rules.NON_NEGATIVE,
    "u_min": rules.ANY, "u_max": rules.ANY, "Tt": rules.POSITIVE,
    "measured": frozenset({MEASURED_MOTOR_SPEED, MEASURED_LOAD_SPEED}),
}
CONSTRAINTS = (
    rules.Constraint(("u_min", "u_max"), "u_min < u_max", lambda g: g.u_min < g.u_max),
    rules.Constraint(("Kd", "Tf"), "Tf > 0 when Kd > 0 (the derivative filter)", lambda g: g.Kd == 0.0 or g.Tf > 0.0),
)


def validate_pid_gains(g: PidGains) -> None:
    """Check a parameter set and raise on the first invalid entry.

    Parameters
    ----------
    g : PidGains
        Parameters to check (rules: :data:`LIMITS`, :data:`CONSTRAINTS`).

    Raises
    ------
    ValueError
        If a parameter is non-finite or outside its admissible range, or two break a
        constraint; the message names the parameters and their values.
    """
    found = rules.problems(g, LIMITS, CONSTRAINTS)
    if found:
        raise ValueError(f"PID parameter {found[0]}")


def initial_pid_state(y0: float = 0.0, integrator: float = 0.0) -> PidState:
    """Return a state with the derivative filter at rest at ``y0``.

    Parameters
    ----------
    y0 : float
        Initial measurement [rad/s]; starting the filter there avoids a
        derivative kick at t = 0.
    integrator : float
        Initial integrator value [V].

    Returns
    -------
    PidState
        The initial state.
    """
    return PidState(integrator=float(integrator), filter_state=float(y0))


def select_measurement(omega1: float, omega2: float, gains: PidGains) -> float:
    """Return the fed-back speed chosen by ``gains.measured``.

    Parameters
    ----------
    omega1, omega2 : float
        Motor and load speeds [rad/s].
    gains : PidGains
        Parameters (only ``measured`` is used).

    Returns
    -------
    float
        ω1 if ``measured == 0`` else ω2 [rad/s].
    """
    return omega2 if gains.measured == MEASURED_LOAD_SPEED else omega1


def _saturate(u: float, gains: PidGains) -> float:
    return min(max(u, gains.u_min), gains.u_max)


def _derivative(state: PidState, y: float, gains: PidGains) -> float:
    # Kd == 0 must not touch Tf, which may legitimately be 0 then.
    if gains.Kd == 0.0:
        return 0.0
    return -gains.Kd * (y - state.filter_state) / gains.Tf


def pid_unsaturated(state: PidState, r: float, y: float, gains: PidGains) -> float:
    """Return the unsaturated control law ``Kp*e + I + D`` [V].

    Parameters
    ----------
    state : PidState
        Current state.
    r, y : float
        Reference and measured speed [rad/s].
    gains : PidGains
        Parameters.

    Returns
    -------
    float
        Unsaturated output [V].
    """
    return gains.Kp * (r - y) + state.integrator + _derivative(state, y, gains)


def pid_output(
    state: PidState,
    r: float,
    y: float,
    u_track: float,
    active: bool | int,
    gains: PidGains,
) -> float:
    """Return the saturated PID output for the current inputs.

    Direct feedthrough from ``r`` and ``y``: evaluating this after setting the
    inputs gives the output for those inputs.  ``u_track`` and ``active``
    only steer the state update (:func:`pid_step`); they do not enter the
    output, so connecting the applied voltage back to ``u_track`` creates no
    algebraic loop.

    Parameters
    ----------
    state : PidState
        Current state.
    r : float
        Speed reference [rad/s].
    y : float
        Measured speed [rad/s] (see :func:`select_measurement`).
    u_track : float
        Voltage actually applied to the plant [V] (unused here).
    active : bool or int
        Whether the PID is the active controller (unused here).
    gains : PidGains
        Parameters.

    Returns
    -------
    float
        Command ``u_a`` in [u_min, u_max] [V].
    """
    return _saturate(pid_unsaturated(state, r, y, gains), gains)


def _exp_convolution(h: float, t1: float, t2: float) -> float:
    """Return ``∫_0^h exp(-(h-s)/t1) * exp(-s/t2) ds`` [s] without cancellation."""
    lam = 1.0 / t1 - 1.0 / t2
    if lam == 0.0:
        return h * math.exp(-h / t1)
    if abs(lam * h) < 1.0:
        # expm1 keeps precision when the two time constants are close.
        return math.exp(-h / t1) * math.expm1(lam * h) / lam
    # Both exponentials are <= 1 here, so this form cannot overflow.
    return (math.exp(-h / t2) - math.exp(-h / t1)) / lam


def pid_step(
    state: PidState,
    r: float,
    y: float,
    u_track: float,
    active: bool | int,
    h: float,
    gains: PidGains,
) -> PidState:
    """Advance the state over one step with all inputs held (ZOH).

    The derivative filter and the integrator are integrated exactly over
    ``h``.  The regime (linear, saturated, tracking) is evaluated at the start
    of the step and kept for the whole step, matching the sampled-data loop in
    which the output read at the start of the step is applied to the plant.

    Parameters
    ----------
    state : PidState
        State at the start of the step.
    r : float
        Speed reference [rad/s].
    y : float
        Measured speed [rad/s].
    u_track : float
        Voltage applied to the plant [V]; the integrator tracks it (clipped
        to the output limits) while ``active`` is false.
    active : bool or int
        True/non-zero when the PID drives the plant.
    h : float
        Step size [s], >= 0.
    gains : PidGains
        Parameters.

    Returns
    -------
    PidState
        State at the end of the step.

    Raises
    ------
    ValueError
        If ``h`` is negative or not finite.
    """
    if not math.isfinite(h) or h < 0.0:
        raise ValueError(f"step size h must be finite and >= 0, got {h!r}")
    if h == 0.0:
        return state

    e = r - y
    d0 = _derivative(state, y, gains)

    if gains.Tf > 0.0:
        x_f = y + (state.filter_state - y) * math.exp(-h / gains.Tf)
    else:
        x_f = y  # only reachable with Kd == 0, where the filter is unused

    i0 = state.integrator
    if gains.Ki == 0.0:
        return PidState(integrator=i0, filter_state=x_f)

    if active:
        u_unsat = gains.Kp * e + i0 + d0
        u_applied = _saturate(u_unsat, gains)
        if u_applied == u_unsat:
            # Linear regime: the back-calculation term is zero, pure ramp.
            return PidState(integrator=i0 + gains.Ki * e * h, filter_state=x_f)
        drive = gains.Ki * e
    else:
        u_applied = _saturate(u_track, gains)
        drive = 0.0  # see module docstring: exact convergence to u_track

    # dI/dt = drive + (u_applied - Kp*e - I - d0*exp(-t/Tf))/Tt, solved exactly.
    tt = gains.Tt
    i_inf = drive * tt + u_applied - gains.Kp * e
    i_new = i_inf + (i0 - i_inf) * math.exp(-h / tt)
    if d0 != 0.0:
        i_new -= d0 / tt * _exp_convolution(h, tt, gains.Tf)
    return PidState(integrator=i_new, filter_state=x_f)
