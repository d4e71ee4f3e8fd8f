"""The plant's event loop as it was written on numpy arrays: an oracle for plant_fmu.integrator.

The plant integrates in scalars (plain Python: the FMUs ship no numpy). This is the same
automaton written independently on numpy arrays, with scipy's matrix exponential for the exact
flows of the piecewise-affine modes and classical RK4 for the smooth ones: the tests compare
the two (modes, events and states), step by step.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from plant_fmu.integrator import BAND, MAX_EVENTS, RK4_DT, TOL_T, TOL_W, TOL_X, Mode, _hermite_min
from plant_fmu.law import COULOMB, DEAD_ZONE, DriveParameters, motor_voltage

_DIP_MARGIN = 0.05


def _shaft(y: np.ndarray, contact: int | None, p: DriveParameters) -> tuple[float, np.ndarray]:
    """Shaft torque in ``contact`` mode and its gradient with respect to y."""
    x2, x3 = y[0] - y[2], y[1] - y[3]
    if contact is None:
        sech2 = 1.0 - math.tanh(p.a * x2) ** 2
        k = p.C * (1.0 - p.a * p.delta * sech2)
        grad = np.array([k, p.d_shaft, -k, -p.d_shaft])
        return p.C * (x2 - p.delta * math.tanh(p.a * x2)) + p.d_shaft * x3, grad
    if contact in (1, -1):
        grad = np.array([p.C, p.d_shaft, -p.C, -p.d_shaft])
        return p.C * (x2 - contact * p.delta) + p.d_shaft * x3, grad
    return 0.0, np.zeros(4)


def mode_rhs(y: np.ndarray, mode: Mode, u_r: float, M_load: float, p: DriveParameters) -> np.ndarray:
    """dy/dt in a given mode [rad/s, rad/s², rad/s, rad/s²]."""
    contact, friction = mode
    Ts, _ = _shaft(y, contact, p)
    w1, w2 = y[1], y[3]
    dw1 = (p.km * (u_r - p.ke * w1) / p.R - Ts) / p.J1
    if friction == 0:
        return np.array([w1, dw1, 0.0, 0.0])
    if friction is None:
        Mf = p.alpha * math.tanh(p.b * w2)
    else:
        Mf = friction * p.alpha
    return np.array([w1, dw1, w2, (Ts - Mf - p.d_load * w2 - M_load) / p.J2])


def guards(y: np.ndarray, mode: Mode, M_load: float, p: DriveParameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Guard values (a mode holds while all are >= 0), their gradients, and tolerances."""
    contact, friction = mode
    rows: list[np.ndarray] = []
    vals: list[float] = []
    tols: list[float] = []
    x2 = y[0] - y[2]
    e2 = np.array([1.0, 0.0, -1.0, 0.0])
    if contact is not None:
        d = p.delta
        if contact == 0:
            vals += [d - x2, x2 + d]
            rows += [-e2, e2]
            tols += [TOL_X, TOL_X]
        else:
            side = 1 if contact > 0 else -1
            vals.append(side * x2 - d)
            rows.append(side * e2)
            tols.append(TOL_X)
            if p.d_shaft > 0:
                raw, grad = _shaft(y, side, p)
                sign = side if abs(contact) == 1 else -side  # contact: torque on its side; clamped: opposite
                vals.append(sign * raw)
                rows.append(sign * grad)
                tols.append(TOL_T)
    if friction in (1, -1):
        vals.append(friction * y[3])
        rows.append(np.array([0.0, 0.0, 0.0, float(friction)]))
        tols.append(TOL_W)
    elif friction == 0:
        Ts, grad = _shaft(y, contact, p)
        net = Ts - M_load
        vals += [p.alpha - net, p.alpha + net]
        rows += [-grad, grad]
        tols += [TOL_T, TOL_T]
    if not vals:
        return np.zeros(0), np.zeros((0, 4)), np.zeros(0)
    return np.array(vals), np.array(rows), np.array(tols)


def _leaving(value: float, rate: float, accel: float, tol: float) -> bool:
    """Whether a quantity is positive, or on its boundary and about to become positive."""
    if value > tol:
        return True
    if value < -tol:
        return False
    if rate != 0.0:
        return rate > 0.0
    return accel > 0.0


