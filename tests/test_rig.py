"""The rig scenario's bars (issue 13) on shortened runs: the master (Gauss-Seidel) and libcosim (Jacobi).

The rig's encoder variants read the twist through the observer's low-pass (``observer.twist_tau``)
and the backstepping's twist trim (``abc.twist_trim_time``): ``scenarios.catalog.OBSERVED_TWIST``.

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
    """Both hold 10 rad/s within a few 1e-7 rad/s peak to peak; with the rig's twist settings the backstepping is the
    quieter (bar 1 holds: 1.42e-7 <= 3.22e-7 under Gauss-Seidel, 1.94e-7 <= 4.08e-7 in libcosim)."""
    found, metrics = rig
    m = by_phase(metrics)["paper-4096"]
    pid, abc = m["PID"].peak_to_peak, m["ABC"].peak_to_peak
    assert pid < 5e-7 and abc < 3e-7, (pid, abc)
    assert found[0].holds, found[0].line()


def test_a_noisier_observer_makes_both_fluctuate_more(fmus):
    """With the unknown total torque drifting 1e-14 (N·m/s)²/Hz both fluctuate 17-40x more than with the default."""
    _, metrics = run_bars(STOP, overrides={"observer.drift_psd": 1e-14, "observer.twist_drift_psd": 1e-14})
    m = by_phase(metrics)["paper-4096"]
    assert m["PID"].peak_to_peak > 3e-6 and m["ABC"].peak_to_peak > 3e-6, (m["PID"].peak_to_peak,
                                                                             m["ABC"].peak_to_peak)
