"""Run a scenario's SSP in libcosim (OSP, through libcosimpy) and record the same signals as the master.

    python -m scenarios libcosim NAME [--stop-time T] [--step H] [--set comp.param=value ...] --out file.csv

The scenario is exported with :func:`scenarios.interop.ssp.export_ssp` (shortened with
:meth:`scenarios.catalog.Scenario.shortened` when ``--stop-time`` is given, so the switch instant scales),
and loaded by libcosim's SSP parser with a fixed step in integer nanoseconds (1 ms =
1 000 000 ns). A buffered time-series observer records every step, from the initialized state
at t = 0 to the stop time.

libcosim's fixed-step algorithm is a **Jacobi** scheme (``fixed_step_algorithm.cpp``):

* initialization: every FMU gets ``setupExperiment`` + ``enterInitializationMode``; the
  parameters of the SSV files are set; then N times (N = number of FMUs) every FMU sets its
  pending inputs and reads its outputs, and all connections are transferred; then every FMU
  ``exitInitializationMode`` and its outputs are read and transferred;
* each step ``[t_k, t_k + h]``: every FMU sets the inputs transferred at the end of the
  previous step, does ``doStep(t_k, h)`` and its outputs are read; then all connections are
  transferred (to be set before the next step). An output is read right after its FMU's
  step, with the inputs of the step just done: a direct-feedthrough output (``switch.u``,
  ``pid.u``) seen at t_{k+1} was computed from the inputs of t_k.

:class:`scenarios.master.Master` with ``ordering="jacobi"`` follows the same semantics and
reproduces libcosim to rounding (see INTEROP.md for the figures).

libcosim (the FMI Library it uses) ignores FMI 2.0 ``Enumeration`` variables: a scenario that
sets one (``abc.variant`` in ``paper-as-printed``) is refused here instead of silently run with
the default. Boolean outputs cannot be recorded (libcosimc has no Boolean time series).

A failing FMU may take the process down, so :func:`run_libcosim` runs libcosim in a child
process; :func:`run_ssp` is what that child runs.
"""

from __future__ import annotations

import argparse
import ctypes
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..catalog import SCENARIOS, Scenario
from ..paths import FMU_DIR, fmu_path, require
from ..results import RunResult, read_csv, write_csv
from .ssp import WORKER_THREADS, export_ssp

NS = 1_000_000_000
#: The signals compared with the master by default (Real and Integer outputs only).


def recordable(scenario: Scenario, fmu_dir: Path = FMU_DIR) -> tuple[str, ...]:
    """The scenario's recorded signals that libcosim can record: its Real and Integer ones."""
    from ..validate import variables_of

    kinds = {c: variables_of(m, fmu_dir) for c, m in scenario.components.items()}
    return tuple(r for r in scenario.record if kinds[r.split(".", 1)[0]][r.split(".", 1)[1]].type != "Boolean")


class LibcosimError(RuntimeError):
    """libcosim refused the system, failed during the run or crashed."""


def to_ns(seconds: float) -> int:
    """A time in seconds as integer nanoseconds (libcosim's time unit)."""
    return round(seconds * NS)


# ---------------------------------------------------------------------------------------- in process
def run_ssp(ssp: Path, stop_time: float, step_ns: int, record: list[str] | tuple[str, ...],
            use_annotation: bool = False) -> RunResult:
    """Run an ``.ssp`` archive in libcosim *in this process* and return the recorded signals.

    Times are ``k * step_ns / 1e9``.
    With ``use_annotation`` the algorithm is the SSD's own (its base step must be ``step_ns``;
    its number of worker threads applies), otherwise a fixed-step algorithm of ``step_ns``.
    """
    from libcosimpy._internal import get_last_error_message, libcosimc, wrap_function
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    stop_ns = to_ns(stop_time)
    if step_ns <= 0 or stop_ns <= 0 or stop_ns % step_ns:
        raise LibcosimError(f"stop time {stop_ns} ns is not a positive multiple of the step {step_ns} ns")
    n_steps = stop_ns // step_ns
    log_output_level(CosimLogLevel.ERROR)
    try:
        execution = CosimExecution.from_ssp_file(str(ssp), step_size=None if use_annotation else step_ns)
    except AssertionError:
        raise LibcosimError(f"libcosim could not load {ssp}: {get_last_error_message()}") from None
    slaves = {info.name.decode(): info.index for info in execution.slave_infos()}
    variables = {name: {v.name.decode(): (v.reference, v.type) for v in execution.slave_variables(idx)}
                 for name, idx in slaves.items()}
    observer = CosimObserver.create_time_series(buffer_size=n_steps + 16)
    execution.add_observer(observer)
    refs: list[tuple[int, int, int]] = []
    for ref in record:
        comp, var = ref.split(".", 1)
        if comp not in slaves or var not in variables[comp]:
            raise LibcosimError(f"libcosim has no variable {ref} (FMI 2.0 Enumerations are ignored)")
        vr, vtype = variables[comp][var]
        if vtype not in (CosimVariableType.REAL.value, CosimVariableType.INTEGER.value):
            raise LibcosimError(f"{ref}: only Real and Integer variables can be recorded by libcosim")
        observer.start_time_series(slaves[comp], vr, CosimVariableType(vtype))
        refs.append((slaves[comp], vr, vtype))
    if not execution.simulate_until(stop_ns):
        raise LibcosimError(f"libcosim run failed at {execution.status().current_time / NS:g} s: "
                            f"{get_last_error_message()}")

    n = n_steps + 1
    getters = {}
    samplers = ((CosimVariableType.REAL.value, "cosim_observer_slave_get_real_samples", ctypes.c_double),
                (CosimVariableType.INTEGER.value, "cosim_observer_slave_get_integer_samples", ctypes.c_int))
    for vtype, fname, ctype in samplers:
        getters[vtype] = (wrap_function(libcosimc(), fname, ctypes.c_int64,
                                        [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint32, ctypes.c_int64,
                                         ctypes.c_size_t, ctypes.POINTER(ctype), ctypes.POINTER(ctypes.c_int64),
                                         ctypes.POINTER(ctypes.c_int64)]), ctype)
    data: dict[str, np.ndarray] = {}
    times = None
    obs_ptr = ctypes.cast(observer.ptr(), ctypes.c_void_p)
    for name, (slave, vr, vtype) in zip(record, refs, strict=True):
        get, ctype = getters[vtype]
        values, steps, tpoints = (ctype * n)(), (ctypes.c_int64 * n)(), (ctypes.c_int64 * n)()
        got = get(obs_ptr, slave, vr, 0, n, values, steps, tpoints)
        if got != n or not np.array_equal(np.ctypeslib.as_array(steps), np.arange(n)):
            raise LibcosimError(f"{name}: libcosim returned {got} samples, expected {n} (steps 0..{n_steps})")
        t = np.ctypeslib.as_array(tpoints)  # views of the arrays, no copy through Python lists
        if times is None:
            times = t
        elif not np.array_equal(times, t):
            raise LibcosimError(f"{name}: sample times differ between signals")
        data[name] = np.ctypeslib.as_array(values).astype(float)
    time_s = (times if times is not None else np.arange(n, dtype=np.int64) * step_ns) / NS
    return RunResult(time_s, data, None, {"step_ns": step_ns, "engine": "libcosim"})


