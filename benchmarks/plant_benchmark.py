"""Plant benchmark: µs per step at h = 1 ms, before and after, plain and through fmpy.

Run: ``python benchmarks/plant_benchmark.py [--before REV] [--runs N]``

Two cases, both at h = 1 ms with u_a (and M_load = 0) held over each step:

* (a) constant speed: u_a = 3 V after 3 s of settling, shaft in contact and load sliding,
  5000 timed steps without any event;
* (b) the 10 s reversing profile below: reversals through the gap with rattling, stick
  phases, about 240 events.

Each is timed on ``DriveIntegrator.advance`` (plain Python) and on ``DrivePlant.fmu`` through
fmpy (``setReal`` of u_a + ``doStep``; for (a) also ``doStep`` alone, whose excess over the
plain figure is the FMI crossing), for the current tree ("after") and for the commit
``--before`` ("before": its hybrid.py is loaded from git, its FMU built from ``git archive``
into a temporary folder). Runs are interleaved before/after and the medians printed; the
machine may be shared, so compare figures of one run only. Each FMU is timed in its own
process: two builds of DrivePlant.fmu vendor the same module names and cannot share one.
Without git (or with ``--before none``) only the current tree is measured.

Also printed: the largest difference of the states, after against before, over the profile,
and how far each depends on the communication step (h = 1 ms against 10 ms).
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from plant_fmu import hybrid  # noqa: E402
from plant_fmu.physics import DriveParameters  # noqa: E402

# The last commit before the fast integrator (plant-speed).
DEFAULT_BEFORE = "094c197018b60d2ace2cd2e32c76d65337c26cdc"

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
def load_before(rev: str) -> types.ModuleType:
    """plant_fmu/hybrid.py of commit ``rev``, importable next to the current one (same physics.py)."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:plant_fmu/hybrid.py"], capture_output=True,
                         text=True, check=True).stdout
    name = "plant_fmu._hybrid_before"
    mod = types.ModuleType(name)
    mod.__package__ = "plant_fmu"
    sys.modules[name] = mod
    exec(compile(src, f"{rev[:10]}:plant_fmu/hybrid.py", "exec"), mod.__dict__)  # noqa: S102 - our own history
    return mod


def plain_const(mod: types.ModuleType) -> tuple[float, int]:
    integ = mod.DriveIntegrator(DriveParameters())
    state = integ.initial_state(np.zeros(4), CONST_U, 0.0)
    for _ in range(CONST_SETTLE):
        state, _ = integ.advance(state, CONST_U, 0.0, H)
    events = 0
    t0 = time.perf_counter()
    for _ in range(CONST_STEPS):
        state, e = integ.advance(state, CONST_U, 0.0, H)
        events += e
    return (time.perf_counter() - t0) / CONST_STEPS * 1e6, events


def plain_profile(mod: types.ModuleType) -> tuple[float, int]:
    integ = mod.DriveIntegrator(DriveParameters())
    state = integ.initial_state(np.zeros(4), profile_u(0.0), 0.0)
    u = [profile_u(k * H) for k in range(PROFILE_STEPS)]
    events = 0
    t0 = time.perf_counter()
    for k in range(PROFILE_STEPS):
        state, e = integ.advance(state, u[k], 0.0, H)
        events += e
    return (time.perf_counter() - t0) / PROFILE_STEPS * 1e6, events


def trajectory(mod: types.ModuleType, h: float, t_end: float = 10.0) -> np.ndarray:
    integ = mod.DriveIntegrator(DriveParameters())
    state = integ.initial_state(np.zeros(4), profile_u(0.0), 0.0)
    ys = [np.array(state.y)]
    for k in range(round(t_end / h)):
        state, _ = integ.advance(state, profile_u(k * h), 0.0, h)
        ys.append(np.array(state.y))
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


