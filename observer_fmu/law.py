"""State observer of the two-mass drive: ω1, ω2, x2 = q1 − q2, x3 = ω1 − ω2 from the encoders.

Plain functions in plain Python, no FMI (the adapter is :mod:`observer_fmu.fmu`).
README.md has the equations and the design.

Model: the drive's equations with its known coefficients, a nominal backlash and friction,
and two unknown torques as states::

    q1' = ω1        J1·ω1' = km·(u_r − ke·ω1)/R − Ts(q1 − q2) − d1
    q2' = ω2        J2·ω2' = Ts(q1 − q2) − α·tanh(b·ω2) − d2
    d1' = 0         d2' = 0                       (random walks in the filter)

with u_r = clip(ka·u_a, ±u_max) the amplifier's output for the applied command u_a,
Ts(x2) = C·(x2 − clip(x2, −δ, δ)) the dead-zone shaft with the nominal half gap δ, and d1,
d2 what the model does not know (motor side: its friction, model errors; load side: the load
torque, the error of the nominal friction and backlash). The measurements are the encoders'
decoded angles (and, if fitted, the tachometer) of a sample taken at ``t_sample``.

Per communication step [t_k, t_k + h] with u_a held:

* **prediction**: the model integrated by classical RK4 (substeps of at most ``MAX_SUBSTEP``);
* **correction**, when a new sample arrives: a Kalman filter on the model linearized in
  contact. The estimate of the instant the sample was taken (kept in the history) is
  corrected, x⁺ = x⁻ + K·(y − H·x⁻), K = P⁻Hᵀ(HP⁻Hᵀ + R)⁻¹, and the steps since then are
  predicted again with the commands applied meanwhile: the sensor's delay is compensated and
  the output is the estimate of t_k + h;
* **covariance**: P⁻ = Φ P⁺ Φᵀ + Q over the interval between samples, with a small base
  process noise Q (the model is trusted: quantization does not reach the estimate) and a
  large one added while an innovation leaves ±``window`` counts (the model is wrong for a
  moment: a reversal through the gap, a load step; the gain rises within a few samples and
  decays again as the samples agree with the model). R is the encoders' quantization noise
  Δ²/12 (and the tachometer's variance). P⁺ = P⁻ − K·(P⁻Hᵀ)ᵀ, computed on the upper triangle
  and mirrored: symmetric by construction (K is this prior's optimal gain, so the Joseph form's
  guard against another gain is not needed);
* **output twist** (``twist_tau`` > 0): x2 takes the filter's corrections of the twist, other
  than those made with the boost, through a first-order low-pass (:func:`next_twist_lag`).

Matrices are lists of rows in the design (:mod:`fmu_common.linalg`, once per parameter set);
the covariance of the state is a flat tuple of 36 floats (row-major), as is Φ. :class:`Observer`
holds what one parameter set derives (the FMU adapter keeps one per parameter set).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from fmu_common import drive, linalg, rig, rules
from fmu_common.drive import DriveCoefficients, amplifier_output, dead_zone, encoder_quantum
from fmu_common.linalg import Matrix
from fmu_common.ode import rk4

#: Largest RK4 substep of the prediction [s].
MAX_SUBSTEP = 1e-3
#: Largest admissible history (steps of measurement lag that can be compensated).
MAX_HISTORY = 64
N_STATES = 6
Q1, W1, Q2, W2, D1, D2 = range(N_STATES)


@dataclass(frozen=True)
class ObserverParameters(DriveCoefficients):
    """The observer's model and noise design (SI units; defaults: :mod:`fmu_common.rig`).

    The model's coefficients are the drive's (:class:`~fmu_common.drive.DriveCoefficients`), with
    delta and alpha the nominal half gap of its dead zone and Coulomb friction.
    """

    b: float = rig.SMOOTH_B  # s/rad, smoothing of the model's friction tanh(b·ω2)
    cpr1: int = rig.ENCODER_CPR  # lines per revolution of the motor encoder (its quantization)
    cpr2: int = rig.ENCODER_CPR  # of the load encoder
    tacho: bool = False  # correct with the tachometer reading too
    tacho_std: float = rig.TACHO_STD  # rad/s, std of the tachometer's noise per sample
    torque_psd: float = 1.0e-18  # (N·m)²/Hz, base white torque noise on each mass
    drift_psd: float = 1.0e-18  # (N·m/s)²/Hz, base random walk of d1 + d2 (split to accelerate both masses alike)
    twist_drift_psd: float = 1.0e-18  # (N·m/s)²/Hz, base random walk of (d1 − d2)/2 (what bends the shaft)
    boost_torque_psd: float = 1.0e-8  # (N·m)²/Hz, added while an innovation is outside the window
    boost_drift_psd: float = 1.0e-6  # (N·m/s)²/Hz, added likewise
    window: float = 1.0  # counts: an innovation beyond ±window quanta boosts the process noise
    twist_tau: float = 0.0  # s, the output twist takes the filter's corrections of it through a low-pass (0: at once)
    max_lag: int = 8  # steps of history: the oldest sample that can still be used


LIMITS: dict[str, rules.Range | frozenset[int]] = {
    **drive.LIMITS, "b": rules.POSITIVE,
    "cpr1": rules.Range(1, 1 << 24), "cpr2": rules.Range(1, 1 << 24),
    # noise levels: positive, and bounded so that the covariance stays far from overflow
    "tacho_std": rules.Range(0.0, 1e6, min_open=True),
    "torque_psd": rules.Range(0.0, 1e6, min_open=True), "drift_psd": rules.Range(0.0, 1e6, min_open=True),
    "twist_drift_psd": rules.Range(0.0, 1e6, min_open=True),
    "boost_torque_psd": rules.Range(0.0, 1e6), "boost_drift_psd": rules.Range(0.0, 1e6),  # 0: a plain filter
    "window": rules.POSITIVE, "max_lag": rules.Range(0, MAX_HISTORY),
    "twist_tau": rules.Range(0.0, 1e3),
}


def parameter_problems(p: ObserverParameters) -> list[str]:
    """One message per invalid parameter of ``p``."""
    return rules.problems(p, LIMITS)


# ---------------------------------------------------------------------------------------- filter design
def linear_model(p: ObserverParameters) -> tuple[Matrix, Matrix]:
    """A of the model linearized in contact (friction slope 0), and G, the inputs of the process noise.

    The noise inputs are a torque on each mass, the rate of the total unknown torque d1 + d2
    (shared so that both masses accelerate alike: it moves the speed, not the twist) and the
    rate of the unknown torque pair (d1 − d2)/2 that only bends the shaft.
    """
    a = linalg.zeros(N_STATES, N_STATES)
    a[Q1][W1] = a[Q2][W2] = 1.0
    a[W1][Q1], a[W1][Q2], a[W1][W1], a[W1][D1] = -p.C / p.J1, p.C / p.J1, -p.km * p.ke / (p.R * p.J1), -1.0 / p.J1
    a[W2][Q1], a[W2][Q2], a[W2][D2] = p.C / p.J2, -p.C / p.J2, -1.0 / p.J2
    g = linalg.zeros(N_STATES, 4)
    g[W1][0], g[W2][1] = 1.0 / p.J1, 1.0 / p.J2
    g[D1][2], g[D2][2] = p.J1 / (p.J1 + p.J2), p.J2 / (p.J1 + p.J2)
    g[D1][3], g[D2][3] = 1.0, -1.0
    return a, g


def measured(p: ObserverParameters) -> tuple[int, ...]:
    """The states the measurements read (H picks them): the encoders' angles, and the tachometer's ω1."""
    return (Q1, Q2, W1) if p.tacho else (Q1, Q2)


def measurement_matrix(p: ObserverParameters) -> Matrix:
    """H: the encoders' angles (and the tachometer's ω1) from the state."""
    return [[float(j == i) for j in range(N_STATES)] for i in measured(p)]


def quanta(p: ObserverParameters) -> tuple[float, float]:
    """The encoders' quanta Δ [rad]."""
    return encoder_quantum(p.cpr1), encoder_quantum(p.cpr2)