# ---------------------------------------------------------------------------------------- subprocess
def _enumerations(scenario: Scenario, parameters: dict[str, Any], fmu_dir: Path) -> list[str]:
    from fmpy import read_model_description

    bad = []
    for ref in parameters:
        comp, var = ref.split(".", 1)
        md = read_model_description(str(fmu_path(scenario.components[comp], fmu_dir)))
        if any(v.name == var and v.type == "Enumeration" for v in md.modelVariables):
            bad.append(ref)
    return bad


def run_libcosim(scenario: Scenario | str, stop_time: float | None = None, step: float = 1e-3,
                 record: list[str] | tuple[str, ...] | None = None, parameters: dict[str, Any] | None = None,
                 fmu_dir: Path = FMU_DIR, workdir: Path | None = None, timeout: float = 600.0,
                 worker_threads: int | None = WORKER_THREADS) -> RunResult:
    """Export ``scenario`` (shortened to ``stop_time``) as SSP and run it in libcosim in a child process.

    ``record`` defaults to :func:`recordable`; ``parameters`` to the (shortened) scenario's;
    ``step`` is rounded to integer
    nanoseconds; ``worker_threads`` sets the size of libcosim's thread pool (default 0: the
    calling thread steps the FMUs, see :data:`~scenarios.interop.ssp.WORKER_THREADS`; None:
    libcosim's default pool, one less than the cores). Raises :class:`LibcosimError` when
    libcosim refuses, fails or crashes.
    """
    require("libcosimpy", "libcosim")
    if isinstance(scenario, str):
        scenario = SCENARIOS[scenario]
    if stop_time is not None:
        scenario = scenario.shortened(stop_time)
    params = dict(scenario.variant_parameters() if parameters is None else parameters)
    record = recordable(scenario, fmu_dir) if record is None else record
    enums = _enumerations(scenario, params, fmu_dir)
    if enums:
        raise LibcosimError(f"libcosim ignores FMI 2.0 Enumeration variables; cannot set {', '.join(enums)}")
    step_ns = to_ns(step)
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        ssp = export_ssp(scenario, Path(tmp) / f"{scenario.name}.ssp", params, scenario.stop_time, fmu_dir, step,
                         worker_threads)
        out = Path(tmp) / "libcosim.csv"
        cmd = [sys.executable, "-m", "scenarios.interop.libcosim", str(ssp),
               "--stop-time", repr(float(scenario.stop_time)), "--step-ns", str(step_ns),
               "--record", ",".join(record), "--out", str(out), "--use-annotation"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=tmp)
        if proc.returncode != 0 or not out.exists():
            tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-15:])
            raise LibcosimError(f"libcosim child exited with {proc.returncode}:\n{tail}")
        time_s, data = read_csv(out)
    return RunResult(time_s, {r: data[r] for r in record}, None, {"step_ns": step_ns, "engine": "libcosim"})


# ---------------------------------------------------------------------------------------- child process
def _worker(argv: list[str] | None = None) -> int:
    """What the child process of :func:`run_libcosim` runs: one SSP in libcosim, the signals to a CSV."""
    parser = argparse.ArgumentParser(prog="python -m scenarios.interop.libcosim",
                                     description="(internal) run an SSP in libcosim in this process")
    parser.add_argument("ssp", type=Path)
    parser.add_argument("--stop-time", type=float, required=True)
    parser.add_argument("--step-ns", type=int, required=True)
    parser.add_argument("--record", required=True, help="comma-separated signals")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--use-annotation", action="store_true", help="the SSD's algorithm (worker threads)")
    args = parser.parse_args(argv)
    try:
        result = run_ssp(args.ssp, args.stop_time, args.step_ns, tuple(args.record.split(",")), args.use_annotation)
    except LibcosimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    write_csv(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(_worker())
