"""Cost of one FMI call into the FMUs, in a Python host and in C hosts; system calls per FMI call.

    python benchmarks/fmi_call_cost.py                      # fmus/ (built if missing)
    python benchmarks/fmi_call_cost.py --compare OLD_DIR    # also a directory of older builds, side by side

For each directory of FMUs, with one FMU (``--model``, default ControlSwitch: the cheapest do_step):

* **ctypes** (a Python host, as FMPy): µs per ``fmi2GetReal`` (one Real output) and per
  ``fmi2DoStep`` (h = 1 ms), called straight through ctypes; median of ``--rounds`` rounds of
  ``-n`` calls, in a child process per directory (FMUs of one name share their Python modules
  within a process).
* **C host** (``tests/hosts/fmu_host.c``, its ``threads:`` command): the same two calls from a
  second thread with no Python thread state, as libcosim's workers; ns per call, median of the rounds.
  Under ``strace -f -c -e trace=mmap,munmap`` it gives mmap + munmap per FMI call (a run with
  the same set-up and no calls is subtracted).
* **libcosim**: ``scenarios.interop.libcosim.run_libcosim("paper", stop_time=--libcosim-stop)``
  (a child process), wall time and the child's user and system CPU time,
  median of ``--libcosim-runs``; and, under strace, its mmap + munmap count.

The machine is shared: compare the figures of one run of this script only.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from scenarios import build  # noqa: E402
from scenarios.interop.libcosim import recordable, run_libcosim, to_ns  # noqa: E402
from scenarios.paths import FMU_DIR  # noqa: E402
from tests import c_host  # noqa: E402


def _output_vr(md) -> int:
    return next(v.valueReference for v in md.modelVariables if v.type == "Real" and v.causality == "output")


def ctypes_cost(fmu: Path, n: int, rounds: int) -> tuple[float, float]:
    """µs per fmi2GetReal and per fmi2DoStep through ctypes (medians)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(fmu)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu), modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="bench")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    get, step = slave.dll.fmi2GetReal, slave.dll.fmi2DoStep
    get.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t, ctypes.POINTER(ctypes.c_double)]
    step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
    get.restype = step.restype = ctypes.c_int
    c, vr, value = slave.component, (ctypes.c_uint * 1)(_output_vr(md)), (ctypes.c_double * 1)()
    gets, steps, t = [], [], 0.0
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(n):
            get(c, vr, 1, value)
        t1 = time.perf_counter()
        for _ in range(n):
            step(c, t, 1e-3, 1)
            t += 1e-3
        t2 = time.perf_counter()
        gets.append((t1 - t0) / n * 1e6)
        steps.append((t2 - t1) / n * 1e6)
    slave.terminate()
    slave.freeInstance()
    return statistics.median(gets), statistics.median(steps)


def ctypes_cost_in_child(fmu: Path, n: int, rounds: int) -> tuple[float, float]:
    """:func:`ctypes_cost` in a fresh process: FMUs of the same name share Python modules in one process."""
    proc = subprocess.run([sys.executable, __file__, "--ctypes-child", str(fmu), "-n", str(n), "--rounds", str(rounds)],
                          capture_output=True, text=True, check=True)
    g, s = json.loads(proc.stdout.strip().splitlines()[-1])
    return g, s


def compile_host(out_dir: Path) -> Path:
    exe = c_host.build(out_dir)
    if exe is None:
        raise SystemExit("gcc is needed for the C host")
    return exe


def _strace_counts(cmd: list[str], env: dict[str, str], cwd: Path) -> int:
    """mmap + munmap calls of ``cmd`` and its threads and children (strace -f -c)."""
    with tempfile.NamedTemporaryFile("r", suffix=".strace") as out:
        subprocess.run(["strace", "-f", "-c", "-e", "trace=mmap,munmap", "-o", out.name, *cmd], env=env, cwd=cwd,
                       check=True, capture_output=True)
        text = Path(out.name).read_text()
    return sum(int(m[1]) for m in re.finditer(r"^\s*[\d.]+\s+[\d.]+\s+\d+\s+(\d+)\s+(?:\d+\s+)?(mmap|munmap)$",
                                                  text, re.MULTILINE))


