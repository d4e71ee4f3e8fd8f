"""Event-located integration of the drive over one communication step, in plain Python.

With the default models (dead zone, Coulomb friction) the drive is piecewise affine: inside
one *mode* ``y' = A·y + B·[u_r, M_load, 1]`` and the exact solution is a matrix exponential. A
mode is a pair

* ``contact``: +1 / −1 shaft in contact on the positive / negative side, 0 inside the gap,
  +2 / −2 beyond the gap but with the damped torque clamped at zero (only with
  ``d_shaft > 0``); ``None`` for the smooth shaft;
* ``friction``: +1 / −1 load sliding forwards / backwards, 0 load stuck; ``None`` for the
  smooth friction.

Each mode holds while its *guards* stay >= 0: contact at ``|x2| = δ``, a zero of ω2, and
``|Ts − M_load| = α`` for stick/slip. A step is cut into pieces of at most an eighth of the
shaft's resonance period (a guard then has at most one extremum per piece). At the ends of each
piece every guard and its rate are checked: a guard past ``-tol`` at the start is an event
there; one past ``-tol`` at the end, or one whose cubic Hermite estimate dips low in between,
is searched, by safeguarded Newton iteration along the exact flow, and the integration restarts
at the crossing in the mode chosen by :func:`select_mode`. The result does not depend on the
communication step.

The flow inside a mode:

* piecewise-affine models (the defaults): the propagator ``[Φ, Γ] = exp([[A, B], [0, 0]]·τ)``
  of each mode, built once per step length τ by its Taylor series, is applied to
  ``(x2, ω1, 0, ω2)`` and q2 added back (the drive does not change when both angles turn
  alike, so rounding is relative to the twist and not to angles of hundreds of radians). An
  event is searched on the Taylor polynomial of the flow from the piece's start, whose degree
  puts the truncation below the rounding (:func:`_taylor_degree`). The step without event is
  written out (it is the common case: a few µs);
* a smooth model: classical RK4 with steps of at most ``RK4_DT`` (no closed form).

``tests/plant_oracle.py`` runs the same automaton on numpy arrays with scipy's exponential;
the tests compare the two.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

from fmu_common.drive import amplifier_output
from fmu_common.linalg import taylor_expm
from fmu_common.ode import rk4

from .law import COULOMB, DEAD_ZONE, DriveParameters, motor_voltage

Mode = tuple[int | None, int | None]
State4 = tuple[float, float, float, float]

TOL_X = 1e-12  # rad: guard band on positions
TOL_W = 1e-10  # rad/s: guard band on speeds
TOL_T = 1e-11  # N·m: guard band on torques
RK4_DT = 1e-4  # s: internal step of the RK4 flow used by the smooth models
MAX_EVENTS = 10_000  # per communication step; more means a Zeno-like mode chatter
#: Pieces of one communication step at most: a drive whose fastest mode needs more (a stiffness
#: or a constant of 1e300, which the ranges admit) is refused instead of stepping for ever.
MAX_PIECES = 100_000
# Events are located just past the boundary (guard = -tol); mode selection treats a band wider
# than that as "on the boundary" and decides by the rates.
BAND = 4.0
# The balanced norm of a mode's A times the piece length stays below this, so that the Taylor
# polynomial of the flow over a piece has modest degree and no cancellation (terms <= e^3).
TAYLOR_BETA_MAX = 3.0
_TAYLOR_EPS = 2.0**-60  # relative truncation of the Taylor polynomial (below double rounding)
# A dip whose cubic Hermite estimate stays above this fraction of the guard's scale is not
# searched: over a piece (<= 1/8 resonance period) the Hermite error is below 1e-3 of that scale.
_DIP_MARGIN = 0.05


class DriveState:
    """Continuous state ``x = (q1, ω1, q2, ω2)`` [rad, rad/s, rad, rad/s] and the discrete mode.

    Immutable by convention; pickles (FMU state) as ``(x, mode)``.
    """

    __slots__ = ("x", "mode")

    def __init__(self, y: Iterable[float], mode: Mode) -> None:
        x = tuple(float(v) for v in y)
        if len(x) != 4:
            raise ValueError(f"DriveState needs 4 state values [q1, ω1, q2, ω2], got {len(x)}")
        self.x: State4 = x  # type: ignore[assignment]
        self.mode: Mode = mode

    def __reduce__(self) -> tuple[type, tuple]:
        return (DriveState, (self.x, self.mode))

    def __repr__(self) -> str:
        return f"DriveState(x={self.x!r}, mode={self.mode!r})"


_new_object = object.__new__


def _state(x: State4, mode: Mode) -> DriveState:
    """A DriveState from a tuple of floats, without the checks of the constructor (hot path)."""
    s = _new_object(DriveState)
    s.x = x
    s.mode = mode
    return s


# ---------------------------------------------------------------------------------------- the model
def shaft_in_mode(contact: int | None, x2: float, x3: float, p: DriveParameters) -> tuple[float, float]:
    """Shaft torque [N·m] in ``contact`` mode, and its slope in the twist dTs/dx2 [N·m/rad].

    (Its slope in the twist rate is ``d_shaft`` in contact and under the smooth shaft, else 0.)
    """
    if contact is None:
        ta = math.tanh(p.a * x2)
        return p.C * (x2 - p.delta * ta) + p.d_shaft * x3, p.C * (1.0 - p.a * p.delta * (1.0 - ta * ta))
    if contact == 1 or contact == -1:
        return p.C * (x2 - contact * p.delta) + p.d_shaft * x3, p.C
    return 0.0, 0.0


def mode_rhs(mode: Mode, q1: float, w1: float, q2: float, w2: float, u_r: float, M_load: float,
             p: DriveParameters) -> State4:
    """dy/dt in ``mode`` at ``y = (q1, ω1, q2, ω2)`` with motor voltage ``u_r`` [V] [rad/s, rad/s², rad/s, rad/s²]."""
    contact, friction = mode
    Ts = shaft_in_mode(contact, q1 - q2, w1 - w2, p)[0] if contact != 0 else 0.0
    dw1 = (p.km * (u_r - p.ke * w1) / p.R - Ts) / p.J1
    if friction == 0:
        return w1, dw1, 0.0, 0.0
    Mf = p.alpha * math.tanh(p.b * w2) if friction is None else friction * p.alpha
    return w1, dw1, w2, (Ts - Mf - p.d_load * w2 - M_load) / p.J2


def _leaving(value: float, rate: float, accel: float, tol: float) -> bool:
    """Whether a quantity is positive, or on its boundary and about to become positive."""
    if value > tol:
        return True
    if value < -tol:
        return False
    if rate != 0.0:
        return rate > 0.0
    return accel > 0.0


def select_mode(q1: float, w1: float, q2: float, w2: float, u_r: float, M_load: float,
                p: DriveParameters) -> tuple[Mode, State4]:
    """Mode valid at ``y = (q1, ω1, q2, ω2)``, using rates to decide on a boundary; returns the (snapped) state.

    On entering stick the load speed is set to exactly zero.
    """
    x2, x3 = q1 - q2, w1 - w2
    coulomb = p.friction_model == COULOMB
    # Rate of x3 with the shaft open: decides the side when x2 sits on ±δ with x3 = 0.
    guess = (0 if abs(w2) <= BAND * TOL_W else (1 if w2 > 0 else -1)) if coulomb else None
    free = mode_rhs((0, guess), q1, w1, q2, w2, u_r, M_load, p)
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
    if coulomb:
        if w2 > BAND * TOL_W:
            friction = 1
        elif w2 < -BAND * TOL_W:
            friction = -1
        else:
            Ts, slope = shaft_in_mode(contact, x2, x3, p)
            damping = p.d_shaft if contact is None or contact == 1 or contact == -1 else 0.0
            stuck = mode_rhs((contact, 0), q1, w1, q2, w2, u_r, M_load, p)
            stuck_rate = slope * stuck[0] + damping * stuck[1]  # dTs/dt; the load's rates are 0 when stuck
            net = Ts - M_load
            direction = 1 if net > 0 or (net == 0 and stuck_rate > 0) else -1
            if _leaving(direction * net - p.alpha, direction * stuck_rate, 0.0, BAND * TOL_T):
                friction = direction
            else:
                friction = 0
                w2 = 0.0
    return (contact, friction), (q1, w1, q2, w2)


# ---------------------------------------------------------------------------------------- guards
def guards(mode: Mode, q1: float, w1: float, q2: float, w2: float, f: State4, M_load: float,
           p: DriveParameters) -> list[tuple[float, float, float]]:
    """``(value, rate, tol)`` of each guard of ``mode`` at ``y`` (whose derivative is ``f``).

    A mode holds while all its guards are >= 0. The piecewise-affine modes use the same guards
    in the scalar form of :func:`_affine_guards`.
    """
    contact, friction = mode
    x2, x3 = q1 - q2, w1 - w2
    dx2, dx3 = f[0] - f[2], f[1] - f[3]
    out = []
    if contact is not None:
        if contact == 0:
            out += [(p.delta - x2, -dx2, TOL_X), (x2 + p.delta, dx2, TOL_X)]
        else:
            side = 1 if contact > 0 else -1
            out.append((side * x2 - p.delta, side * dx2, TOL_X))
            if p.d_shaft > 0:
                raw = p.C * (x2 - side * p.delta) + p.d_shaft * x3
                sign = side if abs(contact) == 1 else -side  # contact: torque on its side; clamped: opposite
                out.append((sign * raw, sign * (p.C * dx2 + p.d_shaft * dx3), TOL_T))
    if friction == 1 or friction == -1:
        out.append((friction * w2, friction * f[3], TOL_W))
    elif friction == 0:
        Ts, slope = shaft_in_mode(contact, x2, x3, p)
        damping = p.d_shaft if contact is None or contact == 1 or contact == -1 else 0.0
        net, rate = Ts - M_load, slope * dx2 + damping * dx3
        out += [(p.alpha - net, -rate, TOL_T), (p.alpha + net, rate, TOL_T)]
    return out


# A guard of an affine mode as ``(a2, a3, aw, c0, cM, tol)``: its value is
# ``a2·x2 + a3·x3 + aw·ω2 + c0 + cM·M_load`` (x2 = q1 − q2, x3 = ω1 − ω2) and its rate
# ``a2·dx2 + a3·dx3 + aw·dω2``. Same guards, order and tolerances as :func:`guards`.
Guard = tuple[float, float, float, float, float, float]
#: What :meth:`DriveIntegrator._guards_over` returns for a guard past its band at a piece's start
#: (compared by identity).
_AT_START: list = []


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


def _dips(g0: float, g1: float, r0: float, r1: float, tau: float) -> bool:
    """Whether a guard inside at both ends of a piece (falling, then rising) may turn low enough to cross."""
    return _hermite_min(g0, g1, r0, r1, tau) < _DIP_MARGIN * (abs(g0) + abs(g1) + (abs(r0) + abs(r1)) * tau)


def _root(fun: Callable[[float], tuple[float, float | None]], lo: float, hi: float, xtol: float) -> float:
    """Zero of ``fun`` in [lo, hi] with fun(lo) > 0 >= fun(hi), to ``xtol``; returns a point with fun <= 0.

    ``fun`` returns ``(f, df)``; Newton steps where df is known, bisection otherwise or when a
    Newton step leaves the bracket. A converged Newton step is pushed 0.9·xtol past the root, so
    the bracket closes at the next evaluation (without it, convergence on the side fun > 0 could
    only shrink the bracket by bisection towards the far end: ~40 more evaluations).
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
        if df and abs(t_new - t) < 0.5 * xtol:
            t_new = t + 0.9 * xtol if f > 0 else t - 0.9 * xtol
        if not lo < t_new < hi:
            t_new = 0.5 * (lo + hi)
        t = t_new
        f, df = fun(t)
    return hi