def select_mode(y: np.ndarray, u_r: float, M_load: float, p: DriveParameters) -> tuple[Mode, np.ndarray]:
    """Mode valid at ``y``, using rates to decide on a boundary; returns the (snapped) state.

    On entering stick the load speed is set to exactly zero.
    """
    y = np.array(y, dtype=float)
    x2, x3 = y[0] - y[2], y[1] - y[3]
    # Rate of x3 with the shaft open: decides the side when x2 sits on ±δ with x3 = 0.
    guess = None if p.friction_model != COULOMB else (0 if abs(y[3]) <= BAND * TOL_W else int(np.sign(y[3])))
    free = mode_rhs(y, (0, guess), u_r, M_load, p)
    dx3 = free[1] - free[3]

    contact: int | None = None
    if p.shaft_model == DEAD_ZONE:
        contact = 0
        for side in (1, -1):
            if _leaving(side * x2 - p.delta, side * x3, side * dx3, BAND * TOL_X):
                contact = side
                if p.d_shaft > 0:
                    raw = p.C * (x2 - side * p.delta) + p.d_shaft * x3
                    rate = p.C * x3 + p.d_shaft * dx3
                    if not _leaving(side * raw, side * rate, 0.0, BAND * TOL_T):
                        contact = 2 * side
                break

    friction: int | None = None
    if p.friction_model == COULOMB:
        if y[3] > BAND * TOL_W:
            friction = 1
        elif y[3] < -BAND * TOL_W:
            friction = -1
        else:
            Ts, grad = _shaft(y, contact, p)
            net = Ts - M_load
            stuck_rate = grad @ mode_rhs(y, (contact, 0), u_r, M_load, p)
            direction = 1 if net > 0 or (net == 0 and stuck_rate > 0) else -1
            if _leaving(direction * net - p.alpha, direction * stuck_rate, 0.0, BAND * TOL_T):
                friction = direction
            else:
                friction = 0
                y[3] = 0.0
    return (contact, friction), y




