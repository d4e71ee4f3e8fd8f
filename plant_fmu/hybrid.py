"""Event-located integration of the drive over one communication step.

With the default models (dead zone, Coulomb friction) the drive is piecewise
affine: inside one *mode* ``y' = A·y + B·[u_r, M_load, 1]`` and the exact
solution is a matrix exponential. A mode is a pair

* ``contact``: +1 / −1 shaft in contact on the positive / negative side,
  0 inside the gap, +2 / −2 beyond the gap but with the damped torque clamped
  at zero (only with ``d_shaft > 0``); ``None`` for the smooth shaft;
* ``friction``: +1 / −1 load sliding forwards / backwards, 0 load stuck;
  ``None`` for the smooth friction.

Each mode holds while its *guards* (affine in y for the defaults) stay >= 0:
contact at ``|x2| = δ``, a zero of ω2, and ``|Ts − M_load| = α`` for stick/slip.
Within a step the guards are checked at the end of each piece and, through
their rates, for a dip in between; the crossing is located by safeguarded
Newton iteration on the exact solution and the integration restarts there
in the mode chosen by :func:`select_mode`. The result does not depend on the
communication step. With a smooth model the same loop runs on a fixed-step
RK4 flow (no closed form).

Speed (piecewise-affine models). A step costs a few µs of plain Python when
no event falls inside it, which is the common case at h = 1 ms:

* the propagator ``[Φ, Γ] = exp([[A, B], [0, 0]]·τ)`` of each mode is built
  once per step length τ (and parameter set), by its Taylor series: entries
  within about an ulp. It is applied in scalar float arithmetic to
  ``(x2, ω1, 0, ω2)`` and q2 is added back (the drive does not change when
  both angles turn alike), so that rounding is relative to the twist and not
  to angles of hundreds of radians; no numpy array is made per step;
* the guards and their rates are affine in the twist, its rate and ω2 and are
  evaluated as scalars at both ends of the step, with the checks of
  :meth:`DriveIntegrator._first_event` (past -tol, Hermite dip);
* only when a check fires is an event searched, on the Taylor polynomial of
  the exact flow from the piece's start (degree from a bound of the balanced
  norm, so that the truncation is below the rounding, see
  :func:`_taylor_degree`). Guard values and rates along the piece are then
  scalar polynomials in t, and a Newton step costs about a microsecond
  instead of a 7×7 matrix exponential; :func:`select_mode` is mirrored in
  scalars (:meth:`DriveIntegrator._select`, same decisions).

The state is kept as a tuple of floats (:attr:`DriveState.x`); the numpy
array :attr:`DriveState.y` is made only when someone reads it. The smooth
models run the numpy loop (:meth:`DriveIntegrator._advance_general`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from fmu_common.linalg import expm

from .physics import COULOMB, DEAD_ZONE, DriveParameters, motor_voltage

Mode = tuple[int | None, int | None]

TOL_X = 1e-12  # rad: guard band on positions
TOL_W = 1e-10  # rad/s: guard band on speeds
TOL_T = 1e-11  # N·m: guard band on torques
RK4_DT = 1e-4  # s: internal step of the RK4 flow used by the smooth models
MAX_EVENTS = 10_000  # per communication step; more means a Zeno-like mode chatter
# Events are located just past the boundary (guard = -tol); mode selection treats a band wider
# than that as "on the boundary" and decides by the rates.
BAND = 4.0


# The balanced norm of a mode's A times the piece length stays below this, so that the Taylor
# polynomial of the flow over a piece has modest degree and no cancellation (terms <= e^3).
TAYLOR_BETA_MAX = 3.0
_TAYLOR_EPS = 2.0**-60  # relative truncation of the Taylor polynomial (below double rounding)


class DriveState:
    """Continuous state ``y = [q1, ω1, q2, ω2]`` and the discrete mode.

    Immutable by convention. The state is stored as the tuple of floats :attr:`x`;
    :attr:`y` is the same as a read-only numpy array, made on first access (the
    integrator itself never needs it, and an array per step costs more than the step).
    Pickles (FMU state) as ``(x, mode)`` only.
    """

    __slots__ = ("x", "mode", "_y")

    def __init__(self, y: Iterable[float], mode: Mode) -> None:
        x = tuple(float(v) for v in y)
        if len(x) != 4:
            raise ValueError(f"DriveState needs 4 state values [q1, ω1, q2, ω2], got {len(x)}")
        self.x: tuple[float, float, float, float] = x  # type: ignore[assignment]
        self.mode: Mode = mode
        self._y: np.ndarray | None = None

    @property
    def y(self) -> np.ndarray:
        """``[q1, ω1, q2, ω2]`` as a read-only float array (copy it to modify)."""
        y = self._y
        if y is None:
            y = np.array(self.x)
            y.flags.writeable = False
            self._y = y
        return y

    def __reduce__(self) -> tuple[type, tuple]:
        return (DriveState, (self.x, self.mode))

    def __repr__(self) -> str:
        return f"DriveState(y={list(self.x)!r}, mode={self.mode!r})"


_new_object = object.__new__


def _state(x: tuple[float, float, float, float], mode: Mode) -> DriveState:
    """A DriveState from a tuple of floats, without the checks of the constructor (hot path)."""
    s = _new_object(DriveState)
    s.x = x
    s.mode = mode
    s._y = None
    return s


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


# A dip whose cubic Hermite estimate stays above this fraction of the guard's scale is not
# searched: over a piece (<= 1/8 resonance period) the Hermite error is below 1e-3 of that scale.
_DIP_MARGIN = 0.05


def _hermite_min(g0: float, g1: float, r0: float, r1: float, tau: float) -> float:
    """Minimum over [0, tau] of the cubic with values g0, g1 and slopes r0, r1 at the ends."""
    # p(s) = h00 g0 + h10 tau r0 + h01 g1 + h11 tau r1, s in [0, 1]; p'(s) = A s^2 + B s + C
    A = 6.0 * g0 + 3.0 * tau * r0 - 6.0 * g1 + 3.0 * tau * r1
    B = -6.0 * g0 - 4.0 * tau * r0 + 6.0 * g1 - 2.0 * tau * r1
    C = tau * r0
    roots = []
    if abs(A) > 1e-300:
        disc = B * B - 4.0 * A * C
        if disc >= 0.0:
            q = math.sqrt(disc)
            roots = [(-B - q) / (2.0 * A), (-B + q) / (2.0 * A)]
    elif abs(B) > 1e-300:
        roots = [-C / B]
    best = min(g0, g1)
    for sr in roots:
        if 0.0 < sr < 1.0:
            s2, s3 = sr * sr, sr * sr * sr
            value = ((2 * s3 - 3 * s2 + 1) * g0 + (s3 - 2 * s2 + sr) * tau * r0 + (-2 * s3 + 3 * s2) * g1
                     + (s3 - s2) * tau * r1)
            best = min(best, value)
    return best


# -- piecewise-affine models: scalar building blocks of the fast integrator

# A guard of an affine mode as ``(a2, a3, aw, c0, cM, tol)``: its value is
# ``a2·x2 + a3·x3 + aw·ω2 + c0 + cM·M_load`` (x2 = q1 − q2, x3 = ω1 − ω2) and its rate
# ``a2·dx2 + a3·dx3 + aw·dω2``. Same guards, order and tolerances as :func:`guards`.
Guard = tuple[float, float, float, float, float, float]


def _affine_guards(mode: Mode, p: DriveParameters) -> tuple[Guard, ...]:
    """The guards of an affine ``mode`` in the scalar form above (see :func:`guards`)."""
    contact, friction = mode
    d = p.delta
    out: list[Guard] = []
    if contact == 0:
        out += [(-1.0, 0.0, 0.0, d, 0.0, TOL_X), (1.0, 0.0, 0.0, d, 0.0, TOL_X)]
    else:
        side = 1 if contact > 0 else -1
        out.append((float(side), 0.0, 0.0, -d, 0.0, TOL_X))
        if p.d_shaft > 0:
            sign = side if abs(contact) == 1 else -side
            out.append((sign * p.C, sign * p.d_shaft, 0.0, -sign * p.C * side * d, 0.0, TOL_T))
    if friction in (1, -1):
        out.append((0.0, 0.0, float(friction), 0.0, 0.0, TOL_W))
    else:
        # Ts = kC·x2 + kd·x3 + k0 in this contact mode; guards α − (Ts − M) and α + (Ts − M)
        if contact in (1, -1):
            kC, kd, k0 = p.C, p.d_shaft, -p.C * contact * d
        else:
            kC = kd = k0 = 0.0
        out += [(-kC, -kd, 0.0, p.alpha - k0, 1.0, TOL_T), (kC, kd, 0.0, p.alpha + k0, -1.0, TOL_T)]
    return tuple(out)


def _balanced_norm(A: np.ndarray, s: float) -> float:
    """∞-norm of D⁻¹·A·D with D = diag(1, s, 1, s): speeds in units of s, a bound on the flow's growth rate."""
    d = np.array([1.0, s, 1.0, s])
    return float(np.max(np.sum(np.abs(A) * d[None, :] / d[:, None], axis=1)))


