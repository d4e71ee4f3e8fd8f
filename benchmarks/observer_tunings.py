"""The measurements that chose the DriveObserver's filter (docs/2026-12-observer-tuning.md).

Run: ``python benchmarks/observer_tunings.py [--stop-time 40] [--engine master|libcosim]`` (needs the
FMUs: ``python -m scenarios build``). Prints figures, asserts nothing.

For each tuning of the observer (its parameters, as ``--set`` would give them), the rig's
bar figures at 4096 lines (``check rig`` on the bars' variants, :data:`scenarios.catalog.RIG_BARS`):
the peak-to-peak of ω2 at constant speed under the PID and under the backstepping (``paper``, the last 10 s of each
phase), the backstepping's RMS error on ``tracking`` from 1 s after the hand-over (the
exact-state run gives the reference), and the same with the observer's nominal backlash and
friction half the plant's (a model error the unknown torques must absorb).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import tempfile  # noqa: E402

from scenarios.catalog import BAR_VARIANTS, SCENARIOS  # noqa: E402
from scenarios.run import RunSettings, metrics_by_variant, run_scenario  # noqa: E402


def bar_metrics(stop_time: float, engine: str, overrides: dict) -> dict:
    """The metrics ``[variant][phase]`` of the rig's bars' variants."""
    settings = RunSettings(stop_time=stop_time, engine=engine, variants=BAR_VARIANTS, overrides=overrides)
    with tempfile.TemporaryDirectory() as tmp:
        report = run_scenario(SCENARIOS["rig"], Path(tmp), settings, plot=False)
    return metrics_by_variant(report.metrics)

#: name -> observer parameters. "fixed" tunings have no boost: a plain Kalman filter that settles at one gain.
TUNINGS = {
    "fixed, fast (torque 1e-8, drift 1e-6)": {"torque_psd": 1e-8, "drift_psd": 1e-6, "twist_drift_psd": 1e-6,
                                              "boost_torque_psd": 0.0, "boost_drift_psd": 0.0},
    "fixed, slow (torque 1e-14, drift 1e-10)": {"torque_psd": 1e-14, "drift_psd": 1e-10, "twist_drift_psd": 1e-10,
                                                "boost_torque_psd": 0.0, "boost_drift_psd": 0.0},
    "boosted, drift 1e-14": {"drift_psd": 1e-14, "twist_drift_psd": 1e-14},
    "boosted, drift 1e-18 (default)": {},
}
MISMATCH = {"delta": 0.01, "alpha": 0.025}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop-time", type=float, default=40.0, help="shortened runs [s] (switch at half)")
    parser.add_argument("--engine", choices=("master", "libcosim"), default="master")
    args = parser.parse_args()
    print(f"rig at 4096 lines, {args.stop_time:g} s runs, {args.engine}")
    print(f"  {'tuning':42s} {'p-p PID':>9s} {'p-p ABC':>9s} {'RMS trk':>8s} {'exact':>8s} {'RMS, model':>10s}")
    print(f"  {'':42s} {'[rad/s]':>9s} {'[rad/s]':>9s} {'[rad/s]':>8s} {'[rad/s]':>8s} {'error':>10s}")
    for name, tuning in TUNINGS.items():
        over = {f"observer.{k}": v for k, v in tuning.items()}
        m = bar_metrics(args.stop_time, args.engine, over)
        w = bar_metrics(args.stop_time, args.engine, {**over, **{f"observer.{k}": v for k, v in MISMATCH.items()}})
        paper, tracking, exact = m["paper-4096"], m["tracking-4096"], m["tracking-exact"]
        print(f"  {name:42s} {paper['PID'].peak_to_peak:9.2e} {paper['ABC'].peak_to_peak:9.2e} "
              f"{tracking['ABC'].rms_settled:8.4f} {exact['ABC'].rms_settled:8.4f} "
              f"{w['tracking-4096']['ABC'].rms_settled:10.4f}")


if __name__ == "__main__":
    main()