def measurement_variance(p: ObserverParameters) -> tuple[float, ...]:
    """The diagonal of R: the quantization noise Δ²/12 of each encoder (and the tachometer's variance)."""
    return tuple([d * d / 12.0 for d in quanta(p)] + ([p.tacho_std ** 2] if p.tacho else []))


def discretize(a: Matrix, g: Matrix, psd: Sequence[float], t: float) -> tuple[Matrix, Matrix]:
    """Φ = e^{A·t} and the covariance Q of the process noise over ``t`` (Van Loan's method).

    ``psd`` holds one-sided densities S of white noises, i.e. w(t)w(s)ᵀ = (S/2)·δ(t − s).
    """
    n = len(a)
    gs = [[gij * 0.5 * s for gij, s in zip(row, psd, strict=True)] for row in g]
    qc = linalg.matmul(gs, linalg.transpose(g))
    m = linalg.zeros(2 * n, 2 * n)
    for i in range(n):
        for j in range(n):
            m[i][j] = -a[i][j] * t
            m[i][n + j] = qc[i][j] * t
            m[n + i][n + j] = a[j][i] * t
    e = linalg.expm(m)
    phi = linalg.transpose([row[n:] for row in e[n:]])
    qd = linalg.matmul(phi, [row[n:] for row in e[:n]])
    return phi, [[0.5 * (qd[i][j] + qd[j][i]) for j in range(n)] for i in range(n)]


