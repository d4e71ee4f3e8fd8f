"""Plant benchmark: µs per doStep at h = 1 ms and accuracy against the communication step.

Run: ``python benchmarks/plant_benchmark.py`` (builds fmus/DrivePlant.fmu if missing; needs scipy).
Prints medians of repeated runs; the machine is shared, so compare figures of one run only.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from plant_fmu.hybrid import DriveIntegrator  # noqa: E402
from plant_fmu.physics import DriveParameters  # noqa: E402
from scenarios import build  # noqa: E402
from scenarios.paths import FMU_DIR  # noqa: E402
from tests.fmu_util import Instance  # noqa: E402
from tests.reference_plant import simulate_reference  # noqa: E402
from tests.test_plant_law import PROFILE, profile_u, run  # noqa: E402

P = DriveParameters()


def fmu_step_times(path: Path, n: int = 5000, repeats: int = 5) -> list[float]:
    out = []
    for r in range(repeats):
        inst = Instance(path, f"bench{r}")
        inst.init()
        vr = inst.vr["u_a"]
        t0 = time.perf_counter()
        for k in range(n):
            inst.fmu.setReal([vr], [profile_u(k * 1e-3)])
            inst.fmu.doStep(k * 1e-3, 1e-3)
        out.append((time.perf_counter() - t0) / n * 1e6)
        inst.free()
    return out


def plain_step_times(n: int = 5000, repeats: int = 5) -> list[float]:
    out = []
    for _ in range(repeats):
        integ = DriveIntegrator(P)
        state = integ.initial_state(np.zeros(4), 0.0, 0.0)
        t0 = time.perf_counter()
        for k in range(n):
            state, _ = integ.advance(state, profile_u(k * 1e-3), 0.0, 1e-3)
        out.append((time.perf_counter() - t0) / n * 1e6)
    return out


def main() -> None:
    if build.missing_fmus():
        build.build_all()
    path = FMU_DIR / "DrivePlant.fmu"
    fmu = fmu_step_times(path)
    plain = plain_step_times()
    print("Speed at h = 1 ms over the 10 s reversing profile's first 5 s (median of 5 runs):")
    print(f"  DrivePlant.fmu via fmpy (setReal + doStep): {statistics.median(fmu):8.1f} µs/step")
    print(f"  plain DriveIntegrator.advance:              {statistics.median(plain):8.1f} µs/step")
    print(f"  FMI + pythonfmu overhead ratio:             {statistics.median(fmu) / statistics.median(plain):8.2f}")

    t_out = np.round(np.arange(0, 1001) * 0.01, 10)
    y_ref = simulate_reference(P, [(t_end, u, 0.0) for t_end, u in PROFILE], t_out)
    scale = np.abs(y_ref).max(axis=0)
    print("\nAccuracy against solve_ivp (DOP853, rtol 1e-12, events) over 10 s, at 10 ms output points:")
    print("     h [s]   max |err| q1 [rad]  ω1 [rad/s]  q2 [rad]   ω2 [rad/s]   max rel. to range")
    for h in (1e-4, 1e-3, 2e-3, 5e-3, 1e-2):
        _, y, _ = run(P, h, 10.0, profile_u)
        err = np.abs(y[:: round(0.01 / h)] - y_ref).max(axis=0)
        print(f"  {h:8.0e}   {err[0]:10.2e} {err[1]:11.2e} {err[2]:10.2e} {err[3]:11.2e}   {np.max(err / scale):10.2e}")


if __name__ == "__main__":
    main()
