"""The observer's filter design and estimates (observer_fmu.law) as plain functions."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg

from fmu_common import linalg
from fmu_common.drive import encoder_quantum
from observer_fmu import kernels
from observer_fmu import law as ob
from plant_fmu.integrator import DriveIntegrator
from plant_fmu.law import DriveParameters
from sensors_fmu import law as sl
from tests import observer_oracle

H = 1e-3


def _square(flat) -> np.ndarray:
    return np.reshape(np.array(flat, dtype=float), (ob.N_STATES, ob.N_STATES))


def _error_poles(p: ob.ObserverParameters, t: float, boosted: bool) -> np.ndarray:
    """Continuous-time equivalents ln(λ)/t [1/s] of the stationary filter's error dynamics (I − KH)Φ."""
    phi = _square(ob.transition(p, t)[0])
    prior = _square(ob.stationary_covariance(p, t, boosted))
    hm, r = np.array(ob.measurement_matrix(p)), np.diag(ob.measurement_variance(p))
    k = prior @ hm.T @ np.linalg.inv(hm @ prior @ hm.T + r)
    return np.log((np.linalg.eigvals((np.eye(ob.N_STATES) - k @ hm) @ phi)).astype(complex)) / t


def test_matrix_exponential_and_van_loan_against_scipy():
    p = ob.ObserverParameters()
    a, g = ob.linear_model(p)
    a_np = np.array(a)
    for t in (1e-3, 3e-3, 0.5):
        assert np.allclose(linalg.expm((a_np * t).tolist()), scipy.linalg.expm(a_np * t), rtol=1e-11, atol=1e-13)
    psd = [1e-6, 2e-6, 3e-4, 5e-5]
    phi, q = (np.array(m) for m in ob.discretize(a, g, psd, 2e-3))
    a, g, psd = a_np, np.array(g), np.array(psd)
    # Q = ∫0^t e^{As} G (S/2) Gᵀ e^{Aᵀs} ds, by the trapezoidal rule on a fine grid
    s = np.linspace(0.0, 2e-3, 2001)
    integrand = np.array([scipy.linalg.expm(a * si) @ g @ np.diag(0.5 * psd) @ g.T @ scipy.linalg.expm(a.T * si)
                          for si in s])
    assert np.allclose(phi, scipy.linalg.expm(a * 2e-3), rtol=1e-12)
    assert np.allclose(q, np.trapezoid(integrand, s, axis=0), rtol=1e-6, atol=1e-20)


@pytest.mark.parametrize("tacho", [False, True])
@pytest.mark.parametrize("boosted", [False, True])
def test_stationary_covariance_solves_the_riccati_equation(tacho, boosted):
    p = ob.ObserverParameters(tacho=tacho)
    phi, q_base, q_boost = (_square(m) for m in ob.transition(p, H))
    q = q_base + q_boost if boosted else q_base
    hm, r = np.array(ob.measurement_matrix(p)), np.diag(ob.measurement_variance(p))
    got = _square(ob.stationary_covariance(p, H, boosted))

    def residual(cov: np.ndarray) -> float:
        gain_term = phi @ cov @ hm.T @ np.linalg.solve(hm @ cov @ hm.T + r, hm @ cov @ phi.T)
        return float(np.max(np.abs(phi @ cov @ phi.T - gain_term + q - cov)) / np.max(np.abs(cov)))

    assert residual(got) < 1e-12 and np.all(np.linalg.eigvalsh(got) > 0)
    want = scipy.linalg.solve_discrete_are(phi.T, hm.T, q, r)
    if boosted:  # well conditioned: scipy agrees
        assert np.allclose(got, want, rtol=1e-8, atol=1e-12 * np.max(np.abs(want)))
    else:  # a mode on the unit circle (the trusted model's average): doubling is the more accurate
        assert residual(got) < 1e-3 * residual(want)


def test_error_poles():
    p = ob.ObserverParameters()
    fast, slow = _error_poles(p, H, True), _error_poles(p, H, False)
    assert np.all(fast.real < -5.0)  # boosted: every mode decays within a fraction of a second
    assert np.all(slow.real < 1e-6)  # base: the model is trusted; the slowest mode is an average
    assert np.sort(-slow.real)[-1] == pytest.approx(1.67, abs=0.05)  # the drive's own rigid-body mode