def dare_filter(phi: Matrix, h: Matrix, q: Matrix, r: Sequence[float], iterations: int = 80) -> Matrix:
    """The stationary prior covariance P of a Kalman filter, by structure-preserving doubling.

    P = Φ P Φᵀ − Φ P Hᵀ (H P Hᵀ + R)⁻¹ H P Φᵀ + Q (R diagonal), solved as the control DARE of (Φᵀ, Hᵀ).
    """
    n = len(phi)
    eye = linalg.identity(n)
    ht = linalg.transpose(h)
    a_k, h_k = linalg.transpose(phi), [list(row) for row in q]
    g_k = linalg.matmul(ht, [[x / ri for x in row] for row, ri in zip(h, r, strict=True)])
    for _ in range(iterations):
        w = linalg.solve(linalg.add(eye, linalg.matmul(g_k, h_k)), [ra + rg for ra, rg in zip(a_k, g_k, strict=True)])
        w_a, w_g = [row[:n] for row in w], [row[n:] for row in w]
        h_next = linalg.add(h_k, linalg.matmul(linalg.matmul(linalg.transpose(a_k), h_k), w_a))
        g_k = linalg.add(g_k, linalg.matmul(linalg.matmul(a_k, w_g), linalg.transpose(a_k)))
        a_k = linalg.matmul(a_k, w_a)
        change = max(abs(x - y) for rx, ry in zip(h_next, h_k, strict=True) for x, y in zip(rx, ry, strict=True))
        converged = change <= 1e-13 * max(1e-300, max(abs(x) for row in h_next for x in row))
        h_k = h_next
        if converged:
            break
    return [[0.5 * (h_k[i][j] + h_k[j][i]) for j in range(n)] for i in range(n)]


def _flat(m: Matrix) -> tuple[float, ...]:
    return tuple(x for row in m for x in row)


def transition(p: ObserverParameters, t: float) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """Φ, the base Q and the boost Q over ``t`` seconds, flat."""
    a, g = linear_model(p)
    phi, q_base = discretize(a, g, (p.torque_psd, p.torque_psd, p.drift_psd, p.twist_drift_psd), t)
    _, q_boost = discretize(a, g, (p.boost_torque_psd, p.boost_torque_psd, p.boost_drift_psd, p.boost_drift_psd), t)
    return _flat(phi), _flat(q_base), _flat(q_boost)


def stationary_covariance(p: ObserverParameters, t: float, boosted: bool) -> tuple[float, ...]:
    """The prior covariance the filter settles at with samples every ``t`` seconds, base or boosted noise (flat)."""
    phi, q_base, q_boost = transition(p, t)
    q = tuple(a + b for a, b in zip(q_base, q_boost, strict=True)) if boosted else q_base
    rows = [list(v[6 * i:6 * i + 6]) for v in (phi, q) for i in range(N_STATES)]
    return _flat(dare_filter(rows[:6], measurement_matrix(p), rows[6:], measurement_variance(p)))


