"""The PID law (exact sampled-data step, anti-windup, tracking) and its PI tuning, without FMI."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller_fmu.pid.derivation.tune_pid import (
    RIG,
    design_pi,
    margins,
    max_stable_gain,
    mechanical_time_constant,
    plant_transfer_functions,
)
from controller_fmu.pid.law import (
    PidGains,
    PidState,
    initial_pid_state,
    pid_output,
    pid_step,
    pid_unsaturated,
    select_measurement,
    validate_pid_gains,
)
from controller_fmu.switch.law import switch_output
from fmu_common.rig import U_A_MAX

WIDE = 1.0e6  # output limit [V] that is never reached


def run(state, gains, r, y, t_end, h, u_track=0.0, active=True):
    """Advance ``state`` to ``t_end`` with fixed inputs and step ``h``."""
    n = round(t_end / h)
    assert math.isclose(n * h, t_end)
    for _ in range(n):
        state = pid_step(state, r, y, u_track, active, h, gains)
    return state


# --------------------------------------------------------------------- PID --


def test_the_default_gains_are_the_loop_shaping_design_rounded():
    """Kp is design_pi's to two digits, Ki = Kp/Tm (the zero on the mechanical pole) to two; a PI, no D."""
    g = PidGains()
    kp, _ = design_pi()
    assert g.Kp == round(kp, 2) and g.Ki == round(g.Kp / mechanical_time_constant(RIG), 2)
    assert g.Kd == 0.0 and -g.u_min == g.u_max == U_A_MAX
    validate_pid_gains(g)


def test_pure_p_output_and_saturation():
    g = PidGains(Kp=0.5, Ki=0.0, Kd=0.0)
    s = PidState()
    assert pid_output(s, 10.0, 4.0, 0.0, True, g) == pytest.approx(3.0, abs=1e-15)
    assert pid_output(s, 100.0, 0.0, 0.0, True, g) == 10.0
    assert pid_output(s, -100.0, 0.0, 0.0, True, g) == -10.0
    # Ki == 0: the integrator stays frozen, also while saturated or tracking.
    s2 = run(s, g, 100.0, 0.0, 1.0, 0.1)
    s3 = run(s, g, 1.0, 0.0, 1.0, 0.1, u_track=5.0, active=False)
    assert s2.integrator == 0.0 and s3.integrator == 0.0


def test_output_does_not_depend_on_track_or_active():
    s = PidState(integrator=1.0, filter_state=2.0)
    g = PidGains(Kd=0.01)
    u = pid_output(s, 3.0, 1.0, 0.0, True, g)
    assert pid_output(s, 3.0, 1.0, 99.0, False, g) == u


@pytest.mark.parametrize("h", [1e-4, 1e-3, 1 / 77, 0.1, 0.25, 1.0])
def test_integrator_ramp_is_exact_for_any_step(h):
    g = PidGains(Kp=0.47, Ki=0.78, u_min=-WIDE, u_max=WIDE)
    e, t_end = 0.5, 1.0
    s = run(PidState(), g, e, 0.0, t_end, h)
    assert s.integrator == pytest.approx(g.Ki * e * t_end, rel=1e-12)
    u = pid_output(s, e, 0.0, 0.0, True, g)
    assert u == pytest.approx(g.Kp * e + g.Ki * e * t_end, rel=1e-12)


@pytest.mark.parametrize("h", [1e-3, 0.01, 0.07])
def test_derivative_filter_step_response_is_exponential(h):
    kd, tf = 0.02, 0.05
    g = PidGains(Kp=0.0, Ki=0.0, Kd=kd, Tf=tf)
    s = initial_pid_state(y0=0.0)
    y = 1.0  # measurement step at t = 0, held
    for k in range(40):
        t = k * h
        u = pid_output(s, 0.0, y, 0.0, True, g)
        assert u == pytest.approx(-kd / tf * math.exp(-t / tf), rel=1e-12, abs=1e-15)
        s = pid_step(s, 0.0, y, 0.0, True, h, g)


def test_no_derivative_kick_on_reference_step():
    g = PidGains(Kp=0.0, Ki=0.0, Kd=0.02, Tf=0.05)
    s = initial_pid_state(y0=3.0)
    assert pid_output(s, 0.0, 3.0, 0.0, True, g) == 0.0
    assert pid_output(s, 50.0, 3.0, 0.0, True, g) == 0.0


def test_measurement_selection():
    assert select_measurement(1.0, 2.0, PidGains(measured=0)) == 1.0
    assert select_measurement(1.0, 2.0, PidGains(measured=1)) == 2.0


