"""The switch between the PID and the backstepping command, without FMI."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller_fmu.switch.law import switch_output, validate_switch_params


def test_switch_time_mode_hard():
    assert switch_output(0.99, 1.0, 2.0, 1.0, 0.0, 0, 0) == (1.0, 0)
    assert switch_output(1.0, 1.0, 2.0, 1.0, 0.0, 0, 0) == (2.0, 1)
    assert switch_output(5.0, 1.0, 2.0, 1.0, 0.0, 0, 0) == (2.0, 1)
    # select is ignored in time mode
    assert switch_output(0.5, 1.0, 2.0, 1.0, 0.0, 0, 1) == (1.0, 0)


def test_switch_time_mode_blend_is_linear():
    t_s, tb, u_p, u_a = 1.0, 0.4, -3.0, 5.0
    for w in np.linspace(0.0, 0.95, 20):
        u, idx = switch_output(t_s + w * tb, u_p, u_a, t_s, tb, 0, 0)
        assert u == pytest.approx((1 - w) * u_p + w * u_a, abs=1e-12)
        assert idx == 1
    assert switch_output(t_s + tb, u_p, u_a, t_s, tb, 0, 0) == (u_a, 1)
    assert switch_output(t_s - 1e-9, u_p, u_a, t_s, tb, 0, 0) == (u_p, 0)


def test_switch_select_mode():
    assert switch_output(0.0, 1.0, 2.0, 100.0, 0.5, 1, 0) == (1.0, 0)
    assert switch_output(0.0, 1.0, 2.0, 100.0, 0.5, 1, 1) == (2.0, 1)
    assert switch_output(200.0, 1.0, 2.0, 100.0, 0.5, 1, False) == (1.0, 0)
    assert switch_output(200.0, 1.0, 2.0, 100.0, 0.5, 1, True) == (2.0, 1)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((math.nan, 0.0, 0), "t_switch"),
        ((1.0, -0.1, 0), "T_blend"),
        ((1.0, math.inf, 0), "T_blend"),
        ((1.0, 0.0, 2), "select_mode"),
        ((1.0, 0.0, True), "select_mode"),
        (("1", 0.0, 0), "t_switch"),
    ],
)
def test_switch_validation(args, name):
    with pytest.raises(ValueError, match=name):
        validate_switch_params(*args)
    validate_switch_params(1.0, 0.0, 0)
    validate_switch_params(-1.0, 0.2, 1)


