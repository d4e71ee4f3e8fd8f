"""The native layer: the FMU's binary (fmu_common/native/shim.c) and DriveSlave's native boundary.

Wrong-type and unknown value references are fmi2Error (never Fatal: pythonfmu's Fatal path
releases Python objects twice), the status word survives logging off, FMU states and fmi2Reset;
many instances with errors in one process end cleanly; a C host thread keeps one Python thread
state (no create/delete per call) and gives it back when it exits.
"""

from __future__ import annotations

import math
import pickle
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from fmpy.fmi1 import FMICallException

from scenarios.build import FMUS
from tests import c_host as c_host_module
from tests.fmu_util import Instance

ROOT = Path(__file__).resolve().parent.parent
NAMES = [s.model_identifier for s in FMUS]
ERROR, FATAL = 3, 4


def status_of(call, *args) -> int:
    try:
        call(*args)
    except FMICallException as exc:
        return exc.status
    return 0


def _non_real(inst: Instance):
    return next((v for v in inst.md.modelVariables if v.type != "Real"), None)


def test_bad_set_is_an_error_with_logging_off(fmus):
    inst = Instance(fmus["ControlSwitch"], "quiet", logging_on=False)
    inst.fmu.setDebugLogging(False, [])
    inst.init()
    inst.log.clear()
    assert status_of(inst.fmu.setReal, [inst.vr["u"]], [1.0]) == ERROR  # an output
    assert status_of(inst.fmu.setReal, [inst.vr["t_switch"]], [math.nan]) == ERROR
    assert [s for s, _ in inst.log] == [ERROR, ERROR]  # errors pass the filter
    assert "u is an output" in inst.log[0][1] and "t_switch" in inst.log[1][1]
    assert status_of(inst.fmu.doStep, 0.0, 1e-3) == 0
    inst.free()


def test_status_word_is_not_in_the_fmu_state_and_survives_set_state_and_reset(fmus):
    inst = Instance(fmus["ControlSwitch"], "state")
    inst.init()
    inst.fmu.doStep(0.0, 1e-3)
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    saved = pickle.loads(blob)  # the FMU's modules are importable in this process
    assert not any("status" in k for k in saved), sorted(saved)
    inst.fmu.setFMUstate(inst.fmu.deSerializeFMUstate(blob))
    other = _non_real(inst)
    assert status_of(inst.fmu.getReal, [other.valueReference]) == ERROR
    inst.fmu.freeFMUstate(state)
    inst.fmu.reset()  # pythonfmu makes a new Python object: the shim hands it the word again
    inst.init()
    assert status_of(inst.fmu.getReal, [other.valueReference]) == ERROR
    assert status_of(inst.fmu.doStep, 0.0, 1e-3) == 0
    inst.free()


def test_bytes_that_are_no_state_and_null_states_are_errors_not_fatal(fmus):
    from fmpy.fmi2 import fmi2FMUstate

    inst = Instance(fmus["ControlSwitch"], "bytes")
    inst.init()
    assert status_of(inst.fmu.deSerializeFMUstate, b"not a pickled state") == ERROR
    assert "not a state serialized by this FMU" in inst.log[-1][1]
    assert status_of(inst.fmu.setFMUstate, fmi2FMUstate()) == ERROR  # NULL
    assert status_of(inst.fmu.serializeFMUstate, fmi2FMUstate()) == ERROR
    assert "the FMU state is NULL" in inst.log[-1][1]
    assert status_of(inst.fmu.doStep, 0.0, 1e-3) == 0
    inst.free()


def _slave_of(inst: Instance):
    # the Python slave behind an instance in this process: the one whose instance name it has
    import gc
    return next(o for o in gc.get_objects()
                if type(o).__name__ == inst.md.coSimulation.modelIdentifier
                and getattr(o, "instance_name", None) == inst.fmu.instanceName)


