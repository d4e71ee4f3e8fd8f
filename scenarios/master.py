"""A fixed-step co-simulation master over FMI 2.0 Co-Simulation FMUs (loaded with FMPy).

The order of a step is :mod:`fmu_common.cosim.schedule`'s (Gauss-Seidel by default, or
Jacobi; connections with extra steps of delay) and the step runs on
:class:`fmu_common.cosim.engine.Engine`, the engine the ClosedLoop FMU runs in-process; here
its backend makes the FMI calls of the loaded FMUs. The time loop runs in C
(:mod:`scenarios.native_loop`, the same calls with the same values, bit for bit) when gcc is
there and no trace is asked for, else in the engine's Python loop.

Time: Gauss-Seidel uses ``t_k = k * h`` and ``doStep(t_k, h)``. Jacobi keeps libcosim's time
arithmetic, which it reproduces bit for bit: integer nanoseconds, ``t_k = k * h_ns / 1e9`` and
``doStep(t_k, t_{k+1} - t_k)`` (a step size that varies by an ulp), when h is a whole number of
nanoseconds; with ``Master.jacobi_time_grid = "kh"`` it uses ``t_k = k * h`` too.

Recording: the recorded signals ride on the step's reads where their value is final for t_k
(the schedule says where); rows go to a :class:`~scenarios.recording.Recorder` in blocks of
:data:`~scenarios.recording.BLOCK`, each checked for divergence first (a non-finite or huge
value ends the run cleanly, with when and why). Errors carry the FMU's own log lines.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import shutil
import signal
import tempfile
import threading
import time
from collections import defaultdict, deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import fmpy
import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    defaultCallbacks,
    fmi2Boolean,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Component,
    fmi2Integer,
    fmi2Real,
    fmi2ValueReference,
)

from fmu_common.cosim.engine import WARNING, Batch, CallFailedError, Engine, Trace
from fmu_common.cosim.schedule import Schedule, Signal, Wiring, WiringError, evaluation_plan, schedule

from . import native_loop
from .paths import EXTRACT_DIR, FMU_DIR, fmu_path
from .recording import BLOCK, STEP_TOLERANCE, InMemory, Recorder, Strided, stride_of
from .results import RunResult

# FMI type of a variable -> the suffix of fmi2Get*/fmi2Set* and the ctypes element type
_KINDS = {"Real": ("Real", fmi2Real), "Integer": ("Integer", fmi2Integer), "Enumeration": ("Integer", fmi2Integer),
          "Boolean": ("Boolean", fmi2Boolean), "String": ("String", ctypes.c_char_p)}
_LOG_LINES = 8  # FMU log lines kept per component for the error messages


class MasterError(RuntimeError):
    """A wiring, parameter or FMU error, with a message for the user."""


@dataclass
class Component:
    """One FMU instance in the master."""

    name: str
    path: Path
    fmu: FMU2Slave
    library: ctypes.PyDLL  # the FMU's binary, for the per-step calls (see FmiBackend)
    variables: dict[str, Any]  # name -> fmpy ModelVariable
    feedthrough: dict[str, frozenset[str]]  # output -> inputs it reads directly
    log: deque  # the FMU's last log lines (status, text)
    c: Any = None  # the fmi2Component while instantiated


def extracted(path: Path, into: Path = EXTRACT_DIR) -> str:
    """Extraction folder of an FMU under ``into``, reused while the FMU file is unchanged.

    Safe when several processes extract the same FMU at once (the workers of a sweep): each
    unzips into its own temporary folder beside the target and renames it into place, so the
    target appears complete or not at all; a process that loses the race drops its copy.
    """
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    target = Path(into) / f"{path.stem}-{digest}"
    if not (target / "modelDescription.xml").exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}-", dir=target.parent))
        extract(str(path), unzipdir=str(tmp))
        try:
            tmp.rename(target)
        except OSError:  # another process renamed its copy first
            shutil.rmtree(tmp, ignore_errors=True)
            if not (target / "modelDescription.xml").exists():
                raise
    return str(target)


@contextmanager
def _ctrl_c_between_steps() -> Iterator[threading.Event]:
    """An event a Ctrl-C (SIGINT) during the steps sets; the loops check it between two steps.

    Python would raise the KeyboardInterrupt in whatever code runs, which is mostly an FMU's:
    the FMU (which may let no exception reach pythonfmu's binary) would answer fmi2Error and the
    run would end as an FMU failure. Here the first SIGINT only sets the event; a second one is
    Python's again. Only in the main thread, and only while SIGINT has Python's default handler.
    """
    stop = threading.Event()
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield stop
        return

    def request(_signum: int, _frame: Any) -> None:
        stop.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)

    signal.signal(signal.SIGINT, request)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def _split(ref: str) -> Signal:
    if "." not in ref:
        raise MasterError(f"'{ref}' is not of the form component.variable")
    comp, var = ref.split(".", 1)
    return comp, var


class FmiBackend:
    """The engine's calls as FMI calls of the loaded FMUs.

    The per-step calls go to the FMU's binary as a ``ctypes.PyDLL`` without ``argtypes``: no
    argument conversion (about 0.4 µs per call less), so every argument is a ctypes object of
    the exact C type (``c_void_p``, arrays, ``c_size_t``); and the GIL is not released around the
    call (the FMUs are Python FMUs, which take it again at once, and the master runs in one thread).
    """

    def __init__(self, components: dict[str, Component], step_times: list[float] | None = None) -> None:
        self.components = components
        self.step_times = step_times  # the doStep wall time of each component, added up [s]

    def _function(self, comp: Component, name: str) -> Any:
        f = getattr(comp.library, name)
        f.restype = ctypes.c_int
        return f

    def batches(self, comp_name: str, names: Sequence[str], setter: bool) -> list[Batch]:
        comp = self.components[comp_name]
        groups: dict[str, list[str]] = defaultdict(list)
        for n in names:
            groups[_KINDS[comp.variables[n].type][0]].append(n)
        handle = ctypes.c_void_p(comp.c)
        out = []
        for kind, group in groups.items():
            ctype = _KINDS[kind][1]
            name = f"fmi2{'Set' if setter else 'Get'}{kind}"
            f = self._function(comp, name)
            vrs = (fmi2ValueReference * len(group))(*[comp.variables[n].valueReference for n in group])
            buf, count = (ctype * len(group))(), ctypes.c_size_t(len(group))
            address = ctypes.cast(f, ctypes.c_void_p).value
            call = lambda f=f, vrs=vrs, buf=buf, count=count: f(handle, vrs, count, buf)  # noqa: E731
            out.append(Batch(kind, tuple(group), buf, call, f"{name} {group}", (address, handle.value, vrs)))
        return out

    def stepper(self, comp_name: str) -> Callable[[float, float], int]:
        comp = self.components[comp_name]
        f = self._function(comp, "fmi2DoStep")
        f.argtypes = [fmi2Component, ctypes.c_double, ctypes.c_double, ctypes.c_int]  # floats need them
        handle, totals = ctypes.c_void_p(comp.c), self.step_times
        if totals is None:
            return lambda t, h: f(handle, t, h, 1)
        i, clock = list(self.components).index(comp_name), time.perf_counter

        def timed(t: float, h: float) -> int:
            start = clock()
            status = f(handle, t, h, 1)
            totals[i] += clock() - start
            return status

        return timed

    def native_steps(self) -> list[tuple[str, int, int]]:
        """(name, fmi2DoStep address, fmi2Component) of each component, for the C loop."""
        return [(c.name, ctypes.cast(self._function(c, "fmi2DoStep"), ctypes.c_void_p).value, c.c)
                for c in self.components.values()]


class Master:
    """Fixed-step master over named FMU instances; a master can run many times (the FMUs stay loaded).

    Parameters
    ----------
    components : dict
        Instance name -> model identifier (``fmu_dir/<id>.fmu``) or the path of an ``.fmu`` file.
    connections : sequence of (str, str)
        ``("plant.omega2", "abc.omega2")``: source output -> destination input.
    parameters : dict
        ``"plant.delta" -> value``: start values set before initialization.
    ordering : str
        ``"gauss-seidel"`` or ``"jacobi"``.
    fmu_dir : Path
        Where the FMUs are.
    delays : dict, optional
        ``"plant.u_a" -> N``: N >= 0 extra steps of delay on the connection into that input.
    extract_dir : Path, optional
        Where they are unzipped (default ``fmus/.extracted``); a sweep's worker uses its own.
    trace : callable, optional
        Sees every FMI call of the steps: (component, call, values, status); the run then steps
        in the engine's Python loop.

    Attributes
    ----------
    jacobi_time_grid : str
        Time arithmetic of the Jacobi ordering: ``"ns"`` (default) libcosim's integer
        nanoseconds, ``"kh"`` ``t_k = k * h`` with a constant ``h``. Gauss-Seidel always uses ``"kh"``.
    native_loop : bool
        Step in the compiled loop when gcc is there (default); False: the engine's Python loop.
    loop_used : str
        Which loop the last run stepped in: ``"native"`` or ``"python"``.
    """

    jacobi_time_grid: str = "ns"
    native_loop: bool = True

    def __init__(self, components: dict[str, str], connections: list[tuple[str, str]],
                 parameters: dict[str, Any] | None = None, ordering: str = "gauss-seidel",
                 fmu_dir: Path = FMU_DIR, delays: dict[str, int] | None = None,
                 extract_dir: Path = EXTRACT_DIR, trace: Trace | None = None) -> None:
        self.ordering = ordering
        self.trace = trace
        self.loop_used = ""
        self._extract_dir = Path(extract_dir)
        self.components: dict[str, Component] = {}
        self._callbacks = self._make_callbacks()
        for name, model in components.items():
            path = fmu_path(model, fmu_dir)
            if not path.exists():
                raise MasterError(f"{path} not found: run `python -m scenarios build`")
            md = read_model_description(str(path))
            variables = {v.name: v for v in md.modelVariables}
            inputs = frozenset(v.name for v in md.modelVariables if v.causality == "input")
            # undeclared dependencies: direct feedthrough from every input
            feed = {u.variable.name: (inputs if u.dependencies is None else frozenset(d.name for d in u.dependencies))
                    for u in md.outputs}
            unzipped = extracted(path, extract_dir)
            identifier = md.coSimulation.modelIdentifier
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=identifier, instanceName=name)
            binary = os.path.join(unzipped, "binaries", fmpy.platform, identifier + fmpy.sharedLibraryExtension)
            self.components[name] = Component(name, path, fmu, ctypes.PyDLL(binary), variables, feed,
                                              deque(maxlen=_LOG_LINES))
        self._by_instance = {name.encode(): comp for name, comp in self.components.items()}
        checked = [(self._check(src, "output"), self._check(dst, "input")) for src, dst in connections]
        self.parameters = dict(parameters or {})
        for ref in self.parameters:
            self._check(ref, None)
        delayed = {self._check(ref, "input"): n for ref, n in (delays or {}).items()}
        try:
            self.wiring = Wiring(tuple(self.components), {c.name: c.feedthrough for c in self.components.values()},
                                 tuple(checked), delayed)
            self.plan = evaluation_plan(self.wiring)
            schedule(self.wiring, ordering)  # the ordering is known, the wiring has no algebraic loop
        except WiringError as exc:
            raise MasterError(str(exc)) from None

    # ------------------------------------------------------------------ wiring
    def _check(self, ref: str, causality: str | None) -> Signal:
        comp, var = _split(ref)
        if comp not in self.components:
            raise MasterError(f"unknown component '{comp}' in '{ref}' (have {', '.join(self.components)})")
        variables = self.components[comp].variables
        if var not in variables:
            raise MasterError(f"{self.components[comp].path.name} has no variable '{var}'")
        if causality and variables[var].causality != causality:
            raise MasterError(f"'{ref}' is a {variables[var].causality}, not an {causality}")
        return comp, var

    # ------------------------------------------------------------------ FMU log
    def _make_callbacks(self) -> fmi2CallbackFunctions:
        def logger(_env, instance, status, _category, message):
            comp = self._by_instance.get(instance)
            if comp is not None and message is not None:
                comp.log.append((status, message.decode(errors="replace").replace("%%", "%")))

        callbacks = fmi2CallbackFunctions()
        self._logger = fmi2CallbackLoggerTYPE(logger)  # kept on the master: the FMUs call it until freed
        callbacks.logger = self._logger
        callbacks.allocateMemory = defaultCallbacks.allocateMemory
        callbacks.freeMemory = defaultCallbacks.freeMemory
        return callbacks

    def _failure(self, comp_name: str, what: str) -> MasterError:
        comp = self.components[comp_name]
        lines = [text for status, text in comp.log if status >= 2]
        detail = (": " + " | ".join(lines[-3:])) if lines else ""
        return MasterError(f"{comp.name} ({comp.path.name}): {what}{detail}")

    @staticmethod
    def _raw(comp: Component, name: str, *args: Any) -> int:
        """An FMI call that is not per step, on the instance; its status (FMPy's own wrappers raise)."""
        f = getattr(comp.library, name)
        f.restype = ctypes.c_int
        if name == "fmi2SetupExperiment":
            f.argtypes = [fmi2Component, ctypes.c_int, ctypes.c_double, ctypes.c_double, ctypes.c_int,
                          ctypes.c_double]
        return f(ctypes.c_void_p(comp.c), *args)

    def _call(self, comp: Component, name: str, *args: Any) -> None:
        status = self._raw(comp, name, *args)
        if status > WARNING:
            raise self._failure(comp.name, f"{name} failed with status {status}")

    # ------------------------------------------------------------------ run
    def run(self, stop_time: float, step: float = 1e-3, record: list[str] | None = None,
            output_interval: float | None = None, divergence_limit: float = 1e6,
            parameters: dict[str, Any] | None = None, time_steps: bool = False,
            recorder: Recorder | None = None) -> RunResult:
        """Simulate from 0 to ``stop_time`` with communication step ``step`` and record signals.

        ``record`` are recorded every ``output_interval`` (a whole multiple of ``step``; default:
        every step) into ``recorder`` (default: :class:`~scenarios.recording.InMemory`).
        ``parameters`` (default: the master's) are the start values of this run. A non-finite
        or huge (> ``divergence_limit``) recorded value ends the run cleanly; ``RunResult.stopped``
        then says when and why. With ``time_steps`` the wall time of each component's doStep
        calls is added up: ``RunResult.extra["doStep_s"]``.
        """
        if not (math.isfinite(step) and step > 0):
            raise MasterError(f"step must be finite and > 0, got {step!r}")
        if not (math.isfinite(stop_time) and stop_time > 0):
            raise MasterError(f"stop time must be finite and > 0, got {stop_time!r}")
        n_steps = round(stop_time / step)
        if abs(n_steps * step - stop_time) > STEP_TOLERANCE * max(1.0, stop_time):
            raise MasterError(f"stop time {stop_time} is not a multiple of the step {step}")
        recorder = recorder or InMemory()
        if output_interval is not None:
            try:
                stride = stride_of(output_interval, step)
            except ValueError as exc:
                raise MasterError(f"output interval {exc}") from None
            if stride > 1:
                recorder = Strided(recorder, stride)
        if self.jacobi_time_grid not in ("ns", "kh"):
            raise MasterError(f"jacobi_time_grid must be 'ns' or 'kh', got {self.jacobi_time_grid!r}")
        record = list(record or [])
        params = self.parameters if parameters is None else dict(parameters)
        for ref in params:
            self._check(ref, None)
        rec_refs = [self._check(r, None) for r in record]
        for comp in self.components.values():
            comp.log.clear()
        instantiated = []
        try:
            for comp in self.components.values():
                comp.fmu.instantiate(callbacks=self._callbacks, loggingOn=False)
                comp.c = comp.fmu.component
                instantiated.append(comp)
            with _ctrl_c_between_steps() as stop:
                return self._simulate(n_steps, step, record, rec_refs, divergence_limit, params, time_steps,
                                      recorder, stop)
        finally:
            for comp in instantiated:  # the libraries stay loaded for the next run
                self._raw(comp, "fmi2Terminate")
                comp.library.fmi2FreeInstance.restype = None
                comp.library.fmi2FreeInstance(ctypes.c_void_p(comp.c))
                comp.c = None

    def close(self) -> None:
        """Unload the FMUs' libraries (the master cannot run afterwards)."""
        for comp in self.components.values():
            comp.fmu.freeLibrary()
        self.components = {}

    def __enter__(self) -> Master:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _initialize(self, params: dict[str, Any], backend: FmiBackend, engine: Engine) -> None:
        by_comp: dict[str, dict[str, Any]] = defaultdict(dict)
        for ref, value in params.items():
            comp, var = _split(ref)
            by_comp[comp][var] = value
        for comp in self.components.values():
            self._call(comp, "fmi2SetupExperiment", 0, 0.0, 0.0, 0, 0.0)
            self._call(comp, "fmi2EnterInitializationMode")
            values = by_comp.get(comp.name, {})
            for batch in backend.batches(comp.name, list(values), setter=True):
                for j, name in enumerate(batch.names):  # a String (a start value only) as UTF-8 bytes
                    batch.buffer[j] = values[name].encode() if batch.kind == "String" else values[name]
                status = batch.call()
                if status > WARNING:
                    raise self._failure(comp.name, f"setting {list(batch.names)} failed with status {status}")
        try:
            engine.propagate_initial_values()  # the connected inputs, in the order of a Gauss-Seidel step
        except CallFailedError as exc:
            raise self._failure(exc.comp, exc.what) from None
        for comp in self.components.values():
            if self._raw(comp, "fmi2ExitInitializationMode") > WARNING:
                raise self._failure(comp.name, "refused its parameters at fmi2ExitInitializationMode")

    def _simulate(self, n_steps: int, step: float, record: list[str], rec_refs: list[Signal],
                  limit: float, params: dict[str, Any], time_steps: bool, recorder: Recorder,
                  stop: threading.Event) -> RunResult:
        step_times = [0.0] * len(self.components) if time_steps else None
        backend = FmiBackend(self.components, step_times)
        sched = schedule(self.wiring, self.ordering, rec_refs)
        engine = Engine(self.wiring, sched, backend, self.trace)
        self._initialize(params, backend, engine)
        # Jacobi keeps libcosim's time arithmetic (see the module docstring)
        step_ns = round(step * 1e9)
        ns_grid = (self.ordering == "jacobi" and self.jacobi_time_grid == "ns" and step_ns >= 1
                   and abs(step * 1e9 - step_ns) < 1e-3)
        times = np.empty(BLOCK)
        rows = np.empty((BLOCK, len(record)))
        keep = _Keeper(recorder, record, limit, times, rows)
        recorder.start(record)
        native = self._native(engine, backend, sched) if self.native_loop and self.trace is None else None
        self.loop_used = "python" if native is None else "native"
        extra: dict[str, Any] = {}
        try:
            if native is not None:
                stopped = self._run_native(native, keep, n_steps, step, step_ns, ns_grid, step_times, stop)
            else:
                stopped = self._run_python(engine, keep, n_steps, step, step_ns, ns_grid, stop)
        except MasterError as exc:  # an FMU refused: the run ends here, with what it recorded
            stopped = str(exc)
        except KeyboardInterrupt:  # what was recorded is kept (a streamed file stays whole)
            keep.flush()
            recorder.finish("interrupted", extra)
            raise
        stopped = keep.flush() or stopped
        if time_steps:
            extra["doStep_s"] = dict(zip(self.components, step_times, strict=True))
        return recorder.finish(stopped, extra)

    def _run_python(self, engine: Engine, keep: _Keeper, n_steps: int, step: float, step_ns: int,
                    ns_grid: bool, stop: threading.Event) -> str | None:
        def time_of(k: int) -> float:
            return (k * step_ns) / 1e9 if ns_grid else k * step

        pending: list[tuple] = []  # rows of the block, converted by numpy at once: cheaper than by row
        record = engine.record
        try:
            for _k, t in engine.steps(n_steps, time_of, None if ns_grid else step):
                if stop.is_set():
                    raise KeyboardInterrupt
                keep.times[keep.row] = t
                pending.append(record())
                keep.row += 1
                if keep.row == BLOCK:
                    keep.rows[:] = pending
                    pending.clear()
                    stopped = keep.flush()
                    if stopped:
                        return stopped
        except CallFailedError as exc:
            raise self._failure(exc.comp, exc.what) from None
        finally:
            if pending:
                keep.rows[:len(pending)] = pending
        return None

    # ------------------------------------------------------------------ native loop
    def _native(self, engine: Engine, backend: FmiBackend, sched: Schedule) -> tuple | None:
        """The compiled loop and its programs for this engine, or None (no gcc, or an op it lacks)."""
        f = native_loop.loop(self._extract_dir)
        if f is None:
            return None
        programs = [native_loop.program(parts) for parts in (engine.evaluate_parts, engine.transfer_parts)]
        if None in programs:
            return None
        steps = native_loop.step_program(backend.native_steps())
        return f, programs[0], programs[1], steps, native_loop.record_program(engine.record_cells)

    def _run_native(self, native: tuple, keep: _Keeper, n_steps: int, step: float, step_ns: int,
                    ns_grid: bool, step_times: list[float] | None, stop: threading.Event) -> str | None:
        """The loop in C, paused for each full block of rows (and every ``native_loop.MAX_STEPS`` steps,
        for a Ctrl-C); ``step_times`` gets the doStep times."""
        f, ev, tr, st, rec = native
        k, after, row, bad = ctypes.c_int64(0), ctypes.c_int(0), ctypes.c_int64(0), ctypes.c_int64(-1)
        step_s = None if step_times is None else (ctypes.c_double * max(1, st.n))()
        try:
            while True:
                row.value = keep.row
                code = f(ev.ops, ev.n, tr.ops, tr.n, st.ops, st.n, rec, len(keep.names), keep.times.ctypes.data,
                         keep.rows.ctypes.data, ctypes.byref(k), ctypes.byref(after), n_steps, step, step_ns,
                         int(ns_grid), ctypes.byref(row), BLOCK, native_loop.MAX_STEPS, step_s, ctypes.byref(bad))
                keep.row = row.value
                if stop.is_set():
                    raise KeyboardInterrupt
                if code == 4:  # a pause between steps, for a Ctrl-C
                    continue
                if code:
                    comp, what = (ev, tr, st)[code - 1].failures[bad.value]
                    if code == 3:
                        t = (k.value * step_ns) / 1e9 if ns_grid else k.value * step
                        what = f"doStep failed at t = {t:.3f} s"
                    return str(self._failure(comp, what))
                if keep.row == BLOCK:
                    stopped = keep.flush()
                    if stopped:
                        return stopped
                if k.value > n_steps:
                    return None
        finally:
            if step_s is not None:
                step_times[:] = step_s[:st.n]


class _Keeper:
    """The block of rows being recorded: checked for divergence, then handed to the recorder."""

    def __init__(self, recorder: Recorder, names: list[str], limit: float, times: np.ndarray,
                 rows: np.ndarray) -> None:
        self.recorder, self.names, self.limit, self.times, self.rows = recorder, names, limit, times, rows
        self.row = 0  # rows filled

    def flush(self) -> str | None:
        """Hand the rows filled to the recorder, up to the first that diverged; why the run must stop, or None."""
        n, self.row = self.row, 0
        if n == 0:
            return None
        chunk = self.rows[:n]
        bad = ~(np.isfinite(chunk) & (np.abs(chunk) <= self.limit))
        if not bad.any():
            self.recorder.add(self.times[:n], chunk)
            return None
        first = int(np.argmax(bad.any(axis=1)))
        self.recorder.add(self.times[:first + 1], self.rows[:first + 1])
        names = [self.names[i] for i in np.nonzero(bad[first])[0]]
        return (f"diverged at t = {self.times[first]:.3f} s: {', '.join(names)} non-finite or beyond "
                f"{self.limit:g}")