def _taylor_degree(beta: float) -> int:
    """Degree n with β^n/(n+1)! <= 2^-60: the relative truncation of the flow's Taylor polynomial."""
    n, term = 2, beta * beta / 6.0
    while term > _TAYLOR_EPS:
        n += 1
        term *= beta / (n + 1)
    return n


class _AffineMode:
    """What the fast integrator keeps per mode: A, the guards, and the propagators per step length."""

    __slots__ = ("mode", "contact", "friction", "A", "guards", "norm", "props", "has_Ts", "cd", "Mf",
                 "x_guards", "w_guard", "w_sign", "w_tol", "t_guards", "needs_dw1")

    def __init__(self, mode: Mode, A: np.ndarray, p: DriveParameters, s: float) -> None:
        self.mode = mode
        self.contact, self.friction = mode
        # For the inlined mode_rhs: Ts = C·(x2 − cd) + d_shaft·x3 in contact, Mf = friction·α.
        self.has_Ts = self.contact in (1, -1)
        self.cd = self.contact * p.delta
        self.Mf = self.friction * p.alpha
        self.A: tuple[float, ...] = tuple(A.ravel().tolist())
        assert self.A[0:4] == (0.0, 1.0, 0.0, 0.0) and self.A[8:12] == (0.0, 0.0, 0.0, float(self.friction != 0))
        self.guards = _affine_guards(mode, p)
        # The same guards sorted by what they read, for the step without event (terms with a zero
        # coefficient left out: same values). On the twist only: (a2, c0, tol, guard); on ω2 only
        # (at most one): the guard, its sign (0.0: none) and tol; the others (shaft torque, load
        # torque): (a2, a3, c0, cM, tol, guard).
        kinds: dict[tuple[bool, ...], list[Guard]] = {}
        for g in self.guards:  # which of x2, x3, ω2, M_load it reads
            kinds.setdefault((g[0] != 0.0, g[1] != 0.0, g[2] != 0.0, g[4] != 0.0), []).append(g)
        self.x_guards = tuple((g[0], g[3], g[5], g) for g in kinds.pop((True, False, False, False), []))
        (self.w_guard,) = kinds.pop((False, False, True, False), [None])
        self.w_sign, self.w_tol = (self.w_guard[2], self.w_guard[5]) if self.w_guard else (0.0, 0.0)
        self.t_guards = tuple((g[0], g[1], g[3], g[4], g[5], g) for gs in kinds.values() for g in gs)
        self.needs_dw1 = any(g[1] != 0.0 for g in self.guards)
        self.norm = _balanced_norm(A, s)
        # τ -> (Φ row-major, Γ row-major) as 28 floats; [Φ, Γ] = expm([[A, B], [0, 0]]·τ)
        self.props: dict[float, tuple[float, ...]] = {}


