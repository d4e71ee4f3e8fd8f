"""The reference signals against derivatives taken independently (sympy), and the load torque.

The master and the monolithic reference loop both use :func:`reference_signals`, so a wrong
derivative would pass both: these checks are the ones that catch it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from reference_fmu.signals import ReferenceParameters, load_torque, reference_problems, reference_signals

CASES = [ReferenceParameters(), ReferenceParameters(y0=0.0, amplitude=10.0, period=10.0),
         ReferenceParameters(y0=-3.0, amplitude=2.5, period=0.7, t_ref=1.3)]


@pytest.mark.parametrize("p", CASES)
def test_derivatives_are_those_of_y_d(p):
    t = sp.symbols("t", real=True)
    y = p.y0 + p.amplitude * sp.sin(2 * sp.pi / p.period * (t - p.t_ref))
    exact = [sp.lambdify(t, sp.diff(y, t, k)) for k in range(4)]
    for tk in np.linspace(p.t_ref + 1e-3, p.t_ref + 3 * p.period, 97):
        got = reference_signals(float(tk), p)
        want = [float(f(tk)) for f in exact] if p.amplitude else [p.y0, 0.0, 0.0, 0.0]
        scale = [max(1.0, abs(p.amplitude) * (2 * math.pi / p.period) ** k) for k in range(4)]
        for k in range(4):
            assert got[k] == pytest.approx(want[k], abs=1e-12 * scale[k]), (k, tk)


def test_derivatives_by_central_differences():
    p = CASES[2]
    h = 1e-5
    for tk in (1.5, 2.0, 3.3):
        lo, hi = reference_signals(tk - h, p), reference_signals(tk + h, p)
        mid = reference_signals(tk, p)
        for k in range(3):
            assert (hi[k] - lo[k]) / (2 * h) == pytest.approx(mid[k + 1], rel=1e-6, abs=1e-6)


def test_constant_before_the_sine_starts():
    p = CASES[2]
    assert reference_signals(p.t_ref - 1e-9, p) == (p.y0, 0.0, 0.0, 0.0)
    assert reference_signals(p.t_ref, p)[1] == pytest.approx(p.amplitude * 2 * math.pi / p.period)


def test_load_torque_step_and_square_wave():
    step = ReferenceParameters(M_step=0.03, t_load=20.0)
    assert load_torque(19.999, step) == 0.0 and load_torque(20.0, step) == 0.03 and load_torque(1e3, step) == 0.03
    wave = ReferenceParameters(M_step=0.03, t_load=20.0, load_period=50.0)
    assert [load_torque(t, wave) for t in (19.0, 20.0, 44.9, 45.0, 69.9, 70.0, 95.0)] == [
        0.0, 0.03, 0.03, 0.0, 0.0, 0.03, 0.0]


@pytest.mark.parametrize(("field", "value"), [("period", 0.0), ("period", -1.0), ("load_period", -1.0),
                                              ("y0", math.nan), ("amplitude", math.inf)])
def test_problems_name_the_parameter(field, value):
    problems = reference_problems(ReferenceParameters(**{field: value}))
    assert problems and all(field in m for m in problems)
    assert reference_problems(ReferenceParameters()) == []
