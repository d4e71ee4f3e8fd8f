"""Interoperability: libcosim runs the SSP, the closed loop as one FMU, the FMI cross-check export.

libcosim and the container run in child processes (a crash there must not take pytest down).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from scenarios.catalog import SCENARIOS
from scenarios.interop.hosts import fmusim
from scenarios.interop.omsimulator import omsimulator
from scenarios.results import read_csv
from tests.closed_loop import COMPARED, max_scaled_difference, run_master

pytestmark = pytest.mark.slow  # other tools in child processes, long runs

T = 2.0  # shortened runs: the switch at 1 s

needs_libcosim = pytest.mark.skipif(importlib.util.find_spec("libcosimpy") is None,
                                    reason="libcosimpy is not installed (pip install -e '.[test]')")
needs_omsimulator = pytest.mark.skipif(
    omsimulator() is None,
    reason="OMSimulator not found (set OMSIMULATOR or PATH; it builds from source: scenarios/interop/omsimulator.py)")
needs_toolbox = pytest.mark.skipif(importlib.util.find_spec("fmu_manipulation_toolbox") is None,
                                   reason="fmu-manipulation-toolbox is not installed (pip install -e '.[test]')")


# ------------------------------------------------------------------------------------------ SSP
def test_ssp_uses_the_standard_prefixes(fmus, tmp_path):
    from scenarios.interop.ssp import export_ssp

    path = export_ssp(SCENARIOS["paper"], tmp_path / "p.ssp")
    with zipfile.ZipFile(path) as z:
        ssd = z.read("SystemStructure.ssd").decode()
        ssv = z.read("resources/switch.ssv").decode()
    assert "<ssd:SystemStructureDescription" in ssd and "<ssc:Real" in ssd and "ns0:" not in ssd
    assert "<ssv:ParameterSet" in ssv


# ------------------------------------------------------------------------------------------ libcosim
@needs_libcosim
@pytest.mark.parametrize("name", ["paper", "tracking"])
def test_libcosim_reproduces_the_master_jacobi(fmus, tmp_path, name):
    from scenarios.interop.libcosim import run_libcosim

    scenario = SCENARIOS[name].shortened(T)
    if name == "paper":  # through the command line
        out = tmp_path / "lc.csv"
        proc = subprocess.run([sys.executable, "-m", "scenarios", "libcosim", name, "--stop-time", str(T),
                               "--record", ",".join(COMPARED), "--out", str(out)],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        time, data = read_csv(out)
    else:
        lc = run_libcosim(scenario, record=COMPARED)
        time, data = lc.time, lc.data
    jacobi = run_master(scenario, "jacobi")
    assert len(time) == round(T / 1e-3) + 1
    np.testing.assert_array_equal(time, jacobi.time)
    assert max_scaled_difference(data, jacobi.data, COMPARED) <= 1e-9  # measured: 0 (bit for bit)
    # Gauss-Seidel is another scheme: the same system, visibly different over the transients
    gs = run_master(scenario, "gauss-seidel")
    assert max_scaled_difference(data, gs.data, COMPARED) > 1e-4
    # both controllers ran
    assert np.any(data["abc.theta2_hat"] != 0.0)


@needs_libcosim
def test_libcosim_holds_the_tracking_bars(fmus):
    """libcosim (Jacobi, its own time grid), 20 s of tracking: the bars of the master's runs."""
    from scenarios.interop.libcosim import run_libcosim
    from scenarios.report.metrics import phase_metrics

    scenario = SCENARIOS["tracking"].shortened(20.0)
    lc = run_libcosim(scenario, record=("plant.omega2", "ref.y_d", "switch.u", "abc.theta1_hat", "abc.theta2_hat"))
    m = phase_metrics(lc.time, lc.data, scenario.phases[1])
    assert m.rms_settled < 0.1 and m.saturated < 1.0, m  # measured: 0.017, 0 %


@needs_libcosim
def test_libcosim_worker_threads_give_the_same_result(fmus):
    """libcosim steps the FMUs from its thread pool: 0 (the calling thread), 1 or 4 worker threads, bit-identical."""
    from scenarios.interop.libcosim import run_libcosim

    scenario = SCENARIOS["tracking"].shortened(1.0)
    none, one, four = (run_libcosim(scenario, record=COMPARED, worker_threads=n) for n in (0, 1, 4))
    assert len(one.time) == 1001
    for key in COMPARED:
        np.testing.assert_array_equal(one.data[key], four.data[key])
        np.testing.assert_array_equal(one.data[key], none.data[key])


