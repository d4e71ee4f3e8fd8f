"""Interoperability: libcosim runs the SSP, the closed loop as one FMU, the FMI cross-check export.

libcosim and the C hosts run in child processes (a crash there must not take pytest down).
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
    for name in COMPARED:  # the same scheme and time arithmetic: bit for bit
        np.testing.assert_array_equal(data[name], jacobi.data[name], err_msg=name)
    # Gauss-Seidel is another scheme: the same system, visibly different over the transients
    gs = run_master(scenario, "gauss-seidel")
    assert max_scaled_difference(data, gs.data, COMPARED) > 1e-4
    # both controllers ran
    assert np.any(data["abc.theta2_hat"] != 0.0)


@needs_libcosim
def test_libcosim_holds_the_tracking_bars(fmus):
    """libcosim (Jacobi, its own time grid), 20 s of tracking: the bars of the master's runs."""
    from scenarios.interop.libcosim import run_libcosim
    from scenarios.report.metrics import metrics_of

    scenario = SCENARIOS["tracking"].shortened(20.0)
    lc = run_libcosim(scenario, record=("plant.omega2", "ref.y_d", "switch.u", "abc.theta1_hat", "abc.theta2_hat"))
    m = metrics_of(lc.time, lc.data, scenario.phases)[1]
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


# ------------------------------------------------------------------------------------------ ClosedLoop.fmu
needs_fmusim = pytest.mark.skipif(fmusim() is None, reason="fmusim not found (set FMUSIM or PATH; it builds from "
                                  "modelica/Reference-FMUs v0.0.39: scenarios/interop/hosts.py)")


@needs_fmusim
def test_closed_loop_fmu_in_fmusim_is_the_master_gauss_seidel(fmus, tmp_path):
    """A C host with no environment at all, its start values set before fmi2SetupExperiment: the master's run."""
    scenario = SCENARIOS["paper"].shortened(T)
    out = tmp_path / "fmusim.csv"
    proc = subprocess.run([fmusim(), "--interface-type", "cs", "--stop-time", str(T), "--output-interval", "1e-3",
                           "--start-value", "switch.t_switch", repr(scenario.parameters["switch.t_switch"]),
                           "--output-file", str(out), str(fmus["ClosedLoop"])],
                          env={}, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and out.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]
    time, data = read_csv(out)
    gs = run_master(scenario, "gauss-seidel")
    np.testing.assert_allclose(time, gs.time, atol=1e-12)
    assert max_scaled_difference(data, gs.data, COMPARED) <= 1e-12  # fmusim writes 16 digits


def test_closed_loop_fmu_holds_the_band_for_100_s(fmus, tmp_path):
    """What a user runs: `fmpy simulate fmus/ClosedLoop.fmu --stop-time 100`."""
    out = tmp_path / "out.csv"
    proc = subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(fmus["ClosedLoop"]), "--stop-time",
                           "100", "--output-file", str(out)], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    time, data = read_csv(out)
    after = time >= 50.0
    error = np.abs(data["plant.omega2"][after] - data["ref.y_d"][after])
    assert error.max() <= 0.01 * 10.0, error.max()  # the ±1 % band of y_d = 10 rad/s from the switch on
    assert np.abs(np.diff(data["switch.u"][after])).max() < 0.1  # no chatter


@needs_omsimulator
def test_omsimulator_runs_the_closed_loop_fmu_without_an_error(fmus, tmp_path):
    """One FMU in OMSimulator (the paper's full 100 s loop, run 2 s): no error in its log, one time column."""
    from scenarios.interop.omsimulator import omsimulator

    result = tmp_path / "res.csv"
    proc = subprocess.run([omsimulator(), str(fmus["ClosedLoop"]), f"--stopTime={T!r}", "--resultFile=" + str(result),
                           "--mode=cs"], env={}, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0 and "error" not in log.lower(), log[-3000:]
    header = result.read_text().splitlines()[0]
    assert header.split(",").count('"time"') + header.split(",").count("time") == 1, header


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