# ---------------------------------------------------------------------------------------- the observer
class Entry(NamedTuple):
    """One step of history: the estimate at its start (from the samples known then) and its input."""

    t: float  # s, start of the step
    x: tuple[float, ...]  # estimate at t
    u_a: float  # V, command held over the step
    h: float  # s, step size


class ObserverState(NamedTuple):
    """The observer's whole state (``cov`` is never changed in place)."""

    x: tuple[float, ...]  # estimate at the current time
    history: tuple[Entry, ...]  # the last steps, oldest first
    t_last: float  # s, when the last sample used was taken (−inf: none yet)
    cov: tuple[float, ...]  # covariance after the last correction (P⁺), or the prior of the first sample; flat 6×6
    boosted: bool  # the last correction's innovation was outside the window
    innovation: tuple[float, ...]  # y − H·x⁻ of the last correction (rad, rad[, rad/s])
    twist_lag: float = 0.0  # rad, the filter's twist less the output twist: corrections not yet passed (twist_tau)


def predict_covariance(cov: Sequence[float], phi: Sequence[float], q: Sequence[float]) -> tuple[float, ...]:
    """Φ·P·Φᵀ + Q (flat 6×6; P and Q symmetric).

    With the structure of Φ: d1 and d2 are constant, so rows 4 and 5 of Φ are e4 and e5; and P
    is symmetric, so its columns are its rows.
    """
    rows = [cov[6 * k:6 * k + 6] for k in range(N_STATES)]
    fs = [phi[6 * i:6 * i + 6] for i in range(4)]
    # T = Φ·P: rows 0-3 computed (T[i][j] = Φ_i·P_j), rows 4 and 5 are P's
    t = [[f0 * c0 + f1 * c1 + f2 * c2 + f3 * c3 + f4 * c4 + f5 * c5 for c0, c1, c2, c3, c4, c5 in rows]
         for f0, f1, f2, f3, f4, f5 in fs]
    out = list(q)
    for i in range(4):
        t0, t1, t2, t3, t4, t5 = ti = t[i]
        for j in range(i, 4):  # (T·Φᵀ)[i][j] = T_i·Φ_j
            f0, f1, f2, f3, f4, f5 = fs[j]
            out[6 * i + j] = out[6 * j + i] = (t0 * f0 + t1 * f1 + t2 * f2 + t3 * f3 + t4 * f4 + t5 * f5) + q[6 * i + j]
        for j in (4, 5):
            out[6 * i + j] = out[6 * j + i] = ti[j] + q[6 * i + j]
    for i, j in ((4, 4), (4, 5), (5, 5)):
        out[6 * i + j] = out[6 * j + i] = rows[i][j] + q[6 * i + j]
    return tuple(out)


_UPPER = tuple((i, j) for i in range(N_STATES) for j in range(i, N_STATES))


def _finite(values: Sequence[float]) -> bool:
    # one pass in C: the sum is not finite when a value is not (or when they are absurd, near 1e308)
    total = sum(values)
    return total - total == 0.0


