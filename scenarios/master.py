"""A small fixed-step co-simulation master over FMI 2.0 Co-Simulation FMUs (loaded with FMPy).

Per communication step ``[t_k, t_k + h]``:

* **Gauss-Seidel** (default): the outputs are evaluated in an order derived from the
  FMUs' declared dependencies. An input is set just before an output of its FMU that
  depends on it is read; inputs no output reads directly (``dependencies=""``) are set
  after all outputs at t_k are known. All inputs then hold over the step and every FMU
  does ``doStep(t_k, h)``. For the drive loop: plant outputs at t_k, then the
  controllers, then the switch, then the plant input.
* **Jacobi** (libcosim's fixed-step algorithm, reproduced bit for bit): all outputs at t_k
  are read first, with the inputs the FMUs still hold from the previous step; the recorded
  signals are read then too; then all connected inputs are set from those outputs and every
  FMU does ``doStep(t_k, h)``. So a direct-feedthrough output recorded at t_k (``switch.u``,
  ``pid.u``) was computed from the inputs of t_{k-1}, as an engine that reads each FMU's
  outputs right after its step sees it. At t = 0 the inputs are the initialization's: the
  connected inputs are propagated in initialization mode (in dependency order, the same fixed
  point libcosim reaches with its N Jacobi iterations there), then ``exitInitializationMode``,
  then the outputs read at t = 0 are recorded and set before the first step. Time is
  libcosim's too: integer nanoseconds, ``t_k = k * h_ns / 1e9`` and ``doStep(t_k, t_{k+1} -
  t_k)`` (a step size that varies by an ulp), when h is a whole number of nanoseconds;
  Gauss-Seidel uses ``t_k = k * h`` and ``doStep(t_k, h)``, and so does Jacobi with
  ``Master.jacobi_time_grid = "kh"`` (the fmu-manipulation-toolbox container's time).
* **delays** (either ordering): a connection into an input listed in ``delays`` delivers the
  value its source had N steps earlier (N extra steps of transport delay, as a rig's
  computation delay or a slower host adds; the first N steps get the initialization value).

Speed: the per-step work is a precompiled list of FMI calls with prebuilt argument arrays
(one get and one set per FMU, type and evaluation level; recorded signals ride on those gets
where their values are final), values copied between arrays, and the recording written into
a preallocated array. The list runs in C (:mod:`scenarios.native_loop`, ``master_loop.c``,
about a quarter of a step less), else as generated straight-line Python through ctypes (no
gcc, a delayed Boolean connection): the same calls with the same values, bit for bit. A
cycle through direct feedthrough is an algebraic loop and is refused. Errors carry the FMU's
own log lines.
"""

from __future__ import annotations

import ctypes
import gc
import hashlib
import math
import shutil
import signal
import tempfile
import threading
import time
from collections import defaultdict, deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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

from . import native_loop
from .paths import EXTRACT_DIR, FMU_DIR
from .results import RunResult

# FMI type of a variable -> ctypes element type and the suffix of fmi2Get*/fmi2Set*
_CTYPES = {"Real": (fmi2Real, "Real"), "Integer": (fmi2Integer, "Integer"), "Enumeration": (fmi2Integer, "Integer"),
           "Boolean": (fmi2Boolean, "Boolean")}
_WARNING = 1  # fmi2Warning: worse than this is a failure
_LOG_LINES = 8  # FMU log lines kept per component for the error messages


class MasterError(RuntimeError):
    """A wiring, parameter or FMU error, with a message for the user."""


@dataclass
class Component:
    """One FMU instance in the master."""

    name: str
    path: Path
    fmu: FMU2Slave
    variables: dict[str, Any]  # name -> fmpy ModelVariable
    feedthrough: dict[str, set[str]]  # output -> inputs it reads directly
    log: deque  # the FMU's last log lines (status, text)
    c: Any = None  # the fmi2Component while instantiated
    raw: Any = None  # the FMU's library as a ctypes.PyDLL, for the per-step calls (Master._raw)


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


#: Set by a Ctrl-C during a run's steps (:func:`_ctrl_c_between_steps`); the loops raise it.
_INTERRUPTED = [False]


