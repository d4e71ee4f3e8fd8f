"""Co-simulation benchmark: every figure of the speed targets, each beside its target, from one run.

Run: ``FMUSIM=... OMSIMULATOR=... python benchmarks/cosim_benchmark.py [--stop-time 20] [--runs 5]``
(needs the FMUs: ``python -m scenarios build``; libcosim from the extra ``[interop]``; fmusim and
OMSimulator where installed). Prints figures, asserts nothing; the docs' table is its output.

In one process, interleaved run by run, median of ``--runs``, each in a child process:

* **floor**: 5 trivial pythonfmu FMUs (one Real input, one Real output, a do_step of one
  addition; built here with plain pythonfmu, no project code), stepped by a plain fmpy loop:
  one ``setReal``, one ``getReal`` and one ``doStep`` per FMU per step. Every ratio is to it;
* **master**, **ClosedLoop.fmu** through ``fmpy.simulate_fmu`` (every output recorded) and
  **libcosim** on ``paper``'s SSP (the SSP's own algorithm: the calling thread steps the FMUs):
  per step, as the floor (which times only its steps): a run of a twentieth of the time taken
  from the whole run's, after a first short run for the imports; the start-up (loading,
  extraction, instantiation) printed apart. libcosim is compared with the master, recording the
  six signals the master's comparison uses, and recording nothing (its observer's share);
* **ClosedLoop.fmu in fmusim** (a C host, one output recorded): the whole process, start-up included;
* **OMSimulator** on the same SSP (the whole process), against the master;
* the **rig** (``paper-4096``: the loop on encoders through Sensors and DriveObserver) through
  the master, per step as the master's, its ratio and real-time factor;
* µs per doStep of each FMU, medians of ``--runs`` timed master runs (``time_steps=True``), the
  backstepping's and the observer's beside their targets.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from scenarios.catalog import SCENARIOS, Scenario  # noqa: E402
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

#: FMPy's own share of ClosedLoop.fmu's figure: a trivial FMU with its outputs (17 Real, an Integer, a Boolean).
OUTPUTS_LIKE_CLOSED_LOOP = '''
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
class Outputs(Fmi2Slave):
    """17 Real outputs, an Integer and a Boolean, a do_step of one addition."""
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for k in range(17):
            setattr(self, f"y{k}", 0.0)
            self.register_variable(Real(f"y{k}", causality=Fmi2Causality.output))
        self.n, self.b = 0, False
        self.register_variable(Integer("n", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        self.register_variable(Boolean("b", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
    def do_step(self, current_time, step_size):
        self.y0 = self.y0 + 1.0
        return True
'''


# ---------------------------------------------------------------------------------------- child processes
#: What the children that time a whole run print: the run's time per step times the steps (the
#: start-up excluded, as in the floor: a run of a twentieth of the time taken from the whole run's,
#: both after a first short run for the imports), and the start-up [s] (loading, instantiation).
PACE = '''
import sys, time
def pace(run, stop):
    run(stop / 20)
    short, long = run(stop / 20), run(stop)
    n, m = round(stop / 1e-3), round(stop / 20 / 1e-3)
    per_step = (long - short) / (n - m)
    print(per_step * n, long - per_step * n)
'''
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
    "master": '''
from scenarios.catalog import SCENARIOS
from scenarios.master import Master
stop, name, variant = float(sys.argv[1]), sys.argv[2], sys.argv[3:]
sc = SCENARIOS[name].shortened(stop)
sc = sc.variant(variant[0]) if variant else sc
def run(t):
    m = Master(sc.components, list(sc.connections), sc.variant_parameters())
    t0 = time.perf_counter()
    r = m.run(t, 1e-3, record=list(sc.record))
    assert r.stopped is None, r.stopped
    return time.perf_counter() - t0
pace(run, stop)
''',
    "closedloop": '''
from fmpy import simulate_fmu
path, stop = sys.argv[1], float(sys.argv[2])
start = {"switch.t_switch": stop / 2} if "switch" in sys.argv[3:] else {}
def run(t):
    t0 = time.perf_counter()
    simulate_fmu(path, stop_time=t, output_interval=1e-3, start_values=start)
    return time.perf_counter() - t0
pace(run, stop)
''',
    "libcosim": '''
from scenarios.interop.libcosim import run_ssp, to_ns
ssp, stop, options = sys.argv[1], float(sys.argv[2]), sys.argv[4:]
record = [r for r in sys.argv[3].split(",") if r]
def run(t):
    t0 = time.perf_counter()
    run_ssp(ssp, t, to_ns(1e-3), record, use_annotation="annotated" in options)
    return time.perf_counter() - t0
pace(run, stop)
''',
}


def child(kind: str, *args: str, env: dict[str, str] | None = None) -> list[float]:
    """Run one child measurement; returns the numbers it printed."""
    source = CHILD[kind] if kind == "floor" else PACE + CHILD[kind]
    proc = subprocess.run([sys.executable, "-c", source, *args], capture_output=True,
                          text=True, cwd=ROOT, env=env, timeout=3600)
    if proc.returncode != 0:
        raise RuntimeError(f"{kind} failed ({proc.returncode}): {proc.stderr[-1500:]}")
    return [float(x) for x in proc.stdout.strip().splitlines()[-1].split()]  # the last line: tools print too


def timed_process(argv: list[str], env: dict[str, str] | None, cwd: Path | None = None) -> float:
    """Wall time of a whole host process [s] (for hosts that cannot time themselves), run in ``cwd``."""
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=cwd, timeout=3600)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{argv[0]} failed ({proc.returncode}): {proc.stderr[-1500:]}")
    return wall


def build_trivial(into: Path, source: str = TRIVIAL, name: str = "Trivial") -> Path:
    """A plain pythonfmu FMU of ``source`` (class ``name``), built in ``into``."""
    script = into / f"{name}.py"
    script.write_text(source)
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(into)], check=True,
                   capture_output=True, cwd=into)
    return into / f"{name}.fmu"


#: The targets (issue "Speed, second round"): name -> (what is compared, the limit, "<=" or ">=").
TARGETS = {
    "master": ("paper through the master / floor", 1.2, "<="),
    "closedloop_fmpy": ("ClosedLoop.fmu in FMPy / floor", 1.0, "<="),
    "closedloop_fmusim": ("ClosedLoop.fmu in fmusim / floor", 1.0, "<="),
    "libcosim": ("paper in libcosim / the master", 1.2, "<="),
    "rig_ratio": ("rig paper-4096 through the master / floor", 2.0, "<="),
    "rig_rtf": ("rig paper-4096, real-time factor", 8.0, ">="),
    "abc": ("BacksteppingController doStep [µs]", 10.0, "<="),
    "observer": ("DriveObserver doStep [µs]", 30.0, "<="),
}


def verdict(key: str, value: float) -> str:
    """``value (target <= limit: met)`` for the table."""
    _, limit, op = TARGETS[key]
    met = value <= limit if op == "<=" else value >= limit
    return f"{op} {limit:g}: {'met' if met else 'NOT met'}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop-time", type=float, default=20.0, help="simulated time per run [s]")
    parser.add_argument("--runs", type=int, default=5, help="runs per figure (median)")
    parser.add_argument("--markdown", type=Path, metavar="FILE",
                        help="also write the table to FILE (docs/benchmarks.md), with the command and the date")
    args = parser.parse_args()
    stop = args.stop_time
    scenario = SCENARIOS["paper"].shortened(stop)
    cases = process_cases(scenario, stop, Path(tempfile.mkdtemp(prefix="cosim_bench_")))
    times: dict[str, list[float]] = {k: [] for k in cases}
    for run in range(args.runs):
        for name, measure in cases.items():
            times[name].append(measure())
        print(f"run {run + 1}/{args.runs} done", file=sys.stderr)
    med = {k: statistics.median(v) for k, v in times.items()}
    per_fmu, rig_fmu = master_timings(scenario, stop, args.runs)
    lines = table(med, per_fmu, rig_fmu, stop, args.runs)
    print("\n".join(lines))
    print(json.dumps({"median_s": med, "stop_time": stop, "runs": args.runs}))
    if args.markdown:
        command = "python benchmarks/cosim_benchmark.py " + " ".join(sys.argv[1:])
        args.markdown.write_text(
            "# Co-simulation benchmark\n\nWritten by `benchmarks/cosim_benchmark.py` (do not edit): "
            f"`{command}`, {time.strftime('%Y-%m-%d')}, Python {sys.version.split()[0]}. The machine is "
            "shared: compare the ratios of one run, not absolute times across runs.\n" + "\n".join(lines) + "\n")


#: The start-up of each run of the cases timed by pace (loading, extraction, instantiation) [s].
STARTUP: dict[str, list[float]] = {}


def _paced(case: str, figures: list[float]) -> float:
    """A pace child's run time (start-up excluded); its start-up kept in STARTUP."""
    STARTUP.setdefault(case, []).append(figures[1])
    return figures[0]


