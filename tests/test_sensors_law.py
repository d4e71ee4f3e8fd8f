"""The sensors' measurement model (sensors_fmu.law, sensors_fmu.noise) as plain functions."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fmu_common.drive import encoder_quantum
from sensors_fmu import law as sl
from sensors_fmu.noise import gaussian, uniform

H = 1e-3


def _run(p: sl.SensorParameters, q1, q2, w1, n: int, h: float = H) -> list[sl.SensorState]:
    """States after each of n steps with the inputs given as functions of t (held over each step)."""
    state = sl.initial_state(0.0, q1(0.0), q2(0.0), w1(0.0), p)
    states = [state]
    for k in range(n):
        t = k * h
        state = sl.step(state, t, h, q1(t), q2(t), w1(t), p)
        states.append(state)
    return states


@pytest.mark.parametrize("cpr", [1, 1024, 4096, 10000])
def test_quantization_and_decoding(cpr):
    delta = encoder_quantum(cpr)
    assert delta == pytest.approx(2 * math.pi / (4 * cpr))
    rng = np.random.default_rng(1)
    for q in rng.uniform(-50.0, 50.0, 500):
        n = sl.count(q, cpr, offset=0.3)
        assert n * delta <= q + 0.3 < (n + 1) * delta
        assert abs(sl.decoded_angle(n, cpr) - (q + 0.3)) <= 0.5 * delta + 1e-12
    assert sl.count(-1e-12, cpr) == -1 and sl.count(0.0, cpr) == 0
    with pytest.raises(ValueError, match="not finite"):
        sl.count(math.inf, cpr)


def test_counter_wraps_like_32_bits():
    assert sl.wrapped(5) == 5 and sl.wrapped(-5) == -5
    assert sl.wrapped(2**31) == -(2**31) and sl.wrapped(2**31 - 1) == 2**31 - 1 and sl.wrapped(2**32 + 7) == 7


def test_one_step_delay_and_the_sample_at_initialization():
    p = sl.SensorParameters()
    states = _run(p, lambda t: 10.0 * t, lambda t: 9.0 * t, lambda t: 10.0, 20)
    for k, s in enumerate(states):
        taken = max(k - 1, 0) * H  # at t_k the outputs show the sample of t_{k-1} (t_0 at the start)
        assert s.held.t == pytest.approx(taken)
        assert s.held.count1 == sl.count(10.0 * taken, p.cpr1)
        assert s.held.count2 == sl.count(9.0 * taken, p.cpr2)


@pytest.mark.parametrize("delay", [1, 2, 5])
@pytest.mark.parametrize("period_steps", [1, 3])
def test_sample_and_hold_and_delay(delay, period_steps):
    p = sl.SensorParameters(delay_steps=delay, T_sample=period_steps * H)
    states = _run(p, lambda t: 3.0 * t, lambda t: 0.0, lambda t: 0.0, 40)
    for k, s in enumerate(states):
        # the newest sample instant j*T whose sample has reached the outputs: j*T + delay*h <= t_k
        visible = [j * period_steps for j in range(0, k + 1) if j * period_steps + delay <= k and j > 0]
        taken = (visible[-1] if visible else 0) * H
        assert s.held.t == pytest.approx(taken), (k, s.held.t, taken)
        assert s.held.count1 == sl.count(3.0 * taken, p.cpr1)


def test_a_sensor_slower_than_the_step_samples_once_per_step():
    p = sl.SensorParameters(T_sample=0.25 * H)
    states = _run(p, lambda t: t, lambda t: 0.0, lambda t: 0.0, 10)
    assert [s.held.t for s in states[2:]] == pytest.approx([k * H for k in range(1, 10)])


def test_counter_based_noise_is_reproducible_and_gaussian():
    z = np.array([gaussian(7, 0, i) for i in range(40000)])
    assert np.array_equal(z[:100], [gaussian(7, 0, i) for i in range(100)])
    assert abs(z.mean()) < 0.02 and abs(z.std() - 1.0) < 0.02 and abs(np.mean(z**4) - 3.0) < 0.1
    assert abs(np.corrcoef(z[:-1], z[1:])[0, 1]) < 0.02
    other_seed = np.array([gaussian(8, 0, i) for i in range(40000)])
    other_stream = np.array([gaussian(7, 1, i) for i in range(40000)])
    assert abs(np.corrcoef(z, other_seed)[0, 1]) < 0.02 and abs(np.corrcoef(z, other_stream)[0, 1]) < 0.02
    u = np.array([uniform(3, 2, i) for i in range(20000)])
    assert 0.0 < u.min() and u.max() < 1.0 and abs(u.mean() - 0.5) < 0.01


def test_angle_noise_moves_the_counts_and_the_seed_fixes_them():
    p = sl.SensorParameters(angle_noise=5 * encoder_quantum(4096))
    a = _run(p, lambda t: 1.0, lambda t: 2.0, lambda t: 0.0, 200)
    b = _run(p, lambda t: 1.0, lambda t: 2.0, lambda t: 0.0, 200)
    c = _run(replace(p, seed=2), lambda t: 1.0, lambda t: 2.0, lambda t: 0.0, 200)
    counts = [s.held.count1 for s in a]
    assert counts == [s.held.count1 for s in b] and counts != [s.held.count1 for s in c]
    spread = np.std([sl.decoded_angle(n, 4096) for n in counts[1:]])
    assert spread == pytest.approx(5 * encoder_quantum(4096), rel=0.25)


def test_tachometer_gain_filter_and_noise():
    p = sl.SensorParameters(tacho=True, tacho_gain_error=0.02, tacho_tau=5e-3, tacho_noise_psd=0.0)
    states = _run(p, lambda t: 0.0, lambda t: 0.0, lambda t: 0.0 if t < 0.01 else 10.0, 60)
    # a first-order step response, sampled with one step of delay: 1 - exp(-(t - 0.01)/tau)
    for k in (20, 30, 59):
        taken = states[k].held.t
        want = 10.2 * (1.0 - math.exp(-(taken - 0.01) / 5e-3)) if taken > 0.01 else 0.0
        assert states[k].held.omega1 == pytest.approx(want, rel=1e-9, abs=1e-12)
    noisy = replace(p, tacho_noise_psd=2e-7, tacho_gain_error=0.0)
    readings = np.array([s.held.omega1 for s in _run(noisy, lambda t: 0.0, lambda t: 0.0, lambda t: 3.0, 20000)])
    assert np.std(readings[100:]) == pytest.approx(sl.tacho_stationary_std(noisy), rel=0.1)
    assert sl.tacho_stationary_std(noisy) == pytest.approx(math.sqrt(2e-7 / (4 * 5e-3)))
    white = replace(noisy, tacho_tau=0.0)
    readings = np.array([s.held.omega1 for s in _run(white, lambda t: 0.0, lambda t: 0.0, lambda t: 3.0, 20000)])
    assert np.mean(readings) == pytest.approx(3.0, abs=3e-3)
    assert np.std(readings) == pytest.approx(math.sqrt(2e-7 / (2 * H)), rel=0.05)
    off = _run(sl.SensorParameters(), lambda t: 0.0, lambda t: 0.0, lambda t: 3.0, 5)
    assert all(s.held.omega1 == 0.0 for s in off)


def test_parameter_rules():
    assert sl.parameter_problems(sl.SensorParameters()) == []
    for bad in ({"cpr1": 0}, {"cpr2": -4}, {"delay_steps": 0}, {"T_sample": 0.0}, {"tacho_tau": -1e-3},
                {"angle_noise": -1.0}, {"tacho_gain_error": -1.0}, {"seed": -1}):
        problems = sl.parameter_problems(replace(sl.SensorParameters(), **bad))
        assert len(problems) == 1 and next(iter(bad)) in problems[0], (bad, problems)
