"""The rig scenario's bars (issue 13) on shortened runs: the master (Gauss-Seidel) and libcosim (Jacobi).

40 s runs, switch at 20 s: the PID's window is 10-20 s, the backstepping's 30-40 s (the
metrics' last 10 s of each phase). The figures are in README.md ("What the rig shows").
"""

from __future__ import annotations

import pytest

from scenarios.report.rig import by_phase, run_bars

pytestmark = pytest.mark.slow  # 3 runs of 40 s per engine

STOP = 40.0


@pytest.fixture(scope="module", params=["gauss-seidel", "libcosim"])
def rig(fmus, request):
    if request.param == "libcosim":
        return run_bars(STOP, engine="libcosim")
    return run_bars(STOP, engine="master", ordering=request.param)


def test_tracking_and_saturation_bars_hold(rig):
    found, _ = rig
    tracking, *saturation = found[1:]
    assert tracking.holds, tracking.line()  # RMS after the hand-over <= 2x the exact-state figure
    assert tracking.value < tracking.limit / 2 * 1.1  # and in fact about the exact state's figure
    assert all(b.holds for b in saturation), [b.line() for b in saturation]


def test_constant_speed_fluctuation(rig):
    """Both hold 10 rad/s within a few 1e-6 rad/s peak to peak; the PID is the quieter (bar 1 fails)."""
    found, metrics = rig
    m = by_phase(metrics)["paper-4096"]
    pid, abc = m["PID"].peak_to_peak, m["ABC"].peak_to_peak
    assert pid < 1e-6 and abc < 3e-6, (pid, abc)
    assert not found[0].holds and abc < 10 * pid


def test_a_noisier_observer_makes_the_backstepping_the_quieter(fmus):
    """With the unknown total torque drifting 1e-14 (N·m/s)²/Hz, both fluctuate more, the PID the most."""
    found, metrics = run_bars(STOP, overrides={"observer.drift_psd": 1e-14, "observer.twist_drift_psd": 1e-14})
    m = by_phase(metrics)["paper-4096"]
    assert found[0].holds, found[0].line()
    assert m["PID"].peak_to_peak > 3e-6