@pytest.mark.parametrize("tf", [0.1, 0.3, 1e-3])
def test_saturated_regime_is_integrated_exactly(tf):
    # Stays saturated for the whole interval, so one step must equal many
    # steps and a tight numerical reference, including the D forcing term
    # (tf = Tt hits the equal-time-constant branch).
    g = PidGains(Kp=1.0, Ki=1.0, Kd=0.05, Tf=tf, Tt=0.1)
    r, y = 50.0, 0.0
    s0 = PidState(integrator=2.0, filter_state=5.0)  # D0 > 0: stays at u_max
    t_end = 0.5
    assert pid_unsaturated(s0, r, y, g) > g.u_max
    one = pid_step(s0, r, y, 0.0, True, t_end, g)
    many = run(s0, g, r, y, t_end, 1e-3)
    assert one.integrator == pytest.approx(many.integrator, rel=1e-10)
    assert one.filter_state == pytest.approx(many.filter_state, rel=1e-12)

    def rhs(_t, x):
        i, xf = x
        e = r - y
        u_unsat = g.Kp * e + i - g.Kd * (y - xf) / g.Tf
        return [g.Ki * e + (g.u_max - u_unsat) / g.Tt, (y - xf) / g.Tf]

    ref = solve_ivp(
        rhs, (0.0, t_end), [2.0, 5.0], method="Radau", rtol=1e-12, atol=1e-12
    )
    assert one.integrator == pytest.approx(ref.y[0, -1], rel=1e-8)
    # Precondition of the test: really saturated throughout.
    assert pid_unsaturated(many, r, y, g) > g.u_max


def test_anti_windup_bounds_integrator_and_recovers():
    g = PidGains()  # Kp 0.47, Ki 0.78, Tt 0.1, limits ±10 V
    h, e_hi, e_lo = 1e-3, 10.0, -2.0
    s = run(PidState(), g, e_hi, 0.0, 5.0, h)
    i_naive = g.Ki * e_hi * 5.0  # no anti-windup: 39 V
    i_bound = g.u_max - g.Kp * e_hi + g.Ki * e_hi * g.Tt  # back-calc equilibrium
    assert s.integrator <= i_bound + 1e-9
    assert s.integrator == pytest.approx(i_bound, abs=1e-6)
    assert i_naive > 5 * i_bound

    # Error reverses: with anti-windup the output leaves the limit at once;
    # the naive integrator keeps it pinned for (39 + 0.94 - 10)/(0.78*2) s.
    assert pid_output(s, e_lo, 0.0, 0.0, True, g) < g.u_max - 4.0
    naive = PidState(integrator=i_naive)
    t_pinned = (i_naive + g.Kp * e_lo - g.u_max) / (-g.Ki * e_lo)
    assert t_pinned > 15.0
    assert pid_output(naive, e_lo, 0.0, 0.0, True, g) == g.u_max


def _closed_loop_overshoot(gains, anti_windup, r=200.0, t_end=4.0, h=1e-3):
    """Rigid first-order plant ω' = (24*u - ω)/0.6, exact ZOH discretisation."""
    k_dc, tm = RIG.ka / RIG.ke, mechanical_time_constant(RIG)
    a = math.exp(-h / tm)
    s, w, w_max = PidState(), 0.0, 0.0
    for _ in range(round(t_end / h)):
        u = pid_output(s, r, w, 0.0, True, gains)
        if anti_windup:
            s = pid_step(s, r, w, u, True, h, gains)
        else:
            s = PidState(s.integrator + gains.Ki * (r - w) * h, s.filter_state)
        w = a * w + (1.0 - a) * k_dc * u
        w_max = max(w_max, w)
    return w_max - r


def test_anti_windup_reduces_closed_loop_overshoot():
    g = PidGains()
    with_aw = _closed_loop_overshoot(g, True)
    without = _closed_loop_overshoot(g, False)
    assert with_aw < 2.0  # rad/s
    assert without > 10.0 * max(with_aw, 0.1)


def test_bumpless_tracking_converges_to_u_track():
    g = PidGains()
    r, y, u_track = 100.0, 80.0, 3.0  # e = 20: P part alone would give 9.4 V
    s = run(PidState(), g, r, y, 2.0, 1e-3, u_track=u_track, active=False)
    u_last = pid_output(s, r, y, u_track, False, g)
    assert u_last == pytest.approx(u_track, abs=1e-6)
    # Activation: the first active output is the tracked one.
    assert pid_output(s, r, y, u_track, True, g) == pytest.approx(u_track, abs=1e-6)


def test_tracking_target_is_clipped_to_limits():
    g = PidGains()
    r, y = 10.0, 0.0
    s = run(PidState(), g, r, y, 2.0, 1e-2, u_track=15.0, active=False)
    assert s.integrator == pytest.approx(g.u_max - g.Kp * (r - y), abs=1e-6)


