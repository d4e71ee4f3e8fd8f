"""The closed loop as one FMU (closed_loop_fmu): the master's Gauss-Seidel run inside one FMU, bit for bit."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from scenarios.build.closed_loop import closed_loop_spec
from scenarios.catalog import SCENARIOS
from tests.closed_loop import run_master
from tests.fmu_util import Instance

T = 4.0  # shortened: the switch at 2 s


@pytest.fixture(scope="module")
def paper():
    scenario = SCENARIOS["paper"].shortened(T)
    spec = closed_loop_spec("ClosedLoop")
    return scenario, run_master(scenario, "gauss-seidel", record=spec["outputs"])


def test_closed_loop_fmu_is_the_master_gauss_seidel_bit_for_bit(fmus, paper):
    scenario, master = paper
    outputs = list(master.data)
    res = simulate_fmu(str(fmus["ClosedLoop"]), stop_time=T, output_interval=1e-3, output=outputs,
                       start_values={"switch.t_switch": scenario.parameters["switch.t_switch"]})
    np.testing.assert_array_equal(res["time"], master.time)
    for name in outputs:
        np.testing.assert_array_equal(res[name].astype(float), master.data[name], err_msg=name)


def test_a_host_that_reads_no_output_steps_the_same_loop(fmus, paper):
    """The outputs are read when asked: a host that reads none until the end gets the master's end values."""
    scenario, master = paper
    inst = Instance(fmus["ClosedLoop"])
    inst.init({"switch.t_switch": scenario.parameters["switch.t_switch"]})
    for k in range(len(master.time) - 1):
        inst.fmu.doStep(k * 1e-3, 1e-3)
    real = {v.name for v in read_model_description(str(fmus["ClosedLoop"])).modelVariables if v.type == "Real"}
    names = [n for n in master.data if n in real]
    got = inst.get(*names)
    inst.free()
    assert got == [master.data[n][-1] for n in names]


def test_without_its_reference_fed_the_same_reference_it_is_the_same_loop(fmus, paper):
    """ClosedLoopExternalReference with y_d and its derivatives set by the host at each point."""
    scenario, _ = paper
    refs = ("ref.y_d", "ref.dy_d", "ref.d2y_d", "ref.d3y_d")
    compared = ("plant.omega1", "plant.q2", "switch.u", "abc.theta2_hat")
    master = run_master(scenario, "gauss-seidel", record=[*refs, *compared])
    inst = Instance(fmus["ClosedLoopExternalReference"])
    inst.init({"switch.t_switch": scenario.parameters["switch.t_switch"]})
    got = []
    for k in range(len(master.time)):
        for r in refs:
            inst.set(r.split(".")[1], master.data[r][k])
        got.append(inst.get(*compared))
        if k < len(master.time) - 1:
            inst.fmu.doStep(k * 1e-3, 1e-3)
    inst.free()
    np.testing.assert_array_equal(np.array(got), np.column_stack([master.data[c] for c in compared]))


def test_a_host_step_of_many_internal_steps_gives_the_same_points(fmus, paper):
    scenario, master = paper
    res = simulate_fmu(str(fmus["ClosedLoop"]), stop_time=T, step_size=0.01, output_interval=0.01,
                       output=["plant.omega1", "switch.u"],
                       start_values={"switch.t_switch": scenario.parameters["switch.t_switch"]})
    for name in ("plant.omega1", "switch.u"):
        np.testing.assert_array_equal(res[name], master.data[name][::10], err_msg=name)


def test_every_parameter_is_its_own_and_no_variable_is_called_time(fmus):
    md = read_model_description(str(fmus["ClosedLoop"]))
    names = {v.name: v for v in md.modelVariables}
    assert "time" not in names
    for member in ("plant", "ref", "pid", "abc", "switch"):
        assert any(n.startswith(member + ".") and v.causality == "parameter" for n, v in names.items()), member
    assert float(names["switch.t_switch"].start) == 50.0 and names["plant.delta"].unit == "rad"
    assert {v.name for v in md.modelVariables if v.causality == "input"} == {"M_load"}