def c_host_cost(exe: Path, fmu: Path, n: int, rounds: int, strace: bool) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        unzipped = c_host.extract(fmu, Path(tmp) / "fmu")
        vr = unzipped.vr[unzipped.outputs[0]]

        def command(calls: int, count: int) -> list[str]:
            return [str(exe), "--fmu", str(unzipped.dir), unzipped.model, unzipped.guid, "bench", "init", "exit",
                    f"threads:{vr}:{calls}:{count}", "free"]

        proc = subprocess.run(command(n, rounds), env={}, capture_output=True, text=True, check=True)
        figures = {k: float(v) for k, v in re.findall(r"(\w+)=([\d.]+)", proc.stdout)}
        if strace and shutil.which("strace"):
            calls = figures["calls"]
            with_calls = _strace_counts(command(n, rounds), {}, unzipped.dir)
            without = _strace_counts(command(0, 1), {}, unzipped.dir)
            figures["mmap_munmap_per_call"] = (with_calls - without) / calls
        return figures


def libcosim_cost(fmu_dir: Path, stop: float, runs: int) -> dict[str, float]:
    walls, users, systems = [], [], []
    for _ in range(runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        run_libcosim("paper", stop_time=stop, fmu_dir=fmu_dir)
        walls.append(time.perf_counter() - t0)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        users.append(after.ru_utime - before.ru_utime)
        systems.append(after.ru_stime - before.ru_stime)
    return {"wall_s": statistics.median(walls), "user_s": statistics.median(users), "sys_s": statistics.median(systems)}


def libcosim_mmaps(fmu_dir: Path, stop: float) -> int:
    """mmap + munmap of the libcosim child process for ``paper`` to ``stop``."""
    from scenarios.catalog import SCENARIOS
    from scenarios.interop.ssp import export_ssp

    scenario = SCENARIOS["paper"].shortened(stop)
    with tempfile.TemporaryDirectory() as tmp:
        ssp = export_ssp(scenario, Path(tmp) / "paper.ssp", fmu_dir=fmu_dir, step=1e-3)
        cmd = [sys.executable, "-m", "scenarios.interop.libcosim", str(ssp), "--stop-time", repr(float(stop)),
               "--step-ns", str(to_ns(1e-3)), "--record", ",".join(recordable(scenario, fmu_dir)),
               "--out", str(Path(tmp) / "o.csv")]
        return _strace_counts(cmd, dict(os.environ), Path(tmp))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmu-dir", type=Path, default=FMU_DIR)
    parser.add_argument("--compare", type=Path, action="append", default=[], help="another directory of FMUs")
    parser.add_argument("--model", default="ControlSwitch")
    parser.add_argument("-n", type=int, default=20000, help="calls per round")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--libcosim-stop", type=float, default=2.0, help="0: skip libcosim")
    parser.add_argument("--libcosim-runs", type=int, default=3)
    parser.add_argument("--no-strace", action="store_true")
    parser.add_argument("--ctypes-child", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.ctypes_child:
        print(json.dumps(ctypes_cost(args.ctypes_child, args.n, args.rounds)))
        return 0
    if args.fmu_dir == FMU_DIR and build.missing_fmus():
        build.build_all()
    dirs = [args.fmu_dir, *args.compare]
    with tempfile.TemporaryDirectory() as tmp:
        exe = compile_host(Path(tmp))
        rows = []
        for d in dirs:
            fmu = d / f"{args.model}.fmu"
            g, s = ctypes_cost_in_child(fmu, args.n, args.rounds)
            host = c_host_cost(exe, fmu, args.n, args.rounds, not args.no_strace)
            row = {"dir": str(d), "ctypes getReal us": g, "ctypes doStep us": s,
                   "C host getReal us": host["getReal_ns"] / 1e3, "C host doStep us": host["doStep_ns"] / 1e3}
            if "mmap_munmap_per_call" in host:
                row["C host mmap+munmap per call"] = host["mmap_munmap_per_call"]
            if args.libcosim_stop > 0:
                row.update({f"libcosim paper {args.libcosim_stop:g} s {k}": v
                            for k, v in libcosim_cost(d, args.libcosim_stop, args.libcosim_runs).items()})
                if not args.no_strace and shutil.which("strace"):
                    row[f"libcosim paper {args.libcosim_stop:g} s mmap+munmap"] = libcosim_mmaps(d, args.libcosim_stop)
            rows.append(row)
            print(f"done: {d}", file=sys.stderr, flush=True)
    keys = list(dict.fromkeys(k for r in rows for k in r if k != "dir"))
    width = max(map(len, keys))
    print(f"{args.model}.fmu".ljust(width), *(r["dir"][-28:].rjust(28) for r in rows))
    for k in keys:
        cells = [r.get(k) for r in rows]
        print(k.ljust(width), *(("-" if v is None else f"{v:.3f}" if isinstance(v, float) and v < 100
                                  else f"{v:.0f}").rjust(28) for v in cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