def _crossing(along: Callable[[float], tuple[float, float]], g1: float, dips: bool, tau: float,
              tol: float) -> float | None:
    """When a guard, ``along(t) -> (value, rate)`` over [0, tau], first reaches ``-tol``; None if it does not.

    ``g1`` is its value at ``tau``; ``dips`` says whether it may dip below in between (both
    ends inside): then its minimum is found first.
    """
    hi = None
    if g1 < -tol:
        hi = tau
    elif dips:
        t_min = _root(lambda t: (-along(t)[1], None), 0.0, tau, 1e-9 * tau)
        if along(t_min)[0] < -tol:
            hi = t_min
    if hi is None:
        return None

    def shifted(t: float) -> tuple[float, float]:
        g, r = along(t)
        return g + tol, r

    # Located just past the boundary (g = -tol), so that the next mode starts inside.
    return _root(shifted, 0.0, hi, 1e-15 + 4e-16 * hi)


# ---------------------------------------------------------------------------------------- affine modes
def _balanced_norm(A: tuple[float, ...], s: float) -> float:
    """∞-norm of D⁻¹·A·D, D = diag(1, s, 1, s), A row-major 4×4: speeds in units of s, a bound on the flow's growth."""
    d = (1.0, s, 1.0, s)
    return max(sum(abs(A[4 * i + j]) * d[j] / d[i] for j in range(4)) for i in range(4))