def build_before_fmu(rev: str, into: Path) -> Path:
    """DrivePlant.fmu built from commit ``rev`` (git archive into ``into``, then its own build)."""
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(into, filter="data")
    subprocess.run([sys.executable, "-c", "from scenarios import build; build.build_all(names=['DrivePlant'])"],
                   cwd=into, check=True, capture_output=True)
    return into / "fmus" / "DrivePlant.fmu"


# ---------------------------------------------------------------------------------- main
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", default=DEFAULT_BEFORE, help="commit to compare with, or 'none'")
    parser.add_argument("--runs", type=int, default=5, help="runs per figure (median), >= 5 advised")
    parser.add_argument("--fmu-worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.fmu_worker:
        print(json.dumps(fmu_worker(args.fmu_worker)))
        return

    from scenarios import build
    from scenarios.paths import FMU_DIR

    build.build_all(names=["DrivePlant"])  # the current tree's FMU, always rebuilt
    versions: dict[str, tuple[types.ModuleType, Path]] = {"after": (hybrid, FMU_DIR / "DrivePlant.fmu")}
    tmp = tempfile.TemporaryDirectory(prefix="plant_before_")
    if args.before != "none":
        try:
            versions = {"before": (load_before(args.before), build_before_fmu(args.before, Path(tmp.name))),
                        **versions}
        except (OSError, subprocess.CalledProcessError) as exc:
            print(f"(no 'before' figures: {exc})")

    times: dict[tuple[str, str], list[float]] = {}
    events: dict[tuple[str, str], int] = {}
    for _ in range(args.runs):
        for name, (mod, path) in versions.items():  # interleaved, so that load changes hit both alike
            for case, fun in (("(a) constant speed, plain advance", plain_const),
                              ("(b) reversing profile, plain advance", plain_profile)):
                us, ev = fun(mod)
                times.setdefault((case, name), []).append(us)
                events[case, name] = ev
            fmu = fmu_run(path)
            times.setdefault(("(a) constant speed, fmpy setReal + doStep", name), []).append(fmu["const"])
            times.setdefault(("(a) constant speed, fmpy doStep alone", name), []).append(fmu["const_dostep"])
            times.setdefault(("(b) reversing profile, fmpy setReal + doStep", name), []).append(fmu["profile"])
    tmp.cleanup()

    names = list(versions)
    print(f"\nµs per step at h = 1 ms, median of {args.runs} runs"
          + (f" (before = {args.before[:10]})" if "before" in versions else "") + ":")
    print(f"  {'':46s}" + "".join(f"{n:>10s}" for n in names) + ("   speed-up" if len(names) == 2 else ""))
    for case in dict.fromkeys(c for c, _ in times):
        med = [statistics.median(times[case, n]) for n in names]
        line = f"  {case:46s}" + "".join(f"{m:10.1f}" for m in med)
        if len(med) == 2:
            line += f"   {med[0] / med[1]:7.1f}x"
        print(line)
    for case in dict.fromkeys(c for c, _ in events):
        print(f"  events in {case.split(',')[0]}: " + ", ".join(f"{n} {events[case, n]}" for n in names))

    print("\nStates over the 10 s profile: max |difference| per state [q1 rad, ω1 rad/s, q2 rad, ω2 rad/s]")
    runs = {(n, h): trajectory(mod, h) for n, (mod, _) in versions.items() for h in (1e-3, 1e-2)}
    if "before" in versions:
        for h in (1e-3, 1e-2):
            d = np.abs(runs["after", h] - runs["before", h]).max(axis=0)
            print(f"  after - before, h = {h * 1e3:4.0f} ms:         " + "  ".join(f"{v:9.2e}" for v in d))
    for n in names:
        d = np.abs(runs[n, 1e-3][::10] - runs[n, 1e-2]).max(axis=0)
        print(f"  {n:6s} h = 1 ms - h = 10 ms (10 ms grid): " + "  ".join(f"{v:9.2e}" for v in d))


if __name__ == "__main__":
    main()
