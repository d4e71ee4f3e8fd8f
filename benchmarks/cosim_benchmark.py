"""Co-simulation benchmark: the project's closed loop against the FMI plumbing floor.

Run: ``python benchmarks/cosim_benchmark.py [--stop-time 100] [--runs 5]`` (needs the FMUs:
``python -m scenarios build``; libcosim from the test extra). Prints figures, asserts nothing.

In one process, interleaved run by run, median of ``--runs``:

1. **floor**: 5 trivial pythonfmu FMUs (one Real input, one Real output, a do_step of one
   addition; built here with plain pythonfmu, no project code), stepped by a plain fmpy loop:
   one ``setReal``, one ``getReal`` and one ``doStep`` per FMU per step;
2. **monolithic**: the same plain functions as the FMUs, stepped with the same zero-order-hold
   semantics, without FMI (:mod:`tests.monolithic`, the tests' reference);
3. **master**: ``paper`` through the project's master, every step recorded. Its wall time
   includes the run's instantiation of the five FMUs, which the floor's leaves out: the first
   one in a process imports their Python code (and compiles it when ``PYTHONDONTWRITEBYTECODE``
   is set, as on the project's machines), about 0.1 s, i.e. some 20 µs per step of a 5 s run and
   1 µs of a 100 s one (a second run in the same process times the steps alone). For the µs per
   doStep, also the ``rig`` scenario's ``paper-4096``: the same loop through Sensors and DriveObserver;
4. **ClosedLoop.fmu** through ``fmpy.simulate_fmu`` (in a child process: the container embeds
   the same FMUs), timed inside the child;
5. **libcosim**: ``paper``'s SSP, and ClosedLoop.fmu alone, in libcosim (child processes,
   timed inside the child: libcosim's worker threads are host threads).
   ClosedLoop.fmu three ways: libcosim's default pool (one worker on this 2-core machine: the
   worker steps the FMU, the calling thread waits on a condition variable, some six futex calls
   per step); 0 workers (the calling thread steps it, as FMPy does); and the default pool with
   the process pinned to one core, beside FMPy pinned the same way. The pinned pair separates
   what the FMU costs in a host thread from the cross-core wake-ups of libcosim's pool, which a
   C FMU pays too (Dahlquist.fmu of the Reference FMUs: about 20 µs per step with the pool
   against 2 without, here);
6. **fmusim** (when ``$FMUSIM`` or ``PATH`` has it), a C host whose only thread has no Python
   thread state: the whole process, start-up included.

For each: the wall time, the real-time factor and the ratio to the floor. Then µs per doStep
of each FMU (from a timed master run), the peak RSS of master runs that record every step
(¼, ½ and all of the stop time: recording grows linearly), and the start-up time (from the
command to the first step).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from scenarios.catalog import SCENARIOS  # noqa: E402
from scenarios.interop.hosts import fmusim  # noqa: E402
from scenarios.paths import FMU_DIR  # noqa: E402

H = 1e-3
TRIVIAL = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class Trivial(Fmi2Slave):
    """One Real input, one Real output, a do_step of one addition."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y = self.u + 1.0
        return True
'''


# ---------------------------------------------------------------------------------------- child processes
CHILD = {
    "floor": '''
import sys, time
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
path, stop = sys.argv[1], float(sys.argv[2])
md = read_model_description(path)
where = extract(path)
fmus = [FMU2Slave(guid=md.guid, unzipDirectory=where, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=f"t{k}") for k in range(5)]
u, y = [v.valueReference for v in md.modelVariables]
for f in fmus:
    f.instantiate(); f.setupExperiment(startTime=0.0); f.enterInitializationMode(); f.exitInitializationMode()
n = round(stop / 1e-3)
t0 = time.perf_counter()
value = 0.0
for k in range(n):
    t = k * 1e-3
    for f in fmus:
        f.setReal([u], [value])
        value = f.getReal([y])[0]
        f.doStep(t, 1e-3)