@contextmanager
def _ctrl_c_between_steps() -> Iterator[None]:
    """A Ctrl-C (SIGINT) during the steps becomes a KeyboardInterrupt between two steps.

    Python raises it in whatever code runs, which is mostly an FMU's: the FMU (which may let no
    exception reach pythonfmu's binary) would answer fmi2Error and the run would end as an FMU
    failure. Here the first SIGINT only sets a flag that the loops check between steps (the
    compiled loop returns every ``native_loop.MAX_STEPS`` steps); a second one is Python's
    again. Only in the main thread, and only while SIGINT has Python's default handler.
    """
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield
        return

    def request(_signum: int, _frame: Any) -> None:
        _INTERRUPTED[0] = True
        signal.signal(signal.SIGINT, signal.default_int_handler)

    _INTERRUPTED[0] = False
    signal.signal(signal.SIGINT, request)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        _INTERRUPTED[0] = False


def _split(ref: str) -> tuple[str, str]:
    if "." not in ref:
        raise MasterError(f"'{ref}' is not of the form component.variable")
    comp, var = ref.split(".", 1)
    return comp, var


class Master:
    """Fixed-step master over named FMU instances; a master can run many times (the FMUs stay loaded).

    Parameters
    ----------
    components : dict
        Instance name -> model identifier (``fmus/<id>.fmu``).
    connections : sequence of (str, str)
        ``("plant.omega2", "abc.omega2")``: source output -> destination input.
    parameters : dict
        ``"plant.delta" -> value``: start values set before initialization.
    ordering : str
        ``"gauss-seidel"`` or ``"jacobi"``.
    fmu_dir : Path
        Where the FMUs are.
    extract_dir : Path, optional
        Where they are unzipped (default ``fmus/.extracted``); a sweep's worker uses its own.
    delays : dict, optional
        ``"plant.u_a" -> N``: N >= 0 extra steps of delay on the connection into that input.

    Attributes
    ----------
    jacobi_time_grid : str
        Time arithmetic of the Jacobi ordering: ``"ns"`` (default) libcosim's integer
        nanoseconds, ``"kh"`` ``t_k = k * h`` with a constant ``h`` (what an
        fmu-manipulation-toolbox container does). Gauss-Seidel always uses ``"kh"``.
    """

    jacobi_time_grid: str = "ns"
    #: Run the steps in the compiled loop of :mod:`scenarios.native_loop` when gcc is there (the
    #: same calls and values as the generated Python step, bit for bit); False: the Python step.
    native_loop: bool = True

    def __init__(self, components: dict[str, str], connections: list[tuple[str, str]],
                 parameters: dict[str, Any] | None = None, ordering: str = "gauss-seidel",
                 fmu_dir: Path = FMU_DIR, delays: dict[str, int] | None = None,
                 extract_dir: Path = EXTRACT_DIR) -> None:
        if ordering not in ("gauss-seidel", "jacobi"):
            raise MasterError(f"unknown ordering '{ordering}' (gauss-seidel or jacobi)")
        self.ordering = ordering
        self.components: dict[str, Component] = {}
        self._callbacks = self._make_callbacks()
        for name, model in components.items():
            path = Path(fmu_dir) / f"{model}.fmu"
            if not path.exists():
                raise MasterError(f"{path} not found: run `python -m scenarios build`")
            md = read_model_description(str(path))
            variables = {v.name: v for v in md.modelVariables}
            feed = {u.variable.name: {d.name for d in (u.dependencies or [])} for u in md.outputs}
            for u in md.outputs:
                if u.dependencies is None:  # undeclared: direct feedthrough from every input
                    feed[u.variable.name] = {v.name for v in md.modelVariables if v.causality == "input"}
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=extracted(path, extract_dir),
                            modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
            self.components[name] = Component(name, path, fmu, variables, feed, deque(maxlen=_LOG_LINES))
        self._by_instance = {name.encode(): comp for name, comp in self.components.items()}
        self.connections = [(self._check(src, "output"), self._check(dst, "input")) for src, dst in connections]
        seen = defaultdict(list)
        for src, dst in self.connections:
            seen[dst].append(src)
        for dst, srcs in seen.items():
            if len(srcs) > 1:
                raise MasterError(f"input {dst[0]}.{dst[1]} is connected more than once: {srcs}")
        self.parameters = dict(parameters or {})
        for ref in self.parameters:
            self._check(ref, None)
        self.delays: dict[tuple[str, str], int] = {}
        for ref, n in (delays or {}).items():
            dst = self._check(ref, "input")
            if dst not in seen:
                raise MasterError(f"delay on {ref}, which is not connected")
            if int(n) != n or n < 0:
                raise MasterError(f"delay of {ref} must be a whole number of steps >= 0, got {n!r}")
            self.delays[dst] = int(n)
        self._source = {dst: src for src, dst in self.connections}
        self._plan = self._evaluation_plan()
        self._extract_dir = Path(extract_dir)
        #: Which loop the last run stepped in: "native" or "python".
        self.loop_used = ""

    # ------------------------------------------------------------------ wiring
    def _check(self, ref: str, causality: str | None) -> tuple[str, str]:
        comp, var = _split(ref)
        if comp not in self.components:
            raise MasterError(f"unknown component '{comp}' in '{ref}' (have {', '.join(self.components)})")
        variables = self.components[comp].variables
        if var not in variables:
            raise MasterError(f"{self.components[comp].path.name} has no variable '{var}'")
        if causality and variables[var].causality != causality:
            raise MasterError(f"'{ref}' is a {variables[var].causality}, not an {causality}")
        return comp, var

    def _evaluation_plan(self) -> list[tuple[str, list[str], list[str]]]:
        """Levels of (component, inputs to set, outputs to read), from the declared dependencies."""
        source = self._source
        needed = {src for src, _ in self.connections}
        level: dict[tuple[str, str], int] = {}
        visiting: set[tuple[str, str]] = set()

        def out_level(node: tuple[str, str]) -> int:
            if node in level:
                return level[node]
            if node in visiting:
                raise MasterError(f"algebraic loop through {node[0]}.{node[1]}")
            visiting.add(node)
            comp, var = node
            deps = [source[(comp, i)] for i in self.components[comp].feedthrough.get(var, ()) if (comp, i) in source]
            level[node] = 1 + max((out_level(d) for d in deps), default=-1)
            visiting.discard(node)
            return level[node]

        plan: dict[int, dict[str, tuple[list, list]]] = defaultdict(lambda: defaultdict(lambda: ([], [])))
        for node in sorted(needed):
            plan[out_level(node)][node[0]][1].append(node[1])
        # an input goes with the first read of an output of its FMU that depends on it
        late = []
        for comp, var in sorted(source):
            readers = [level[(comp, o)] for o, ins in self.components[comp].feedthrough.items()
                       if var in ins and (comp, o) in level]
            if readers:
                plan[min(readers)][comp][0].append(var)
            else:
                late.append((comp, var))
        steps = [(comp, sets, gets) for lv in sorted(plan) for comp, (sets, gets) in plan[lv].items()]
        by_comp = defaultdict(list)
        for comp, var in late:
            by_comp[comp].append(var)
        steps += [(comp, vars_, []) for comp, vars_ in by_comp.items()]
        return steps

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

    def _failure(self, comp: Component, what: str) -> MasterError:
        lines = [text for status, text in comp.log if status >= 2]
        detail = (": " + " | ".join(lines[-3:])) if lines else ""
        return MasterError(f"{comp.name} ({comp.path.name}): {what}{detail}")

    # ------------------------------------------------------------------ calls
    def _function(self, comp: Component, name: str, argtypes: list) -> Callable[..., int]:
        f = getattr(comp.fmu.dll, name)
        f.argtypes, f.restype = argtypes, ctypes.c_int
        return f

    def _raw(self, comp: Component, name: str) -> Callable[..., int]:
        """``name`` of the FMU's library for the per-step calls: no argument conversion, GIL held.

        Without ``argtypes`` ctypes converts nothing (about 0.4 µs per call less), so the callers
        pass ctypes objects of the exact C types (``c_void_p``, arrays, ``c_size_t``). Through a
        ``PyDLL`` the GIL is not released around the call: the FMUs are Python FMUs, which take
        it again at once (pythonfmu's PyGILState_Ensure), and the master runs in one thread.
        """
        if comp.raw is None:
            comp.raw = ctypes.PyDLL(comp.fmu.dll._name, handle=comp.fmu.dll._handle)
        f = getattr(comp.raw, name)
        f.restype = ctypes.c_int
        return f

    def _batch(self, comp: Component, names: list[str], setter: bool) -> list[tuple]:
        """Per variable type: (function, vrs array, count, value array, positions in ``names``)."""
        groups: dict[str, list[int]] = defaultdict(list)
        for k, n in enumerate(names):
            groups[_CTYPES[comp.variables[n].type][1]].append(k)
        batches = []
        for suffix, idx in groups.items():
            ctype = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}[suffix]
            pointer = ctypes.POINTER(ctype)
            f = self._function(comp, f"fmi2{'Set' if setter else 'Get'}{suffix}",
                               [fmi2Component, ctypes.POINTER(fmi2ValueReference), ctypes.c_size_t, pointer])
            vrs = (fmi2ValueReference * len(idx))(*[comp.variables[names[k]].valueReference for k in idx])
            batches.append((f, vrs, len(idx), (ctype * len(idx))(), idx, suffix))
        return batches

    def _call(self, comp: Component, what: str, status: int) -> None:
        if status > _WARNING:
            raise self._failure(comp, f"{what} failed with status {status}")

    # ------------------------------------------------------------------ run
    def run(self, stop_time: float, step: float = 1e-3, record: list[str] | None = None,
            output_interval: float | None = None, divergence_limit: float = 1e6,
            parameters: dict[str, Any] | None = None, time_steps: bool = False) -> RunResult:
        """Simulate from 0 to ``stop_time`` with communication step ``step`` and record signals.

        ``parameters`` (default: the master's) are the start values of this run. A
        non-finite or huge (> ``divergence_limit``) recorded value ends the run cleanly;
        ``RunResult.stopped`` then says when and why. With ``time_steps`` the wall time of
        each component's doStep calls is added up: ``RunResult.extra["doStep_s"]``.
        """
        if not (math.isfinite(step) and step > 0):
            raise MasterError(f"step must be finite and > 0, got {step!r}")
        if not (math.isfinite(stop_time) and stop_time > 0):
            raise MasterError(f"stop time must be finite and > 0, got {stop_time!r}")
        n_steps = round(stop_time / step)
        if abs(n_steps * step - stop_time) > 1e-9 * max(1.0, stop_time):
            raise MasterError(f"stop time {stop_time} is not a multiple of the step {step}")
        stride = 1 if output_interval is None else max(1, round(output_interval / step))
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
            with _ctrl_c_between_steps():
                return self._simulate(n_steps, step, stride, record, rec_refs, divergence_limit, params, time_steps)
        finally:
            for comp in instantiated:  # the libraries stay loaded for the next run
                self._function(comp, "fmi2Terminate", [fmi2Component])(comp.c)
                free = comp.fmu.dll.fmi2FreeInstance
                free.argtypes, free.restype = [fmi2Component], None
                free(comp.c)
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

    def _initialize(self, params: dict[str, Any], propagate: Callable[[], None]) -> None:
        by_comp: dict[str, tuple[list, list]] = defaultdict(lambda: ([], []))
        for ref, value in params.items():
            comp, var = _split(ref)
            by_comp[comp][0].append(var)
            by_comp[comp][1].append(value)
        for comp in self.components.values():
            setup = self._function(comp, "fmi2SetupExperiment",
                                   [fmi2Component, ctypes.c_int, ctypes.c_double, ctypes.c_double, ctypes.c_int,
                                    ctypes.c_double])
            self._call(comp, "fmi2SetupExperiment", setup(comp.c, 0, 0.0, 0.0, 0, 0.0))
            enter = self._function(comp, "fmi2EnterInitializationMode", [fmi2Component])
            self._call(comp, "fmi2EnterInitializationMode", enter(comp.c))
            if comp.name in by_comp:
                names, vals = by_comp[comp.name]
                for f, vrs, n, buf, idx, _suffix in self._batch(comp, names, True):
                    for j, k in enumerate(idx):
                        buf[j] = vals[k]
                    self._call(comp, f"setting {[names[k] for k in idx]}", f(comp.c, vrs, n, buf))
        propagate()  # initial values of the connected inputs, in the order of a Gauss-Seidel step
        for comp in self.components.values():
            leave = self._function(comp, "fmi2ExitInitializationMode", [fmi2Component])
            status = leave(comp.c)
            if status > _WARNING:
                raise self._failure(comp, "refused its parameters at fmi2ExitInitializationMode")

    def _simulate(self, n_steps, step, stride, record, rec_refs, limit, params, time_steps) -> RunResult:
        comps = self.components
        jacobi = self.ordering == "jacobi"
        # Values: each read lands in a ctypes array; a set copies from there (a delayed one
        # through a ring of the last N + 1 values). An op is ("get" | "set", comp, batches).
        cell: dict[tuple[str, str], tuple[Any, int]] = {}  # (comp, var) -> (array, index) of its last read
        rings: dict[tuple[str, str], deque] = {}

        def getter(comp: Component, names: list[str]) -> tuple:
            batches = self._batch(comp, names, False)
            for _f, _vrs, _n, buf, idx, _s in batches:
                for j, k in enumerate(idx):
                    cell[(comp.name, names[k])] = (buf, j)
            return ("get", comp, [(f, vrs, n, buf, f"fmi2Get{s} {[names[k] for k in idx]}", [], None)
                                  for f, vrs, n, buf, idx, s in batches])

        def setter(comp: Component, names: list[str]) -> tuple:
            parts = []
            for f, vrs, n, buf, idx, s in self._batch(comp, names, True):
                copies = []
                for j, k in enumerate(idx):
                    dst = (comp.name, names[k])
                    src_buf, src_i = cell[self._source[dst]]
                    ring = None
                    if self.delays.get(dst, 0):  # one ring per input: the initialization's ops (Jacobi) share it
                        ring = rings.setdefault(dst, deque(maxlen=self.delays[dst] + 1))
                    copies.append((j, src_buf, src_i, ring))
                # A Boolean or Integer input (enable, active) rarely changes: it is set only when
                # its value does, the last value sent kept in ``sent`` (None: never sent).
                sent = [None] if s != "Real" and not any(c[3] for c in copies) else None
                parts.append((f, vrs, n, buf, f"fmi2Set{s} {[names[k] for k in idx]}", copies, sent))
            return ("set", comp, parts)

        # Recorded signals ride on the plan's reads where their value there is final for t_k.
        late_inputs = {comp: set(sets) for comp, sets, gets in self._plan if not gets}
        set_after: dict[tuple[str, int], set[str]] = {}
        last_read: dict[str, int] = {}
        for i, (comp, _sets, gets) in enumerate(self._plan):
            if gets:
                last_read[comp] = i
        for i, (comp, _sets, _gets) in enumerate(self._plan):
            later = {s for c, sets, _ in self._plan[i + 1:] if c == comp for s in sets}
            set_after[(comp, i)] = later | late_inputs.get(comp, set())
        extra_now: dict[int, list[str]] = defaultdict(list)  # plan index -> recorded outputs read with it
        extra_end: dict[str, list[str]] = defaultdict(list)  # comp -> recorded, read after the plan
        connected_reads = {(c, v) for c, _s, gets in self._plan for v in gets}
        for comp, var in dict.fromkeys(rec_refs):
            if (comp, var) in connected_reads:
                continue
            i = last_read.get(comp)
            deps = comps[comp].feedthrough.get(var)
            if not jacobi and i is not None and deps is not None and not deps & set_after[(comp, i)]:
                extra_now[i].append(var)
            else:
                extra_end[comp].append(var)

        if jacobi:  # every read at once, the recorded signals with them; then every set
            names_by_comp: dict[str, list[str]] = defaultdict(list)
            for comp, _sets, gets in self._plan:
                names_by_comp[comp] += gets
            for comp, names in extra_end.items():
                names_by_comp[comp] += names
            evaluate = [getter(comps[c], names) for c, names in names_by_comp.items() if names]
            transfer = [setter(comps[c], sets) for c, sets, _ in self._plan if sets]
        else:
            evaluate, transfer = [], []
            for i, (comp, sets, gets) in enumerate(self._plan):
                if sets:
                    evaluate.append(setter(comps[comp], sets))
                names = gets + extra_now.get(i, [])
                if names:
                    evaluate.append(getter(comps[comp], names))
            evaluate += [getter(comps[comp], names) for comp, names in extra_end.items()]
        sources = [cell[r] for r in rec_refs]  # where each recorded value is read, every step
        # Gauss-Seidel's initialization order for the connected inputs, also under Jacobi
        init = self._compile(evaluate if not jacobi else self._init_ops(getter, setter))
        self._initialize(params, init)
        # Rings start full of the initialization value.
        for dst, ring in rings.items():
            src_buf, src_i = cell[self._source[dst]]
            ring.clear()
            ring.extend([src_buf[src_i]] * (ring.maxlen - 1))
        native = self._native(evaluate, transfer, sources) if self.native_loop else None
        self.loop_used = "python" if native is None else "native"
        step_times = [0.0] * len(comps)
        if native is None:  # the generated Python step
            evaluate_now, transfer_now = self._compile(evaluate), self._compile(transfer)
            do_steps = self._compile_steps(step_times if time_steps else None)
            read_record = self._compile_record(sources)

        n_rows = n_steps // stride + 1 + (1 if n_steps % stride else 0)
        rows = np.empty((n_rows, len(record)))
        times = np.empty(n_rows)
        if self.jacobi_time_grid not in ("ns", "kh"):
            raise MasterError(f"jacobi_time_grid must be 'ns' or 'kh', got {self.jacobi_time_grid!r}")
        # Jacobi keeps libcosim's time arithmetic: integer nanoseconds, t_k = k * h_ns / 1e9 and a
        # doStep size of t_{k+1} - t_k (which varies by an ulp), when h is a whole number of ns.
        step_ns = round(step * 1e9)
        ns_grid = (jacobi and self.jacobi_time_grid == "ns" and step_ns >= 1 and abs(step * 1e9 - step_ns) < 1e-3)
        stopped = None
        row = 0
        check_every = 256  # rows checked for divergence at once
        # No cyclic garbage collection during the steps: they make no reference cycles (what the
        # instantiation leaves is collected after), and the collector's passes over the heap of
        # Python, numpy and fmpy cost about 7 % of a step. Restored at the end of the loop.
        collecting = gc.isenabled()
        gc.disable()
        pending: list[tuple] = []  # recorded rows not yet in ``rows``
        try:
            if native is not None:
                stopped, row = self._run_native(native, times, rows, n_steps, stride, step, step_ns, ns_grid,
                                                check_every, record, limit, step_times if time_steps else None)
            else:
                for k in range(n_steps + 1):
                    if _INTERRUPTED[0]:
                        raise KeyboardInterrupt
                    t = (k * step_ns) / 1e9 if ns_grid else k * step
                    evaluate_now()
                    if k % stride == 0 or k == n_steps:
                        times[row] = t
                        pending.append(read_record())
                        row += 1
                        if row % check_every == 0:
                            rows[row - check_every:row] = pending  # converted by numpy at once: cheaper than by row
                            pending.clear()
                            stopped, row = self._diverged(times, rows, row, check_every, record, limit)
                            if stopped:
                                break
                    if k == n_steps:
                        break
                    transfer_now()
                    do_steps(t, ((k + 1) * step_ns) / 1e9 - t if ns_grid else step)
        except MasterError as exc:  # an FMU refused: the run ends here, with what it recorded
            stopped = str(exc)
        finally:
            if collecting:
                gc.enable()
        if pending:
            rows[row - len(pending):row] = pending
        diverged, row = self._diverged(times, rows, row, row % check_every or check_every, record, limit)
        extra = {"doStep_s": dict(zip(comps, step_times, strict=True))} if time_steps else {}
        return RunResult(times[:row].copy(), {r: rows[:row, i].copy() for i, r in enumerate(record)},
                         diverged or stopped, extra)

    # ------------------------------------------------------------------ native loop
    def _native(self, evaluate: list[tuple], transfer: list[tuple], sources: list[tuple[Any, int]]) -> tuple | None:
        """The compiled loop and its programs for these ops, or None (no gcc, or an op it lacks)."""
        f = native_loop.loop(self._extract_dir)
        if f is None:
            return None

        def handle(comp: Component) -> int:
            return ctypes.c_void_p(comp.c).value

        programs = [native_loop.program(ops, self._raw, handle) for ops in (evaluate, transfer)]
        if None in programs:
            return None
        steps = native_loop.step_program(list(self.components.values()), self._raw, handle)
        return f, programs[0], programs[1], steps, native_loop.record_program(sources)

    def _run_native(self, native: tuple, times: np.ndarray, rows: np.ndarray, n_steps: int, stride: int,
                    step: float, step_ns: int, ns_grid: bool, check_every: int, record: list[str],
                    limit: float, step_times: list[float] | None) -> tuple[str | None, int]:
        """The loop of :meth:`_simulate` in C, paused every ``check_every`` rows for the divergence check
        (and every ``native_loop.MAX_STEPS`` steps, for a Ctrl-C); ``step_times`` gets the doStep times."""
        f, ev, tr, st, rec = native
        k, after, row, bad = ctypes.c_int64(0), ctypes.c_int(0), ctypes.c_int64(0), ctypes.c_int64(-1)
        step_s = None if step_times is None else (ctypes.c_double * max(1, st.n))()
        try:
            while True:
                code = f(ev.ops, ev.n, tr.ops, tr.n, st.ops, st.n, rec, len(record), times.ctypes.data,
                         rows.ctypes.data, ctypes.byref(k), ctypes.byref(after), n_steps, stride, step, step_ns,
                         int(ns_grid), ctypes.byref(row), check_every, native_loop.MAX_STEPS, step_s,
                         ctypes.byref(bad))
                if _INTERRUPTED[0]:
                    raise KeyboardInterrupt
                if code == 4:  # a pause between steps, for a Ctrl-C
                    continue
                if code:
                    comp, what = (ev, tr, st)[code - 1].failures[bad.value]
                    if code == 3:
                        t = (k.value * step_ns) / 1e9 if ns_grid else k.value * step
                        what = f"doStep failed at t = {t:.3f} s"
                    return str(self._failure(comp, what)), row.value
                if k.value > n_steps:
                    return None, row.value
                stopped, at = self._diverged(times, rows, row.value, check_every, record, limit)
                if stopped:
                    return stopped, at
        finally:
            if step_s is not None:
                step_times[:] = step_s[:st.n]

    # ------------------------------------------------------------------ compiled steps
    # The per-step work is generated as straight-line Python (as namedtuple does): no loops,
    # no tuple unpacking, each ctypes array and function a local name.
    def _compile(self, ops: list[tuple]) -> Callable[[], None]:
        names: dict[int, str] = {}
        env: dict[str, Any] = {"fail": self._failure, "W": _WARNING}

        def name(obj: Any, prefix: str) -> str:
            if id(obj) not in names:
                names[id(obj)] = f"{prefix}{len(names)}"
                env[names[id(obj)]] = obj
            return names[id(obj)]

        # The calls go through Master._raw: every argument a ctypes object of its C type.
        handles = {comp.name: ctypes.c_void_p(comp.c) for _kind, comp, _parts in ops}
        raw: dict[tuple[str, str], Callable[..., int]] = {}
        lines = []
        for _kind, comp, parts in ops:
            c, k = name(handles[comp.name], "c"), name(comp, "comp")
            for f, vrs, n, buf, what, copies, sent in parts:
                b = name(buf, "b")
                key = (comp.name, f.__name__)
                if key not in raw:
                    raw[key] = self._raw(comp, f.__name__)
                count = name(ctypes.c_size_t(n), "n")
                call = (f"if {name(raw[key], 'f')}({c}, {name(vrs, 'v')}, {count}, {b}) > W: "
                        f"raise fail({k}, {what!r})")
                if sent is not None:  # only when a value changed
                    values = ", ".join(f"{name(src_buf, 'b')}[{src_i}]" for _j, src_buf, src_i, _r in copies)
                    last = name(sent, "s")
                    lines.append(f"    new = ({values},)")
                    lines.append(f"    if new != {last}[0]:")
                    lines += [f"        {b}[{j}] = new[{m}]" for m, (j, _sb, _si, _r) in enumerate(copies)]
                    lines.append(f"        {call}")
                    lines.append(f"        {last}[0] = new")
                    continue
                for j, src_buf, src_i, ring in copies:
                    src = name(src_buf, "b")
                    if ring is None:
                        lines.append(f"    {b}[{j}] = {src}[{src_i}]")
                    else:
                        r = name(ring, "r")
                        lines.append(f"    {r}.append({src}[{src_i}]); {b}[{j}] = {r}[0]")
                lines.append(f"    {call}")
        return self._function_of(env, lines or ["    pass"], "")

    def _compile_steps(self, totals: list[float] | None) -> Callable[[float, float], None]:
        env: dict[str, Any] = {"fail": self._failure, "W": _WARNING, "clock": time.perf_counter, "acc": totals}
        lines = []
        for i, comp in enumerate(self.components.values()):
            env[f"d{i}"] = f = self._raw(comp, "fmi2DoStep")
            f.argtypes = [fmi2Component, ctypes.c_double, ctypes.c_double, ctypes.c_int]  # floats need them
            env[f"c{i}"], env[f"comp{i}"] = comp.c, comp
            call = f"d{i}(c{i}, t, h, 1)"
            if totals is not None:  # timed: how long each component's steps take
                lines.append(f"    s = clock(); status = {call}; acc[{i}] += clock() - s")
                call = "status"
            lines.append(f"    if {call} > W: raise fail(comp{i}, f'doStep failed at t = {{t:.3f}} s')")
        return self._function_of(env, lines, "t, h")

    def _compile_record(self, sources: list[tuple[Any, int]]) -> Callable[[], tuple]:
        env: dict[str, Any] = {}
        names: dict[int, str] = {}
        items = []
        for buf, i in sources:
            names.setdefault(id(buf), f"b{len(names)}")
            env[names[id(buf)]] = buf
            items.append(f"{names[id(buf)]}[{i}]")
        return self._function_of(env, [f"    return ({', '.join(items)}{',' if len(items) == 1 else ''})"], "")

    @staticmethod
    def _function_of(env: dict[str, Any], lines: list[str], args: str) -> Callable:
        source = f"def generated({args}):\n" + "\n".join(lines) + "\n"
        exec(compile(source, "<master step>", "exec"), env)  # noqa: S102 - code built above from our own names
        return env["generated"]

    def _init_ops(self, getter, setter) -> list[tuple]:
        """Under Jacobi: a Gauss-Seidel pass for the initialization, into the same value cells."""
        ops = []
        for comp, sets, gets in self._plan:
            if sets:
                ops.append(setter(self.components[comp], sets))
            if gets:
                ops.append(getter(self.components[comp], gets))
        return ops

    @staticmethod
    def _diverged(times, rows, row, window, record, limit) -> tuple[str | None, int]:
        """Find the first recorded row in the last ``window`` with a non-finite or huge value."""
        start = max(0, row - window)
        chunk = rows[start:row]
        bad = ~(np.isfinite(chunk) & (np.abs(chunk) <= limit))
        if not bad.any():
            return None, row
        first = int(np.argmax(bad.any(axis=1)))
        names = [record[i] for i in np.nonzero(bad[first])[0]]
        at = start + first
        return f"diverged at t = {times[at]:.3f} s: {', '.join(names)} non-finite or beyond {limit:g}", at + 1
