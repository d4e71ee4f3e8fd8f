"""Plant physics and its event-located integrator, without FMI."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from plant_fmu import integrator, law
from plant_fmu.integrator import DriveIntegrator
from plant_fmu.law import DriveParameters
from tests import plant_oracle
from tests.plant_oracle import OracleIntegrator
from tests.reference_plant import simulate_reference

P = DriveParameters()

# A voltage profile that reverses direction through the gap several times, with stick phases
# (|0.35 V| cannot overcome the friction). Levels change on a 10 ms grid.
PROFILE = [(1.0, 5.0), (2.0, -5.0), (3.0, 3.0), (4.0, -4.0), (5.0, 0.35), (6.0, -0.35), (7.0, 6.0),
           (8.0, -6.0), (9.0, 2.0), (10.0, 0.0)]


def run(p: DriveParameters, h: float, t_end: float, u_of_t, M_load: float = 0.0, y0=None):
    integ = DriveIntegrator(p)
    n = round(t_end / h)
    state = integ.initial_state((0.0,) * 4 if y0 is None else y0, u_of_t(0.0), M_load)
    ys = [state.x]
    modes = [state.mode]
    for k in range(n):
        state, _ = integ.advance(state, u_of_t(k * h), M_load, h)
        ys.append(state.x)
        modes.append(state.mode)
    return np.arange(n + 1) * h, np.array(ys), modes


def profile_u(t: float) -> float:
    for t_end, u in PROFILE:
        if t < t_end - 1e-9:
            return u
    return PROFILE[-1][1]


def test_propagators_are_the_exact_flow():
    """[Φ, Γ] of each affine mode (the Taylor series, in plain Python) against scipy's expm."""
    for p in AFFINE_PARAMS:
        integ = DriveIntegrator(p)
        for mode in _affine_modes(p):
            md = integ._mode(mode)
            for tau in (1e-4, 1e-3, integ.piece):
                M = np.zeros((7, 7))
                M[:4, :4] = np.reshape(md.A, (4, 4)) * tau
                M[:4, 4:] = np.reshape(md.B, (4, 3)) * tau
                E = scipy.linalg.expm(M)
                got = np.array(integ._propagator(md, tau))
                want = np.concatenate([E[:4, :4].ravel(), E[:4, 4:].ravel()])
                assert np.allclose(got, want, rtol=1e-14, atol=1e-15 * np.abs(want).max())


def test_no_torque_inside_dead_zone():
    for x2 in np.linspace(-P.delta, P.delta, 41):
        assert law.shaft_torque(float(x2), 3.0, P) == 0.0
    assert law.shaft_torque(P.delta + 0.01, 0.0, P) == pytest.approx(P.C * 0.01)
    # Motor spins inside the gap: the load, at rest, never moves.
    y0 = [0.0, 0.0, 0.0, 0.0]
    t, y, modes = run(P, 1e-3, 0.02, lambda t: 0.5, y0=y0)
    x2 = y[:, 0] - y[:, 2]
    assert np.all(np.abs(x2) < P.delta)
    assert np.all(y[:, 2:] == 0.0)


def test_steady_speed_closed_form():
    u = 3.0
    _, y, modes = run(P, 1e-3, 12.0, lambda t: u)  # mechanical time constant 0.6 s
    w_inf = (P.ka * u - P.R * P.alpha / P.km) / P.ke
    assert modes[-1] == (1, 1)
    assert y[-1, 1] == pytest.approx(w_inf, rel=1e-6)
    assert y[-1, 3] == pytest.approx(w_inf, rel=1e-6)
    # the twist settles where the spring carries the friction
    assert y[-1, 0] - y[-1, 2] == pytest.approx(P.delta + P.alpha / P.C, rel=1e-6)


