"""The observer filter's covariance prediction and encoder correction as loops: the oracle of observer_fmu.kernels;
its model's prediction as :func:`fmu_common.ode.rk4` of the equations written as a function.

These are the loops the generated kernels were written out from, and the function the
prediction's inlined right-hand side was written from (the same operations in the same order):
``tests/test_observer_law.py`` checks the observer against them bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from fmu_common.drive import amplifier_output, dead_zone
from fmu_common.ode import rk4

N_STATES = 6
_UPPER = tuple((i, j) for i in range(N_STATES) for j in range(i, N_STATES))


def predict_covariance(cov: Sequence[float], phi: Sequence[float], q: Sequence[float]) -> tuple[float, ...]:
    """Φ·P·Φᵀ + Q (flat 6×6; P and Q symmetric; rows 4 and 5 of Φ are e4 and e5)."""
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


def correct_encoders(x: Sequence[float], prior: Sequence[float], y: Sequence[float],
                     r: Sequence[float]) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, float]]:
    """The estimate corrected with y = (q1_m, q2_m) (states 0 and 2), its covariance and the innovation."""
    idx = (0, 2)
    innov = tuple([y[a] - x[i] for a, i in enumerate(idx)])
    c0, c1 = [prior[6 * i:6 * i + 6] for i in idx]  # the columns of P⁻Hᵀ (P symmetric: its rows)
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
    return corrected, tuple(post), (n0, n1)


def predict(p, x: Sequence[float], u_a: float, h: float) -> tuple[float, ...]:
    """The observer's model over ``h`` s with ``u_a`` held: RK4 in substeps of at most 1 ms, d1 and d2 held."""
    u_r = amplifier_output(u_a, p.ka, p.u_max)
    n = max(1, math.ceil(h / 1e-3 - 1e-9))
    d1, d2 = x[4], x[5]

    def rhs(q1: float, w1: float, q2: float, w2: float) -> tuple[float, float, float, float]:
        ts = p.C * dead_zone(q1 - q2, p.delta)
        tm = p.km * (u_r - p.ke * w1) / p.R
        return w1, (tm - ts - d1) / p.J1, w2, (ts - p.alpha * math.tanh(p.b * w2) - d2) / p.J2

    return (*rk4(rhs, x[:4], h / n, n), d1, d2)
