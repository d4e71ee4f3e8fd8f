"""Stress the FMUs' native layer: many instances with errors in one process, and many short host runs.

    python benchmarks/stress_instances.py                 # full: 1,000 instances x 2 processes, 200 ClosedLoop runs
    python benchmarks/stress_instances.py --quick         # CI: 200 instances x 2 processes, 20 ClosedLoop runs
    python benchmarks/stress_instances.py instances [--fmu ControlSwitch] [-n 1000] [--procs 2] [--rounds 1]
    python benchmarks/stress_instances.py closed-loop [--runs 200] [--jobs 2] [--stop-time 0.2]
    python benchmarks/stress_instances.py probe FMU_PATH [-n 200]   # one probe process
    python benchmarks/stress_instances.py memcheck FMU_PATH [-n 20] # the probe under valgrind memcheck

``probe`` instantiates and frees ``n`` instances of one FMU in a row, in one process, while one
long-lived instance stays alive. Each of the ``n`` gets a bad value for a Real parameter (NaN,
+-inf, -1e300, in turn), a getReal with the value reference of a non-Real variable and one with
an unknown reference, then exitInitializationMode, terminate and freeInstance; logging goes to
stdout (a pipe when run by ``instances``), with loggingOn alternating. Then the long-lived
instance is stepped, its FMU state got, set, serialized and deserialized, it gets the two bad
getReal calls and is freed last. After a call answers fmi2Fatal the probe frees that instance
and calls nothing else on it (what the standard allows). Python's cyclic garbage collector is
run after every 10th instance. It prints one summary line.

``instances`` runs ``--procs`` probes at once with their output piped, ``--rounds`` times, and
counts the processes that did not exit with 0 (negative code: killed by that signal, -6 is the
glibc heap-corruption abort). ``closed-loop`` runs ``fmpy simulate fmus/ClosedLoop.fmu`` (the
closed loop as one FMU) ``--runs`` times, ``--jobs`` at once, and
counts the runs that did not exit with 0; each run's output goes to a file. Before the
exit-time fix, ``closed-loop --fmu fmus/ClosedLoopExternalReference.fmu --stop-time 2`` aborted
("corrupted double-linked list", after the results were written) in 38 runs of 100; with the
runs' output piped instead, in none of 200: how often the corruption aborts depends on the
heap's layout at exit.

``memcheck`` runs the probe under valgrind's memcheck, with PYTHONMALLOC=malloc so that Python
objects are malloc blocks valgrind can see, and lists every invalid read, write or free except
the ones valgrind reports inside the dynamic loader (ld.so's strncmp reading 8 bytes at a time in
``is_dst``, while libraries load: a known false positive, there with or without any FMU).
Exit code: 0 when no process failed (memcheck: when nothing is listed).
"""

from __future__ import annotations

import argparse
import collections
import gc
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from scenarios.paths import FMU_DIR  # noqa: E402

STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]
BAD_VALUES = (math.nan, math.inf, -math.inf, -1e300)


