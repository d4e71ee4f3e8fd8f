"""Delay margin of the backstepping loop: extra steps of transport delay on the plant's input.

Run: ``python benchmarks/delay_margin.py [--stop-time 20] [--workers 2]`` (needs the FMUs).
Prints figures, asserts nothing.

For h = 0.5, 1 and 2 ms, Gauss-Seidel and Jacobi, and N = 0..5 extra steps of delay on the
connection switch.u -> plant.u_a (the master's ``delays``: a rig's computation delay or a
slower host), it runs ``paper`` and ``tracking`` shortened to ``--stop-time`` (the switch in
the middle) through the project's master, twice: with the delay unknown to the controller
(``abc.loop_delay = 0``) and declared (``abc.loop_delay = N``). A case holds when ``paper``
stays in the ±1 % band from the switch on and ``tracking`` keeps RMS(ω2 − y_d) < 0.1 rad/s
from 1 s after the switch (the issue's criteria). The margin is the largest N for which
every N' <= N holds.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from scenarios.catalog import SCENARIOS  # noqa: E402
from scenarios.master import Master  # noqa: E402
from scenarios.report.metrics import metrics_of  # noqa: E402

STEPS = (5e-4, 1e-3, 2e-3)
ORDERINGS = ("gauss-seidel", "jacobi")
DELAYS = range(6)
RECORD = ["plant.omega2", "ref.y_d", "switch.u", "abc.theta1_hat", "abc.theta2_hat"]


def case(args: tuple[str, float, str, int, bool, float]) -> tuple[tuple, float, float, str | None]:
    """One run: (key, settling time or RMS, saturated %, why it stopped)."""
    name, h, ordering, n, declared, stop = args
    scenario = SCENARIOS[name].shortened(stop)
    params = scenario.variant_parameters("", {"abc.loop_delay": n if declared else 0})
    master = Master(scenario.components, list(scenario.connections), params, ordering=ordering,
                    delays={"plant.u_a": n})
    result = master.run(scenario.stop_time, h, record=RECORD)
    master.close()
    m = metrics_of(result.time, result.data, scenario.phases)[1]
    figure = m.settling_time if name == "paper" else m.rms_settled
    return (name, h, ordering, n, declared), figure, m.saturated, result.stopped


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop-time", type=float, default=20.0, help="length of each run [s]")
    parser.add_argument("--workers", type=int, default=2, help="processes")
    args = parser.parse_args()
    jobs = [(name, h, o, n, declared, args.stop_time) for declared in (False, True) for h in STEPS
            for o in ORDERINGS for n in DELAYS for name in ("paper", "tracking")]
    with ProcessPoolExecutor(args.workers) as pool:
        results = {key: (fig, sat, stopped) for key, fig, sat, stopped in pool.map(case, jobs)}

    def holds(h: float, o: str, n: int, declared: bool) -> bool:
        paper, _, p_stop = results["paper", h, o, n, declared]
        rms, _, t_stop = results["tracking", h, o, n, declared]
        return p_stop is None and t_stop is None and paper == 0.0 and rms < 0.1

    for declared in (False, True):
        print(f"\nExtra delay {'declared (abc.loop_delay = N)' if declared else 'not declared (abc.loop_delay = 0)'}"
              f", {args.stop_time:g} s runs: margin = largest N in 0..5 that holds (and all below it)")
        print("  ordering        h     margin   tracking RMS from 1 s after the switch for N = 0..5 [rad/s]")
        for o in ORDERINGS:
            for h in STEPS:
                margin = -1
                for n in DELAYS:
                    if not holds(h, o, n, declared):
                        break
                    margin = n
                rms = "  ".join(f"{results['tracking', h, o, n, declared][0]:.3g}"
                                + ("" if holds(h, o, n, declared) else "*") for n in DELAYS)
                print(f"  {o:12s} {h * 1e3:4.1f} ms  {'none' if margin < 0 else margin:>6}   {rms}")
        print("  (* that N fails: paper leaves the band or tracking RMS >= 0.1 or the run stopped)")


if __name__ == "__main__":
    main()
