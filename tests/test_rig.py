"""The rig scenario's bars (issue 13) on shortened runs: the master (Gauss-Seidel) and libcosim (Jacobi).

The bars are the rig's criteria (``scenarios.catalog.RIG_BARS``); ``check rig`` judges them.
The rig's encoder variants read the twist through the observer's low-pass (``observer.twist_tau``)
and the backstepping's twist trim (``abc.twist_trim_time``): ``scenarios.catalog.OBSERVED_TWIST``.

40 s runs, switch at 20 s: the PID's window is 10-20 s, the backstepping's 30-40 s (the
metrics' last 10 s of each phase). The figures are in README.md ("What the rig shows").
"""

from __future__ import annotations

import pytest

from scenarios.catalog import BAR_VARIANTS, RIG_BARS, SCENARIOS
from scenarios.run import RunSettings, metrics_by_variant, run_scenario

pytestmark = pytest.mark.slow  # 3 runs of 40 s per engine

STOP = 40.0


def _bars(tmp_path, engine="master", overrides=None):
    settings = RunSettings(stop_time=STOP, engine=engine, variants=BAR_VARIANTS, overrides=overrides or {})
    return run_scenario(SCENARIOS["rig"], tmp_path, settings, plot=False, progress=False)


@pytest.fixture(scope="module", params=["master", "libcosim"])
def rig(fmus, request, tmp_path_factory):
    return _bars(tmp_path_factory.mktemp(request.param), engine=request.param)


def _verdicts(report):
    return {v.criterion.text: v for v in report.verdicts if v.criterion.text in RIG_BARS}


def test_tracking_and_saturation_bars_hold(rig):
    bars = _verdicts(rig)
    assert len(bars) == len(RIG_BARS)
    tracking = bars[RIG_BARS[1]]
    assert tracking.passed, tracking.line("rig")  # RMS after the hand-over <= 2x the exact-state figure
    assert tracking.figure < tracking.limit / 2 * 1.1  # and in fact about the exact state's figure
    assert all(bars[b].passed for b in RIG_BARS[2:]), [bars[b].line("rig") for b in RIG_BARS[2:]]


def test_constant_speed_fluctuation(rig):
    """Both hold 10 rad/s within a few 1e-7 rad/s peak to peak; with the rig's twist settings the backstepping is the
    quieter (bar 1 holds: 1.42e-7 <= 3.22e-7 under Gauss-Seidel, 1.94e-7 <= 4.08e-7 in libcosim)."""
    m = metrics_by_variant(rig.metrics)["paper-4096"]
    pid, abc = m["PID"].peak_to_peak, m["ABC"].peak_to_peak
    assert pid < 5e-7 and abc < 3e-7, (pid, abc)
    bar1 = _verdicts(rig)[RIG_BARS[0]]
    assert bar1.passed and (bar1.figure, bar1.limit) == (abc, pid), bar1.line("rig")


def test_both_controllers_sit_at_the_encoder_floor(rig):
    """Bar 1's windows: ω2 fluctuates about as much as the observer's speed-estimate error (observer.omega2 −
    plant.omega2), the floor the encoders set. Measured at 40 s: floor 3.62e-7 (PID window) and 1.42e-7 rad/s
    (ABC window), p-p ω2 / floor 0.89 and 0.998 under Gauss-Seidel; 4.58e-7 and 1.43e-7, 0.891 and 1.35 in
    libcosim (100 s: 0.85-0.90 in both). Below 1, since the error's p-p also holds the estimate's own ripple,
    which the controllers do not pass on. The band, 0.7-1.6, leaves about 20 % either side of those."""
    m = metrics_by_variant(rig.metrics)["paper-4096"]
    assert len(rig.notes) == 2 and all("encoder floor" in n for n in rig.notes)
    for phase in ("PID", "ABC"):
        floor = m[phase].floor
        assert 5e-8 < floor < 1e-6, floor  # finite, positive, a few 1e-7 rad/s
        assert 0.7 < m[phase].peak_to_peak / floor < 1.6, (phase, m[phase])
    assert m["PID"].floor != m["ABC"].floor  # each window its own (they were one figure when unclipped)


def test_a_noisier_observer_makes_both_fluctuate_more(fmus, tmp_path):
    """With the unknown total torque drifting 1e-14 (N·m/s)²/Hz both fluctuate 17-40x more than with the default."""
    report = _bars(tmp_path, overrides={"observer.drift_psd": 1e-14, "observer.twist_drift_psd": 1e-14})
    m = metrics_by_variant(report.metrics)["paper-4096"]
    assert m["PID"].peak_to_peak > 3e-6 and m["ABC"].peak_to_peak > 3e-6, (m["PID"].peak_to_peak,
                                                                             m["ABC"].peak_to_peak)
