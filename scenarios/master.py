"""A small fixed-step co-simulation master on fmpy's ``FMU2Slave`` API.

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

Get and set calls are batched per FMU and per evaluation level; a cycle through direct
feedthrough is an algebraic loop and is refused.
"""

from __future__ import annotations

import hashlib
import math
import shutil
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference, fmi2Warning

from .paths import EXTRACT_DIR, FMU_DIR
from .results import RunResult

# FMI type -> ctypes element type and the suffix of fmi2Get*/fmi2Set*
_CTYPES = {"Real": (fmi2Real, "Real"), "Integer": (fmi2Integer, "Integer"), "Enumeration": (fmi2Integer, "Integer"),
           "Boolean": (fmi2Boolean, "Boolean")}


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


def extracted(path: Path) -> str:
    """Extraction folder of an FMU, reused while the FMU file is unchanged."""
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    target = EXTRACT_DIR / f"{path.stem}-{digest}"
    if not (target / "modelDescription.xml").exists():
        tmp = Path(extract(str(path)))
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(tmp), target)
    return str(target)


def _split(ref: str) -> tuple[str, str]:
    if "." not in ref:
        raise MasterError(f"'{ref}' is not of the form component.variable")
    comp, var = ref.split(".", 1)
    return comp, var


class Master:
    """Fixed-step master over named FMU instances.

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

    Attributes
    ----------
    jacobi_time_grid : str
        Time arithmetic of the Jacobi ordering: ``"ns"`` (default) libcosim's integer
        nanoseconds, ``"kh"`` ``t_k = k * h`` with a constant ``h`` (what an
        fmu-manipulation-toolbox container does). Gauss-Seidel always uses ``"kh"``.
    """

    jacobi_time_grid: str = "ns"

    def __init__(self, components: dict[str, str], connections: list[tuple[str, str]],
                 parameters: dict[str, Any] | None = None, ordering: str = "gauss-seidel",
                 fmu_dir: Path = FMU_DIR) -> None:
        if ordering not in ("gauss-seidel", "jacobi"):
            raise MasterError(f"unknown ordering '{ordering}' (gauss-seidel or jacobi)")
        self.ordering = ordering
        self.components: dict[str, Component] = {}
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
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=extracted(path),
                            modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
            self.components[name] = Component(name, path, fmu, variables, feed)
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
        self._source = {dst: src for src, dst in self.connections}
        self._plan = self._evaluation_plan()
        self._batch_cache: dict[tuple, list] = {}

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

    def _evaluation_plan(self) -> list[tuple[str, list[tuple[str, str]], list[str]]]:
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

    # ------------------------------------------------------------------ values
    def _batches(self, comp: Component, names: tuple[str, ...], setter: bool) -> list:
        """ctypes arrays per variable type for one fixed list of variables, built once."""
        key = (comp.name, names, setter)
        if key not in self._batch_cache:
            groups: dict[str, list[int]] = defaultdict(list)
            for k, n in enumerate(names):
                groups[comp.variables[n].type].append(k)
            batches = []
            for vtype, idx in groups.items():
                ctype, prefix = _CTYPES[vtype]
                function = comp.fmu._functions[f"fmi2{'Set' if setter else 'Get'}{prefix}"]
                vrs = (fmi2ValueReference * len(idx))(*[comp.variables[names[k]].valueReference for k in idx])
                batches.append((function, vrs, len(idx), (ctype * len(idx))(), idx, vtype))
            self._batch_cache[key] = batches
        return self._batch_cache[key]

    def _get(self, comp: Component, names: list[str]) -> list[Any]:
        out: list[Any] = [None] * len(names)
        for function, vrs, n, buffer, idx, vtype in self._batches(comp, tuple(names), False):
            status = function(comp.fmu.component, vrs, n, buffer)
            if status > fmi2Warning:
                raise MasterError(f"{comp.name}: fmi2Get{vtype} failed with status {status}")
            for k, v in zip(idx, buffer, strict=True):
                out[k] = bool(v) if vtype == "Boolean" else v
        return out

    def _set(self, comp: Component, names: list[str], values: list[Any]) -> None:
        for function, vrs, n, buffer, idx, vtype in self._batches(comp, tuple(names), True):
            for j, k in enumerate(idx):
                buffer[j] = values[k]
            status = function(comp.fmu.component, vrs, n, buffer)
            if status > fmi2Warning:
                raise MasterError(f"{comp.name}: fmi2Set{vtype} {[names[k] for k in idx]} failed with status {status}")

    # ------------------------------------------------------------------ run
    def run(self, stop_time: float, step: float = 1e-3, record: list[str] | None = None,
            output_interval: float | None = None, divergence_limit: float = 1e6) -> RunResult:
        """Simulate from 0 to ``stop_time`` with communication step ``step`` and record signals.

        A non-finite or huge (> ``divergence_limit``) recorded value ends the run cleanly;
        ``RunResult.stopped`` then says when and why.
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
        rec_refs = [self._check(r, None) for r in record]
        rec_by_comp: dict[str, list[str]] = defaultdict(list)
        for comp, var in rec_refs:
            rec_by_comp[comp].append(var)

        for comp in self.components.values():
            comp.fmu.instantiate(loggingOn=False)
        try:
            return self._simulate(n_steps, step, stride, record, rec_refs, rec_by_comp, divergence_limit)
        finally:
            for comp in self.components.values():
                try:
                    comp.fmu.terminate()
                finally:
                    comp.fmu.freeInstance()

    def _initialize(self) -> dict[tuple[str, str], Any]:
        by_comp: dict[str, tuple[list, list]] = defaultdict(lambda: ([], []))
        for ref, value in self.parameters.items():
            comp, var = _split(ref)
            by_comp[comp][0].append(var)
            by_comp[comp][1].append(value)
        for comp in self.components.values():
            comp.fmu.setupExperiment(startTime=0.0)
            comp.fmu.enterInitializationMode()
            if comp.name in by_comp:
                try:
                    self._set(comp, *by_comp[comp.name])
                except Exception as exc:
                    raise MasterError(f"{comp.name}: setting {by_comp[comp.name][0]} failed: {exc}") from exc
        values: dict[tuple[str, str], Any] = {}
        # Initial values of the connected inputs, in the same order as a step.
        self._evaluate(values)
        for comp in self.components.values():
            try:
                comp.fmu.exitInitializationMode()
            except Exception as exc:
                raise MasterError(f"{comp.name} ({comp.path.name}) refused its parameters: {exc}") from exc
        return values

    def _jacobi_read(self, values: dict[tuple[str, str], Any]) -> None:
        """Jacobi, first half: every connected output, with the inputs the FMUs hold."""
        gets: dict[str, list[str]] = defaultdict(list)
        for name, _sets, outs in self._plan:
            gets[name] += outs
        for name, outs in gets.items():
            for var, v in zip(outs, self._get(self.components[name], outs), strict=True):
                values[(name, var)] = v

    def _jacobi_write(self, values: dict[tuple[str, str], Any]) -> None:
        """Jacobi, second half: every connected input, from the outputs just read."""
        source = self._source
        for name, sets, _ in self._plan:
            if sets:
                self._set(self.components[name], sets, [values[source[(name, s)]] for s in sets])

    def _evaluate(self, values: dict[tuple[str, str], Any]) -> None:
        """Gauss-Seidel: inputs and outputs level by level, in dependency order."""
        source = self._source
        comps = self.components
        for name, sets, outs in self._plan:
            if sets:
                self._set(comps[name], sets, [values[source[(name, s)]] for s in sets])
            if outs:
                for var, v in zip(outs, self._get(comps[name], outs), strict=True):
                    values[(name, var)] = v

    def _simulate(self, n_steps, step, stride, record, rec_refs, rec_by_comp, limit) -> RunResult:
        values = self._initialize()
        times, rows = [], []
        stopped = None
        comps = list(self.components.values())
        jacobi = self.ordering == "jacobi"
        # Jacobi keeps libcosim's time arithmetic: integer nanoseconds, t_k = k * h_ns / 1e9 and a
        # doStep size of t_{k+1} - t_k (which varies by an ulp), when h is a whole number of ns
        # (jacobi_time_grid "ns"); "kh" is t_k = k * h, doStep(t_k, h), as Gauss-Seidel.
        if self.jacobi_time_grid not in ("ns", "kh"):
            raise MasterError(f"jacobi_time_grid must be 'ns' or 'kh', got {self.jacobi_time_grid!r}")
        step_ns = round(step * 1e9)
        ns_grid = (jacobi and self.jacobi_time_grid == "ns" and step_ns >= 1
                   and abs(step * 1e9 - step_ns) < 1e-3)
        for k in range(n_steps + 1):
            t = (k * step_ns) / 1e9 if ns_grid else k * step
            h = ((k + 1) * step_ns) / 1e9 - t if ns_grid else step
            # at k = 0 too: the states are only final after exitInitializationMode
            if jacobi:
                self._jacobi_read(values)  # the inputs are set after recording, as libcosim does
            else:
                self._evaluate(values)
            if k % stride == 0 or k == n_steps:
                got: dict[tuple[str, str], Any] = {}
                for name, vars_ in rec_by_comp.items():
                    for var, v in zip(vars_, self._get(self.components[name], vars_), strict=True):
                        got[(name, var)] = v
                row = [float(got[r]) for r in rec_refs]
                times.append(t)
                rows.append(row)
                bad = [record[i] for i, v in enumerate(row) if not (math.isfinite(v) and abs(v) <= limit)]
                if bad:
                    stopped = f"diverged at t = {t:.3f} s: {', '.join(bad)} non-finite or beyond {limit:g}"
                    break
            if k == n_steps:
                break
            if jacobi:
                self._jacobi_write(values)
            for comp in comps:
                try:
                    comp.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
                except Exception as exc:
                    stopped = f"{comp.name} failed at t = {t:.3f} s: {exc}"
                    break
            if stopped:
                break
        data = np.array(rows, dtype=float).reshape(len(rows), len(record))
        return RunResult(np.array(times), {r: data[:, i] for i, r in enumerate(record)}, stopped)
