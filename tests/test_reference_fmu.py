"""ReferenceGenerator.fmu through fmpy, against the plain functions it adapts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu

from reference_fmu.law import ReferenceParameters, load_torque, reference_signals
from reference_fmu.profile import load_profile, profile_signals
from tests.fmu_util import Instance
from tests.test_reference_law import BAD_FILES, SAMPLE

OUTPUTS = ("y_d", "dy_d", "d2y_d", "d3y_d")
H = 1e-3


def test_outputs_are_the_signals(fmus):
    start = {"y0": 1.0, "amplitude": 2.0, "period": 0.4, "t_ref": 0.1, "M_step": 0.02, "t_load": 0.3,
             "load_period": 0.2}
    res = simulate_fmu(fmus["ReferenceGenerator"], start_values=start, stop_time=1.0, step_size=1e-3,
                       output_interval=1e-3)
    p = ReferenceParameters(**start)
    for k, t in enumerate(res["time"]):
        want = reference_signals(float(t), p)
        got = (res["y_d"][k], res["dy_d"][k], res["d2y_d"][k], res["d3y_d"][k])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        assert res["M_load"][k] == load_torque(float(t), p)


def _run(inst: Instance, n: int) -> list[tuple[float, list[float]]]:
    """Steps of H from 0, driven here: the FMU's time after step k is k*H + H, computed alike here."""
    out = []
    for k in range(n):
        inst.fmu.doStep(k * H, H)
        out.append((k * H + H, inst.get(*OUTPUTS, "M_load")))
    return out


@pytest.mark.parametrize("set_empty", [False, True])
def test_an_empty_profile_is_the_sine_law_bit_for_bit(fmus, set_empty):
    """Without a profile (never set, or set to "") the FMU gives reference_signals' sine exactly."""
    start = {"y0": -3.0, "amplitude": 2.5, "period": 0.7, "t_ref": 0.13, "M_step": 0.02, "t_load": 0.3}
    inst = Instance(fmus["ReferenceGenerator"])
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    for name, value in start.items():
        inst.set(name, value)
    if set_empty:
        inst.fmu.setString([inst.vr["profile"]], [""])
    inst.fmu.exitInitializationMode()
    inst.initialized = True
    p = ReferenceParameters(**start)
    for t, got in _run(inst, 1000):
        assert got == [*reference_signals(t, p), load_torque(t, p)], t
    inst.free()


def _off_grid_profile(tmp_path: Path) -> str:
    # knots off the output grid: an ulp of difference between the host's time and the FMU's
    # (fmpy steps by next − t) cannot put a point on the other side of a jump of d3y_d
    path = tmp_path / "off_grid.csv"
    path.write_text("time,y_d\n0.2345,2.0\n0.8111,9.0\n1.3579,9.5\n2.4681,-4.0\n2.9999,0.5\n3.7777,3.0\n")
    return str(path)


def test_a_profile_gives_the_spline_alone_with_its_derivatives(fmus, tmp_path):
    path = _off_grid_profile(tmp_path)
    start = {"profile": path, "y0": 100.0, "amplitude": 3.0, "M_step": 0.02, "t_load": 0.3, "load_period": 0.2}
    res = simulate_fmu(fmus["ReferenceGenerator"], start_values=start, stop_time=4.5, step_size=H,
                       output_interval=H)
    spline = load_profile(path)
    p = ReferenceParameters(**start)
    want = np.array([profile_signals(float(t), spline) for t in res["time"]])
    for k, name in enumerate(OUTPUTS):
        scale = max(1.0, float(np.max(np.abs(want[:, k]))))
        np.testing.assert_allclose(res[name], want[:, k], rtol=0, atol=1e-12 * scale, err_msg=name)
    np.testing.assert_array_equal(res["M_load"], [load_torque(float(t), p) for t in res["time"]])
    before, after = res["time"] < 0.2345, res["time"] >= 3.7777  # held: the end values, zero derivatives
    assert np.all(res["y_d"][before] == 2.0) and np.all(res["y_d"][after] == 3.0)
    for name in OUTPUTS[1:]:
        assert np.all(res[name][before | after] == 0.0), name


def test_the_sample_profile_through_the_fmu(fmus):
    res = simulate_fmu(fmus["ReferenceGenerator"], start_values={"profile": str(SAMPLE)}, stop_time=5.0,
                       step_size=H, output_interval=H)
    spline = load_profile(str(SAMPLE))
    want = [profile_signals(float(t), spline)[0] for t in res["time"]]
    np.testing.assert_allclose(res["y_d"], want, rtol=0, atol=1e-12)  # y_d is continuous: no ulp matters
    assert max(res["y_d"]) > 12.0  # the spline's overshoot between the two points at 10 rad/s (readme)


