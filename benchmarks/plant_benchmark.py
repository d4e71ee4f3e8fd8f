"""Plant benchmark: µs per step at h = 1 ms, plain and through fmpy, and the dependence on the step.

Run: ``python benchmarks/plant_benchmark.py [--runs N]``

Two cases, both at h = 1 ms with u_a (and M_load = 0) held over each step:

* (a) constant speed: u_a = 3 V after 3 s of settling, shaft in contact and load sliding,
  5000 timed steps without any event;
* (b) the 10 s reversing profile below: reversals through the gap with rattling, stick
  phases, about 240 events.

Each is timed on ``DriveIntegrator.advance`` (plain Python) and on ``DrivePlant.fmu`` through
fmpy (``setReal`` of u_a + ``doStep``; for (a) also ``doStep`` alone, whose excess over the
plain figure is the FMI crossing), the FMU in a process of its own; medians of ``--runs``.
The machine may be shared: compare figures of one run only.

Also printed: how far the states depend on the communication step (h = 1 ms against 10 ms
over the profile).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from plant_fmu.integrator import DriveIntegrator  # noqa: E402
from plant_fmu.law import DriveParameters  # noqa: E402

# The reversing profile of tests/test_plant_law.py: reverses through the gap several times,
# with stick phases (|0.35 V| cannot overcome the friction). Levels change on a 10 ms grid.
PROFILE = [(1.0, 5.0), (2.0, -5.0), (3.0, 3.0), (4.0, -4.0), (5.0, 0.35), (6.0, -0.35), (7.0, 6.0),
           (8.0, -6.0), (9.0, 2.0), (10.0, 0.0)]
H = 1e-3
CONST_U, CONST_SETTLE, CONST_STEPS = 3.0, 3000, 5000
PROFILE_STEPS = 10_000


def profile_u(t: float) -> float:
    """u_a [V] of the reversing profile at time t [s]."""
    for t_end, u in PROFILE:
        if t < t_end - 1e-9:
            return u
    return PROFILE[-1][1]


# ---------------------------------------------------------------------------------- plain
def plain_const() -> tuple[float, int]:
    integ = DriveIntegrator(DriveParameters())
    state = integ.initial_state(np.zeros(4), CONST_U, 0.0)
    for _ in range(CONST_SETTLE):
        state, _ = integ.advance(state, CONST_U, 0.0, H)
    events = 0
    t0 = time.perf_counter()
    for _ in range(CONST_STEPS):
        state, e = integ.advance(state, CONST_U, 0.0, H)
        events += e
    return (time.perf_counter() - t0) / CONST_STEPS * 1e6, events


def plain_profile() -> tuple[float, int]:
    integ = DriveIntegrator(DriveParameters())
    state = integ.initial_state(np.zeros(4), profile_u(0.0), 0.0)
    u = [profile_u(k * H) for k in range(PROFILE_STEPS)]
    events = 0
    t0 = time.perf_counter()
    for k in range(PROFILE_STEPS):
        state, e = integ.advance(state, u[k], 0.0, H)
        events += e
    return (time.perf_counter() - t0) / PROFILE_STEPS * 1e6, events


def trajectory(h: float, t_end: float = 10.0) -> np.ndarray:
    integ = DriveIntegrator(DriveParameters())
    state = integ.initial_state(np.zeros(4), profile_u(0.0), 0.0)
    ys = [np.array(state.x)]
    for k in range(round(t_end / h)):
        state, _ = integ.advance(state, profile_u(k * h), 0.0, h)
        ys.append(np.array(state.x))
    return np.array(ys)


# ---------------------------------------------------------------------------------- fmpy
def fmu_worker(path: str) -> dict[str, float]:
    """One run of both cases on the FMU at ``path`` (in a process of its own)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = extract(path)
    out = {}

    def instance(name: str, u0: float) -> FMU2Slave:
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName=name)
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([vr["u_a"]], [u0])
        fmu.exitInitializationMode()
        return fmu

    fmu = instance("const", CONST_U)
    for k in range(CONST_SETTLE):
        fmu.doStep(k * H, H)
    ref = [vr["u_a"]]
    t0 = time.perf_counter()
    for k in range(CONST_SETTLE, CONST_SETTLE + CONST_STEPS):
        fmu.setReal(ref, [CONST_U])
        fmu.doStep(k * H, H)
    out["const"] = (time.perf_counter() - t0) / CONST_STEPS * 1e6
    t0 = time.perf_counter()  # the same without setReal: the doStep crossing alone
    for k in range(CONST_SETTLE + CONST_STEPS, CONST_SETTLE + 2 * CONST_STEPS):
        fmu.doStep(k * H, H)
    out["const_dostep"] = (time.perf_counter() - t0) / CONST_STEPS * 1e6
    fmu.terminate()
    fmu.freeInstance()

    fmu = instance("profile", profile_u(0.0))
    u = [[profile_u(k * H)] for k in range(PROFILE_STEPS)]
    t0 = time.perf_counter()
    for k in range(PROFILE_STEPS):
        fmu.setReal(ref, u[k])
        fmu.doStep(k * H, H)
    out["profile"] = (time.perf_counter() - t0) / PROFILE_STEPS * 1e6
    out["q2_end"] = fmu.getReal([vr["q2"]])[0]
    fmu.terminate()
    fmu.freeInstance()
    return out


def fmu_run(path: Path) -> dict[str, float]:
    res = subprocess.run([sys.executable, __file__, "--fmu-worker", str(path)], capture_output=True, text=True,
                         check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------------- main
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="runs per figure (median), >= 5 advised")
    parser.add_argument("--fmu-worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.fmu_worker:
        print(json.dumps(fmu_worker(args.fmu_worker)))
        return

    from scenarios import build
    from scenarios.paths import FMU_DIR

    build.build_all(names=["DrivePlant"])  # the current tree's FMU, always rebuilt
    times: dict[str, list[float]] = {}
    events: dict[str, int] = {}
    for _ in range(args.runs):
        for case, fun in (("(a) constant speed, plain advance", plain_const),
                          ("(b) reversing profile, plain advance", plain_profile)):
            us, ev = fun()
            times.setdefault(case, []).append(us)
            events[case] = ev
        fmu = fmu_run(FMU_DIR / "DrivePlant.fmu")
        times.setdefault("(a) constant speed, fmpy setReal + doStep", []).append(fmu["const"])
        times.setdefault("(a) constant speed, fmpy doStep alone", []).append(fmu["const_dostep"])
        times.setdefault("(b) reversing profile, fmpy setReal + doStep", []).append(fmu["profile"])
    print(f"\nµs per step at h = 1 ms, median of {args.runs} runs:")
    for case, values in times.items():
        print(f"  {case:46s} {statistics.median(values):10.1f}")
    for case, n in events.items():
        print(f"  events in {case.split(',')[0]}: {n}")
    print("\nStates over the 10 s profile, h = 1 ms against h = 10 ms (10 ms grid): max |difference| per state "
          "[q1 rad, ω1 rad/s, q2 rad, ω2 rad/s]")
    d = np.abs(trajectory(1e-3)[::10] - trajectory(1e-2)).max(axis=0)
    print("  " + "  ".join(f"{v:9.2e}" for v in d))


if __name__ == "__main__":
    main()
