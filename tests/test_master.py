"""The co-simulation master, the scenarios and the command line."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from scenarios.catalog import SCENARIOS
from scenarios.master import Master, MasterError
from scenarios.run import RunSettings, run_scenario
from tests.closed_loop import COMPARED, run_master
from tests.monolithic import simulate_closed_loop


def _master(scenario, params=None, ordering="gauss-seidel"):
    params = scenario.variant_parameters() if params is None else params
    return Master(scenario.components, list(scenario.connections), params, ordering=ordering)


@pytest.mark.parametrize("name", ["paper", "tracking", "disturbance"])
def test_master_matches_monolithic_reference(fmus, name):
    scenario = SCENARIOS[name].shortened(2.0)
    res = run_master(scenario)
    ref = simulate_closed_loop(scenario.variant_parameters(), scenario.stop_time, 1e-3)
    assert res.stopped is None
    for key in COMPARED:
        scale = max(1.0, float(np.max(np.abs(ref[key]))))
        assert np.max(np.abs(res.data[key] - ref[key])) <= 1e-9 * scale, key
    # both controllers were active
    assert np.any(res.data["abc.theta2_hat"] != 0.0)


def test_evaluation_order_follows_dependencies(fmus):
    scenario = SCENARIOS["paper"]
    plan = _master(scenario).plan
    reads = [(comp, var) for comp, _sets, gets in plan for var in gets]
    at = reads.index
    assert at(("plant", "omega1")) < at(("pid", "u")) < at(("switch", "u"))
    # abc.u_a is computed in its doStep (no feedthrough): known at once, like the plant's outputs
    assert at(("abc", "u_a")) < at(("switch", "u")) and at(("abc", "u_a")) < at(("pid", "u"))
    # the switch's selection depends on no connected input: it is known before it is used
    assert at(("switch", "abc_active")) < at(("switch", "u")) and at(("switch", "pid_active")) < at(("pid", "u"))
    late = [(comp, sets) for comp, sets, gets in plan if not gets]
    # inputs that no output reads directly are set after every output at t_k is known
    assert ("plant", ["M_load", "u_a"]) in late
    assert any(comp == "pid" and "u_track" in sets for comp, sets in late)


def test_algebraic_loop_is_refused(fmus):
    with pytest.raises(MasterError, match="algebraic loop"):
        Master({"pid": "PIDController"}, [("pid.u", "pid.r")])


def test_wiring_errors_are_clear(fmus):
    with pytest.raises(MasterError, match="no variable 'nope'"):
        Master({"plant": "DrivePlant"}, [], {"plant.nope": 1.0})
    with pytest.raises(MasterError, match="not an input"):
        Master({"plant": "DrivePlant", "pid": "PIDController"}, [("pid.u", "plant.omega1")])
    with pytest.raises(MasterError, match="connected more than once"):
        Master({"plant": "DrivePlant", "pid": "PIDController", "s": "ControlSwitch"},
               [("pid.u", "plant.u_a"), ("s.u", "plant.u_a")])


def test_bad_parameter_ends_with_a_clear_message(fmus):
    scenario = SCENARIOS["paper"].shortened(0.1)
    with pytest.raises(MasterError, match=r"plant.*refused J1 = -1\.0: J1 must be > 0"):
        _master(scenario, scenario.variant_parameters("", {"plant.J1": -1.0})).run(0.1, 1e-3, record=["plant.omega1"])


def test_jacobi_is_another_scheme_and_the_loop_holds_under_both(fmus):
    """Jacobi adds a sample of delay through each feedthrough block: close to Gauss-Seidel, not equal.

    The backstepping's output has no feedthrough and its prediction covers the switch's extra
    step, so after the switch its command is as smooth under Jacobi as under Gauss-Seidel.
    """
    scenario = SCENARIOS["paper"].shortened(1.0)
    gs = _master(scenario).run(1.0, 1e-3, record=["plant.omega2", "switch.u"])
    jc = _master(scenario, ordering="jacobi").run(1.0, 1e-3, record=["plant.omega2", "switch.u"])
    pid_phase = gs.time < 0.5
    diff = np.max(np.abs(gs.data["plant.omega2"] - jc.data["plant.omega2"])[pid_phase])
    assert 0.0 < diff < 0.5
    tv_gs, tv_jc = (np.abs(np.diff(r.data["switch.u"][~pid_phase])).sum() for r in (gs, jc))
    assert tv_gs < 20.0 and tv_jc < 20.0, (tv_gs, tv_jc)  # chatter at ±10 V would be ~5000 V


#: Runs for the native loop against the generated Python step: scenario, stop time, run options, delays.
_LOOP_CASES = {
    "paper": ("paper", 1.0, {}, {}),
    "every 7th step recorded": ("tracking", 2.0, {"output_interval": 7e-3}, {}),  # pauses of both kinds
    "a delayed connection": ("paper", 1.0, {}, {"plant.u_a": 3, "abc.x3": 1}),
    "a run that diverges": ("paper-as-printed", 4.0, {}, {}),
}


@pytest.mark.parametrize("ordering", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("case", list(_LOOP_CASES))
def test_the_native_loop_gives_the_python_step_bit_for_bit(fmus, ordering, case):
    """The compiled loop (scenarios/native_loop.py) makes the same calls with the same values: the
    same rows, the same stop and message, also past the 256-row divergence checks."""
    name, stop, options, delays = _LOOP_CASES[case]
    scenario = SCENARIOS[name].shortened(stop)
    runs = {}
    for native in (True, False):
        m = Master(scenario.components, list(scenario.connections), scenario.variant_parameters(),
                   ordering=ordering, delays=delays)
        m.native_loop = native
        runs[native] = m.run(scenario.stop_time, 1e-3, record=list(scenario.record), **options)
        assert m.loop_used == ("native" if native else "python")
    fast, slow = runs[True], runs[False]
    assert fast.stopped == slow.stopped
    if case == "a run that diverges":
        assert fast.stopped is not None and fast.time[-1] < stop
    np.testing.assert_array_equal(fast.time, slow.time)
    for key in scenario.record:
        np.testing.assert_array_equal(fast.data[key], slow.data[key], err_msg=key)


@pytest.mark.parametrize("ordering", ["gauss-seidel", "jacobi"])
def test_a_delay_of_n_steps_gives_the_initialization_value_first(fmus, ordering):
    """The input read at t_k holds its source's value of t_(k-N) (Jacobi: one step more, read before
    the sets); the first steps hold the initialization value (Jacobi once gave them the new value)."""
    scenario = SCENARIOS["tracking"].shortened(0.05)
    n = 5
    m = Master(scenario.components, list(scenario.connections), scenario.variant_parameters(), ordering=ordering,
               delays={"pid.r": n})
    res = m.run(0.05, 1e-3, record=["pid.r", "ref.y_d"])
    shift = n + (ordering == "jacobi")
    r, yd = res.data["pid.r"], res.data["ref.y_d"]
    assert yd[1] != yd[0]
    np.testing.assert_array_equal(r[shift:], yd[:-shift])
    assert np.all(r[:shift] == yd[0])


@pytest.mark.parametrize("native", [True, False])
def test_a_ctrl_c_stops_a_run_between_steps(fmus, native):
    """A Ctrl-C (SIGINT) mid-run is a KeyboardInterrupt from the master, soon, not an FMU error
    (the FMU code it lands in would answer fmi2Error): the compiled loop returns to Python every
    1024 steps, also when it records rarely (the 256-row checks come every 256 s of this run)."""
    scenario = SCENARIOS["paper"]
    m = Master(scenario.components, list(scenario.connections), scenario.variant_parameters())
    m.native_loop = native
    previous = signal.signal(signal.SIGALRM, lambda *_: signal.raise_signal(signal.SIGINT))
    signal.setitimer(signal.ITIMER_REAL, 0.5)
    started = time.perf_counter()
    try:
        with pytest.raises(KeyboardInterrupt):
            m.run(100.0, 1e-3, record=["plant.omega2"], output_interval=1.0)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert m.loop_used == ("native" if native else "python")
    assert time.perf_counter() - started < 3.0  # the whole run takes 10 s or more
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert m.run(0.01, 1e-3, record=["plant.omega2"]).stopped is None  # the master runs again


def test_without_a_place_for_the_compiled_loop_the_master_takes_the_python_step(fmus, tmp_path, monkeypatch):
    from scenarios import native_loop

    monkeypatch.setattr(native_loop, "_LOOPS", {})  # not the library this process loaded already
    blocked = tmp_path / "a-file"
    blocked.write_text("not a folder")
    assert native_loop.loop(blocked / "cache") is None  # no error: the caller falls back
    monkeypatch.setattr(native_loop, "loop", lambda cache_dir: None)
    scenario = SCENARIOS["paper"].shortened(0.1)
    m = Master(scenario.components, list(scenario.connections), scenario.variant_parameters())
    res = m.run(0.1, 1e-3, record=["plant.omega2"])
    assert res.stopped is None and m.loop_used == "python"


@pytest.mark.parametrize("native", [True, False])
def test_a_timed_run_gives_each_doStep_time_and_the_same_rows(fmus, native):
    scenario = SCENARIOS["paper"].shortened(0.5)
    m = Master(scenario.components, list(scenario.connections), scenario.variant_parameters())
    m.native_loop = native
    plain = m.run(0.5, 1e-3, record=["plant.omega2", "switch.u"])
    timed = m.run(0.5, 1e-3, record=["plant.omega2", "switch.u"], time_steps=True)
    assert m.loop_used == ("native" if native else "python")
    for key in plain.data:
        np.testing.assert_array_equal(plain.data[key], timed.data[key])
    seconds = timed.extra["doStep_s"]
    assert set(seconds) == set(scenario.components)
    # 500 steps each, timed: something, and less than 10 ms per doStep
    assert all(0.0 < s < 500 * 1e-2 for s in seconds.values()), seconds
    assert seconds["abc"] > seconds["switch"]  # two law evaluations against a selection


def test_a_delayed_boolean_connection_takes_the_python_step(fmus):
    scenario = SCENARIOS["paper"].shortened(0.1)
    m = Master(scenario.components, list(scenario.connections), scenario.variant_parameters(),
               delays={"abc.enable": 2})
    res = m.run(0.1, 1e-3, record=["plant.omega2"])
    assert res.stopped is None and m.loop_used == "python"


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_scenario_runs_shortened(fmus, tmp_path, name):
    report = run_scenario(SCENARIOS[name], tmp_path, RunSettings(stop_time=1.0), plot=(name == "backlash-width"))
    for path in report.files["csv"]:
        header = path.read_text().splitlines()[0]
        assert header.startswith('"time","plant.omega1"')
    assert (tmp_path / f"{name}_metrics.json").exists()
    assert len(report.metrics) == 2 * len(SCENARIOS[name].variants)


def test_cli_list_and_errors(fmus):
    run = [sys.executable, "-m", "scenarios"]
    out = subprocess.run([*run, "list"], capture_output=True, text=True, check=True).stdout
    assert all(name in out for name in SCENARIOS)
    for args, needle in ((["run", "nope"], "unknown scenario"),
                         (["run", "paper", "--set", "plant.J1=abc"], "'plant.J1' is Real: give a number, not 'abc'"),
                         (["run", "paper", "--set", "plant.nope=1", "--stop-time", "0.01"], "no variable"),
                         (["run", "paper", "--stop-time", "-1"], "must be a finite number > 0"),
                         (["build", "Nope"], "unknown FMU")):
        res = subprocess.run([*run, *args], capture_output=True, text=True)
        assert res.returncode != 0, args
        lines = [ln for ln in res.stderr.strip().splitlines() if ln]
        assert needle in lines[-1] and "Traceback" not in res.stderr, (args, res.stderr)


def test_a_ctrl_c_during_a_run_exits_130_without_a_traceback(fmus, tmp_path):
    # Python's Ctrl-C handler also where CI ignores SIGINT (a background job)
    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from scenarios.cli import main; sys.exit(main(sys.argv[1:]))")
    proc = subprocess.Popen([sys.executable, "-c", code, "run", "paper", "--no-plot", "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)  # into the steps (the FMUs are built: start-up is about 1 s)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert "interrupted" in err and "Traceback" not in err, err
    # the streamed file is whole up to the interruption: every line complete, times one step apart
    from scenarios.results import read_csv

    t, data = read_csv(tmp_path / "paper.csv")
    assert len(t) > 100 and np.allclose(np.diff(t), 1e-3) and set(data) == set(SCENARIOS["paper"].record)
    assert (tmp_path / "paper.csv").read_text().endswith("\n")


def test_ssp_export_is_valid_and_complete(fmus, tmp_path):
    import zipfile

    from fmpy.ssp.ssd import read_ssd

    from scenarios.interop.ssp import export_ssp

    scenario = SCENARIOS["disturbance"]
    path = export_ssp(scenario, tmp_path / "d.ssp")
    ssd = read_ssd(str(path))  # validates against the SSP 1.0 schema
    assert sorted(e.name for e in ssd.system.elements) == sorted(scenario.components)
    assert len(ssd.system.connections) == len(scenario.connections)
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        ref_ssv = z.read("resources/ref.ssv").decode()
    assert {f"resources/{m}.fmu" for m in scenario.components.values()} <= names
    assert 'name="M_step"' in ref_ssv and 'value="0.03"' in ref_ssv


def test_a_variant_has_its_own_wiring():
    from scenarios.catalog import COMPONENTS, CONNECTIONS

    rig = SCENARIOS["rig"]
    exact = rig.variant("tracking-exact")
    assert exact.components == COMPONENTS and exact.connections == CONNECTIONS and exact.variants[0][0] == (
        "tracking-exact")
    measured = dict((dst, src) for src, dst in rig.variant("paper-1024").connections)
    for dst in ("pid.omega1", "pid.omega2", "abc.omega2", "abc.x2", "abc.x3"):
        assert measured[dst].startswith("observer."), dst
    assert measured["sensors.q1"] == "plant.q1" and measured["observer.u_a"] == "switch.u"
    params = rig.variant("paper-1024").variant_parameters()  # its first (only) variant
    assert params["sensors.cpr1"] == params["observer.cpr2"] == 1024 and params["ref.y0"] == 10.0