def _open_loop(p: ob.ObserverParameters, sp: sl.SensorParameters, u, n: int, plant: DriveParameters | None = None,
               x0_error: tuple[float, ...] = (0.0,) * 6, m_load=lambda t: 0.0):
    """Plant, sensors and observer on a command profile u(t); returns the true and estimated signals."""
    integ = DriveIntegrator(plant or DriveParameters())
    state = integ.initial_state((0.0,) * 4, u(0.0), m_load(0.0))
    sensors = sl.initial_state(0.0, 0.0, 0.0, 0.0, sp)
    q1m, q2m = sl.decoded_angle(sensors.held.count1, sp.cpr1), sl.decoded_angle(sensors.held.count2, sp.cpr2)
    observer = ob.Observer(p)
    obs = observer.initial_state(q1m, q2m)
    obs = obs._replace(x=tuple(a + b for a, b in zip(obs.x, x0_error, strict=True)))
    true, est, boosted = [], [], []
    for k in range(n):
        t = k * H
        q1, w1, q2, w2 = state.x
        true.append((w1, w2, q1 - q2, w1 - w2))
        e = ob.estimates(obs.x)
        est.append((e["omega1"], e["omega2"], e["x2"], e["x3"]))
        boosted.append(obs.boosted)
        y = (sl.decoded_angle(sensors.held.count1, sp.cpr1), sl.decoded_angle(sensors.held.count2, sp.cpr2),
             sensors.held.omega1)
        obs = observer.step(obs, t, H, u(t), y, sensors.held.t)
        sensors = sl.step(sensors, t, H, q1, q2, w1, sp)
        state, _ = integ.advance(state, u(t), m_load(t), H)
    return np.array(true), np.array(est), np.array(boosted)


def _profile(t: float) -> float:
    return 3.0 + 2.0 * math.sin(2.0 * t) + (1.5 if (t % 2.0) > 1.0 else 0.0)


@pytest.mark.parametrize("cpr", [1024, 4096])
def test_estimates_follow_the_drive_from_a_wrong_start(cpr):
    p = ob.ObserverParameters(cpr1=cpr, cpr2=cpr)
    sp = sl.SensorParameters(cpr1=cpr, cpr2=cpr)
    true, est, _ = _open_loop(p, sp, _profile, 4000, x0_error=(0.0, 5.0, 0.0, -5.0, 0.02, -0.02))
    err = np.abs(est - true)
    assert np.all(err[0, :2] > 4.0)  # it starts 5 rad/s off
    late = err[1000:]  # after 1 s
    quantum = encoder_quantum(cpr)
    assert np.max(late[:, 0]) < 0.05 and np.max(late[:, 1]) < 0.05  # ω1, ω2 [rad/s]
    assert np.max(late[:, 2]) < 3 * quantum  # x2, within a few counts through every gap crossing
    assert np.sqrt(np.mean(late[:, 3] ** 2)) < 0.02  # x3 [rad/s]


@pytest.mark.parametrize("delay", [1, 3, 6])
def test_the_sensor_delay_is_compensated(delay):
    p = ob.ObserverParameters()
    base = _open_loop(p, sl.SensorParameters(), _profile, 3000)
    late = _open_loop(p, sl.SensorParameters(delay_steps=delay), _profile, 3000)
    for true, est, _ in (base, late):
        assert np.sqrt(np.mean((est[500:, 1] - true[500:, 1]) ** 2)) < 0.01
    # without compensation an estimate lags by the delay: ω changes by up to 10 rad/s² * delay * h
    shift = np.sqrt(np.mean((late[1][500:, 1] - base[1][500:, 1]) ** 2))
    assert shift < 0.01


def test_model_errors_are_absorbed_by_the_unknown_torques():
    p = ob.ObserverParameters(delta=0.01, alpha=0.03)  # the plant has 0.02 and 0.05, and a load torque
    true, est, boosted = _open_loop(p, sl.SensorParameters(), lambda t: 4.0, 6000, m_load=lambda t: 0.01)
    err = np.abs(est - true)[3000:]
    assert np.max(err[:, 1]) < 2e-3 and np.max(err[:, 2]) < encoder_quantum(4096)
    assert boosted[:100].any() and not boosted[3000:].any()  # boosted while it learns, not at steady speed


def test_boost_follows_the_innovation():
    p = ob.ObserverParameters()
    prior = ob.stationary_covariance(p, H, False)
    x = (1.0, 2.0, 0.5, 2.0, 0.0, 0.0)
    quantum = encoder_quantum(4096)
    _, post, innov, outside = ob.Observer(p).correct(x, prior, (1.0 + 0.4 * quantum, 0.5 - 0.4 * quantum))
    assert not outside and innov == pytest.approx((0.4 * quantum, -0.4 * quantum))
    post_m, prior_m = _square(post), _square(prior)
    assert np.all(np.linalg.eigvalsh(post_m) > 0) and np.all(np.diag(post_m) <= np.diag(prior_m) + 1e-30)
    assert ob.Observer(p).correct(x, prior, (1.0 + 1.5 * quantum, 0.5))[3]