# ------------------------------------------------------------------------------------------ probe
def probe(path: Path, n: int) -> dict[str, object]:
    """Instantiate and free ``n`` instances with errors in this process; returns the status counts."""
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

    md = read_model_description(path)
    unzipped = extract(path)
    variables = md.modelVariables
    params = [v for v in variables if v.type == "Real" and v.causality == "parameter"]
    not_real = next(v for v in variables if v.type != "Real")
    unknown = max(v.valueReference for v in variables) + 1000
    counts: collections.Counter[str] = collections.Counter()
    lines = 0

    def log(_env, _name, status, _category, message):
        nonlocal lines
        lines += 1
        sys.stdout.write(f"[{STATUS[status] if 0 <= status < 6 else status}] {message.decode(errors='replace')}\n")

    logger = fmi2CallbackLoggerTYPE(log)
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = logger
    callbacks.allocateMemory = defaultCallbacks.allocateMemory
    callbacks.freeMemory = defaultCallbacks.freeMemory

    fatal: set[str] = set()

    def call(fmu, name: str, f, *args, **kwargs):
        # After fmi2Fatal the standard allows only fmi2FreeInstance.
        if fmu.instanceName in fatal:
            return None
        try:
            result = f(*args, **kwargs)
            counts[f"{name}:ok"] += 1
            return result
        except FMICallException as exc:
            counts[f"{name}:{STATUS[exc.status]}"] += 1
            if exc.status >= 4:
                fatal.add(fmu.instanceName)
            return None

    def instantiate(name: str, logging_on: bool):
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName=name)
        fmu.instantiate(callbacks=callbacks, loggingOn=logging_on)
        call(fmu, "setupExperiment", fmu.setupExperiment, startTime=0.0)
        call(fmu, "enterInitializationMode", fmu.enterInitializationMode)
        return fmu

    keeper = instantiate("keeper", True)  # alive throughout, stepped with FMU states at the end
    call(keeper, "exitInitializationMode", keeper.exitInitializationMode)
    for i in range(n):
        fmu = instantiate(f"probe{i}", bool(i % 2))
        p = params[i % len(params)]
        call(fmu, "setReal(bad)", fmu.setReal, [p.valueReference], [BAD_VALUES[(i // len(params)) % len(BAD_VALUES)]])
        call(fmu, "getReal(not Real)", fmu.getReal, [not_real.valueReference])
        call(fmu, "getReal(unknown)", fmu.getReal, [unknown])
        call(fmu, "exitInitializationMode", fmu.exitInitializationMode)
        call(fmu, "terminate", fmu.terminate)
        fmu.freeInstance()
        if i % 10 == 9:
            gc.collect()  # what Python's collector does at some point anyway: now, so that runs compare

    for k in range(5):
        call(keeper, "doStep", keeper.doStep, k * 1e-3, 1e-3)
    state = call(keeper, "getFMUstate", keeper.getFMUstate)
    if state is not None:
        call(keeper, "doStep", keeper.doStep, 5e-3, 1e-3)
        call(keeper, "setFMUstate", keeper.setFMUstate, state)
        blob = call(keeper, "serializeFMUstate", keeper.serializeFMUstate, state)
        if blob is not None:
            copy = call(keeper, "deSerializeFMUstate", keeper.deSerializeFMUstate, blob)
            if copy is not None:
                call(keeper, "setFMUstate", keeper.setFMUstate, copy)
                call(keeper, "freeFMUstate", keeper.freeFMUstate, copy)
        call(keeper, "freeFMUstate", keeper.freeFMUstate, state)
    call(keeper, "doStep", keeper.doStep, 5e-3, 1e-3)
    call(keeper, "getReal(not Real)", keeper.getReal, [not_real.valueReference])
    call(keeper, "getReal(unknown)", keeper.getReal, [unknown])
    call(keeper, "terminate", keeper.terminate)
    keeper.freeInstance()
    sys.stdout.flush()
    return {"fmu": path.name, "instances": n, "log_lines": lines, "calls": dict(sorted(counts.items()))}


# ------------------------------------------------------------------------------------------ drivers
def _is_loader_false_positive(block: str) -> bool:
    return " strncmp " in block.split("\n", 2)[1] and ("is_dst" in block or "dl-load.c" in block)


def run_memcheck(fmu: Path, n: int) -> int:
    """The probe under valgrind memcheck; prints the invalid accesses; returns how many."""
    env = {**os.environ, "PYTHONMALLOC": "malloc"}
    with tempfile.TemporaryDirectory(prefix="memcheck_") as tmp:
        log = Path(tmp) / "valgrind.log"
        proc = subprocess.run(["valgrind", "--tool=memcheck", "--num-callers=20", f"--log-file={log}", sys.executable,
                               __file__, "probe", str(fmu), "-n", str(n)], env=env, capture_output=True, text=True)
        text = log.read_text()
    prefix = re.compile(r"^==\d+== ?", re.MULTILINE)
    blocks = [prefix.sub("", b) for b in re.split(r"\n==\d+== \n", text)]
    bad = [b.strip() for b in blocks if re.match(r"\s*(Invalid (read|write|free)|Mismatched free)", b.strip())]
    real = [b for b in bad if not _is_loader_false_positive(b)]
    for b in real:
        lines = b.splitlines()
        where = [ln.strip() for ln in lines[1:4]]
        freed = [ln.strip() for ln in lines if "free'd" in ln or "alloc'd" in ln][:1]
        print(f"  {lines[0]}\n    " + "\n    ".join(where + freed))
    print(f"memcheck ({fmu.name}, {n} instances): probe exit {proc.returncode}, {len(real)} invalid accesses "
          f"({len(bad) - len(real)} in the dynamic loader, not counted)", flush=True)
    return len(real) + (proc.returncode != 0)


def run_instances(fmu: Path, n: int, procs: int, rounds: int) -> list[int]:
    """``procs`` probe processes at once, output piped, ``rounds`` times; returns their exit codes."""
    codes = []
    for r in range(rounds):
        children = [subprocess.Popen([sys.executable, __file__, "probe", str(fmu), "-n", str(n)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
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
                     "--start-values", "t_switch", repr(stop_time / 2)]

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
    p = sub.add_parser("probe", help="one probe process")
    p.add_argument("fmu", type=Path)
    p.add_argument("-n", type=int, default=200)
    m = sub.add_parser("memcheck", help="the probe under valgrind memcheck")
    m.add_argument("fmu", type=Path)
    m.add_argument("-n", type=int, default=20)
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

    if args.cmd == "probe":
        print(json.dumps(probe(args.fmu, args.n)))
        return 0
    if args.cmd == "memcheck":
        return 1 if run_memcheck(args.fmu, args.n) else 0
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