def process_cases(scenario: Scenario, stop: float, tmp: Path) -> dict[str, Callable[[], float]]:
    """The cases timed in a process of their own, name -> a run's wall time [s]; the C hosts' where installed."""
    trivial = build_trivial(tmp)
    outputs = build_trivial(tmp, OUTPUTS_LIKE_CLOSED_LOOP, "Outputs")
    from scenarios.interop.omsimulator import omsimulator
    from scenarios.interop.ssp import export_ssp

    ssp = export_ssp(scenario, tmp / "paper.ssp", step=H)
    loop = str(FMU_DIR / "ClosedLoop.fmu")
    record = "plant.omega1,plant.omega2,plant.q2,switch.u,abc.theta1_hat,abc.theta2_hat"
    cases = {
        "floor": lambda: child("floor", str(trivial), str(stop))[0],
        "master": lambda: _paced("master", child("master", str(stop), "paper")),
        "rig": lambda: _paced("rig", child("master", str(stop), "rig", "paper-4096")),
        "closedloop_fmpy": lambda: _paced("closedloop_fmpy", child("closedloop", loop, str(stop), "switch")),
        "fmpy_outputs": lambda: _paced("fmpy_outputs", child("closedloop", str(outputs), str(stop))),
        "libcosim": lambda: _paced("libcosim", child("libcosim", str(ssp), str(stop), record, "annotated")),
        "libcosim_bare": lambda: _paced("libcosim_bare", child("libcosim", str(ssp), str(stop), "", "annotated")),
    }
    fmusim_path, oms = fmusim(), omsimulator()
    if fmusim_path:  # a C host: its only thread has no Python thread state
        cases["closedloop_fmusim"] = lambda: timed_process(
            [fmusim_path, "--interface-type", "cs", "--stop-time", repr(stop), "--output-interval", repr(H),
             "--start-value", "switch.t_switch", repr(stop / 2), "--output-variable", "plant.omega2",
             "--output-file", str(tmp / "fmusim.csv"), loop], None)
    if oms:
        cases["omsimulator"] = lambda: timed_process(
            [oms, str(ssp), f"--stopTime={stop!r}", f"--resultFile={tmp / 'oms.csv'}"], None, cwd=tmp)  # its temp dir
    return cases