def test_kernels_are_the_loops_bit_for_bit():
    """observer_fmu.kernels does what the loops of tests/observer_oracle.py do, operation for operation."""
    rng = np.random.default_rng(7)
    p = ob.ObserverParameters()
    r = ob.measurement_variance(p)
    phi_design, q_design, _ = ob.transition(p, H)
    for case in range(400):
        m = rng.normal(size=(6, 6)) * 10.0 ** rng.integers(-12, 2)
        cov = tuple((m @ m.T).ravel().tolist())
        if case % 2:  # the design's transition, or any with unit rows for d1 and d2
            phi, q = phi_design, q_design
        else:
            phi = tuple(rng.normal(size=24).tolist()) + (0.0,) * 4 + (1.0, 0.0) + (0.0,) * 5 + (1.0,)
            q = cov[::-1]
        assert kernels.predict_covariance(cov, phi, q) == observer_oracle.predict_covariance(cov, phi, q)
        x, y = tuple(rng.normal(size=6).tolist()), tuple(rng.normal(size=2).tolist())
        assert kernels.correct_encoders(x, cov, y, r) == observer_oracle.correct_encoders(x, cov, y, r)


def test_prediction_is_rk4_of_the_model_bit_for_bit():
    """The inlined right-hand side is the model's equations: in the gap, in contact, saturated, in substeps."""
    rng = np.random.default_rng(11)
    p = ob.ObserverParameters()
    observer = ob.Observer(p)
    assert ob.MAX_SUBSTEP == 1e-3  # the oracle's substep
    for case in range(300):
        twist = p.delta * rng.uniform(-3.0, 3.0)  # a third of them inside the gap
        q2 = rng.normal()
        x = (q2 + twist, *rng.normal(scale=20.0, size=1).tolist(), q2, *rng.normal(scale=20.0, size=3).tolist())
        u_a = rng.normal(scale=30.0)  # beyond the amplifier's limit at times
        h = (1e-3, 5e-4, 3.5e-3, 1e-2)[case % 4]
        assert observer.predict(x, u_a, h) == observer_oracle.predict(p, x, u_a, h)


def test_kernels_are_what_the_generator_writes():
    from observer_fmu.derivation import generate_kernels

    assert generate_kernels.generate() == generate_kernels.TARGET.read_text(), (
        "regenerate: python -m observer_fmu.derivation.generate_kernels")


def test_refusals():
    p = replace(ob.ObserverParameters(), max_lag=2)
    observer = ob.Observer(p)
    s = observer.initial_state(0.0, 0.0)
    for k in range(5):
        s = observer.step(s, k * H, H, 1.0, (0.0, 0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="not in the history"):
        observer.step(s, 5 * H, H, 1.0, (0.0, 0.0, 0.0), 1.5 * H)  # new, but older than the history holds
    with pytest.raises(ValueError, match="after the step's start"):
        observer.step(s, 5 * H, H, 1.0, (0.0, 0.0, 0.0), 7 * H)
    assert ob.parameter_problems(ob.ObserverParameters()) == []
    assert ob.parameter_problems(replace(ob.ObserverParameters(), cpr1=0, torque_psd=0.0))


def test_the_output_twist_takes_the_corrections_through_a_low_pass():
    """twist_tau: the filter is unchanged; its twist's corrections reach the output x2 through a low-pass."""
    assert ob.next_twist_lag(1e-4, 2e-5, H, 0.0) == 0.0  # 0: the output is the filter's twist
    assert ob.next_twist_lag(1e-4, 2e-5, H, 0.5) == pytest.approx(1.2e-4 * math.exp(-H / 0.5))
    sp = sl.SensorParameters()
    states = {}
    for tau in (0.0, 0.5):
        p = ob.ObserverParameters(twist_tau=tau)
        integ = DriveIntegrator(DriveParameters())
        state = integ.initial_state((0.0,) * 4, 3.0, 0.0)
        sensors = sl.initial_state(0.0, 0.0, 0.0, 0.0, sp)
        observer = ob.Observer(p)
        obs = observer.initial_state(0.0, 0.0)
        out, true = [], []
        for k in range(4000):
            t = k * H
            q1, w1, q2, w2 = state.x
            out.append(ob.estimates(obs.x, obs.twist_lag)["x2"])
            true.append(q1 - q2)
            y = (sl.decoded_angle(sensors.held.count1, sp.cpr1), sl.decoded_angle(sensors.held.count2, sp.cpr2),
                 sensors.held.omega1)
            obs = observer.step(obs, t, H, 3.0, y, sensors.held.t)
            sensors = sl.step(sensors, t, H, q1, q2, w1, sp)
            state, _ = integ.advance(state, 3.0, 0.0, H)
        states[tau] = (obs, np.array(out), np.array(true))
    (plain, x2_plain, true), (lagged, x2_lagged, _) = states[0.0], states[0.5]
    assert plain.x == lagged.x and plain.twist_lag == 0.0  # the filter itself is the same
    late = slice(3000, None)  # constant speed, 3 s after the start
    assert np.max(np.abs(x2_lagged[late] - true[late])) < encoder_quantum(4096)  # within a count
    jitter = [np.std(np.diff(x[late] - true[late])) for x in (x2_plain, x2_lagged)]
    assert jitter[1] < 0.25 * jitter[0]  # the step-to-step change of the error: the corrections (9x less)
