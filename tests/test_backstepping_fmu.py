"""BacksteppingController.fmu through fmpy, against the plain functions it adapts."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from controller_fmu.backstepping import law as bs
from controller_fmu.backstepping import sampled
from controller_fmu.backstepping.sampled import BacksteppingLaw, Reference
from fmu_common import rig
from tests.fmu_util import Instance

X = (9.5, 0.045, 0.2)  # omega2, x2, x3
REF = Reference(10.0, 0.5, -0.1, 0.02)



def _law(**gains) -> BacksteppingLaw:
    coeffs = bs.KnownCoefficients.from_plant(**rig.KNOWN)
    return BacksteppingLaw(coeffs, bs.BacksteppingGains(**gains))


def _abc(fmus, start=None) -> Instance:
    inst = Instance(fmus["BacksteppingController"])
    inst.init({"omega2": X[0], "x2": X[1], "x3": X[2], "y_d": REF.yd, "dy_d": REF.dyd, "d2y_d": REF.d2yd,
               "d3y_d": REF.d3yd, **(start or {})})
    return inst


def test_backstepping_dependencies(fmus):
    md = read_model_description(fmus["BacksteppingController"])
    deps = {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}
    inputs = sorted(["omega2", "x2", "x3", "y_d", "dy_d", "d2y_d", "d3y_d"])
    # monitoring, the law at the inputs: z1 = x1 - y_d, z2 = x2 - alpha1, z3 = x3 - alpha2, V of them
    assert deps["z1"] == sorted(["omega2", "y_d"]) and deps["z2"] == sorted(["omega2", "x2", "y_d", "dy_d"])
    assert deps["z3"] == deps["V"] == sorted(["omega2", "x2", "x3", "y_d", "dy_d", "d2y_d"])
    # u_a is computed in doStep for the next communication point: no feedthrough, under any ordering
    assert deps["u_a"] == [] and deps["theta1_hat"] == [] and deps["theta2_hat"] == []
    initial = {u.variable.name: {d.name for d in u.dependencies} for u in md.initialUnknowns}
    assert set(inputs) <= initial["u_a"]  # at t0, u_a is the law at the initial inputs


def test_backstepping_output_and_adaptation_match_the_block(fmus):
    inst = _abc(fmus, {"theta1_0": 0.01, "theta2_0": 20.0})
    law = _law()
    block = law.initial_state((0.01, 20.0), X, REF)
    out = law.evaluate(X, (0.01, 20.0), REF)
    u, z1, z2, z3 = inst.get("u_a", "z1", "z2", "z3")
    assert u == block.outputs[0] == law.command_at(X, (0.01, 20.0), REF) and (z1, z2, z3) == out[1:4]
    u_applied = 0.3
    inst.set("u_applied", u_applied)
    for k in range(20):
        inst.fmu.doStep(k * 1e-3, 1e-3)
        block = law.step(block, X, REF, True, u_applied, 1e-3)
        assert inst.get("u_a", "theta1_hat", "theta2_hat") == [block.outputs[0], *block.theta]
    assert block.theta != (0.01, 20.0)  # it adapted
    inst.free()


def test_backstepping_disabled_does_not_adapt(fmus):
    inst = _abc(fmus, {"theta1_0": 0.01, "theta2_0": 20.0, "enable": False, "track": False})
    for k in range(50):
        inst.fmu.doStep(k * 1e-3, 1e-3)
    assert inst.get("theta1_hat", "theta2_hat") == [0.01, 20.0]
    inst.free()


def test_backstepping_disabled_tracks_the_applied_voltage(fmus):
    # At the PID's steady state (10 rad/s, twist delta + alpha/C, 0.8333 V) the tracked estimates
    # make the design model consistent, and the first command equals the applied voltage.
    x, u_pid = (10.0, 0.045, 0.0), (0.05 * 2.0 / 0.1 + 0.1 * 10.0) / 2.4
    inst = Instance(fmus["BacksteppingController"])
    inst.init({"omega2": x[0], "x2": x[1], "x3": x[2], "y_d": 10.0, "enable": False, "u_applied": u_pid})
    inst.fmu.doStep(0.0, 1e-3)
    theta = inst.get("theta1_hat", "theta2_hat")
    assert theta == list(_law().tracked_estimates(x, (0.0, 0.0), Reference(10.0), u_pid))
    assert theta[1] == pytest.approx(0.05 / 2e-3, rel=1e-9)  # alpha/J2 exactly
    # the command it would give next is the applied voltage: the design model, predicted from
    # the equilibrium with that voltage held, stays there (bumpless)
    assert inst.get("u_a")[0] == pytest.approx(u_pid, rel=1e-7)
    inst.free()


def test_backstepping_output_is_limited(fmus):
    inst = _abc(fmus, {"u_max": 2.0})
    inst.set("y_d", 1000.0)
    inst.fmu.doStep(0.0, 1e-3)
    assert inst.get("u_a") == [2.0]
    inst.free()


@pytest.mark.parametrize("name,value,needle,when", [
    ("c1", 0.0, "c1", "set"), ("J2", -1.0, "J2", "set"), ("variant", 2, "variant", "set"),
    ("a", 40.0, "a*theta1_max", "exit"), ("theta1_0", 0.05, "theta1_0", "exit")])
def test_backstepping_bad_parameters(fmus, name, value, needle, when):
    """A value outside its own range is refused at the set; one breaking a constraint at exitInitializationMode."""
    inst = Instance(fmus["BacksteppingController"])
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    if when == "set":
        with pytest.raises(Exception, match="status 3"):
            inst.set(name, value)
        inst.fmu.exitInitializationMode()
    else:
        inst.set(name, value)
        with pytest.raises(Exception, match="status 3"):
            inst.fmu.exitInitializationMode()
    assert any(needle in m for m in inst.errors()), inst.log
    inst.fmu.freeInstance()


def test_backstepping_tunable_gain_rejected_when_invalid(fmus):
    inst = _abc(fmus)
    inst.set("c2", 20.0)  # valid: accepted after initialization
    assert inst.get("c2") == [20.0]
    with pytest.raises(Exception, match="status 3"):
        inst.set("theta1_max", 0.05)  # a*theta1_max = 1.5
    assert inst.get("theta1_max") == [bs.BacksteppingGains().theta1_max]
    inst.free()


def test_backstepping_non_finite_input(fmus):
    inst = _abc(fmus)
    with pytest.raises(Exception, match="status 3"):
        inst.set("x2", float("nan"))
    assert any("x2" in m for m in inst.errors())
    assert inst.get("x2") == [X[1]]
    inst.fmu.doStep(0.0, 1e-3)
    inst.free()


def test_backstepping_with_input_file(fmus):
    t = np.array([0.0, 0.5, 0.5, 1.0])
    signals = np.array([(tk, 9.5, 0.045, 0.0, y) for tk, y in zip(t, [10.0, 10.0, 11.0, 11.0], strict=True)],
                       dtype=[("time", float), ("omega2", float), ("x2", float), ("x3", float), ("y_d", float)])
    res = simulate_fmu(fmus["BacksteppingController"], input=signals, start_values={"theta2_0": 25.0},
                       stop_time=1.0, step_size=1e-3, output_interval=1e-3)
    law, x = _law(), (9.5, 0.045, 0.0)
    block = law.initial_state((0.0, 25.0), x, Reference(10.0))
    for k in range(1000):
        ref = Reference(10.0 if k * 1e-3 < 0.5 - 1e-9 else 11.0)
        block = law.step(block, x, ref, True, 0.0, 1e-3)  # u_applied unconnected: 0
    assert res["theta2_hat"][-1] == pytest.approx(block.theta[1], rel=1e-12)
    assert res["u_a"][-1] == pytest.approx(block.outputs[0], rel=1e-12)
    assert res["z1"][-1] == pytest.approx(9.5 - 11.0)


def test_backstepping_twist_trim_matches_the_block(fmus):
    """With twist_trim_time the law reads x2 - b, b integrating -(c1/T_i)*z1 (the rig's twist through an observer)."""
    inst = _abc(fmus, {"theta1_0": 0.01, "theta2_0": 20.0, "twist_trim_time": 0.3})
    law = replace(_law(), twist_trim_time=0.3)
    block = law.initial_state((0.01, 20.0), X, REF)
    inst.set("u_applied", 0.3)
    for k in range(20):
        inst.fmu.doStep(k * 1e-3, 1e-3)
        block = law.step(block, (X[0], X[1] - block.twist_trim, X[2]), REF, True, 0.3, 1e-3)
        assert inst.get("u_a", "twist_trim") == [block.outputs[0], block.twist_trim]
    # z1 = -0.5 rad/s held: b grows at (c1/T_i)*0.5 while the command is within its limit
    assert 0.0 < block.twist_trim <= 20e-3 * 0.07 / 0.3 * 0.5 * (1 + 1e-12)
    inst.free()


def test_twist_trim_is_off_by_default_and_frozen_as_the_adaptation():
    law = _law()
    out = law.evaluate(X, (0.01, 20.0), REF)
    assert law.twist_trim_time == 0.0 and law.trim_rate(X, out) == 0.0
    trimmed = replace(law, twist_trim_time=0.3)
    assert trimmed.trim_rate(X, out) == pytest.approx(-0.07 / 0.3 * (X[0] - REF.yd))
    slow = (0.5, X[1], X[2])  # below adapt_min_speed: the load may stick, the model is wrong
    assert trimmed.trim_rate(slow, law.evaluate(slow, (0.01, 20.0), REF)) == 0.0
    assert trimmed.trim_rate(X, (2 * trimmed.u_max, *out[1:])) == 0.0  # saturated
    # the default block is unchanged by the option's existence: its state has no trim
    block = law.step(law.initial_state((0.01, 20.0), X, REF), X, REF, True, 0.3, 1e-3)
    assert block.twist_trim == 0.0


def test_plant_commands_are_the_switch_outputs_on_their_way():
    """The commands the prediction integrates, i = 0 .. ℓ + N: switch.u(t_k+i−N), as plant_commands defines them."""
    for delay in range(4):
        law = BacksteppingLaw(_law().coeffs, _law().gains, loop_delay=delay)
        n = sampled.MAX_LAG + delay + 2
        st = sampled.SampledState((0.0, 0.0), tuple(100.0 + i for i in range(n)), (), 0, True)
        applied = tuple(-1.0 - i for i in range(n))
        for lag in range(sampled.MAX_LAG + 1):
            for trust in (False, True):
                want = []
                for i in range(1 + lag + delay):
                    j = i - delay
                    want.append(applied[-j] if (j <= 0 and trust) else st.outputs[lag - j])
                assert law.plant_commands(st, applied, lag, trust) == tuple(want), (delay, lag, trust)

