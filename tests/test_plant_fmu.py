"""DrivePlant.fmu through fmpy: dependencies, simulation against the plain integrator, instances, state, bad input.

What every FMU must pass (validation, units, documentation) is in ``tests/test_all_fmus.py``.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from plant_fmu.integrator import DriveIntegrator
from plant_fmu.law import DriveParameters
from tests.fmu_util import Instance

P = DriveParameters()


@pytest.fixture(scope="module")
def plant(fmus):
    return fmus["DrivePlant"]


def test_dependencies_and_capabilities(plant):
    md = read_model_description(plant)
    deps = {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}
    assert deps["Ir"] == ["u_a"]
    assert deps["Mf"] == ["M_load"]
    for name in ("omega1", "omega2", "q1", "q2", "x2", "x3", "Ts", "stick"):
        assert deps[name] == [], name
    assert {u.variable.name for u in md.initialUnknowns} == {v.name for v in md.modelVariables
                                                             if v.causality == "output"}
    assert float(md.defaultExperiment.stepSize) == 1e-3
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert md.coSimulation.canHandleVariableCommunicationStepSize


def test_simulate_defaults_and_steady_state(plant):
    res = simulate_fmu(plant, start_values={"u_a": 3.0}, stop_time=12.0)
    w_inf = (P.ka * 3.0 - P.R * P.alpha / P.km) / P.ke
    assert res["omega2"][-1] == pytest.approx(w_inf, rel=1e-6)
    # Ir reads u_a directly: at steady state Ir = (ka*u - ke*omega1)/R = alpha/km
    assert res["Ir"][-1] == pytest.approx(P.alpha / P.km, rel=1e-5)


def test_simulate_with_input_matches_plain_functions(plant):
    t = np.array([0.0, 0.5, 0.5, 1.0, 1.0, 2.0])
    u = np.array([4.0, 4.0, -4.0, -4.0, 1.0, 1.0])
    signals = np.array(list(zip(t, u, strict=True)), dtype=[("time", float), ("u_a", float)])
    res = simulate_fmu(plant, input=signals, stop_time=2.0, step_size=1e-3, output_interval=1e-3)
    integ = DriveIntegrator(P)
    state = integ.initial_state((0.0,) * 4, 4.0, 0.0)
    for k in range(2000):
        tk = k * 1e-3
        state, _ = integ.advance(state, 4.0 if tk < 0.5 - 1e-9 else (-4.0 if tk < 1.0 - 1e-9 else 1.0), 0.0, 1e-3)
    assert res["q2"][-1] == pytest.approx(state.x[2], abs=1e-9)
    assert res["omega1"][-1] == pytest.approx(state.x[1], abs=1e-9)


def test_fmpy_command_line(plant, tmp_path):
    out = tmp_path / "out.csv"
    subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(plant), "--output-file", str(out)], check=True)
    assert out.read_text().splitlines()[0].startswith('"time"')
    inp = tmp_path / "in.csv"
    inp.write_text('"time","u_a"\n0,5\n1,5\n1,-5\n2,-5\n')
    out2 = tmp_path / "out2.csv"
    subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(plant), "--input-file", str(inp),
                    "--stop-time", "2", "--output-file", str(out2)], check=True)
    data = np.genfromtxt(out2, delimiter=",", names=True)
    assert data["omega1"][len(data) // 3] > 10 and data["omega1"][-1] < -10


def test_two_instances_stay_independent(plant):
    a, b = Instance(plant, "a"), Instance(plant, "b")
    a.init({"u_a": 3.0})
    b.init({"u_a": -2.0, "delta": 0.05})
    for k in range(300):
        a.fmu.doStep(k * 1e-3, 1e-3)
        b.fmu.doStep(k * 1e-3, 1e-3)
    alone = Instance(plant, "alone")
    alone.init({"u_a": 3.0})
    for k in range(300):
        alone.fmu.doStep(k * 1e-3, 1e-3)
    assert a.get("q1", "omega2") == alone.get("q1", "omega2")
    assert b.get("omega1")[0] < 0
    for inst in (a, b, alone):
        inst.free()


def test_instantiate_free_many_times(plant):
    """Each new instance starts from its own initial state, whatever the earlier ones did."""
    seen = []
    for k in range(5):
        inst = Instance(plant, f"i{k}")
        inst.init({"u_a": 1.0 + k % 2})
        for j in range(10):
            inst.fmu.doStep(j * 1e-3, 1e-3)
        seen.append(inst.get("q1", "omega1")[0])
        inst.free()
    assert seen[0] > 0.0 and seen[1] > seen[0]
    assert seen[0::2] == [seen[0]] * 3 and seen[1::2] == [seen[1]] * 2


def test_state_round_trip_is_bit_identical(plant):
    inst = Instance(plant)
    inst.init({"u_a": 5.0})
    names = ["q1", "omega1", "q2", "omega2", "Ts", "Mf", "Ir"]
    for k in range(200):
        inst.fmu.doStep(k * 1e-3, 1e-3)
    saved = inst.fmu.getFMUstate()
    inst.set("u_a", -5.0)
    for k in range(200, 400):  # crosses the gap and reverses: the mode changes
        inst.fmu.doStep(k * 1e-3, 1e-3)
    first = inst.get(*names) + [inst.fmu.getBoolean([inst.vr["stick"]])[0]]
    inst.fmu.setFMUstate(saved)
    assert inst.get("u_a") == [5.0]  # inputs are state too
    inst.set("u_a", -5.0)
    for k in range(200, 400):
        inst.fmu.doStep(k * 1e-3, 1e-3)
    assert inst.get(*names) + [inst.fmu.getBoolean([inst.vr["stick"]])[0]] == first
    # serialized state into a second instance
    blob = inst.fmu.serializeFMUstate(saved)
    other = Instance(plant, "other")
    other.init()
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    other.set("u_a", -5.0)
    for k in range(200, 400):
        other.fmu.doStep(k * 1e-3, 1e-3)
    assert other.get(*names) == first[:-1]
    inst.fmu.freeFMUstate(saved)
    inst.free()
    other.free()


@pytest.mark.parametrize("name,value", [("J1", 0.0), ("J2", -1e-3), ("C", 0.0), ("delta", -0.01),
                                        ("alpha", -0.05), ("R", 0.0), ("km", float("nan")),
                                        ("shaft_model", 3), ("q1_0", float("inf"))])
def test_non_physical_parameter_is_refused_and_the_old_value_kept(plant, name, value):
    inst = Instance(plant)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    with pytest.raises(Exception, match="status 3"):
        inst.set(name, value)
    assert any(name in m and (repr(value) in m or str(value) in m) for m in inst.errors()), inst.log
    inst.fmu.exitInitializationMode()  # the instance stays usable, with the default
    inst.fmu.doStep(0.0, 1e-3)
    default = getattr(P, name, 0.0)
    got = inst.fmu.getInteger([inst.vr[name]]) if name == "shaft_model" else inst.get(name)
    assert got == [default]
    inst.free()


def test_constraint_between_parameters_is_checked_at_initialization(plant):
    inst = Instance(plant)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set("shaft_model", 2)  # smooth shaft: a*delta must be < 1
    inst.set("delta", 0.05)  # a*delta = 1.5, each value valid alone
    with pytest.raises(Exception, match="status 3"):
        inst.fmu.exitInitializationMode()
    assert any("a*delta < 1" in m for m in inst.errors()), inst.log
    with pytest.raises(Exception, match="status 3"):
        inst.fmu.doStep(0.0, 1e-3)
    inst.set("delta", 0.02)  # corrected: still in initialization mode
    inst.fmu.exitInitializationMode()
    inst.fmu.doStep(0.0, 1e-3)
    inst.free()


@pytest.mark.parametrize("u_a", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_input_is_rejected_and_state_kept(plant, u_a):
    inst = Instance(plant)
    inst.init({"u_a": 2.0})
    inst.fmu.doStep(0.0, 1e-3)
    before = inst.get("q1", "omega1", "q2", "omega2")
    with pytest.raises(Exception, match="status 3"):
        inst.set("u_a", u_a)
    assert inst.get("u_a") == [2.0]  # the input keeps its value
    assert inst.get("q1", "omega1", "q2", "omega2") == before
    assert any("u_a" in m and "finite" in m for m in inst.errors())
    inst.fmu.doStep(1e-3, 1e-3)  # the host can go on
    assert inst.get("q1")[0] > before[0]
    inst.free()


@pytest.mark.parametrize("name", ["C", "km", "d_shaft"])
def test_an_absurdly_fast_drive_is_refused_at_the_step_not_stepped_for_ever(plant, name):
    """1e300 is within the ranges (> 0, no upper bound); its modes would need 1e150 pieces per step."""
    inst = Instance(plant)
    inst.init({name: 1e300, "u_a": 2.0})
    before = inst.get("q1", "omega1", "q2", "omega2")
    with pytest.raises(Exception, match="status 3"):
        inst.fmu.doStep(0.0, 1e-3)
    assert any("pieces" in m and "physical" in m for m in inst.errors()), inst.errors()
    assert inst.get("q1", "omega1", "q2", "omega2") == before  # state unchanged
    inst.free()


def test_fixed_parameter_cannot_change_after_initialization(plant):
    inst = Instance(plant)
    inst.init()
    with pytest.raises(Exception, match="status 3"):
        inst.set("J1", 5.0)
    assert inst.get("J1") == [P.J1]
    assert any("fixed" in m for m in inst.errors())
    inst.free()


def test_errors_reach_the_host_log_with_logging_off(plant):
    inst = Instance(plant, logging_on=False)
    inst.init()
    with pytest.raises(Exception, match="status 3"):
        inst.fmu.doStep(0.0, -1.0)
    assert inst.errors() and not any(s < 1 for s, _ in inst.log)
    inst.free()


def test_variable_step_size_gives_the_same_result(plant):
    a, b = Instance(plant, "a"), Instance(plant, "b")
    a.init({"u_a": 4.0})
    b.init({"u_a": 4.0})
    for k in range(100):
        a.fmu.doStep(k * 1e-2, 1e-2)
    t = 0.0
    for h in [1e-3, 4e-3, 5e-3] * 100:
        b.fmu.doStep(t, h)
        t += h
    assert math.isclose(t, 1.0, abs_tol=1e-12)
    assert np.allclose(a.get("q1", "omega1", "q2", "omega2"), b.get("q1", "omega1", "q2", "omega2"), atol=1e-9)
    a.free()
    b.free()