def _exit_with_profile(fmu: Path, text: str | bytes | None, tmp_path: Path, name: str = "profile"):
    """An instance in initialization mode with ``name`` set to a file of ``text`` (None: no file); exit once."""
    path = tmp_path / "bad.csv"
    if isinstance(text, bytes):
        path.write_bytes(text)
    elif text is not None:
        path.write_text(text)
    inst = Instance(fmu)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.setString([inst.vr[name]], [str(path)])
    n = len(inst.log)
    try:
        inst.fmu.exitInitializationMode()
        status = 0
    except Exception as exc:  # noqa: BLE001 - fmpy's FMICallException carries the status
        status = getattr(exc, "status", -1)
    return inst, str(path), status, [m for s, m in inst.log[n:] if s >= 3]


@pytest.mark.parametrize("case", [*BAD_FILES, "missing"])
def test_a_bad_profile_is_an_fmi_error_with_the_file_and_the_line(fmus, tmp_path, case):
    text, said = BAD_FILES.get(case, (None, "cannot be read: No such file or directory"))
    inst, path, status, errors = _exit_with_profile(fmus["ReferenceGenerator"], text, tmp_path)
    assert status == 3, (status, inst.log)  # fmi2Error, not fmi2Fatal, not a crash
    assert len(errors) == 1 and f"profile {path!r}" in errors[0] and said in errors[0], errors
    # still in initialization mode, usable: a good file and the exit succeeds
    inst.fmu.setString([inst.vr["profile"]], [str(SAMPLE)])
    inst.fmu.exitInitializationMode()
    inst.initialized = True
    inst.fmu.doStep(0.0, 1.0)
    assert inst.get("y_d") == [profile_signals(1.0, load_profile(str(SAMPLE)))[0]]
    inst.free()


def test_a_bad_profile_stops_simulate_fmu_with_an_error(fmus, tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("time,y_d\n0,1\n0,2\n")
    with pytest.raises(Exception, match="status 3"):
        simulate_fmu(fmus["ReferenceGenerator"], start_values={"profile": str(path)}, stop_time=0.1)


def test_the_profile_is_fixed_and_held_for_the_run(fmus, tmp_path):
    path = Path(_off_grid_profile(tmp_path))
    spline = load_profile(str(path))
    inst = Instance(fmus["ReferenceGenerator"])
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.setString([inst.vr["profile"]], [str(path)])
    assert inst.fmu.getString([inst.vr["profile"]]) == [str(path).encode()]
    assert inst.get("y_d") == [2.0]  # read in initialization mode: the file's spline already
    inst.fmu.exitInitializationMode()
    inst.initialized = True
    path.unlink()  # read at the exit: the run does not need the file any more
    inst.fmu.doStep(0.0, 0.5)
    assert inst.get(*OUTPUTS) == list(profile_signals(0.5, spline))
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    inst.fmu.doStep(0.5, 1.0)
    assert inst.get(*OUTPUTS) == list(profile_signals(1.5, spline))
    n = len(inst.log)
    with pytest.raises(Exception, match="status 3"):
        inst.fmu.setString([inst.vr["profile"]], [""])
    assert any("profile" in m and "fixed parameter" in m for m in inst.errors()[-1:]), inst.log[n:]
    inst.fmu.setFMUstate(inst.fmu.deSerializeFMUstate(blob))
    assert inst.get(*OUTPUTS) == list(profile_signals(0.5, spline))
    inst.fmu.doStep(0.5, 1.0)
    assert inst.get(*OUTPUTS) == list(profile_signals(1.5, spline))
    inst.free()


# ---------------------------------------------------------------------------------------------
# The closed loop as one FMU exposes the reference's String parameter as ref.profile, set in the member.

def test_closed_loop_ref_profile_reaches_the_reference(fmus, tmp_path):
    path = _off_grid_profile(tmp_path)
    res = simulate_fmu(str(fmus["ClosedLoop"]), start_values={"ref.profile": path, "switch.t_switch": 1.0},
                       stop_time=2.0, output_interval=H, output=["ref.y_d", "plant.omega1"])
    spline = load_profile(path)
    np.testing.assert_allclose(res["ref.y_d"], [profile_signals(float(t), spline)[0] for t in res["time"]],
                               rtol=0, atol=1e-12)
    assert np.all(np.isfinite(res["plant.omega1"]))


def test_closed_loop_ref_profile_is_read_back_and_a_bad_one_refused(fmus, tmp_path):
    inst, path, status, errors = _exit_with_profile(fmus["ClosedLoop"], "time,y_d\n0,1\n", tmp_path,
                                                    name="ref.profile")
    assert inst.fmu.getString([inst.vr["ref.profile"]]) == [path.encode()]
    assert status == 3
    assert any(f"profile {path!r}, line 2: the file ends after 1 data row" in m for m in errors), errors
    inst.fmu.freeInstance()