def master_timings(scenario: Scenario, stop: float, runs: int) -> tuple[dict[str, float], dict[str, float]]:
    """Seconds in doStep per FMU, medians of ``runs`` timed master runs in this process: ``scenario``'s, the rig's."""
    from scenarios.master import Master

    rig = SCENARIOS["rig"].shortened(stop).variant("paper-4096")
    found: dict[str, list[dict[str, float]]] = {"paper": [], "rig": []}
    for _ in range(runs):
        for key, sc in (("paper", scenario), ("rig", rig)):
            with Master(sc.components, list(sc.connections), sc.variant_parameters()) as m:
                found[key].append(m.run(sc.stop_time, H, record=list(sc.record), time_steps=True).extra["doStep_s"])
    per_fmu, rig_fmu = ({c: statistics.median(r[c] for r in found[key]) for c in found[key][0]} for key in found)
    return per_fmu, rig_fmu


def table(med: dict[str, float], per_fmu: dict[str, float], rig_fmu: dict[str, float], stop: float,
          runs: int) -> list[str]:
    """The Markdown table of the figures against their targets, and the µs per doStep of each FMU."""
    steps = round(stop / H)
    floor = med["floor"]
    us = {k: v / steps * 1e6 for k, v in med.items()}
    def startup(key: str) -> str:
        return f"{statistics.median(STARTUP[key]) * 1e3:.0f} ms" if key in STARTUP else ""

    out = [f"\n{stop:g} s of `paper` at h = 1 ms ({steps} steps), median of {runs} interleaved runs, one "
           f"process each ({os.cpu_count()} cores, shared). Per step, start-up excluded (as in the floor: the "
           f"time of a run of {stop / 20:g} s taken from the whole run's), the start-up (loading, extraction, "
           "instantiation) apart; the C hosts' whole process:\n",
           "| case | µs per step | start-up | ratio | target |",
           "|---|---|---|---|---|",
           f"| floor: 5 trivial pythonfmu FMUs, one setReal/getReal/doStep each | {us['floor']:.1f} | | 1.00 | |"]
    rows = [("master", "`paper` through the master, every step recorded"),
            ("closedloop_fmpy", "`ClosedLoop.fmu` in `fmpy.simulate_fmu`, every output recorded"),
            ("fmpy_outputs", "FMPy's own share of it: a trivial pythonfmu FMU with its outputs (17 Real, an "
             "Integer, a Boolean) in `fmpy.simulate_fmu`"),
            ("closedloop_fmusim", "`ClosedLoop.fmu` in fmusim, one output recorded (whole process)")]
    for key, text in rows:
        if key in med:
            target = verdict(key, med[key] / floor) if key in TARGETS else ""
            out.append(f"| {text} | {us[key]:.1f} | {startup(key)} | {med[key] / floor:.2f} | {target} |")
    libcosim = med["libcosim"] / med["master"]
    out.append(f"| `paper`'s SSP in libcosim (the calling thread steps the FMUs) | {us['libcosim']:.1f} | "
               f"{startup('libcosim')} | {libcosim:.2f} × master | {verdict('libcosim', libcosim)} |")
    bare = med["libcosim_bare"] / med["master"]
    out.append(f"| the same, nothing recorded (libcosim's time-series observer off) | {us['libcosim_bare']:.1f} | "
               f"{startup('libcosim_bare')} | {bare:.2f} × master | |")
    if "omsimulator" in med:
        out.append(f"| `paper`'s SSP in OMSimulator (whole process) | {us['omsimulator']:.1f} | | "
                   f"{med['omsimulator'] / med['master']:.2f} × master | (INTEROP.md) |")
    rig_ratio, rig_rtf = med["rig"] / floor, stop / med["rig"]
    out.append(f"| rig `paper-4096` (7 FMUs) through the master | {us['rig']:.1f} | {startup('rig')} | "
               f"{rig_ratio:.2f} | {verdict('rig_ratio', rig_ratio)} |")
    out.append(f"| rig `paper-4096`, real-time factor | | | {rig_rtf:.1f} | {verdict('rig_rtf', rig_rtf)} |")
    abc = per_fmu["abc"] / steps * 1e6
    observer = rig_fmu["observer"] / steps * 1e6
    out.append(f"| BacksteppingController doStep, through the master | {abc:.1f} | | | {verdict('abc', abc)} |")
    out.append(f"| DriveObserver doStep, through the master (rig) | {observer:.1f} | | | "
               f"{verdict('observer', observer)} |")
    out.append("\nµs per doStep through the master: "
               + ", ".join(f"{k} {v / steps * 1e6:.1f}" for k, v in per_fmu.items())
               + "; rig: " + ", ".join(f"{k} {v / steps * 1e6:.1f}" for k, v in rig_fmu.items()))
    return out


if __name__ == "__main__":
    main()