class DriveIntegrator:
    """Advances :class:`DriveState` over communication steps, with located events.

    Holds only data derived from the parameters (per-mode matrices and propagators), no
    trajectory state: one integrator may serve several states, and results do not depend
    on what it has cached.
    """

    def __init__(self, p: DriveParameters) -> None:
        self.p = p
        # Longest piece between guard checks: an eighth of the shaft's resonance period,
        # so a guard has at most one extremum per piece.
        w_res = math.sqrt(p.C * (1.0 / p.J1 + 1.0 / p.J2))
        self.piece = 0.25 * math.pi / w_res
        self._affine: dict[Mode, tuple[np.ndarray, np.ndarray]] = {}
        self._flows: dict[tuple[Mode, float], tuple[np.ndarray, np.ndarray]] = {}
        self._fast = p.affine
        if self._fast:
            self._w_res = w_res
            self._modes: dict[Mode, _AffineMode] = {}
            # Parameters read once, as plain floats, for the scalar code.
            self._C, self._delta, self._alpha = p.C, p.delta, p.alpha
            self._km, self._ke, self._R, self._J1, self._J2 = p.km, p.ke, p.R, p.J1, p.J2
            self._ka, self._u_max, self._d_shaft, self._d_load = p.ka, p.u_max, p.d_shaft, p.d_load
            self._consts = (p.C, p.km, p.ke, p.R, p.J1, p.J2, p.d_shaft, p.d_load)
            # The event search uses the Taylor polynomial of the flow over a piece: keep its
            # degree modest. With the project's rig this bound is far from active (β ≈ 1.1).
            contacts = (0, 1, -1, 2, -2) if p.d_shaft > 0 else (0, 1, -1)
            top = max(self._mode(m).norm for m in ((c, f) for c in contacts for f in (0, 1, -1)))
            self.piece = min(self.piece, TAYLOR_BETA_MAX / top)

    # -- flows
    def _system(self, mode: Mode) -> tuple[np.ndarray, np.ndarray]:
        """A and B of an affine mode, read off :func:`mode_rhs` (one source of truth)."""
        if mode not in self._affine:
            zero = np.zeros(4)
            f0 = mode_rhs(zero, mode, 0.0, 0.0, self.p)
            A = np.column_stack([mode_rhs(np.eye(4)[j], mode, 0.0, 0.0, self.p) - f0 for j in range(4)])
            B = np.column_stack(
                [mode_rhs(zero, mode, 1.0, 0.0, self.p) - f0, mode_rhs(zero, mode, 0.0, 1.0, self.p) - f0, f0]
            )
            self._affine[mode] = (A, B)
        return self._affine[mode]

    def _exact(self, mode: Mode, tau: float) -> tuple[np.ndarray, np.ndarray]:
        A, B = self._system(mode)
        M = np.zeros((7, 7))
        M[:4, :4] = A * tau
        M[:4, 4:] = B * tau
        E = expm(M)
        return E[:4, :4], E[:4, 4:]

    def flow(self, y: np.ndarray, mode: Mode, tau: float, w: np.ndarray, cached: bool = False) -> np.ndarray:
        """State after ``tau`` seconds in ``mode`` with inputs ``w = [u_r, M_load, 1]``."""
        if self.p.affine:
            if cached:
                key = (mode, tau)
                if key not in self._flows:
                    if len(self._flows) > 256:
                        self._flows.clear()
                    self._flows[key] = self._exact(mode, tau)
                Phi, G = self._flows[key]
            else:
                Phi, G = self._exact(mode, tau)
            return Phi @ y + G @ w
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

    # -- piecewise-affine models: scalar fast path
    def _mode(self, mode: Mode) -> _AffineMode:
        md = self._modes.get(mode)
        if md is None:
            md = self._modes[mode] = _AffineMode(mode, self._system(mode)[0], self.p, self._w_res)
        return md

    def _propagator(self, md: _AffineMode, tau: float) -> tuple[float, ...]:
        """[Φ, Γ] = expm([[A, B], [0, 0]]·tau) of ``md`` as 28 floats (Φ, then Γ, row-major).

        Taylor series in Horner form, without scaling and squaring: tau <= piece keeps the
        balanced norm below TAYLOR_BETA_MAX, and the entries come out within a few ulp
        (:func:`expm`'s squarings leave up to ~1e-14 relative, which a fixed step repeats).
        """
        if len(md.props) > 64:  # e.g. a host with a new step size on every step; values do not depend on it
            md.props.clear()
        A, B = self._system(md.mode)
        M = np.zeros((7, 7))
        M[:4, :4] = A * tau
        M[:4, 4:] = B * tau
        eye = np.eye(7)
        E = eye
        for k in range(_taylor_degree(md.norm * tau) + 2, 0, -1):
            E = eye + (M @ E) / k
        prop = md.props[tau] = tuple(E[:4, :4].ravel().tolist() + E[:4, 4:].ravel().tolist())
        return prop

    def _rhs(self, contact: int, friction: int, q1: float, w1: float, q2: float, w2: float, u_r: float,
             M_load: float) -> tuple[float, float, float, float]:
        """:func:`mode_rhs` of an affine mode in scalars (same operations, same results)."""
        if contact == 1 or contact == -1:
            Ts = self._C * ((q1 - q2) - contact * self._delta) + self._d_shaft * (w1 - w2)
        else:
            Ts = 0.0
        dw1 = (self._km * (u_r - self._ke * w1) / self._R - Ts) / self._J1
        if friction == 0:
            return w1, dw1, 0.0, 0.0
        return w1, dw1, w2, (Ts - friction * self._alpha - self._d_load * w2 - M_load) / self._J2

    def _select(self, q1: float, w1: float, q2: float, w2: float, u_r: float,
                M_load: float) -> tuple[Mode, tuple[float, float, float, float]]:
        """:func:`select_mode` for the affine models, in scalars (same decisions, same snapped state)."""
        C, delta, alpha, d_shaft = self._C, self._delta, self._alpha, self._d_shaft
        x2, x3 = q1 - q2, w1 - w2
        guess = 0 if abs(w2) <= BAND * TOL_W else (1 if w2 > 0 else -1)
        free = self._rhs(0, guess, q1, w1, q2, w2, u_r, M_load)
        dx3 = free[1] - free[3]
        contact = 0
        for side in (1, -1):
            if _leaving(side * x2 - delta, side * x3, side * dx3, BAND * TOL_X):
                contact = side
                if d_shaft > 0:
                    raw = C * (x2 - side * delta) + d_shaft * x3
                    rate = C * x3 + d_shaft * dx3
                    if not _leaving(side * raw, side * rate, 0.0, BAND * TOL_T):
                        contact = 2 * side
                break
        if w2 > BAND * TOL_W:
            friction = 1
        elif w2 < -BAND * TOL_W:
            friction = -1
        else:
            if contact == 1 or contact == -1:
                Ts = C * (x2 - contact * delta) + d_shaft * x3
                stuck = self._rhs(contact, 0, q1, w1, q2, w2, u_r, M_load)
                stuck_rate = C * stuck[0] + d_shaft * stuck[1]  # grad·rhs; rhs[2] = rhs[3] = 0 when stuck
            else:
                Ts = stuck_rate = 0.0
            net = Ts - M_load
            direction = 1 if net > 0 or (net == 0 and stuck_rate > 0) else -1
            if _leaving(direction * net - alpha, direction * stuck_rate, 0.0, BAND * TOL_T):
                friction = direction
            else:
                friction = 0
                w2 = 0.0
        return (contact, friction), (q1, w1, q2, w2)

    def _taylor(self, md: _AffineMode, x: tuple[float, ...], f: tuple[float, ...],
                tau: float) -> tuple[list[float], ...]:
        """Coefficients of the exact flow ``y(t) = x + Σ_{k=1..n} c_k·t^k`` over [0, tau], highest first.

        c_k = A^(k−1)·f / k! with f = y'(0) (the inputs enter only through f). The degree
        makes the truncation relative to the state's change below 2^-60 (see the piece bound).
        """
        n = _taylor_degree(md.norm * tau)
        _, _, _, _, a10, a11, a12, a13, _, _, _, _, a30, a31, a32, a33 = md.A
        sliding = md.friction != 0
        v0, v1, v2, v3 = f
        c0, c1, c2, c3 = [v0], [v1], [v2], [v3]
        for k in range(2, n + 1):
            # rows 0 and 2 of A are dq1/dt = ω1 and dq2/dt = ω2 (0 when stuck), see _AffineMode
            v0, v1, v2, v3 = (v1 / k,
                              ((a10 * v0 + a12 * v2) + (a11 * v1 + a13 * v3)) / k,
                              v3 / k if sliding else 0.0,
                              ((a30 * v0 + a32 * v2) + (a31 * v1 + a33 * v3)) / k)
            c0.append(v0)
            c1.append(v1)
            c2.append(v2)
            c3.append(v3)
        for c in (c0, c1, c2, c3):
            c.reverse()
        return c0, c1, c2, c3

    @staticmethod
    def _taylor_state(coeffs: tuple[list[float], ...], x: tuple[float, ...],
                      t: float) -> tuple[float, float, float, float]:
        out = []
        for c, x0 in zip(coeffs, x, strict=True):
            s = 0.0
            for ck in c:
                s = s * t + ck
            out.append(x0 + s * t)
        return out[0], out[1], out[2], out[3]

    def _locate(self, md: _AffineMode, x: tuple[float, ...], f: tuple[float, ...], tau: float,
                found: list[tuple[Guard, float, float, float, float]],
                coeffs: tuple[list[float], ...] | None) -> tuple[float | None, tuple[list[float], ...]]:
        """Search the guards in ``found`` over [0, tau] as :meth:`_first_event` does, on the Taylor polynomial.

        ``found`` lists ``(guard, g0, g1, r0, r1)`` of the guards that end past -tol or may dip.
        Returns the first crossing (or None) and the Taylor coefficients.
        """
        if coeffs is None:
            coeffs = self._taylor(md, x, f, tau)
        c0, c1, c2, c3 = coeffs
        best: float | None = None
        for (a2, a3, aw, _, _, tol), g0, g1, r0, r1 in found:
            # The guard along the piece: g(t) = g0 + Σ d_k t^k, its rate g'(t).
            ds = [a2 * (k0 - k2) + a3 * (k1 - k3) + aw * k3 for k0, k1, k2, k3 in zip(c0, c1, c2, c3, strict=True)]

            def poly(t: float, ds: list[float] = ds, g0: float = g0) -> tuple[float, float]:
                s = ds_ = 0.0
                for d in ds:
                    ds_ = ds_ * t + s
                    s = s * t + d
                return g0 + s * t, s + ds_ * t

            hi = None
            if g1 < -tol:
                hi = tau
            elif r0 < 0.0 < r1 and _hermite_min(g0, g1, r0, r1, tau) < _DIP_MARGIN * (
                    abs(g0) + abs(g1) + (abs(r0) + abs(r1)) * tau):
                def rate(t: float, poly=poly) -> tuple[float, None]:
                    return -poly(t)[1], None

                t_min = self._root(rate, 0.0, tau, 1e-9 * tau)
                if poly(t_min)[0] < -tol:
                    hi = t_min
            if hi is None:
                continue

            def shifted(t: float, poly=poly, tol: float = tol) -> tuple[float, float]:
                g, r = poly(t)
                return g + tol, r

            t_i = self._root(shifted, 0.0, hi, 1e-15 + 4e-16 * hi, closing=True)
            best = t_i if best is None else min(best, t_i)
        return best, coeffs

    def _reselect_stuck(self, mode: Mode, q1: float, w1: float, q2: float, w2: float, u_r: float,
                        M_load: float) -> tuple[Mode, tuple[float, float, float, float]]:
        """select_mode at the start of a step in a stick mode: the inputs may free the load.

        Shortcut, with the same result, when the state is clearly inside its stick mode
        (outside every band, so select_mode would not look at rates).
        """
        c = mode[0]
        x2 = q1 - q2
        delta = self._delta
        if w2 == 0.0 and self._d_shaft == 0 and (
                (c == 0 and x2 - delta < -BAND * TOL_X and -x2 - delta < -BAND * TOL_X)
                or ((c == 1 or c == -1) and c * x2 - delta > BAND * TOL_X)):
            Ts = self._C * (x2 - c * delta) + self._d_shaft * (w1 - w2) if c else 0.0
            if abs(Ts - M_load) - self._alpha < -BAND * TOL_T:
                return mode, (q1, w1, q2, 0.0)
        return self._select(q1, w1, q2, w2, u_r, M_load)

    # -- public
    def initial_state(self, y0: np.ndarray, u_a: float, M_load: float) -> DriveState:
        """The state at ``y0`` with its mode selected for the given inputs."""
        if self._fast:
            q1, w1, q2, w2 = (float(v) for v in y0)
            mode, x = self._select(q1, w1, q2, w2, motor_voltage(u_a, self.p), M_load)
            return _state(x, mode)
        mode, y = select_mode(np.asarray(y0, dtype=float), motor_voltage(u_a, self.p), M_load, self.p)
        return DriveState(y, mode)

    def advance(self, state: DriveState, u_a: float, M_load: float, h: float) -> tuple[DriveState, int]:
        """State after ``h`` seconds with ``u_a`` and ``M_load`` held; also the number of events."""
        if not self._fast:
            return self._advance_general(state, u_a, M_load, h)
        # Piecewise-affine models, written for the step without event. Same loop as
        # _advance_general: pieces of at most `piece`, the checks of _first_event at each piece's
        # ends, a located event and select_mode when one fires; in scalars.
        u_r = self._ka * u_a  # motor_voltage
        if u_r > self._u_max:
            u_r = self._u_max
        elif u_r < -self._u_max:
            u_r = -self._u_max
        q1, w1, q2, w2 = state.x
        mode = state.mode
        if mode[1] == 0:
            mode, (q1, w1, q2, w2) = self._reselect_stuck(mode, q1, w1, q2, w2, u_r, M_load)
        md = self._modes.get(mode) or self._mode(mode)
        C, km, ke, R, J1, J2, ds, dl = self._consts
        piece = self.piece
        t, events = 0.0, 0
        while t < h:
            tau = piece if piece < h - t else h - t  # min(h - t, piece)
            sliding = md.friction != 0
            # mode_rhs at the piece's start, inlined (same operations): f1 = dω1 when needed, f3 = dω2
            Ts = C * ((q1 - q2) - md.cd) + ds * (w1 - w2) if md.has_Ts else 0.0
            f3 = (Ts - md.Mf - dl * w2 - M_load) / J2 if sliding else 0.0
            coeffs = None
            if tau == h or tau == piece:
                # Fixed step: the cached propagator. The drive does not change when both angles turn
                # by the same amount, so Φ is applied to (x2, ω1, 0, ω2) and q2 added back: rounding
                # is then relative to the twist, not to the angles (q1·Φ - q2·Φ lost ~1e-12 per step).
                (p00, p01, _, p03, p10, p11, _, p13, p20, p21, _, p23, p30, p31, _, p33,
                 g00, g01, g02, g10, g11, g12, g20, g21, g22, g30, g31, g32) = (
                    md.props.get(tau) or self._propagator(md, tau))
                x2 = q1 - q2
                n1 = q2 + ((p00 * x2 + p01 * w1 + p03 * w2) + ((g00 * u_r + g01 * M_load) + g02))
                n2 = (p10 * x2 + p11 * w1 + p13 * w2) + ((g10 * u_r + g11 * M_load) + g12)
                n3 = q2 + ((p20 * x2 + p21 * w1 + p23 * w2) + ((g20 * u_r + g21 * M_load) + g22))
                n4 = (p30 * x2 + p31 * w1 + p33 * w2) + ((g30 * u_r + g31 * M_load) + g32)
            else:
                f1 = (km * (u_r - ke * w1) / R - Ts) / J1
                coeffs = self._taylor(md, (q1, w1, q2, w2), (w1, f1, w2 if sliding else 0.0, f3), tau)
                n1, n2, n3, n4 = self._taylor_state(coeffs, (q1, w1, q2, w2), tau)
            Tse = C * ((n1 - n3) - md.cd) + ds * (n2 - n4) if md.has_Ts else 0.0
            e3 = (Tse - md.Mf - dl * n4 - M_load) / J2 if sliding else 0.0

            # The checks of _first_event on the scalar guards: a guard past -tol at the start is an
            # event there; one past -tol at the end, or one that may dip between, is searched.
            x2a, x2b = q1 - q2, n1 - n3
            dx2a, dx2b = (w1 - w2, n2 - n4) if sliding else (w1, n2)  # dx2 = ω1 − dq2/dt
            at_start = False
            found = None
            for a2, c0, tol, guard in md.x_guards:
                g0 = a2 * x2a + c0
                if g0 < -tol:
                    at_start = True
                    break
                g1 = a2 * x2b + c0
                r0, r1 = a2 * dx2a, a2 * dx2b
                if g1 < -tol or (r0 < 0.0 < r1 and _hermite_min(g0, g1, r0, r1, tau) < _DIP_MARGIN * (
                        abs(g0) + abs(g1) + (abs(r0) + abs(r1)) * tau)):
                    found = [*(found or ()), (guard, g0, g1, r0, r1)]
            sign = md.w_sign
            if sign and not at_start:
                g0, g1, r0, r1 = sign * w2, sign * n4, sign * f3, sign * e3
                if g0 < -md.w_tol:
                    at_start = True
                elif g1 < -md.w_tol or (r0 < 0.0 < r1 and _hermite_min(g0, g1, r0, r1, tau) < _DIP_MARGIN * (
                        abs(g0) + abs(g1) + (abs(r0) + abs(r1)) * tau)):
                    found = [*(found or ()), (md.w_guard, g0, g1, r0, r1)]
            if md.t_guards and not at_start:
                x3a, x3b = w1 - w2, n2 - n4
                if md.needs_dw1:
                    dx3a = (km * (u_r - ke * w1) / R - Ts) / J1 - f3
                    dx3b = (km * (u_r - ke * n2) / R - Tse) / J1 - e3
                else:
                    dx3a = dx3b = 0.0
                for a2, a3, c0, cM, tol, guard in md.t_guards:
                    g0 = a2 * x2a + a3 * x3a + c0 + cM * M_load
                    if g0 < -tol:
                        at_start = True
                        break
                    g1 = a2 * x2b + a3 * x3b + c0 + cM * M_load
                    r0, r1 = a2 * dx2a + a3 * dx3a, a2 * dx2b + a3 * dx3b
                    if g1 < -tol or (r0 < 0.0 < r1 and _hermite_min(g0, g1, r0, r1, tau) < _DIP_MARGIN * (
                            abs(g0) + abs(g1) + (abs(r0) + abs(r1)) * tau)):
                        found = [*(found or ()), (guard, g0, g1, r0, r1)]

            if at_start:
                t_event = 0.0
            elif found is None:
                q1, w1, q2, w2 = n1, n2, n3, n4
                t = h if tau == h - t else t + tau
                continue
            else:
                f1 = (km * (u_r - ke * w1) / R - Ts) / J1
                t_event, coeffs = self._locate(md, (q1, w1, q2, w2), (w1, f1, w2 if sliding else 0.0, f3), tau,
                                               found, coeffs)
                if t_event is None:  # a dip that does not reach the boundary
                    q1, w1, q2, w2 = n1, n2, n3, n4
                    t = h if tau == h - t else t + tau
                    continue
                if t_event == tau:
                    q1, w1, q2, w2 = n1, n2, n3, n4
                else:
                    q1, w1, q2, w2 = self._taylor_state(coeffs, (q1, w1, q2, w2), t_event)
            t += t_event
            mode, (q1, w1, q2, w2) = self._select(q1, w1, q2, w2, u_r, M_load)
            md = self._modes.get(mode) or self._mode(mode)
            events += 1
            if events > MAX_EVENTS:
                raise ValueError(f"more than {MAX_EVENTS} mode changes in one step (mode chatter near {mode})")
        s = _new_object(DriveState)
        s.x, s.mode, s._y = (q1, w1, q2, w2), md.mode, None
        return s, events

    def _advance_general(self, state: DriveState, u_a: float, M_load: float, h: float) -> tuple[DriveState, int]:
        """:meth:`advance` for any model (the smooth ones: RK4 flow), on numpy arrays."""
        p = self.p
        u_r = motor_voltage(u_a, p)
        w = np.array([u_r, M_load, 1.0])
        y, mode = state.y, state.mode
        # The mode may change with the inputs (e.g. stick under a new load torque).
        mode, y = select_mode(y, u_r, M_load, p) if mode[1] == 0 else (mode, y)
        t, events = 0.0, 0
        while t < h:
            tau = min(h - t, self.piece)
            whole = tau == h
            y1 = self.flow(y, mode, tau, w, cached=whole or tau == self.piece)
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
        return DriveState(y, mode), events
