"""Stress the FMUs' native layer: many instances with errors in one process, and many short host runs.

    python benchmarks/stress_instances.py                 # full: 1,000 instances x 2 processes, 200 ClosedLoop runs
    python benchmarks/stress_instances.py --quick         # CI: 200 instances x 2 processes, 20 ClosedLoop runs
    python benchmarks/stress_instances.py instances [--fmu ControlSwitch] [-n 1000] [--procs 2] [--rounds 1]
    python benchmarks/stress_instances.py closed-loop [--runs 200] [--jobs 2] [--stop-time 0.2]

``instances`` runs ``--procs`` probes (``tests/fmu_probe.py``: many instances with errors in one
process) at once with their output piped, ``--rounds`` times, and
counts the processes that did not exit with 0 (negative code: killed by that signal, -6 is the
glibc heap-corruption abort). ``closed-loop`` runs ``fmpy simulate fmus/ClosedLoop.fmu`` (the
closed loop as one FMU) ``--runs`` times, ``--jobs`` at once, and
counts the runs that did not exit with 0; each run's output goes to a file (pythonfmu's exit-time
double release, which the FMUs' binary works around, aborted such runs; how often depends on the
heap's layout at exit). Exit code: 0 when no process failed.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from scenarios.paths import FMU_DIR  # noqa: E402


def run_instances(fmu: Path, n: int, procs: int, rounds: int) -> list[int]:
    """``procs`` probe processes at once, output piped, ``rounds`` times; returns their exit codes."""
    codes = []
    for r in range(rounds):
        children = [subprocess.Popen([sys.executable, "-m", "tests.fmu_probe", "probe", str(fmu), "-n", str(n)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
                    for _ in range(procs)]
        for child in children:
            out, err = child.communicate()
            codes.append(child.returncode)
            summary = out.strip().splitlines()[-1] if out.strip() else ""
            tail = err.strip().splitlines()[-1] if err.strip() else ""
            print(f"  round {r + 1} pid {child.pid}: exit {child.returncode}"
                  + (f" ({tail})" if child.returncode else "") + (f"\n    {summary}" if r == 0 else ""))
    return codes


def run_closed_loop(fmu: Path, runs: int, jobs: int, stop_time: float) -> list[int]:
    """``fmpy simulate FMU --stop-time T`` ``runs`` times, ``jobs`` at once, output piped; returns exit codes.

    An FMU with inputs (ClosedLoopExternalReference) is run as tests/test_interop.py runs it: a
    constant input file (y_d = 10, the rest 0), the switch at half the run, 1 ms output interval.
    """
    from fmpy import read_model_description

    inputs = [v for v in read_model_description(fmu).modelVariables if v.causality == "input"]
    with tempfile.TemporaryDirectory(prefix="stress_cl_") as tmp:
        extra = []
        if inputs:
            table = Path(tmp) / "inputs.csv"
            row = ",".join("10" if v.name == "y_d" else "0" for v in inputs)
            table.write_text(",".join(['"time"', *(f'"{v.name}"' for v in inputs)]) + f"\n0,{row}\n{stop_time},{row}\n")
            extra = ["--input-file", str(table), "--step-size", "1e-3", "--output-interval", "1e-3",
                     "--start-values", "switch.t_switch", repr(stop_time / 2)]

        def one(k: int) -> int:
            out, log = Path(tmp) / f"run{k}.csv", Path(tmp) / f"run{k}.log"
            with log.open("w") as f:  # a file, not a pipe: the aborts before the fix showed this way
                proc = subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(fmu), "--stop-time",
                                       str(stop_time), "--output-file", str(out), *extra], stdout=f, stderr=f,
                                      timeout=600)
            if proc.returncode != 0:
                tail = (log.read_text().strip().splitlines() or [""])[-1]
                print(f"  run {k}: exit {proc.returncode} ({tail})", flush=True)
            out.unlink(missing_ok=True)
            log.unlink()
            return proc.returncode

        with ThreadPoolExecutor(max_workers=jobs) as pool:
            return list(pool.map(one, range(runs)))


def _report(what: str, codes: list[int], seconds: float) -> int:
    failed = [c for c in codes if c != 0]
    aborts = sum(1 for c in failed if c == -6)
    print(f"{what}: {len(codes)} processes, {len(failed)} failed ({aborts} SIGABRT, codes {sorted(set(failed))}), "
          f"{seconds:.1f} s", flush=True)
    return len(failed)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (CI)")
    sub = parser.add_subparsers(dest="cmd")
    i = sub.add_parser("instances", help="probe processes at once, piped")
    i.add_argument("--fmu", default="ControlSwitch", help="a model identifier in fmus/, or an .fmu path")
    i.add_argument("-n", type=int, default=None)
    i.add_argument("--procs", type=int, default=2)
    i.add_argument("--rounds", type=int, default=1)
    c = sub.add_parser("closed-loop", help="repeated fmpy simulate of ClosedLoop.fmu")
    c.add_argument("--fmu", type=Path, default=FMU_DIR / "ClosedLoop.fmu")
    c.add_argument("--runs", type=int, default=None)
    c.add_argument("--jobs", type=int, default=2)
    c.add_argument("--stop-time", type=float, default=0.2)
    args = parser.parse_args(argv)

    failed = 0
    if args.cmd in (None, "instances"):
        name = getattr(args, "fmu", "ControlSwitch")
        fmu = Path(name) if name.endswith(".fmu") else FMU_DIR / f"{name}.fmu"
        n = getattr(args, "n", None) or (200 if args.quick else 1000)
        t0 = time.perf_counter()
        codes = run_instances(fmu, n, getattr(args, "procs", 2), getattr(args, "rounds", 1))
        failed += _report(f"instances ({fmu.name}, {n} per process)", codes, time.perf_counter() - t0)
    if args.cmd in (None, "closed-loop"):
        fmu = getattr(args, "fmu", FMU_DIR / "ClosedLoop.fmu")
        runs = getattr(args, "runs", None) or (20 if args.quick else 200)
        t0 = time.perf_counter()
        codes = run_closed_loop(fmu, runs, getattr(args, "jobs", 2), getattr(args, "stop_time", 0.2))
        failed += _report(f"closed-loop ({fmu.name}, {runs} runs)", codes, time.perf_counter() - t0)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
