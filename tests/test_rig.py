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
    found, _, _ = rig
    tracking, *saturation = found[1:]
    assert tracking.holds, tracking.line()  # RMS after the hand-over <= 2x the exact-state figure
    assert tracking.value < tracking.limit / 2 * 1.1  # and in fact about the exact state's figure
    assert all(b.holds for b in saturation), [b.line() for b in saturation]


def test_constant_speed_fluctuation(rig):
    """Both hold 10 rad/s within a few 1e-7 rad/s peak to peak; with the rig's twist settings the backstepping is the
    quieter (bar 1 holds: 1.42e-7 <= 3.22e-7 under Gauss-Seidel, 1.94e-7 <= 4.08e-7 in libcosim)."""
    found, metrics, _ = rig
    m = by_phase(metrics)["paper-4096"]
    pid, abc = m["PID"].peak_to_peak, m["ABC"].peak_to_peak
    assert pid < 5e-7 and abc < 3e-7, (pid, abc)
    assert found[0].holds, found[0].line()



def test_both_controllers_sit_at_the_encoder_floor(rig):
    """Bar 1's windows: ω2 fluctuates about as much as the observer's speed-estimate error (observer.omega2 −
    plant.omega2), the floor the encoders set. Measured at 40 s: floor 3.62e-7 (PID window) and 1.42e-7 rad/s
    (ABC window), p-p ω2 / floor 0.89 and 0.998 under Gauss-Seidel; 4.58e-7 and 1.43e-7, 0.891 and 1.35 in
    libcosim (100 s: 0.85-0.90 in both). Below 1, since the error's p-p also holds the estimate's own ripple,
    which the controllers do not pass on. The band, 0.7-1.6, leaves about 20 % either side of those."""
    _, metrics, floor = rig
    m = by_phase(metrics)["paper-4096"]
    assert [f.phase for f in floor] == ["PID", "ABC"]
    for f in floor:
        assert 5e-8 < f.error_pp < 1e-6, f.line()  # finite, positive, a few 1e-7 rad/s
        assert f.omega2_pp == m[f.phase].peak_to_peak  # the figure bar 1 reads
        assert 0.7 < f.ratio < 1.6, f.line()


def test_a_noisier_observer_makes_both_fluctuate_more(fmus):
    """With the unknown total torque drifting 1e-14 (N·m/s)²/Hz both fluctuate 17-40x more than with the default."""
    _, metrics, _ = run_bars(STOP, overrides={"observer.drift_psd": 1e-14, "observer.twist_drift_psd": 1e-14})
    m = by_phase(metrics)["paper-4096"]
    assert m["PID"].peak_to_peak > 3e-6 and m["ABC"].peak_to_peak > 3e-6, (m["PID"].peak_to_peak,
                                                                             m["ABC"].peak_to_peak)
