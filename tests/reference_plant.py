"""An independent reference of the drive plant: scipy ``solve_ivp`` with events.

Written from the equations of the paper (eqs. 1-3) and not from the plant's
code: its own right-hand side, its own event functions and its own stick/slip
logic. Default models only (dead zone, Coulomb friction), no viscous terms.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from plant_fmu.law import DriveParameters


def _rhs(p: DriveParameters, u_a: float, M_load: float, side: int, slip: int):
    u_r = float(np.clip(p.ka * u_a, -p.u_max, p.u_max))

    def f(_t: float, y: np.ndarray) -> np.ndarray:
        q1, w1, q2, w2 = y
        Ts = p.C * (q1 - q2 - side * p.delta) if side else 0.0
        Mm = p.km * (u_r - p.ke * w1) / p.R
        if slip == 0:
            return np.array([w1, (Mm - Ts) / p.J1, 0.0, 0.0])
        return np.array([w1, (Mm - Ts) / p.J1, w2, (Ts - slip * p.alpha - M_load) / p.J2])

    return f


def _events(p: DriveParameters, M_load: float, side: int, slip: int) -> list:
    evs = []

    def make(fun, direction):
        fun.terminal = True
        fun.direction = direction
        evs.append(fun)

    if side == 0:
        make(lambda t, y: (y[0] - y[2]) - p.delta, 1)
        make(lambda t, y: (y[0] - y[2]) + p.delta, -1)
    elif side == 1:
        make(lambda t, y: (y[0] - y[2]) - p.delta, -1)
    else:
        make(lambda t, y: (y[0] - y[2]) + p.delta, 1)
    if slip != 0:
        make(lambda t, y: y[3], -slip)
    else:
        def net(y):
            return (p.C * (y[0] - y[2] - side * p.delta) if side else 0.0) - M_load

        make(lambda t, y: net(y) - p.alpha, 1)
        make(lambda t, y: net(y) + p.alpha, -1)
    return evs


def _side(y: np.ndarray, p: DriveParameters, rate_sign: float) -> int:
    x2 = y[0] - y[2]
    if x2 > p.delta + 1e-13 or (abs(x2 - p.delta) <= 1e-13 and rate_sign > 0):
        return 1
    if x2 < -p.delta - 1e-13 or (abs(x2 + p.delta) <= 1e-13 and rate_sign < 0):
        return -1
    return 0


def simulate_reference(
    p: DriveParameters,
    segments: list[tuple[float, float, float]],
    t_out: np.ndarray,
    y0: np.ndarray | None = None,
    rtol: float = 1e-12,
    atol: float = 1e-13,
    max_step: float = 2e-4,
) -> np.ndarray:
    """States at ``t_out`` for inputs held over ``segments`` = [(t_end, u_a, M_load), ...] from t = 0.

    ``max_step`` bounds the solver's step: solve_ivp sees an event only as a sign change
    between two steps, and the shaft can enter and leave contact within one long step.
    """
    y = np.zeros(4) if y0 is None else np.array(y0, dtype=float)
    side, slip = 0, 0 if y[3] == 0 else int(np.sign(y[3]))
    out = np.full((len(t_out), 4), np.nan)
    t = 0.0
    for t_end, u_a, M_load in segments:
        # stuck load may break free under new inputs
        if slip == 0:
            net = (p.C * (y[0] - y[2] - side * p.delta) if side else 0.0) - M_load
            if abs(net) > p.alpha:
                slip = int(np.sign(net))
        while t < t_end:
            sol = solve_ivp(_rhs(p, u_a, M_load, side, slip), (t, t_end), y, method="DOP853", rtol=rtol,
                            atol=atol, events=_events(p, M_load, side, slip), dense_output=True,
                            max_step=max_step)
            mask = (t_out >= t) & (t_out <= sol.t[-1])
            if mask.any() and sol.t[-1] > t:
                out[mask] = sol.sol(t_out[mask]).T
            t, y = sol.t[-1], sol.y[:, -1].copy()
            if sol.status != 1:
                break
            f = _rhs(p, u_a, M_load, side, slip)(t, y)
            side = _side(y, p, f[0] - f[2] if abs(y[1] - y[3]) < 1e-9 else y[1] - y[3])
            if slip != 0 and abs(y[3]) < 1e-9:
                net = (p.C * (y[0] - y[2] - side * p.delta) if side else 0.0) - M_load
                slip = 0 if abs(net) <= p.alpha else int(np.sign(net))
                if slip == 0:
                    y[3] = 0.0
            elif slip == 0:
                net = (p.C * (y[0] - y[2] - side * p.delta) if side else 0.0) - M_load
                if abs(net) >= p.alpha - 1e-12:
                    slip = int(np.sign(net))
    return out