def test_bumpless_switch_in_closed_loop():
    """ABC stand-in (constant 5 V) drives the rig until t = 3 s, then the PID."""
    g = PidGains()
    k_dc, tm = RIG.ka / RIG.ke, mechanical_time_constant(RIG)
    h, r = 1e-3, 150.0
    a = math.exp(-h / tm)
    s, w, u_prev = PidState(), 0.0, None
    bump = None
    for k in range(round(4.0 / h)):
        t = k * h
        select = 1 if t < 3.0 else 0
        u_pid = pid_output(s, r, w, 0.0, True, g)
        u, active = switch_output(t, u_pid, 5.0, 0.0, 0.0, 1, select)
        if u_prev is not None and active == 0 and bump is None:
            bump = abs(u - u_prev)
            no_tracking_bump = abs(min(g.Kp * (r - w), g.u_max) - u_prev)
        s = pid_step(s, r, w, u, active == 0, h, g)
        w = a * w + (1.0 - a) * k_dc * u
        u_prev = u
    # Residual bump is the tracking lag Tt*Kp*|dω/dt| of a slowly moving plant.
    assert bump < 0.1
    assert no_tracking_bump > 1.0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("Kp", -0.1),
        ("Ki", -1.0),
        ("Kd", -1e-3),
        ("Kp", math.nan),
        ("Ki", math.inf),
        ("Tf", -0.01),
        ("Tt", 0.0),
        ("Tt", -1.0),
        ("u_min", 10.0),
        ("u_max", -20.0),
        ("u_max", math.inf),
        ("measured", 2),
        ("Kp", "1"),
        ("Ki", True),
    ],
)
def test_validation_rejects(field, value):
    with pytest.raises(ValueError, match=field):
        validate_pid_gains(replace(PidGains(), **{field: value}))


def test_validation_derivative_filter():
    with pytest.raises(ValueError, match="Tf"):
        validate_pid_gains(PidGains(Kd=0.01, Tf=0.0))
    validate_pid_gains(PidGains(Kd=0.0, Tf=0.0))  # filter unused then
    s = pid_step(PidState(1.0, 2.0), 1.0, 3.0, 0.0, True, 0.1, PidGains(Tf=0.0))
    assert s.filter_state == 3.0
    with pytest.raises(ValueError, match="h"):
        pid_step(PidState(), 0.0, 0.0, 0.0, True, -1e-3, PidGains())


def test_zero_step_is_identity():
    s = PidState(1.5, -2.0)
    assert pid_step(s, 1.0, 0.0, 0.0, True, 0.0, PidGains()) is s


# ------------------------------------------------------------------ tuning --


def test_plant_transfer_functions():
    num, den = plant_transfer_functions()["omega1"]
    assert np.polyval(num, 0.0) / np.polyval(den, 0.0) == pytest.approx(24.0)
    assert np.sort(np.abs(np.roots(num))) == pytest.approx([math.sqrt(1000.0)] * 2)
    num2, den2 = plant_transfer_functions()["omega2"]
    assert np.polyval(num2, 0.0) / np.polyval(den2, 0.0) == pytest.approx(24.0)
    num_o, den_o = plant_transfer_functions(contact=False)["omega1"]
    assert np.polyval(num_o, 0.0) / np.polyval(den_o, 0.0) == pytest.approx(24.0)


def test_design_rule():
    kp, ki = design_pi(wc_ratio=0.6)
    assert kp == pytest.approx(0.4743, abs=1e-4)
    assert ki == pytest.approx(0.7906, abs=1e-4)
    assert kp / ki == pytest.approx(mechanical_time_constant(RIG))


def test_default_pi_margins_on_omega1():
    g = PidGains()
    m = margins(g.Kp, g.Ki)
    assert m.stable
    assert m.pm_deg == pytest.approx(89.0, abs=2.0)  # documented: 88.96 deg
    assert m.wc == pytest.approx(15.54, abs=0.1)
    assert math.isinf(m.gm)
    assert m.bandwidth == pytest.approx(15.73, abs=0.1)
    # Backlash open (motor alone) stays well damped too.
    m_gap = margins(g.Kp, g.Ki, contact=False)
    assert m_gap.stable and m_gap.pm_deg == pytest.approx(93.4, abs=1.0)


def test_same_pi_on_omega2_is_unstable():
    g = PidGains()
    m = margins(g.Kp, g.Ki, output="omega2")
    assert not m.stable
    assert m.gm_db == pytest.approx(-15.05, abs=0.2)
    assert m.wpc == pytest.approx(54.72, abs=0.1)
    assert max_stable_gain("omega2") == pytest.approx(0.0831, abs=1e-3)
