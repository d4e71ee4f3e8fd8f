"""Selector between the PID and the adaptive backstepping (ABC) command.

Two modes:

* ``select_mode = 0`` (time based): the PID drives the plant for
  ``t < t_switch``; from ``t_switch`` on the ABC is active.  With
  ``T_blend > 0`` the applied voltage moves linearly from ``u_pid`` to
  ``u_abc`` over ``[t_switch, t_switch + T_blend]``; the active index is
  already 1 during the blend, so the PID tracks the blended voltage.
* ``select_mode = 1`` (external): follow the Integer/Boolean ``select``
  input, 0 -> PID, non-zero -> ABC.  No blending in this mode: a blend on
  every change would need internal state (time of last change, value at the
  change), and bumpless behaviour is provided by the PID's tracking instead.

The function is stateless, so it has no FMU state of its own.
"""

from __future__ import annotations

from types import SimpleNamespace

from fmu_common import rules

#: Active index values returned by :func:`switch_output`.
ACTIVE_PID = 0
ACTIVE_ABC = 1

#: Communication points reached by summing steps land a few ulps off t_switch: the time a
#: switch is evaluated at is ``t + TIME_TOLERANCE`` [s].
TIME_TOLERANCE = 1e-9

#: ``select_mode`` values.
SELECT_MODE_TIME = 0
SELECT_MODE_INPUT = 1


#: The rules of each parameter (checked by :func:`validate_switch_params` and, in the FMU, at every set).
LIMITS: dict[str, rules.Range | frozenset[int]] = {
    "t_switch": rules.ANY, "T_blend": rules.NON_NEGATIVE,
    "select_mode": frozenset({SELECT_MODE_TIME, SELECT_MODE_INPUT}),
}


def validate_switch_params(t_switch: float, T_blend: float, select_mode: int) -> None:
    """Check the switch parameters and raise on the first invalid one.

    Parameters
    ----------
    t_switch : float
        Switching time PID -> ABC [s], finite (may be <= start time, which
        means "ABC from the start").
    T_blend : float
        Blend duration [s], finite and >= 0 (0 = hard switch).
    select_mode : int
        0 = time based, 1 = follow the ``select`` input.

    Raises
    ------
    ValueError
        If a parameter is invalid; the message names it and its value.
    """
    values = SimpleNamespace(t_switch=t_switch, T_blend=T_blend, select_mode=select_mode)
    found = rules.problems(values, LIMITS)
    if found:
        raise ValueError(f"switch parameter {found[0]}")


def switch_output(
    t: float,
    u_pid: float,
    u_abc: float,
    t_switch: float,
    T_blend: float,
    select_mode: int,
    select: int | bool,
) -> tuple[float, int]:
    """Return the applied command and the index of the active controller.

    Parameters
    ----------
    t : float
        Current time [s].
    u_pid, u_abc : float
        Commands of the PID and of the adaptive backstepping controller [V].
    t_switch : float
        Switching time [s] (time mode only).
    T_blend : float
        Blend duration [s] (time mode only; 0 = hard switch).
    select_mode : int
        0 = time based, 1 = follow ``select``.
    select : int or bool
        External selection (input mode only): 0 -> PID, non-zero -> ABC.

    Returns
    -------
    u : float
        Applied command [V].  No extra limiting: both inputs are already
        limited and the blend is a convex combination of them.
    active_index : int
        0 = PID, 1 = adaptive backstepping.
    """
    if select_mode == SELECT_MODE_INPUT:
        if select:
            return float(u_abc), ACTIVE_ABC
        return float(u_pid), ACTIVE_PID

    if t < t_switch:
        return float(u_pid), ACTIVE_PID
    if T_blend > 0.0 and t < t_switch + T_blend:
        w = (t - t_switch) / T_blend
        return (1.0 - w) * u_pid + w * u_abc, ACTIVE_ABC
    return float(u_abc), ACTIVE_ABC
