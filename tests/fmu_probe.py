"""A probe of the FMUs' native layer: many instances with errors in one process, and its memcheck.

    python -m tests.fmu_probe probe FMU_PATH [-n 200]      # one probe process; prints a summary
    python -m tests.fmu_probe memcheck FMU_PATH [-n 20]    # the probe under valgrind memcheck

``probe`` instantiates and frees ``n`` instances of one FMU in a row, in one process, while one
long-lived instance stays alive. Each of the ``n`` gets a bad value for a Real parameter (NaN,
+-inf, -1e300, in turn), a getReal with the value reference of a non-Real variable and one with
an unknown reference, then exitInitializationMode, terminate and freeInstance; logging goes to
stdout, with loggingOn alternating. Then the long-lived instance is stepped, its FMU state got,
set, serialized and deserialized, it gets the two bad getReal calls and is freed last. After a
call answers fmi2Fatal the probe frees that instance and calls nothing else on it (what the
standard allows). Python's cyclic garbage collector is run after every 10th instance. It prints
one summary line (JSON).

``memcheck`` runs the probe under valgrind's memcheck, with PYTHONMALLOC=malloc so that Python
objects are malloc blocks valgrind can see, and lists every invalid read, write or free except
the ones valgrind reports inside the dynamic loader (ld.so's strncmp reading 8 bytes at a time in
``is_dst``, while libraries load: a known false positive, there with or without any FMU).

Used by tests/test_shim.py and by benchmarks/stress_instances.py.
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
from pathlib import Path

STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]
BAD_VALUES = (math.nan, math.inf, -math.inf, -1e300)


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("probe", help="one probe process")
    p.add_argument("fmu", type=Path)
    p.add_argument("-n", type=int, default=200)
    m = sub.add_parser("memcheck", help="the probe under valgrind memcheck")
    m.add_argument("fmu", type=Path)
    m.add_argument("-n", type=int, default=20)
    args = parser.parse_args(argv)
    if args.cmd == "probe":
        print(json.dumps(probe(args.fmu, args.n)))
        return 0
    return 1 if run_memcheck(args.fmu, args.n) else 0


if __name__ == "__main__":
    sys.exit(main())