class OracleIntegrator:
    """Advances ``(y, mode)`` over a communication step on numpy arrays, with located events."""

    def __init__(self, p: DriveParameters) -> None:
        self.p = p
        w_res = math.sqrt(p.C * (1.0 / p.J1 + 1.0 / p.J2))
        self.piece = 0.25 * math.pi / w_res

    def _system(self, mode: Mode) -> tuple[np.ndarray, np.ndarray]:
        zero = np.zeros(4)
        f0 = mode_rhs(zero, mode, 0.0, 0.0, self.p)
        A = np.column_stack([mode_rhs(np.eye(4)[j], mode, 0.0, 0.0, self.p) - f0 for j in range(4)])
        B = np.column_stack(
            [mode_rhs(zero, mode, 1.0, 0.0, self.p) - f0, mode_rhs(zero, mode, 0.0, 1.0, self.p) - f0, f0])
        return A, B

    def flow(self, y: np.ndarray, mode: Mode, tau: float, w: np.ndarray) -> np.ndarray:
        """State after ``tau`` seconds in ``mode`` with inputs ``w = [u_r, M_load, 1]``."""
        if self.p.affine:
            A, B = self._system(mode)
            M = np.zeros((7, 7))
            M[:4, :4] = A * tau
            M[:4, 4:] = B * tau
            E = scipy.linalg.expm(M)
            return E[:4, :4] @ y + E[:4, 4:] @ w
        n = max(1, math.ceil(tau / RK4_DT - 1e-9))
        dt = tau / n
        u_r, M_load = w[0], w[1]
        p = self.p
        for _ in range(n):
            k1 = mode_rhs(y, mode, u_r, M_load, p)
            k2 = mode_rhs(y + 0.5 * dt * k1, mode, u_r, M_load, p)
            k3 = mode_rhs(y + 0.5 * dt * k2, mode, u_r, M_load, p)
            k4 = mode_rhs(y + dt * k3, mode, u_r, M_load, p)
            y = y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return y

    # -- event location (general models: numpy, any flow)
    def _guard_at(self, y0: np.ndarray, mode: Mode, tau: float, w: np.ndarray, i: int) -> tuple[float, float]:
        """Guard i and its rate at ``tau`` seconds into the piece."""
        y = self.flow(y0, mode, tau, w)
        g, rows, _ = guards(y, mode, w[1], self.p)
        return g[i], rows[i] @ mode_rhs(y, mode, w[0], w[1], self.p)

    @staticmethod
    def _root(fun, lo: float, hi: float, xtol: float, closing: bool = False) -> float:
        """Zero of ``fun`` in [lo, hi] with fun(lo) > 0 >= fun(hi), to ``xtol``; returns a point with fun <= 0.

        ``fun`` returns ``(f, df)``; Newton steps where df is known, bisection otherwise
        or when a Newton step leaves the bracket. With ``closing``, a converged Newton step is
        pushed 0.9·xtol past the root, so the bracket closes at the next evaluation (without
        it, convergence on the side fun > 0 can only shrink the bracket by bisection towards
        the far end: ~40 more evaluations).
        """
        t = hi
        f, df = fun(t)
        for _ in range(200):
            if f > 0:
                lo = t
            else:
                hi = t
            if hi - lo <= xtol:
                break
            t_new = t - f / df if df else 0.5 * (lo + hi)
            if closing and df and abs(t_new - t) < 0.5 * xtol:
                t_new = t + 0.9 * xtol if f > 0 else t - 0.9 * xtol
            if not lo < t_new < hi:
                t_new = 0.5 * (lo + hi)
            t = t_new
            f, df = fun(t)
        return hi

    def _first_event(self, y0: np.ndarray, y1: np.ndarray, mode: Mode, tau: float, w: np.ndarray) -> float | None:
        """Time of the first guard crossing in [0, tau], or None."""
        p = self.p
        g0, rows0, tols = guards(y0, mode, w[1], p)
        if g0.size == 0:
            return None
        g1, rows1, _ = guards(y1, mode, w[1], p)
        r0 = rows0 @ mode_rhs(y0, mode, w[0], w[1], p)
        r1 = rows1 @ mode_rhs(y1, mode, w[0], w[1], p)
        best: float | None = None
        for i in range(g0.size):
            if g0[i] < -tols[i]:
                return 0.0
            hi = None
            if g1[i] < -tols[i]:
                hi = tau
            elif r0[i] < 0.0 < r1[i] and _hermite_min(g0[i], g1[i], r0[i], r1[i], tau) < _DIP_MARGIN * (
                    abs(g0[i]) + abs(g1[i]) + (abs(r0[i]) + abs(r1[i])) * tau):
                # Both ends are inside but the guard turns low enough to maybe cross: find its minimum.
                def rate(t: float, i: int = i) -> tuple[float, None]:
                    return -self._guard_at(y0, mode, t, w, i)[1], None

                t_min = self._root(rate, 0.0, tau, 1e-9 * tau)
                if self._guard_at(y0, mode, t_min, w, i)[0] < -tols[i]:
                    hi = t_min
            if hi is None or (best is not None and best <= 0.0):
                continue

            # Locate g = -tol (just past the boundary), so that the next mode starts inside.
            def shifted(t: float, i: int = i) -> tuple[float, float]:
                g, r = self._guard_at(y0, mode, t, w, i)
                return g + tols[i], r

            t_i = self._root(shifted, 0.0, hi, 1e-15 + 4e-16 * hi)
            best = t_i if best is None else min(best, t_i)
        return best

    def initial_state(self, y0, u_a: float, M_load: float) -> tuple[np.ndarray, Mode]:
        mode, y = select_mode(np.asarray(y0, dtype=float), motor_voltage(u_a, self.p), M_load, self.p)
        return y, mode

    def advance(self, y: np.ndarray, mode: Mode, u_a: float, M_load: float, h: float) -> tuple[np.ndarray, Mode, int]:
        """``(y, mode)`` after ``h`` seconds with the inputs held, and the number of events."""
        p = self.p
        u_r = motor_voltage(u_a, p)
        w = np.array([u_r, M_load, 1.0])
        # The mode may change with the inputs (e.g. stick under a new load torque).
        mode, y = select_mode(y, u_r, M_load, p) if mode[1] == 0 else (mode, y)
        t, events = 0.0, 0
        while t < h:
            tau = min(h - t, self.piece)
            y1 = self.flow(y, mode, tau, w)
            t_event = self._first_event(y, y1, mode, tau, w)
            if t_event is None:
                y = y1
                t = h if tau == h - t else t + tau
                continue
            y = self.flow(y, mode, t_event, w)
            t += t_event
            mode, y = select_mode(y, u_r, M_load, p)
            events += 1
            if events > MAX_EVENTS:
                raise ValueError(f"more than {MAX_EVENTS} mode changes in one step (mode chatter near {mode})")
        return y, mode, events