class Observer:
    """The observer for one parameter set: its model, its filter, and its step.

    Holds only data derived from the parameters (the measurement's make-up, the transitions per
    sample interval), never a trajectory: one observer serves any number of states.
    """

    def __init__(self, p: ObserverParameters) -> None:
        self.p = p
        self.measured = measured(p)
        self.r = measurement_variance(p)
        d1, d2 = quanta(p)
        self.windows = (p.window * d1, p.window * d2)
        self._model = (p.C, p.delta, p.km, p.ke, p.R, p.J1, p.J2, p.alpha, p.b, p.ka, p.u_max)
        self._transitions: dict[float, tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]] = {}

    # -- the model
    def predict(self, x: Sequence[float], u_a: float, h: float) -> tuple[float, ...]:
        """The estimate after ``h`` seconds with ``u_a`` held (RK4, substeps <= MAX_SUBSTEP; d1, d2 held)."""
        C, delta, km, ke, R, J1, J2, alpha, b, ka, u_max = self._model
        u_r = amplifier_output(u_a, ka, u_max)
        n = max(1, math.ceil(h / MAX_SUBSTEP - 1e-9))
        d1, d2 = x[D1], x[D2]
        tanh = math.tanh

        def rhs(q1: float, w1: float, q2: float, w2: float) -> tuple[float, float, float, float]:
            # J1·ω1' = km·(u_r − ke·ω1)/R − Ts(x2) − d1,  J2·ω2' = Ts(x2) − α·tanh(b·ω2) − d2
            ts = C * dead_zone(q1 - q2, delta)
            tm = km * (u_r - ke * w1) / R
            return w1, (tm - ts - d1) / J1, w2, (ts - alpha * tanh(b * w2) - d2) / J2

        return (*rk4(rhs, x[:D1], h / n, n), d1, d2)

    # -- the filter
    def transition(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """Φ, the base Q and the boosted Q (base + boost) over ``t`` seconds (rounded to 1e-12 s), flat."""
        key = round(t, 12)
        found = self._transitions.get(key)
        if found is None:
            if len(self._transitions) > 32:
                self._transitions.clear()
            phi, q_base, q_boost = transition(self.p, key)
            found = self._transitions[key] = (phi, q_base, tuple(a + b for a, b in zip(q_base, q_boost, strict=True)))
        return found

    def correct(self, x: Sequence[float], prior: Sequence[float],
                y: Sequence[float]) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], bool]:
        """Kalman correction of ``x`` (prior covariance ``prior``, flat) with ``y`` = (q1_m, q2_m[, ω1_m]).

        Returns the corrected estimate, its covariance (flat), the innovation and whether it left the window.
        """
        idx, r = self.measured, self.r
        innov = tuple([y[a] - x[i] for a, i in enumerate(idx)])
        cols = [prior[6 * i:6 * i + 6] for i in idx]  # the columns of P⁻Hᵀ (P symmetric: its rows)
        if len(idx) == 2:
            c0, c1 = cols
            i0, i1 = idx
            s00, s01, s11 = c0[i0] + r[0], c1[i0], c1[i1] + r[1]
            det = s00 * s11 - s01 * s01
            a, b, d = s11 / det, -s01 / det, s00 / det  # S⁻¹ = [[a, b], [b, d]]
            k = [(u * a + v * b, u * b + v * d) for u, v in zip(c0, c1, strict=True)]
            n0, n1 = innov
            corrected = tuple([xi + (k0 * n0 + k1 * n1) for xi, (k0, k1) in zip(x, k, strict=True)])
            post = list(prior)
            for i, j in _UPPER:
                k0, k1 = k[i]
                post[6 * i + j] = post[6 * j + i] = prior[6 * i + j] - (k0 * c0[j] + k1 * c1[j])
        else:
            m = len(idx)
            s_inv = linalg.inverse([[cols[b][i] + (r[a] if a == b else 0.0) for b in range(m)]
                                    for a, i in enumerate(idx)])
            k = [tuple(sum(cols[c][i] * s_inv[c][b] for c in range(m)) for b in range(m)) for i in range(N_STATES)]
            corrected = tuple([xi + sum(kb * nb for kb, nb in zip(ki, innov, strict=True))
                               for xi, ki in zip(x, k, strict=True)])
            post = list(prior)
            for i, j in _UPPER:
                post[6 * i + j] = post[6 * j + i] = prior[6 * i + j] - sum(k[i][b] * cols[b][j] for b in range(m))
        outside = abs(innov[0]) > self.windows[0] or abs(innov[1]) > self.windows[1]
        return corrected, tuple(post), innov, outside

    # -- the block
    def initial_state(self, q1_m: float, q2_m: float, omega1: float = 0.0, omega2: float = 0.0,
                      t_sample: float = 1e-3) -> ObserverState:
        """The start: the measured angles, the given speeds, no unknown torque, the boosted filter's covariance.

        ``t_sample`` is the sampling period the initial covariance is designed for.
        """
        x = (q1_m, omega1, q2_m, omega2, 0.0, 0.0)
        cov = stationary_covariance(self.p, t_sample, boosted=True)
        return ObserverState(x, (), -math.inf, cov, False, (0.0,) * len(self.measured))

    def step(self, state: ObserverState, t: float, h: float, u_a: float, y: Sequence[float],
             t_sample: float) -> ObserverState:
        """The state after ``doStep(t, h)``: ``y`` = (q1_m, q2_m[, ω1_m]) sampled at ``t_sample``, ``u_a`` held.

        A sample is new when it was taken after the last one used; it must be one of the
        history's instants (within a millionth of a step). Raises ValueError otherwise, or when the
        estimate becomes non-finite.
        """
        p = self.p
        tol = 1e-6 * h + 1e-9 * max(1.0, abs(t))
        history = (*state.history, Entry(t, tuple(state.x), u_a, h))[-(p.max_lag + 1):]
        if not t_sample > state.t_last + tol:
            x = self.predict(state.x, u_a, h)
            if not _finite(x):
                raise ValueError(f"the estimate became non-finite ({x}): the inputs or parameters overflow")
            return state._replace(x=x, history=history,
                                  twist_lag=next_twist_lag(state.twist_lag, 0.0, h, p.twist_tau))
        if t_sample > t + tol:
            raise ValueError(f"the sample is stamped t_sample = {t_sample!r} s, after the step's start t = {t!r} s")
        # the instant the sample was taken: most often one of the last (the newest first)
        j = next((i for i in range(len(history) - 1, -1, -1) if abs(history[i].t - t_sample) <= tol), None)
        if j is None:
            raise ValueError(f"the sample taken at t_sample = {t_sample!r} s is not in the history (the last "
                             f"{len(history)} communication points from {history[0].t!r} s; max_lag = {p.max_lag})")
        prior = state.cov
        if state.t_last > -math.inf:  # the covariance after the last correction, predicted to this sample
            phi, q_base, q_boosted = self.transition(t_sample - state.t_last)
            prior = predict_covariance(prior, phi, q_boosted if state.boosted else q_base)
        x, post, innov, outside = self.correct(history[j].x, prior, y)
        uncorrected = self.predict(state.x, u_a, h) if p.twist_tau > 0.0 and not (outside or state.boosted) else x
        entries = list(history)
        for i in range(j, len(entries)):  # the steps since the sample, again, with their commands
            e = entries[i]
            entries[i] = Entry(e.t, x, e.u_a, e.h)
            x = self.predict(x, e.u_a, e.h)
        if not (_finite(x) and _finite(post)):
            raise ValueError(f"the estimate became non-finite ({x}): the inputs or parameters overflow")
        # what this correction does to the twist at t + h; boosted (the model is wrong for a moment) it passes at once
        jump = 0.0 if (outside or state.boosted) else (x[Q1] - x[Q2]) - (uncorrected[Q1] - uncorrected[Q2])
        return ObserverState(x, tuple(entries), t_sample, post, outside, innov,
                             next_twist_lag(state.twist_lag, jump, h, p.twist_tau))


def next_twist_lag(lag: float, jump: float, h: float, tau: float) -> float:
    """The corrections of the twist not yet passed to the output, after a step of ``h`` s [rad].

    ``jump`` is what the step's correction did to the filter's twist q1 − q2 at the step's end
    (the corrected estimate less the uncorrected prediction; 0 without a new sample, and 0 for
    a correction with the boost, which the output takes at once: the model was wrong). The
    output twist is the filter's less this lag: it follows the filter's prediction (the
    integral of its twist rate x3) at once and its corrections through a first-order low-pass
    of time constant ``tau`` (0: at once, the lag stays 0).
    """
    if tau <= 0.0:
        return 0.0
    return (lag + jump) * math.exp(-h / tau)


def estimates(x: Sequence[float], lag: float = 0.0) -> dict[str, float]:
    """What a controller reads: ω1, ω2, x2 = q1 − q2 − ``lag`` (:func:`next_twist_lag`), x3 = ω1 − ω2, the rest."""
    q1, w1, q2, w2, d1, d2 = x
    return {"q1": q1, "omega1": w1, "q2": q2, "omega2": w2, "x2": q1 - q2 - lag, "x3": w1 - w2, "d1": d1,
            "d2": d2}