@needs_libcosim
def test_libcosim_refuses_enumerations_it_would_ignore(fmus):
    from scenarios.interop.libcosim import LibcosimError, run_libcosim

    with pytest.raises(LibcosimError, match="abc.variant"):
        run_libcosim("paper-as-printed", stop_time=T)


# ------------------------------------------------------------------------------------------ OMSimulator
@needs_omsimulator
@pytest.mark.parametrize("name", ["paper", "tracking"])
def test_omsimulator_runs_the_exported_ssp_as_the_master_gauss_seidel(fmus, name):
    """OMSimulator's command line loads the SSP as exported (its annotation, the FMUs' InitialUnknowns)."""
    from scenarios.interop.omsimulator import run_omsimulator

    scenario = SCENARIOS[name].shortened(T)
    oms = run_omsimulator(scenario, COMPARED)
    gs = run_master(scenario)
    np.testing.assert_allclose(oms.time, gs.time, rtol=0, atol=1e-12)
    # its CSV carries 12 significant digits; measured: 5e-10 (theta2_hat), 6e-11 (omega1)
    assert max_scaled_difference(oms.data, gs.data, COMPARED) <= 1e-8


# ------------------------------------------------------------------------------------------ container
@pytest.fixture(scope="module")
def closed_loops(fmus, tmp_path_factory):
    pytest.importorskip("fmu_manipulation_toolbox")
    from scenarios.build.container import build_closed_loop

    out = tmp_path_factory.mktemp("container")
    return {ref: build_closed_loop(out, ref) for ref in ("internal", "external")}


def _fmpy_simulate(fmu, out, *extra):
    proc = subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(fmu), "--stop-time", str(T),
                           "--step-size", "1e-3", "--output-interval", "1e-3", "--output-file", str(out), *extra],
                          capture_output=True, text=True, timeout=300)
    rows = len(out.read_text().splitlines()) if out.exists() else None
    assert proc.returncode == 0, f"rc {proc.returncode}, output rows {rows}: {proc.stderr}{proc.stdout}"
    time, data = read_csv(out)
    names = {"omega1": "plant.omega1", "omega2": "plant.omega2", "q2": "plant.q2", "u_a": "switch.u",
             "theta1_hat": "abc.theta1_hat", "theta2_hat": "abc.theta2_hat"}
    return time, {names[k]: v for k, v in data.items() if k in names}


@needs_toolbox
def test_closed_loop_container_is_valid(closed_loops):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    for path in closed_loops.values():
        assert validate_fmu(str(path)) == []
    md = read_model_description(str(closed_loops["internal"]))
    by_causality = {}
    for v in md.modelVariables:
        by_causality.setdefault(v.causality, set()).add(v.name)
    assert by_causality["input"] == {"M_load"}
    assert {"omega1", "q2", "omega2", "u_a", "theta1_hat", "theta2_hat", "y_d"} <= by_causality["output"]
    assert {"t_switch", "y0", "amplitude", "period"} <= by_causality["parameter"]
    start = {v.name: v.start for v in md.modelVariables}
    assert float(start["t_switch"]) == 50.0 and float(start["y0"]) == 10.0  # the paper's parameters
    ext = read_model_description(str(closed_loops["external"]))
    assert {v.name for v in ext.modelVariables if v.causality == "input"} == {"y_d", "dy_d", "d2y_d", "d3y_d",
                                                                               "M_load"}