def test_hot_calls_go_straight_to_the_slave_and_their_log_still_arrives(fmus):
    """get/set/doStep call the slave's methods bound at instantiation, not pythonfmu's binary."""
    inst = Instance(fmus["ControlSwitch"], "direct", logging_on=False)
    inst.init()
    # pythonfmu's binary looks its methods up by name at each call: these would answer it
    slave = _slave_of(inst)
    slave.get_real = lambda vrs: [42.0] * len(vrs)
    slave.do_step = lambda t, h: False
    u_pid, pid_active = inst.vr["u_pid"], inst.vr["pid_active"]
    for k in range(20):
        inst.fmu.setReal([u_pid], [float(k)])
        inst.fmu.doStep(k * 1e-3, 1e-3)
        assert inst.fmu.getBoolean([pid_active]) == [True]
        assert inst.fmu.getReal([inst.vr["u"]]) == [float(k)]  # PID selected: u = u_pid
    inst.log.clear()
    # an error of a direct call: fmi2Error, and its line reaches the host (pythonfmu sends it)
    assert status_of(inst.fmu.setReal, [u_pid], [math.nan]) == ERROR
    assert inst.errors() == [
        "direct: setReal: refused u_pid = nan: u_pid must be a finite number; kept 19.0"]
    assert status_of(inst.fmu.doStep, 0.0, 1e-3) == ERROR  # not the end of the last step
    assert "does not continue the last step" in inst.errors()[-1]
    # the last successful time is the shim's to report now
    assert inst.fmu.getRealStatus(2) == 0.0  # fmi2LastSuccessfulTime: the refused step started at 0.0
    inst.fmu.doStep(20e-3, 1e-3)
    assert inst.fmu.getRealStatus(2) == pytest.approx(21e-3, abs=1e-15)
    # NULL arrays are refused, not dereferenced
    dll, c = inst.fmu.dll, inst.fmu.component
    assert dll.fmi2GetReal(c, None, 1, None) == ERROR
    assert "is NULL" in inst.errors()[-1]
    inst.free()


def test_no_reserved_reference_in_the_model_descriptions(fmus):
    from fmu_common.slave import STATUS_WORD_VR

    for name in NAMES:
        with zipfile.ZipFile(fmus[name]) as z:
            assert str(STATUS_WORD_VR) not in z.read("modelDescription.xml").decode()
    source = (ROOT / "fmu_common" / "native" / "shim.c").read_text()
    assert re.search(rf"STATUS_WORD_VR = {STATUS_WORD_VR}u;", source)


def test_many_instances_with_errors_in_one_process_exit_cleanly(fmus):
    """200 instances with errors, the garbage collector run between them (pythonfmu's double
    release of a Fatal instance's objects crashed this), FMU states on a long-lived one."""
    proc = subprocess.run([sys.executable, "-m", "tests.fmu_probe", "probe", str(fmus["ControlSwitch"]), "-n", "200"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = proc.stdout.strip().splitlines()[-1]
    assert "fatal" not in summary and "getReal(not Real):error" in summary, summary


def test_c_host_thread_keeps_one_python_thread_state(fmus, host, tmp_path):
    switch = c_host_module.extract(fmus["ControlSwitch"], tmp_path / "switch")
    run = c_host_module.run(host, [(switch, "sw")], ["init", "exit", f"threads:{switch.vr['u']}:200:3", "free"])
    assert run.returncode == 0, run.stdout[-2000:]
    figures = dict(re.findall(r"(\w+)=([\d.-]+)", run.answer("threads")))
    assert figures["kept_thread_state"] == "1", run.stdout  # pythonfmu's Release did not delete it
    # 50 threads made one call each and exited: their states were deleted with them (left: the
    # state of the host's main thread, which started Python).
    assert int(figures["thread_states"]) == 1, run.stdout


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="no valgrind")
def test_memcheck_finds_no_invalid_access(fmus):
    """valgrind on a short probe: no invalid read or write, at exit either (pythonfmu's static
    Python state was released twice at exit before the shim registered its finalizer)."""
    proc = subprocess.run([sys.executable, "-m", "tests.fmu_probe", "memcheck", str(fmus["ControlSwitch"]), "-n", "5"],
                          capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
