"""The paper scenario's claims, and the comparisons the other scenarios exist for, in numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmu_common import rig
from scenarios.catalog import SCENARIOS
from scenarios.run import RunSettings, run_scenario

pytestmark = pytest.mark.slow  # runs of 20 to 40 s of the scenarios

ALPHA_OVER_J2 = rig.THETA2


def _phases(report):
    return {m.phase: m for _, m in report.metrics}


@pytest.mark.parametrize("ordering", ["gauss-seidel", "jacobi"])
def test_paper_claims(fmus, tmp_path, ordering):
    # 20 s instead of 100 s: the PID settles in ~2 s, the switch is at 10 s
    report = run_scenario(SCENARIOS["paper"], tmp_path, RunSettings(stop_time=20.0, ordering=ordering), plot=False)
    res = report.results[""]
    assert report.passed, report.lines()  # its criteria: in the band from the switch on, unsaturated
    m = _phases(report)
    assert res.stopped is None
    assert m["ABC"].settling_time == 0.0  # in the ±1 % band from the switch on, under either ordering
    if ordering == "gauss-seidel":
        assert m["ABC"].rms_settled <= 1e-6  # the constant-speed result (measured: 6e-10)
    t, th1, th2 = res.time, res.data["abc.theta1_hat"], res.data["abc.theta2_hat"]
    late = t >= 15.0
    assert np.ptp(th1[late]) <= 0.01 * th1[-1] and np.ptp(th2[late]) <= 0.01 * th2[-1]  # θ̂ converged
    assert th2[-1] == pytest.approx(ALPHA_OVER_J2, rel=0.02)
    assert 0.0 < th1[-1] <= 0.03
    # bumpless: the command does not jump at the switch
    k = int(np.searchsorted(t, 10.0))
    assert abs(res.data["switch.u"][k] - res.data["switch.u"][k - 1]) < 0.1


@pytest.mark.parametrize("ordering", ["gauss-seidel", "jacobi"])
def test_tracking_through_reversals(fmus, tmp_path, ordering):
    """From 1 s after the switch: RMS(ω2 − y_d) < 0.1 rad/s, the command saturated on < 1 % of the samples."""
    report = run_scenario(SCENARIOS["tracking"], tmp_path, RunSettings(stop_time=20.0, ordering=ordering), plot=False)
    m = _phases(report)
    assert report.passed, report.lines()
    assert report.results[""].stopped is None
    assert m["ABC"].rms_settled < 0.1 and m["ABC"].saturated < 1.0, m["ABC"]  # measured: 0.017, 0 %
    assert m["ABC"].rms_settled < 0.2 * m["PID"].rms_settled, (m["ABC"], m["PID"])


def test_paper_as_printed_diverges_cleanly_and_says_where(fmus, tmp_path):
    """The printed law (38), (41) does not hold the speed: the run stops at the divergence (after the switch at
    10 s; measured: t = 10.494 s, abc.V beyond 1e6), which its criterion expects, and still leaves its figure."""
    report = run_scenario(SCENARIOS["paper-as-printed"], tmp_path, RunSettings(stop_time=20.0), plot=True)
    res = report.results[""]
    m = _phases(report)
    assert m["PID"].settling_time < 5.0
    assert res.stopped.startswith("diverged at t = 10.")
    assert math.isnan(m["ABC"].rms_error)  # the phase did not end: no figures
    assert report.passed and [v.criterion.text for v in report.verdicts] == ["diverges"]
    assert report.figure.exists()


@pytest.mark.parametrize("steps", [0, 3])
def test_run_delay_option_is_the_masters_transport_delay(fmus, tmp_path, steps):
    """``run --delay plant.u_a=N`` delivers the switch's command N steps late, as ``Master(delays=...)``."""
    from scenarios.cli import main
    from scenarios.master import Master
    from scenarios.results import read_csv

    out = tmp_path / "cli"
    assert main(["run", "paper", "--stop-time", "0.4", "--delay", f"plant.u_a={steps}", "--no-plot",
                 "--out", str(out)]) == 0
    _, data = read_csv(out / "paper.csv")
    sc = SCENARIOS["paper"].shortened(0.4)
    m = Master(sc.components, list(sc.connections), sc.variant_parameters(), delays={"plant.u_a": steps})
    direct = m.run(sc.stop_time, sc.step, record=list(sc.record))
    m.close()
    assert np.array_equal(data["plant.omega1"], direct.data["plant.omega1"])
    if steps:  # the delay changes the loop: not the undelayed run
        m0 = Master(sc.components, list(sc.connections), sc.variant_parameters())
        plain = m0.run(sc.stop_time, sc.step, record=list(sc.record))
        m0.close()
        assert not np.array_equal(data["plant.omega1"], plain.data["plant.omega1"])


@pytest.mark.parametrize("bad", ["plant.u_a=-1", "plant.u_a=1.5", "u_a=2"])
def test_run_delay_option_refuses_what_is_not_a_delay(bad, capsys):
    from scenarios.cli import main

    with pytest.raises(SystemExit):
        main(["run", "paper", "--delay", bad])
    assert "--delay" in capsys.readouterr().err