@needs_toolbox
@pytest.mark.parametrize("case", ["paper", "tracking", "external"])
def test_closed_loop_container_is_the_master_jacobi(closed_loops, tmp_path, case):
    name = "tracking" if case == "tracking" else "paper"
    scenario = SCENARIOS[name].shortened(T)
    start = ["--start-values", "t_switch", repr(scenario.parameters["switch.t_switch"])]
    if case == "tracking":
        start += ["y0", "0", "amplitude", "10", "period", "10"]
    if case == "external":
        inputs = tmp_path / "in.csv"
        inputs.write_text('"time","y_d","dy_d","d2y_d","d3y_d","M_load"\n0,10,0,0,0,0\n2,10,0,0,0,0\n')
        start += ["--input-file", str(inputs)]
    fmu = closed_loops["external" if case == "external" else "internal"]
    time, data = _fmpy_simulate(fmu, tmp_path / "out.csv", *start)
    # The container runs the master's Jacobi scheme at its internal step, with time k*h
    # (not libcosim's nanoseconds)
    from scenarios.build.container import STEP

    jacobi = run_master(scenario, "jacobi", time_grid="kh", step=STEP, output_interval=1e-3)
    np.testing.assert_array_equal(time, jacobi.time)
    assert max_scaled_difference(data, jacobi.data, COMPARED) <= 1e-9  # measured: 0 (bit for bit)
    assert max_scaled_difference(data, run_master(scenario, "gauss-seidel").data, COMPARED) > 1e-4


@needs_toolbox
@pytest.mark.skipif(fmusim() is None, reason="fmusim not found (set FMUSIM or PATH; it builds from "
                    "modelica/Reference-FMUs v0.0.39: scenarios/interop/hosts.py)")
def test_closed_loop_container_in_fmusim_is_the_same_as_in_fmpy(closed_loops, tmp_path):
    """A C host (its calls come from a thread without a Python thread state): the same result.

    fmusim sets start values before fmi2SetupExperiment, which the toolbox's container then
    overrides with its own: the container is built with the shortened scenario's instead.
    """
    from scenarios.build.container import build_closed_loop

    scenario = SCENARIOS["paper"].shortened(T)
    loop = build_closed_loop(tmp_path / "ClosedLoop.fmu", parameters=scenario.variant_parameters())
    out = tmp_path / "fmusim.csv"
    proc = subprocess.run([fmusim(), "--interface-type", "cs", "--stop-time", str(T), "--output-interval", "1e-3",
                           "--output-file", str(out), str(loop)],
                          env={}, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and out.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]
    time, data = read_csv(out)
    names = {"omega1": "plant.omega1", "omega2": "plant.omega2", "q2": "plant.q2", "u_a": "switch.u",
             "theta1_hat": "abc.theta1_hat", "theta2_hat": "abc.theta2_hat"}
    jacobi = run_master(scenario, "jacobi", time_grid="kh", output_interval=1e-3)
    np.testing.assert_allclose(time, jacobi.time, atol=1e-12)
    assert max_scaled_difference({names[k]: v for k, v in data.items() if k in names}, jacobi.data,
                                 COMPARED) <= 1e-12  # fmusim writes 16 digits


@needs_toolbox
def test_closed_loop_container_holds_the_band_for_100_s(closed_loops, tmp_path):
    """What a user runs: `fmpy simulate fmus/ClosedLoop.fmu --stop-time 100` (1 ms, Jacobi inside)."""
    out = tmp_path / "out.csv"
    proc = subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(closed_loops["internal"]), "--stop-time",
                           "100", "--output-file", str(out)], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    time, data = read_csv(out)
    after = time >= 50.0
    error = np.abs(data["omega2"][after] - data["y_d"][after])
    assert error.max() <= 0.01 * 10.0, error.max()  # the ±1 % band of y_d = 10 rad/s from the switch on
    assert np.abs(np.diff(data["u_a"][after])).max() < 0.1  # no chatter


# ------------------------------------------------------------------------------------------ cross-check
def test_crosscheck_export_passes_fmpy_cross_check(fmus, tmp_path):
    from scenarios.interop.crosscheck import PROFILES, check_crosscheck, export_crosscheck

    folders = export_crosscheck(tmp_path)
    assert sorted(f.name for f in folders) == sorted(PROFILES)
    plant = tmp_path / "fmus/2.0/cs/linux64/PythonFMU/0.7.0/DrivePlant"
    assert sorted(p.name for p in plant.iterdir()) == ["DrivePlant.fmu", "DrivePlant_in.csv", "DrivePlant_ref.csv",
                                                       "DrivePlant_ref.opt"]
    ref = (tmp_path / "fmus/2.0/cs/linux64/PythonFMU/0.7.0/ReferenceGenerator")
    assert not (ref / "ReferenceGenerator_in.csv").exists()  # no inputs, no input file
    assert check_crosscheck(tmp_path) == []