print(time.perf_counter() - t0)
''',
    "monolithic": '''
import sys, time
from scenarios.catalog import SCENARIOS
from tests.monolithic import simulate_closed_loop
stop = float(sys.argv[1])
sc = SCENARIOS["paper"].shortened(stop)
t0 = time.perf_counter()
simulate_closed_loop(sc.variant_parameters(), sc.stop_time, 1e-3)
print(time.perf_counter() - t0)
''',
    "master": '''
import resource, sys, time
from scenarios.catalog import SCENARIOS
from scenarios.master import Master
stop = float(sys.argv[1])
sc = SCENARIOS["paper"].shortened(stop)
m = Master(sc.components, list(sc.connections), sc.variant_parameters())
t0 = time.perf_counter()
r = m.run(sc.stop_time, 1e-3, record=list(sc.record))
wall = time.perf_counter() - t0
assert r.stopped is None, r.stopped
print(wall, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
''',
    "container": '''
import os, sys, time
from fmpy import simulate_fmu
path, stop = sys.argv[1], float(sys.argv[2])
if sys.argv[3:] == ["pin"]:
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
t0 = time.perf_counter()
simulate_fmu(path, stop_time=stop, output_interval=1e-3, start_values={"t_switch": stop / 2})
print(time.perf_counter() - t0)
''',
    "libcosim": '''
import os, sys, time
from scenarios.interop.libcosim import run_ssp, to_ns
ssp, stop, record, options = sys.argv[1], float(sys.argv[2]), sys.argv[3].split(","), sys.argv[4:]
if "pin" in options:  # libcosim's threads inherit the affinity
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
t0 = time.perf_counter()
run_ssp(ssp, stop, to_ns(1e-3), record, use_annotation="annotated" in options)
print(time.perf_counter() - t0)
''',
    "startup": '''
import time
from scenarios.catalog import SCENARIOS
from scenarios.master import Master
sc = SCENARIOS["paper"]
m = Master(sc.components, list(sc.connections), sc.variant_parameters())
m.run(1e-3, 1e-3, record=list(sc.record))
print(time.time())  # the first step is done: the parent subtracts its launch time
''',
}


def child(kind: str, *args: str, env: dict[str, str] | None = None) -> list[float]:
    """Run one child measurement; returns the numbers it printed."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(CHILD[kind]), *args], capture_output=True,
                          text=True, cwd=ROOT, env=env, timeout=3600)
    if proc.returncode != 0:
        raise RuntimeError(f"{kind} failed ({proc.returncode}): {proc.stderr[-1500:]}")
    return [float(x) for x in proc.stdout.strip().splitlines()[-1].split()]  # the last line: tools print too


def timed_process(argv: list[str], env: dict[str, str]) -> float:
    """Wall time of a whole host process [s] (for hosts that cannot time themselves)."""
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=3600)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{argv[0]} failed ({proc.returncode}): {proc.stderr[-1500:]}")
    return wall


def build_trivial(into: Path) -> Path:
    script = into / "Trivial.py"
    script.write_text(TRIVIAL)
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(into)], check=True,
                   capture_output=True, cwd=into)
    return into / "Trivial.fmu"


def single_fmu_ssp(fmu: Path, into: Path, worker_threads: int | None = None) -> Path:
    """An SSP holding ClosedLoop.fmu alone (for libcosim), with the paper's t_switch.

    ``worker_threads`` (libcosim's annotation; run it with ``use_annotation``): the size of
    libcosim's thread pool; 0 steps the FMU in the thread that calls ``simulate_until``.
    """
    import zipfile

    algorithm = "" if worker_threads is None else f'''<ssd:DefaultExperiment startTime="0"><ssd:Annotations>
    <ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm>
      <osp:FixedStepAlgorithm baseStepSize="{H!r}" numWorkerThreads="{worker_threads}"/></osp:Algorithm>
    </ssc:Annotation></ssd:Annotations></ssd:DefaultExperiment>'''
    ssd = f'''<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
  xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations" version="1.0" name="closedloop">
  <ssd:System name="closedloop"><ssd:Elements>
    <ssd:Component name="loop" source="resources/{fmu.name}" type="application/x-fmu-sharedlibrary">
      <ssd:Connectors><ssd:Connector name="omega2" kind="output"><ssc:Real/></ssd:Connector></ssd:Connectors>
    </ssd:Component></ssd:Elements></ssd:System>{algorithm}
</ssd:SystemStructureDescription>'''
    path = into / f"closedloop{'' if worker_threads is None else worker_threads}.ssp"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.write(fmu, f"resources/{fmu.name}")
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop-time", type=float, default=100.0, help="simulated time per run [s]")
    parser.add_argument("--runs", type=int, default=5, help="runs per figure (median)")
    args = parser.parse_args()
    stop = args.stop_time
    steps = round(stop / H)
    tmp = Path(tempfile.mkdtemp(prefix="cosim_bench_"))
    trivial = build_trivial(tmp)
    from scenarios.interop.ssp import export_ssp

    scenario = SCENARIOS["paper"].shortened(stop)
    ssp = export_ssp(scenario, tmp / "paper.ssp", step=H)
    loop_ssp = single_fmu_ssp(FMU_DIR / "ClosedLoop.fmu", tmp)
    loop_ssp0 = single_fmu_ssp(FMU_DIR / "ClosedLoop.fmu", tmp, worker_threads=0)
    record = "plant.omega1,plant.omega2,plant.q2,switch.u,abc.theta1_hat,abc.theta2_hat"
    host = None  # the FMUs need nothing of a host's environment
    cases = {
        "floor (5 trivial FMUs, fmpy loop)": lambda: child("floor", str(trivial), str(stop))[0],
        "monolithic (plain functions, no FMI)": lambda: child("monolithic", str(stop))[0],
        "paper through the master": lambda: child("master", str(stop))[0],
        "ClosedLoop.fmu, fmpy simulate_fmu": lambda: child("container", str(FMU_DIR / "ClosedLoop.fmu"), str(stop))[0],
        "paper SSP in libcosim (5 FMUs)": lambda: child("libcosim", str(ssp), str(stop), record, env=host)[0],
        "ClosedLoop.fmu in libcosim": lambda: child("libcosim", str(loop_ssp), str(stop), "loop.omega2", env=host)[0],
        "ClosedLoop.fmu in libcosim, 0 workers": lambda: child(
            "libcosim", str(loop_ssp0), str(stop), "loop.omega2", "annotated", env=host)[0],
        "ClosedLoop.fmu, fmpy, one core": lambda: child(
            "container", str(FMU_DIR / "ClosedLoop.fmu"), str(stop), "pin")[0],
        "ClosedLoop.fmu in libcosim, one core": lambda: child(
            "libcosim", str(loop_ssp), str(stop), "loop.omega2", "pin", env=host)[0],
    }
    fmusim_path = fmusim()
    if fmusim_path:  # a C host: its only thread has no Python thread state
        cases["ClosedLoop.fmu in fmusim (whole process)"] = lambda: timed_process(
            [fmusim_path, "--interface-type", "cs", "--stop-time", repr(stop), "--output-interval", repr(H),
             "--start-value", "t_switch", repr(stop / 2), "--output-variable", "omega2",
             "--output-file", str(tmp / "fmusim.csv"), str(FMU_DIR / "ClosedLoop.fmu")], host)
    times: dict[str, list[float]] = {k: [] for k in cases}
    for run in range(args.runs):
        for name, measure in cases.items():
            times[name].append(measure())
        print(f"run {run + 1}/{args.runs} done", file=sys.stderr)
    med = {k: statistics.median(v) for k, v in times.items()}
    floor = med["floor (5 trivial FMUs, fmpy loop)"]
    print(f"\n{stop:g} s at h = 1 ms ({steps} steps), median of {args.runs} interleaved runs "
          f"(this machine: {os.cpu_count()} cores, shared):")
    print(f"  {'':40s} {'wall [s]':>9s} {'RTF':>7s} {'µs/step':>8s} {'/ floor':>8s}")
    for name, value in med.items():
        print(f"  {name:40s} {value:9.2f} {stop / value:7.1f} {value / steps * 1e6:8.1f} {value / floor:8.2f}")
    fmpy_loop = med["ClosedLoop.fmu, fmpy simulate_fmu"]
    print(f"  ClosedLoop.fmu: libcosim / fmpy = {med['ClosedLoop.fmu in libcosim'] / fmpy_loop:.2f} "
          f"(libcosim's default pool: one worker thread, a host thread, steps the FMU; the calling thread "
          f"waits); with 0 workers {med['ClosedLoop.fmu in libcosim, 0 workers'] / fmpy_loop:.2f}; both on "
          f"one core {med['ClosedLoop.fmu in libcosim, one core'] / med['ClosedLoop.fmu, fmpy, one core']:.2f}")
    if "ClosedLoop.fmu in fmusim (whole process)" in med:
        print(f"  ClosedLoop.fmu: fmusim (whole process, start-up included) / fmpy = "
              f"{med['ClosedLoop.fmu in fmusim (whole process)'] / fmpy_loop:.2f}")

    # µs per doStep of each FMU, from a timed master run (in this process)
    from scenarios.master import Master

    m = Master(scenario.components, list(scenario.connections), scenario.variant_parameters())
    r = m.run(scenario.stop_time, H, record=list(scenario.record), time_steps=True)
    m.close()
    print("\n  µs per doStep, through the master: " + ", ".join(
        f"{k} {v / steps * 1e6:.1f}" for k, v in r.extra["doStep_s"].items()))
    # the rig: the same loop on the encoders, through the Sensors and DriveObserver FMUs
    rig = SCENARIOS["rig"].shortened(stop).variant("paper-4096")
    m = Master(rig.components, list(rig.connections), rig.variant_parameters())
    started = time.perf_counter()
    r = m.run(rig.stop_time, H, record=list(rig.record), time_steps=True)
    wall = time.perf_counter() - started
    m.close()
    print(f"  rig (paper-4096, 7 FMUs) through the master: {wall:.2f} s, RTF {stop / wall:.1f}; µs per doStep: "
          + ", ".join(f"{k} {v / steps * 1e6:.1f}" for k, v in r.extra["doStep_s"].items()))

    rss = [child("master", str(stop * f))[1] for f in (0.25, 0.5, 1.0)]
    print(f"  peak RSS of a master run recording every step: {stop * 0.25:g} s {rss[0] / 1024:.0f} MB, "
          f"{stop * 0.5:g} s {rss[1] / 1024:.0f} MB, {stop:g} s {rss[2] / 1024:.0f} MB "
          f"(increments {(rss[1] - rss[0]) / 1024:.0f} and {(rss[2] - rss[1]) / 1024:.0f} MB)")
    start = []
    for _ in range(args.runs):
        launched = time.time()
        start.append(child("startup")[0] - launched)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "scenarios", "run", "paper", "--stop-time", "0.001", "--no-plot",
                    "--out", str(tmp / "startup")], check=True, capture_output=True, cwd=ROOT)
    cli = time.perf_counter() - t0
    print(f"  start-up, from launching Python to the first step done (imports, FMU extraction cache, load, "
          f"instantiation; FMUs built): median {statistics.median(start):.2f} s; the whole command "
          f"`python -m scenarios run paper --stop-time 0.001 --no-plot` (with its CSV, SSP, metrics): {cli:.2f} s")
    print(json.dumps({"median_s": med, "stop_time": stop, "runs": args.runs}))


if __name__ == "__main__":
    main()