def test_a_step_that_is_not_a_multiple_of_h_is_refused(fmus):
    inst = Instance(fmus["ClosedLoop"])
    inst.init()
    with pytest.raises(Exception, match="status 3"):
        inst.fmu.doStep(0.0, 1.5e-3)
    assert any("not on the grid of the internal step" in m for m in inst.errors())
    inst.fmu.doStep(0.0, 2e-3)  # still usable
    inst.free()


def test_a_member_refusal_is_an_error_with_its_name(fmus):
    inst = Instance(fmus["ClosedLoop"])
    inst.init()
    inst.set("M_load", 0.01)
    with pytest.raises(Exception, match="status 3"):
        inst.set("abc.c1", -1.0)  # a tunable gain, refused by the member
    with pytest.raises(Exception, match="status 3"):
        inst.set("plant.J1", 1.0)  # a fixed parameter while stepping
    assert [m for m in inst.errors()] == [
        "instance.abc: setReal: refused abc.c1 = -1.0: abc.c1 must be > 0; kept 0.07",  # the host's names
        "instance.plant: setReal: plant.J1 is a fixed parameter and cannot change after initialization (in stepping; "
        "ignored)"]
    inst.fmu.doStep(0.0, 1e-3)  # the values kept: it goes on
    inst.free()


def test_a_non_finite_value_between_members_stops_the_loop_until_a_saved_state(fmus, tmp_path):
    """A value no host set (the plant's speed made infinite) is refused by the member it goes into.

    In-process, as the FMU's binary runs it: the status word cleared before each call.
    """
    import math
    import zipfile

    from closed_loop_fmu.fmu import ClosedLoop

    zipfile.ZipFile(fmus["ClosedLoop"]).extractall(tmp_path)
    loop = ClosedLoop(instance_name="loop", resources=str(tmp_path / "resources"))

    def call(method, *args):
        loop._status_word[0] = 0
        return method(*args)

    call(loop.setup_experiment, 0.0)
    call(loop.enter_initialization_mode)
    call(loop.exit_initialization_mode)
    assert call(loop.do_step, 0.0, 1e-3)
    saved = call(loop._get_fmu_state)
    plant = loop._fmi_members["plant"]
    q1, _, q2, w2 = plant.state.x
    plant.state = type(plant.state)((q1, math.inf, q2, w2), plant.state.mode)
    assert not call(loop.do_step, 1e-3, 1e-3)
    assert not call(loop.do_step, 1e-3, 1e-3)  # stopped: no member steps on a half-evaluated loop
    errors = [m.msg for m in loop.log_queue if m.status.name == "error"]
    assert errors[0].startswith("loop.pid: setReal: refused pid.omega1 = inf"), errors
    assert "pid refused setReal ['omega1', 'omega2', 'r']; the closed loop stopped inside the step" in errors[1]
    assert errors[2].startswith("loop: doStep refused: the instance is in failed"), errors
    assert len(errors) == 3, errors
    call(loop._set_fmu_state, saved)
    assert call(loop.do_step, 1e-3, 1e-3)  # a saved state goes on


def test_a_parameter_a_member_refuses_keeps_the_fmu_in_initialization(fmus):
    inst = Instance(fmus["ClosedLoop"])
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set("abc.theta1_0", 0.05)  # above abc.theta1_max: the member's own rule between parameters
    with pytest.raises(Exception, match="status 3"):
        inst.fmu.exitInitializationMode()
    assert any("theta1_0 <= theta1_max" in m for m in inst.errors()), inst.log
    inst.set("abc.theta1_0", 0.01)
    inst.fmu.exitInitializationMode()  # corrected, it goes on
    inst.fmu.doStep(0.0, 1e-3)
    inst.initialized = True
    inst.free()


def test_the_build_prints_only_what_it_built(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "scenarios", "build", "ClosedLoop", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines() == [f"built {tmp_path / 'ClosedLoop.fmu'}"]
    assert proc.stderr.strip() == ""