def _taylor_degree(beta: float) -> int:
    """Degree n with β^n/(n+1)! <= 2^-60: the relative truncation of the flow's Taylor polynomial."""
    n, term = 2, beta * beta / 6.0
    while term > _TAYLOR_EPS:
        n += 1
        term *= beta / (n + 1)
    return n


class _AffineMode:
    """What the integrator keeps per affine mode: A, B, the guards, and the propagators per step length."""

    __slots__ = ("mode", "contact", "friction", "A", "B", "guards", "norm", "props", "has_Ts", "cd", "Mf",
                 "x_guards", "w_guard", "w_sign", "w_tol", "t_guards", "needs_dw1", "sliding")

    def __init__(self, mode: Mode, p: DriveParameters, s: float) -> None:
        self.mode = mode
        self.contact, self.friction = mode
        self.sliding = self.friction != 0  # the load moves: dq2/dt = ω2
        # A and B read off mode_rhs (one source of truth): columns of y' at unit states and inputs.
        f0 = mode_rhs(mode, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, p)
        cols = [mode_rhs(mode, *(float(i == j) for i in range(4)), 0.0, 0.0, p) for j in range(4)]
        self.A: tuple[float, ...] = tuple(cols[j][i] - f0[i] for i in range(4) for j in range(4))
        u_col = mode_rhs(mode, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, p)
        m_col = mode_rhs(mode, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, p)
        self.B: tuple[float, ...] = tuple(v for i in range(4) for v in (u_col[i] - f0[i], m_col[i] - f0[i], f0[i]))
        assert self.A[0:4] == (0.0, 1.0, 0.0, 0.0) and self.A[8:12] == (0.0, 0.0, 0.0, float(self.friction != 0))
        # For the inlined mode_rhs: Ts = C·(x2 − cd) + d_shaft·x3 in contact, Mf = friction·α.
        self.has_Ts = self.contact in (1, -1)
        self.cd = self.contact * p.delta
        self.Mf = self.friction * p.alpha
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
        self.norm = _balanced_norm(self.A, s)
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
        self._affine = p.affine
        if self._affine:
            self._w_res = w_res
            self._modes: dict[Mode, _AffineMode] = {}
            self._consts = (p.C, p.km, p.ke, p.R, p.J1, p.J2, p.d_shaft, p.d_load)
            # The event search uses the Taylor polynomial of the flow over a piece: keep its
            # degree modest. With the project's rig this bound is far from active (β ≈ 1.1).
            contacts = (0, 1, -1, 2, -2) if p.d_shaft > 0 else (0, 1, -1)
            top = max(self._mode(m).norm for m in ((c, f) for c in contacts for f in (0, 1, -1)))
            self.piece = min(self.piece, TAYLOR_BETA_MAX / top)

    # -- public
    def initial_state(self, y0: Iterable[float], u_a: float, M_load: float) -> DriveState:
        """The state at ``y0 = (q1, ω1, q2, ω2)`` with its mode selected for the given inputs."""
        q1, w1, q2, w2 = (float(v) for v in y0)
        mode, x = select_mode(q1, w1, q2, w2, motor_voltage(u_a, self.p), M_load, self.p)
        return _state(x, mode)

    def advance(self, state: DriveState, u_a: float, M_load: float, h: float) -> tuple[DriveState, int]:
        """State after ``h`` seconds with ``u_a`` [V] and ``M_load`` [N·m] held; also the number of events.

        Raises ValueError when the step would take more than :data:`MAX_PIECES` pieces.
        """
        if not h <= MAX_PIECES * self.piece:
            raise ValueError(f"a step of {h:g} s needs more than {MAX_PIECES} pieces of {self.piece:.3g} s: the "
                             "drive's fastest mode is far beyond a physical drive (check C, km, ke, R, J1, J2, "
                             "d_shaft, d_load)")
        if self._affine:
            return self._advance_affine(state, u_a, M_load, h)
        return self._advance_smooth(state, u_a, M_load, h)

    # -- affine modes: the exact flow
    def _mode(self, mode: Mode) -> _AffineMode:
        md = self._modes.get(mode)
        if md is None:
            md = self._modes[mode] = _AffineMode(mode, self.p, self._w_res)
        return md

    def _propagator(self, md: _AffineMode, tau: float) -> tuple[float, ...]:
        """[Φ, Γ] = expm([[A, B], [0, 0]]·tau) of ``md`` as 28 floats (Φ, then Γ, row-major).

        The Taylor series without scaling and squaring: tau <= piece keeps the balanced norm
        below TAYLOR_BETA_MAX, and the entries come out within an ulp or two.
        """
        if len(md.props) > 64:  # e.g. a host with a new step size on every step; values do not depend on it
            md.props.clear()
        M = [[0.0] * 7 for _ in range(7)]
        for i in range(4):
            M[i][:4] = [a * tau for a in md.A[4 * i:4 * i + 4]]
            M[i][4:] = [b * tau for b in md.B[3 * i:3 * i + 3]]
        E = taylor_expm(M, _taylor_degree(md.norm * tau) + 2)
        prop = md.props[tau] = tuple([v for row in E[:4] for v in row[:4]] + [v for row in E[:4] for v in row[4:]])
        return prop

    def _taylor(self, md: _AffineMode, f: tuple[float, ...], tau: float) -> tuple[list[float], ...]:
        """Coefficients of the exact flow ``y(t) = x + Σ_{k=1..n} c_k·t^k`` over [0, tau], highest first.

        c_k = A^(k−1)·f / k! with f = y'(0) (the inputs enter only through f). The degree
        makes the truncation relative to the state's change below 2^-60 (see the piece bound).
        """
        n = _taylor_degree(md.norm * tau)
        _, _, _, _, a10, a11, a12, a13, _, _, _, _, a30, a31, a32, a33 = md.A
        sliding = md.sliding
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
    def _taylor_state(coeffs: tuple[list[float], ...], x: tuple[float, ...], t: float) -> State4:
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
        """The first crossing over [0, tau] of the guards in ``found`` (or None), and the Taylor coefficients.

        ``found`` lists ``(guard, g0, g1, r0, r1)`` of the guards that end past -tol or may dip;
        each is followed along the Taylor polynomial of the flow.
        """
        if coeffs is None:
            coeffs = self._taylor(md, f, tau)
        c0, c1, c2, c3 = coeffs
        best: float | None = None
        for (a2, a3, aw, _, _, tol), g0, g1, r0, r1 in found:
            # The guard along the piece: g(t) = g0 + Σ d_k t^k, its rate g'(t).
            ds = [a2 * (k0 - k2) + a3 * (k1 - k3) + aw * k3 for k0, k1, k2, k3 in zip(c0, c1, c2, c3, strict=True)]

            def along(t: float, ds: list[float] = ds, g0: float = g0) -> tuple[float, float]:
                s = ds_ = 0.0
                for d in ds:
                    ds_ = ds_ * t + s
                    s = s * t + d
                return g0 + s * t, s + ds_ * t

            t_i = _crossing(along, g1, g1 >= -tol and r0 < 0.0 < r1 and _dips(g0, g1, r0, r1, tau), tau, tol)
            if t_i is not None:
                best = t_i if best is None else min(best, t_i)
        return best, coeffs

    def _reselect_stuck(self, mode: Mode, q1: float, w1: float, q2: float, w2: float, u_r: float,
                        M_load: float) -> tuple[Mode, State4]:
        """select_mode at the start of a step in a stick mode: the inputs may free the load.

        Shortcut, with the same result, when the state is clearly inside its stick mode
        (outside every band, so select_mode would not look at rates).
        """
        p = self.p
        c = mode[0]
        x2 = q1 - q2
        delta = p.delta
        if w2 == 0.0 and p.d_shaft == 0 and (
                (c == 0 and x2 - delta < -BAND * TOL_X and -x2 - delta < -BAND * TOL_X)
                or ((c == 1 or c == -1) and c * x2 - delta > BAND * TOL_X)):
            Ts = p.C * (x2 - c * delta) + p.d_shaft * (w1 - w2) if c else 0.0
            if abs(Ts - M_load) - p.alpha < -BAND * TOL_T:
                return mode, (q1, w1, q2, 0.0)
        return select_mode(q1, w1, q2, w2, u_r, M_load, p)

    def _advance_affine(self, state: DriveState, u_a: float, M_load: float, h: float) -> tuple[DriveState, int]:
        # Pieces of at most `piece`: the flow to the piece's end (written out for a full piece, the
        # common case), the checks of the module docstring on the scalar guards (_guards_over), and
        # a located event (_first_crossing) and select_mode when one fires.
        p = self.p
        u_r = amplifier_output(u_a, p.ka, p.u_max)  # motor_voltage, one call less on the hot path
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
            sliding = md.sliding
            # mode_rhs at the piece's start, inlined (same operations): f1 = dω1 when needed, f3 = dω2
            x2a = q1 - q2
            Ts = C * (x2a - md.cd) + ds * (w1 - w2) if md.has_Ts else 0.0
            f3 = (Ts - md.Mf - dl * w2 - M_load) / J2 if sliding else 0.0
            coeffs = None
            if tau == h or tau == piece:
                # Fixed step: the cached propagator, applied to (x2, ω1, 0, ω2) with q2 added back.
                (p00, p01, _, p03, p10, p11, _, p13, p20, p21, _, p23, p30, p31, _, p33,
                 g00, g01, g02, g10, g11, g12, g20, g21, g22, g30, g31, g32) = (
                    md.props.get(tau) or self._propagator(md, tau))
                n1 = q2 + ((p00 * x2a + p01 * w1 + p03 * w2) + ((g00 * u_r + g01 * M_load) + g02))
                n2 = (p10 * x2a + p11 * w1 + p13 * w2) + ((g10 * u_r + g11 * M_load) + g12)
                n3 = q2 + ((p20 * x2a + p21 * w1 + p23 * w2) + ((g20 * u_r + g21 * M_load) + g22))
                n4 = (p30 * x2a + p31 * w1 + p33 * w2) + ((g30 * u_r + g31 * M_load) + g32)
            else:
                f1 = (km * (u_r - ke * w1) / R - Ts) / J1
                coeffs = self._taylor(md, (w1, f1, w2 if sliding else 0.0, f3), tau)
                n1, n2, n3, n4 = self._taylor_state(coeffs, (q1, w1, q2, w2), tau)
            x2b = n1 - n3
            Tse = C * (x2b - md.cd) + ds * (n2 - n4) if md.has_Ts else 0.0
            e3 = (Tse - md.Mf - dl * n4 - M_load) / J2 if sliding else 0.0
            found = self._guards_over(md, tau, x2a, x2b, w1, w2, n2, n4, Ts, f3, Tse, e3, u_r, M_load)
            if found is None:
                q1, w1, q2, w2 = n1, n2, n3, n4
                t = h if tau == h - t else t + tau
                continue
            if found is _AT_START:
                t_event = 0.0
            else:
                t_event, end = self._first_crossing(md, found, (q1, w1, q2, w2), (n1, n2, n3, n4), Ts, f3, u_r, tau,
                                                    coeffs)
                if t_event is None:  # a dip that does not reach the boundary
                    q1, w1, q2, w2 = n1, n2, n3, n4
                    t = h if tau == h - t else t + tau
                    continue
                q1, w1, q2, w2 = end
            t += t_event
            mode, (q1, w1, q2, w2) = select_mode(q1, w1, q2, w2, u_r, M_load, p)
            md = self._modes.get(mode) or self._mode(mode)
            events += 1
            if events > MAX_EVENTS:
                raise ValueError(f"more than {MAX_EVENTS} mode changes in one step (mode chatter near {mode})")
        return _state((q1, w1, q2, w2), md.mode), events

    def _guards_over(self, md: _AffineMode, tau: float, x2a: float, x2b: float, w1: float, w2: float, n2: float,
                     n4: float, Ts: float, f3: float, Tse: float, e3: float, u_r: float,
                     M_load: float) -> list[tuple[Guard, float, float, float, float]] | None:
        """Which guards of ``md`` fire over a piece of ``tau`` s, from their values and rates at its two ends.

        At the start the twist is ``x2a``, the speeds ``w1``, ``w2``, the shaft torque ``Ts`` and
        dω2 ``f3``; at the end ``x2b``, ``n2``, ``n4``, ``Tse``, ``e3``. A guard past -tol at the
        start is an event there: :data:`_AT_START`. Else the ``(guard, g0, g1, r0, r1)`` of those
        past -tol at the end, or that may dip between, to be searched (None: none).
        """
        dx2a, dx2b = (w1 - w2, n2 - n4) if md.sliding else (w1, n2)  # dx2 = ω1 − dq2/dt
        found = None
        for a2, c0, tol, guard in md.x_guards:
            g0 = a2 * x2a + c0
            if g0 < -tol:
                return _AT_START
            g1 = a2 * x2b + c0
            r0, r1 = a2 * dx2a, a2 * dx2b
            if g1 < -tol or (r0 < 0.0 < r1 and _dips(g0, g1, r0, r1, tau)):
                found = [*(found or ()), (guard, g0, g1, r0, r1)]
        sign = md.w_sign
        if sign:
            g0, g1, r0, r1 = sign * w2, sign * n4, sign * f3, sign * e3
            if g0 < -md.w_tol:
                return _AT_START
            if g1 < -md.w_tol or (r0 < 0.0 < r1 and _dips(g0, g1, r0, r1, tau)):
                found = [*(found or ()), (md.w_guard, g0, g1, r0, r1)]
        if md.t_guards:
            x3a, x3b = w1 - w2, n2 - n4
            if md.needs_dw1:
                _, km, ke, R, J1, _, _, _ = self._consts
                dx3a = (km * (u_r - ke * w1) / R - Ts) / J1 - f3
                dx3b = (km * (u_r - ke * n2) / R - Tse) / J1 - e3
            else:
                dx3a = dx3b = 0.0
            for a2, a3, c0, cM, tol, guard in md.t_guards:
                g0 = a2 * x2a + a3 * x3a + c0 + cM * M_load
                if g0 < -tol:
                    return _AT_START
                g1 = a2 * x2b + a3 * x3b + c0 + cM * M_load
                r0, r1 = a2 * dx2a + a3 * dx3a, a2 * dx2b + a3 * dx3b
                if g1 < -tol or (r0 < 0.0 < r1 and _dips(g0, g1, r0, r1, tau)):
                    found = [*(found or ()), (guard, g0, g1, r0, r1)]
        return found

    def _first_crossing(self, md: _AffineMode, found: list[tuple[Guard, float, float, float, float]], x: State4,
                        end: State4, Ts: float, f3: float, u_r: float, tau: float,
                        coeffs: tuple[list[float], ...] | None) -> tuple[float | None, State4]:
        """When the first of the guards ``found`` crosses over the piece ``x`` -> ``end`` (``tau`` s), and the state.

        None (and ``end``) for a dip that does not reach the boundary. ``coeffs``: the piece's
        Taylor coefficients if it has them already.
        """
        _, km, ke, R, J1, _, _, _ = self._consts
        w1, w2 = x[1], x[3]
        f1 = (km * (u_r - ke * w1) / R - Ts) / J1
        t_event, coeffs = self._locate(md, x, (w1, f1, w2 if md.sliding else 0.0, f3), tau, found, coeffs)
        if t_event is None or t_event == tau:
            return t_event, end
        return t_event, self._taylor_state(coeffs, x, t_event)

    # -- smooth models: RK4
    def _flow(self, y: State4, mode: Mode, tau: float, u_r: float, M_load: float) -> State4:
        """State after ``tau`` seconds in ``mode`` (RK4, steps of at most RK4_DT)."""
        p = self.p
        n = max(1, math.ceil(tau / RK4_DT - 1e-9))
        return rk4(lambda q1, w1, q2, w2: mode_rhs(mode, q1, w1, q2, w2, u_r, M_load, p), y, tau / n,
                   n)  # type: ignore[return-value]

    def _guards_at(self, y: State4, mode: Mode, u_r: float, M_load: float) -> list[tuple[float, float, float]]:
        return guards(mode, *y, mode_rhs(mode, *y, u_r, M_load, self.p), M_load, self.p)

    def _first_event(self, y0: State4, y1: State4, mode: Mode, tau: float, u_r: float, M_load: float) -> float | None:
        """Time of the first guard crossing in [0, tau] along the RK4 flow from ``y0`` (``y1`` at tau), or None."""
        start = self._guards_at(y0, mode, u_r, M_load)
        end = self._guards_at(y1, mode, u_r, M_load)
        if any(g0 < -tol for g0, _, tol in start):
            return 0.0
        best: float | None = None
        for i, ((g0, r0, tol), (g1, r1, _)) in enumerate(zip(start, end, strict=True)):
            def along(t: float, i: int = i) -> tuple[float, float]:
                g, r, _ = self._guards_at(self._flow(y0, mode, t, u_r, M_load), mode, u_r, M_load)[i]
                return g, r

            t_i = _crossing(along, g1, g1 >= -tol and r0 < 0.0 < r1 and _dips(g0, g1, r0, r1, tau), tau, tol)
            if t_i is not None:
                best = t_i if best is None else min(best, t_i)
        return best

    def _advance_smooth(self, state: DriveState, u_a: float, M_load: float, h: float) -> tuple[DriveState, int]:
        p = self.p
        u_r = motor_voltage(u_a, p)
        y, mode = state.x, state.mode
        if mode[1] == 0:  # the inputs may free the load
            mode, y = select_mode(*y, u_r, M_load, p)
        t, events = 0.0, 0
        while t < h:
            tau = min(h - t, self.piece)
            y1 = self._flow(y, mode, tau, u_r, M_load)
            t_event = self._first_event(y, y1, mode, tau, u_r, M_load)
            if t_event is None:
                y = y1
                t = h if tau == h - t else t + tau
                continue
            y = self._flow(y, mode, t_event, u_r, M_load) if t_event > 0.0 else y
            t += t_event
            mode, y = select_mode(*y, u_r, M_load, p)
            events += 1
            if events > MAX_EVENTS:
                raise ValueError(f"more than {MAX_EVENTS} mode changes in one step (mode chatter near {mode})")
        return _state(y, mode), events