def test_stick_holds_the_load_exactly():
    # 0.2 V: at stall the motor gives km*ka*u/R = 0.024 N·m, and at most twice that while the
    # spring swings (< alpha). Start in contact, so there is no impact through the gap.
    t, y, modes = run(P, 1e-3, 3.0, lambda t: 0.2, y0=[P.delta, 0.0, 0.0, 0.0])
    Ts = np.array([law.shaft_torque(a - b, c - d, P) for a, c, b, d in y])
    assert np.all(np.abs(Ts) < P.alpha)
    assert np.all(y[:, 2] == 0.0) and np.all(y[:, 3] == 0.0)  # not a creep of 1e-15
    assert all(m[1] == 0 for m in modes)
    # a load torque larger than alpha breaks it free immediately
    integ = DriveIntegrator(P)
    state = integ.initial_state(y[-1], 0.2, 0.0)
    state, _ = integ.advance(state, 0.2, 0.2, 1e-3)
    assert state.mode[1] == -1 and state.x[3] < 0


def test_stick_slip_stick_under_load_torque():
    # load pushed by M_load below alpha stays; above alpha it slides; back below it sticks again
    integ = DriveIntegrator(P)
    state = integ.initial_state((0.0,) * 4, 0.0, 0.04)
    for _ in range(100):
        state, _ = integ.advance(state, 0.0, 0.04, 1e-3)
    assert state.mode == (0, 0) and state.x[3] == 0.0
    for _ in range(5):
        state, _ = integ.advance(state, 0.0, 0.06, 1e-3)
    assert state.mode[1] == -1
    # negative speed decelerates under -alpha... net torque = -0.06 + 0.05 < 0 keeps sliding
    assert state.x[3] == pytest.approx(-(0.06 - 0.05) / P.J2 * 5e-3, rel=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_energy_never_increases_without_voltage(seed):
    rng = np.random.default_rng(seed)
    y0 = (rng.normal(size=4) * [0.05, 30.0, 0.05, 30.0]).tolist()
    _, y, _ = run(P, 1e-3, 2.0, lambda t: 0.0, y0=y0)
    e = np.array([law.energy(s, P) for s in y])
    assert np.all(np.diff(e) <= 1e-12 * e[0])
    assert e[-1] < e[0]


def test_smooth_model_vector_field_is_eq_9():
    p = DriveParameters(shaft_model=law.SMOOTH_SHAFT, friction_model=law.SMOOTH_FRICTION, u_max=1e9)
    rng = np.random.default_rng(3)
    for _ in range(200):
        y = (rng.normal(size=4) * [0.1, 20.0, 0.1, 20.0]).tolist()
        u = float(rng.uniform(-10, 10))
        dy = integrator.mode_rhs((None, None), *y, p.ka * u, 0.0, p)
        x = np.array([y[3], y[0] - y[2], y[1] - y[3]])
        dx = np.array([dy[3], dy[0] - dy[2], dy[1] - dy[3]])
        # eq. (9) written out here
        sp = x[1] - p.delta * math.tanh(p.a * x[1])
        fr = p.alpha / p.J2 * math.tanh(p.b * x[0])
        eq9 = [p.C / p.J2 * sp - fr, x[2],
               -(p.C / p.J1 + p.C / p.J2) * sp + fr - p.ke * p.km / (p.J1 * p.R) * (x[0] + x[2])
               + p.km * p.ka / (p.J1 * p.R) * u]
        assert np.allclose(dx, eq9, rtol=1e-12, atol=1e-9)


@pytest.fixture(scope="module")
def reference():
    t_out = np.round(np.arange(0, 1001) * 0.01, 10)
    segs = [(t_end, u, 0.0) for t_end, u in PROFILE]
    return t_out, simulate_reference(P, segs, t_out)


@pytest.mark.slow
@pytest.mark.parametrize("h,bound", [(1e-3, 1e-6), (1e-2, 1e-4)])
def test_accuracy_against_solve_ivp(reference, h, bound):
    t_out, y_ref = reference
    t, y, _ = run(P, h, 10.0, profile_u)
    stride = round(0.01 / h)
    y = y[::stride]
    err = np.abs(y - y_ref)
    # 1e-6 relative or 1e-8 absolute at 1 ms; 1e-4 at 10 ms
    tol = np.maximum(bound * np.abs(y_ref), 1e-8 if h == 1e-3 else bound)
    assert np.all(err <= tol), f"max error {err.max():.3g} at {t_out[np.argmax(err.max(axis=1))]:.3f} s"


@pytest.mark.slow
def test_result_independent_of_step(reference):
    _, y_ref = reference
    _, y1, _ = run(P, 1e-3, 10.0, profile_u)
    _, y10, _ = run(P, 1e-2, 10.0, profile_u)
    assert np.max(np.abs(y1[::10] - y10)) < 1e-8


def test_viscous_and_smooth_options_run_and_dissipate():
    for p in (DriveParameters(d_shaft=0.01, d_load=1e-4),
              DriveParameters(shaft_model=law.SMOOTH_SHAFT),
              DriveParameters(friction_model=law.SMOOTH_FRICTION)):
        _, y, _ = run(p, 1e-3, 1.0, lambda t: 0.0, y0=[0.1, 20.0, 0.0, -10.0])
        e = np.array([law.energy(s, p) for s in y])
        assert np.all(np.diff(e) <= 1e-9 * e[0])


def test_parameter_problems_name_the_variable():
    probs = law.parameter_problems(DriveParameters(J1=0.0, delta=-0.1, R=float("nan")))
    text = " ".join(probs)
    assert "J1 = 0.0" in text and "delta = -0.1" in text and "R = nan" in text
    assert law.parameter_problems(P) == []


# -- the plant's scalar integrator against the numpy oracle (tests/plant_oracle.py)

AFFINE_PARAMS = [P, DriveParameters(d_shaft=0.01, d_load=1e-4)]


def _affine_modes(p: DriveParameters):
    contacts = (0, 1, -1, 2, -2) if p.d_shaft > 0 else (0, 1, -1)
    return [(c, f) for c in contacts for f in (0, 1, -1)]


def _random_states(rng, n):
    """States near and away from every boundary: the gap edges, ω2 = 0, the bands."""
    for _ in range(n):
        q2 = float(rng.uniform(-300, 300))
        x2 = float(rng.choice([rng.uniform(-0.05, 0.05), P.delta, -P.delta, P.delta + P.alpha / P.C]))
        x2 += float(rng.choice([0.0, 1e-13, -1e-13, 3e-12, -3e-12, 1e-6]))
        w2 = float(rng.choice([0.0, 0.0, 1e-11, -1e-11, rng.normal() * 30]))
        w1 = w2 + float(rng.choice([0.0, rng.normal() * 5]))
        yield (q2 + x2, w1, q2, w2), float(rng.uniform(-10, 10)), float(rng.choice([0.0, 0.03, -0.06]))


ALL_MODELS = [*AFFINE_PARAMS, DriveParameters(shaft_model=law.SMOOTH_SHAFT),
              DriveParameters(friction_model=law.SMOOTH_FRICTION),
              DriveParameters(shaft_model=law.SMOOTH_SHAFT, friction_model=law.SMOOTH_FRICTION, d_shaft=0.01)]


def _modes(p: DriveParameters):
    contacts = (None,) if p.shaft_model == law.SMOOTH_SHAFT else (
        (0, 1, -1, 2, -2) if p.d_shaft > 0 else (0, 1, -1))
    frictions = (None,) if p.friction_model == law.SMOOTH_FRICTION else (0, 1, -1)
    return [(c, f) for c in contacts for f in frictions]


@pytest.mark.parametrize("p", ALL_MODELS)
def test_rhs_and_guards_match_the_oracle(p):
    integ = DriveIntegrator(p)
    rng = np.random.default_rng(7)
    for x, u_a, M_load in _random_states(rng, 300):
        y = np.array(x)
        u_r = law.motor_voltage(u_a, p)
        for mode in _modes(p):
            f = integrator.mode_rhs(mode, *x, u_r, M_load, p)
            assert f == tuple(plant_oracle.mode_rhs(y, mode, u_r, M_load, p))  # same operations: bit for bit
            g, rows, tols = plant_oracle.guards(y, mode, M_load, p)
            scalar = integrator.guards(mode, *x, f, M_load, p)
            assert [s[2] for s in scalar] == list(tols)
            for (value, rate, _), gi, row in zip(scalar, g, rows, strict=True):
                assert value == pytest.approx(gi, rel=1e-12, abs=1e-13)
                assert rate == pytest.approx(row @ np.array(f), rel=1e-12, abs=1e-9)
            if p.affine:  # the affine modes' scalar form of the same guards
                x2, x3 = x[0] - x[2], x[1] - x[3]
                affine = integ._mode(mode).guards
                assert [a[5] for a in affine] == list(tols)
                for (a2, a3, aw, c0, cM, _), gi in zip(affine, g, strict=True):
                    assert a2 * x2 + a3 * x3 + aw * x[3] + c0 + cM * M_load == pytest.approx(gi, rel=1e-12,
                                                                                            abs=1e-13)


@pytest.mark.parametrize("p", ALL_MODELS)
def test_select_mode_matches_the_oracle(p):
    integ = DriveIntegrator(p)
    rng = np.random.default_rng(8)
    for x, u_a, M_load in _random_states(rng, 2000):
        u_r = law.motor_voltage(u_a, p)
        mode, y = plant_oracle.select_mode(np.array(x), u_r, M_load, p)
        assert integrator.select_mode(*x, u_r, M_load, p) == (mode, tuple(y))
        if p.affine:  # the shortcut at the start of a stuck step decides as select_mode does, whatever the stuck mode
            for stuck in (m for m in _modes(p) if m[1] == 0):
                assert integ._reselect_stuck(stuck, *x, u_r, M_load) == (mode, tuple(y))


def test_drive_state_pickles_small():
    import pickle

    state = DriveIntegrator(P).initial_state([0.1, 2.0, 0.05, 0.0], 1.0, 0.0)
    blob = pickle.dumps(state)
    assert len(blob) < 200
    back = pickle.loads(blob)
    assert back.x == state.x and back.mode == state.mode


@pytest.mark.parametrize("p", ALL_MODELS)
def test_integrator_agrees_with_the_oracle(p):
    """Same modes and events at every step, states within rounding (the oracle: scipy's expm on the angles)."""
    ours, oracle = DriveIntegrator(p), OracleIntegrator(p)
    a = ours.initial_state((0.0,) * 4, 5.0, 0.0)
    y, mode = oracle.initial_state(np.zeros(4), 5.0, 0.0)
    events = 0
    for k in range(1500 if p.affine else 400):
        u = profile_u(k * 1e-3 + 0.7)
        (a, ea), (y, mode, eb) = ours.advance(a, u, 0.01, 1e-3), oracle.advance(y, mode, u, 0.01, 1e-3)
        assert a.mode == mode and ea == eb, k
        events += ea
    smooth_only = p.shaft_model == law.SMOOTH_SHAFT and p.friction_model == law.SMOOTH_FRICTION
    assert events > 0 or smooth_only  # both smooth: no guards
    assert np.max(np.abs(np.array(a.x) - y)) < 1e-9


def test_agrees_with_a_40_digit_reference_of_the_same_automaton():
    """Rounding only: the same event logic run in mpmath (40 digits, exact propagators).

    The integrator stays within ~1e-11 of it; the former one, which applied its propagator to
    the absolute angles, drifted to 7e-10 by t = 2 s on this profile.
    """
    mp = pytest.importorskip("mpmath")

    class Reference(DriveIntegrator):
        def _propagator(self, md, tau):
            M = mp.matrix(7, 7)
            for i in range(4):
                for j in range(4):
                    M[i, j] = mp.mpf(md.A[4 * i + j]) * tau
                for j in range(3):
                    M[i, 4 + j] = mp.mpf(md.B[3 * i + j]) * tau
            E = mp.expm(M)
            md.props[tau] = tuple([E[i, j] for i in range(4) for j in range(4)]
                                  + [E[i, 4 + j] for i in range(4) for j in range(3)])
            return md.props[tau]

    with mp.workdps(40):
        eps, integrator._TAYLOR_EPS = integrator._TAYLOR_EPS, mp.mpf(2) ** -135
        try:
            ref = Reference(DriveParameters(**{k: (mp.mpf(v) if isinstance(v, float) else v)
                                               for k, v in P.__dict__.items()}))
            s = ref.initial_state((0.0,) * 4, profile_u(0.0), 0.0)
            y_ref = [s.x]
            for k in range(2500):
                s, _ = ref.advance(s, profile_u(k * 1e-3), 0.0, 1e-3)
                y_ref.append(s.x)
        finally:
            integrator._TAYLOR_EPS = eps
        y_ref = np.array(y_ref, dtype=float)
    _, y, _ = run(P, 1e-3, 2.5, profile_u)
    assert np.max(np.abs(y - y_ref)) < 1e-10
