"""Property-based checks of one FMU's FMI setters and getters, generated from its modelDescription.

    python -m tests.fmu_fuzz fmus/DrivePlant.fmu [--examples N]

Run by ``tests/test_fmu_properties.py`` in a child process per FMU (a crash there is a failed
test, not a dead test run). For every settable variable of the modelDescription and every
mode (instantiated, initialization, stepping, terminated):

* where it may be set: NaN, ±inf, values below ``min`` / above ``max``, an enumeration value
  outside its items, and every wrong-type setter are refused with fmi2Error, a log line that
  names the variable, and the state unchanged (every output and the serialized FMU state);
  random values inside the declared range are accepted, or refused only by a constraint
  between parameters that names the variable; values just above the start value are
  accepted;
* where it may not be set (an output; a fixed parameter while stepping; anything after
  fmi2Terminate): refused the same way;
* after a valid value and a successful step, every Real output reads finite (or its read is
  an fmi2Error): nothing is silently non-finite;
* every getter with a wrong-type or an unknown value reference answers fmi2Error (never
  fmi2Fatal), and a doStep that does not continue the last step is refused.

It prints one JSON line: the number of checks per kind and the failures.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from fmpy.fmi1 import FMICallException
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fmu_util import Instance

MODES = ("instantiated", "initialization", "stepping", "terminated")
SETTERS = ("Real", "Integer", "Boolean", "String")
UNKNOWN_VR = 1_000_000
H = 1e-3


def _kind(var) -> str:
    return "Integer" if var.type == "Enumeration" else var.type


def settable_in(var) -> tuple[str, ...]:
    """The modes in which FMI 2.0 lets a host set ``var``."""
    if var.causality == "output":
        return ()
    if var.causality == "input" or var.variability == "tunable":
        return ("instantiated", "initialization", "stepping")
    return ("instantiated", "initialization")


class Fuzzer:
    """One FMU: instances in each mode, the checks, and their tally."""

    def __init__(self, path: Path, examples: int) -> None:
        self.path = path
        self.examples = examples
        self.counts: dict[str, int] = {}
        self.failures: list[str] = []
        probe = Instance(path, "probe")
        self.md = probe.md
        probe.fmu.freeInstance()
        self.vars = list(self.md.modelVariables)
        self.items = {t.name: {int(i.value) for i in t.items} for t in self.md.typeDefinitions}
        self.outputs = [v for v in self.vars if v.causality == "output"]
        self.instances: dict[str, Instance] = {}
        self.t = 0.0

    # ------------------------------------------------------------------ instances
    def instance(self, mode: str) -> Instance:
        if mode not in self.instances:
            inst = Instance(self.path, f"fuzz_{mode}", logging_on=False)
            if mode != "instantiated":
                inst.fmu.setupExperiment(startTime=0.0)
                inst.fmu.enterInitializationMode()
            if mode in ("stepping", "terminated"):
                inst.fmu.exitInitializationMode()
                for k in range(3):
                    inst.fmu.doStep(k * H, H)
            if mode == "terminated":
                inst.fmu.terminate()
            self.instances[mode] = inst
        return self.instances[mode]

    def close(self) -> None:
        for inst in self.instances.values():
            inst.fmu.freeInstance()

    # ------------------------------------------------------------------ FMI helpers
    def call(self, f, *args) -> int:
        try:
            f(*args)
        except FMICallException as exc:
            return exc.status
        return 0

    def set(self, inst: Instance, kind: str, vr: int, value) -> int:
        fmu = inst.fmu
        f = {"Real": fmu.setReal, "Integer": fmu.setInteger, "Boolean": fmu.setBoolean, "String": fmu.setString}[kind]
        return self.call(f, [vr], [value])

    def get(self, inst: Instance, kind: str, vr: int) -> tuple[int, list]:
        fmu = inst.fmu
        f = {"Real": fmu.getReal, "Integer": fmu.getInteger, "Boolean": fmu.getBoolean, "String": fmu.getString}[kind]
        try:
            return 0, f([vr])
        except FMICallException as exc:
            return exc.status, []

    def snapshot(self, inst: Instance) -> tuple:
        fmu = inst.fmu
        values = []
        for v in self.outputs:  # repr: a NaN output equals itself
            values.append(repr(self.get(inst, _kind(v), v.valueReference)))
        state = fmu.getFMUstate()
        blob = bytes(fmu.serializeFMUstate(state))
        fmu.freeFMUstate(state)
        return tuple(values), blob

    # ------------------------------------------------------------------ checks
    def check(self, kind: str, ok: bool, message: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if not ok:
            self.failures.append(f"{self.md.modelName}: {message}")

    def refused(self, inst: Instance, mode: str, var, setter: str, value, why: str) -> None:
        before, n = self.snapshot(inst), len(inst.log)
        status = self.set(inst, setter, var.valueReference, value)
        lines = [m for s, m in inst.log[n:] if s >= 3]
        self.check("refused", status == 3, f"set{setter} {var.name} = {value!r} ({why}) in {mode}: status {status}")
        self.check("named", any(var.name in m for m in lines),
                   f"set{setter} {var.name} = {value!r} ({why}) in {mode}: no log line names it: {lines}")
        self.check("unchanged", self.snapshot(inst) == before,
                   f"set{setter} {var.name} = {value!r} ({why}) in {mode}: the state changed")

    def accepted(self, inst: Instance, mode: str, var, value, constraint_ok: bool) -> None:
        fmu = inst.fmu
        saved = fmu.getFMUstate()
        before, n = self.snapshot(inst), len(inst.log)
        status = self.set(inst, _kind(var), var.valueReference, value)
        lines = [m for s, m in inst.log[n:] if s >= 3]
        if status == 3 and constraint_ok:  # a constraint between parameters, which must say so
            self.check("constraint", any(var.name in m and "would not hold" in m for m in lines),
                       f"{var.name} = {value!r} in {mode} refused without naming a constraint: {lines}")
            self.check("unchanged", self.snapshot(inst) == before,
                       f"{var.name} = {value!r} in {mode}: refused but the state changed")
        else:
            self.check("accepted", status == 0, f"valid {var.name} = {value!r} in {mode}: status {status} {lines}")
            got = self.get(inst, _kind(var), var.valueReference)[1]
            self.check("stored", status != 0 or got == [value], f"{var.name} = {value!r} in {mode} reads {got}")
            if status == 0 and mode == "stepping":
                before_step = self.snapshot(inst)
                step = self.call(fmu.doStep, self.clock(inst), H)
                self.check("step", step in (0, 3), f"doStep after {var.name} = {value!r}: status {step}")
                if step == 3:
                    self.check("unchanged", self.snapshot(inst) == before_step,
                               f"a failed doStep after {var.name} = {value!r} changed the state")
                else:  # nothing silently non-finite: an output is finite, or its read is an error
                    for out in self.outputs:
                        if out.type == "Real":
                            got, got_values = self.get(inst, "Real", out.valueReference)
                            self.check("finite", got == 3 or all(map(math.isfinite, got_values)),
                                       f"after {var.name} = {value!r} and a step, {out.name} = {got_values}")
        fmu.setFMUstate(saved)
        fmu.freeFMUstate(saved)

    def clock(self, inst: Instance) -> float:
        """The time the instance's next step must start at (3 steps were done when it was opened)."""
        return 3 * H

    # ------------------------------------------------------------------ per variable
    def variable(self, var) -> None:
        kind = _kind(var)
        modes = settable_in(var)
        for mode in MODES:
            inst = self.instance(mode)
            if mode not in modes:
                value = {"Real": 1.0, "Integer": 1, "Boolean": True, "String": "x"}[kind]
                self.refused(inst, mode, var, kind, value, "not settable in this mode")
                continue
            for other in SETTERS:
                if other != kind:
                    value = {"Real": 1.0, "Integer": 1, "Boolean": True, "String": "x"}[other]
                    self.refused(inst, mode, var, other, value, f"wrong type {other}")
            if kind == "Real":
                self.real(inst, mode, var)
            elif var.type == "Enumeration":
                items = self.items[var.declaredType.name]
                for value in sorted(items):
                    self.accepted(inst, mode, var, value, constraint_ok=True)
                for value in (min(items) - 1, max(items) + 1, -(2**31), 2**31 - 1):
                    self.refused(inst, mode, var, "Integer", value, "not an item")
            elif kind == "Integer":
                lo = int(var.min) if var.min is not None else None
                hi = int(var.max) if var.max is not None else None
                first, last = lo if lo is not None else -2, hi if hi is not None else 2
                if last - first <= 16:  # every value
                    for value in range(first, last + 1):
                        self.accepted(inst, mode, var, value, constraint_ok=True)
                else:  # the ends, and values drawn in between
                    for value in (first, first + 1, last - 1, last):
                        self.accepted(inst, mode, var, value, constraint_ok=True)
                    options = dict(max_examples=self.examples, deadline=None, database=None, derandomize=True,
                                   suppress_health_check=list(HealthCheck))
                    self.run(given(st.integers(min_value=first, max_value=last))(settings(**options)(
                        self._acceptor(inst, mode, var))))
                if lo is not None:
                    self.refused(inst, mode, var, "Integer", lo - 1, "below min")
                if hi is not None:
                    self.refused(inst, mode, var, "Integer", hi + 1, "above max")
            elif kind == "Boolean":
                for value in (True, False):
                    self.accepted(inst, mode, var, value, constraint_ok=False)

    def _acceptor(self, inst: Instance, mode: str, var):
        """A one-argument check that ``var = v`` is accepted (for hypothesis, which needs no defaults)."""
        return lambda v: self.accepted(inst, mode, var, v, constraint_ok=True)

    def real(self, inst: Instance, mode: str, var) -> None:
        lo = float(var.min) if var.min is not None else None
        hi = float(var.max) if var.max is not None else None
        for value in (math.nan, math.inf, -math.inf):
            self.refused(inst, mode, var, "Real", value, "not finite")
        options = dict(max_examples=self.examples, deadline=None, database=None, derandomize=True,
                       suppress_health_check=list(HealthCheck))
        if lo is not None:
            self.run(given(st.floats(max_value=lo, exclude_max=True, allow_nan=False, allow_infinity=False))(
                settings(**options)(lambda v: self.refused(inst, mode, var, "Real", v, "below min"))))
        if hi is not None:
            self.run(given(st.floats(min_value=hi, exclude_min=True, allow_nan=False, allow_infinity=False))(
                settings(**options)(lambda v: self.refused(inst, mode, var, "Real", v, "above max"))))
        inside = st.floats(min_value=lo, max_value=hi, exclude_min=lo is not None, exclude_max=hi is not None,
                           allow_nan=False, allow_infinity=False)
        self.run(given(inside)(settings(**options)(lambda v: self.accepted(inst, mode, var, v, constraint_ok=True))))
        # just above the start value (inside the range): valid whatever the other parameters are
        start = float(var.start) if var.start is not None else 0.0
        for frac in (1e-3, 1e-2):
            value = start + frac * max(abs(start), 1e-3)
            if (hi is None or value < hi) and (lo is None or value > lo):
                self.accepted(inst, mode, var, value, constraint_ok=False)

    def run(self, test) -> None:
        # the checks tally failures themselves; hypothesis only draws the values
        try:
            test()
        except Exception as exc:  # noqa: BLE001
            self.failures.append(f"{self.md.modelName}: hypothesis run raised {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ getters and steps
    def getters(self) -> None:
        for mode in MODES:
            inst = self.instance(mode)
            for var in self.vars:
                for other in SETTERS:
                    if other == _kind(var):
                        continue
                    n = len(inst.log)
                    status, _ = self.get(inst, other, var.valueReference)
                    self.check("getter", status == 3, f"get{other} of {var.name} in {mode}: status {status}")
                    self.check("named", any(var.name in m for s, m in inst.log[n:] if s >= 3),
                               f"get{other} of {var.name} in {mode}: no log line names it")
            for kind in SETTERS:
                status, _ = self.get(inst, kind, UNKNOWN_VR)
                self.check("getter", status == 3, f"get{kind} of an unknown value reference in {mode}: {status}")
                status = self.set(inst, kind, UNKNOWN_VR, {"Real": 1.0, "Integer": 1, "Boolean": True,
                                                           "String": "x"}[kind])
                self.check("refused", status == 3, f"set{kind} of an unknown value reference in {mode}: {status}")
        inst = self.instance("stepping")
        before = self.snapshot(inst)
        status = self.call(inst.fmu.doStep, self.clock(inst) + 5.0, H)
        self.check("step", status == 3, f"doStep that skips 5 s: status {status}")
        self.check("unchanged", self.snapshot(inst) == before, "a refused doStep changed the state")
        saved = inst.fmu.getFMUstate()
        status = self.call(inst.fmu.doStep, self.clock(inst), H)
        self.check("step", status == 0, f"the instance is usable after the errors: doStep status {status}")
        inst.fmu.setFMUstate(saved)
        inst.fmu.freeFMUstate(saved)

    def all(self) -> dict:
        for var in self.vars:
            self.variable(var)
        self.getters()
        self.close()
        return {"fmu": self.md.modelName, "counts": self.counts, "failures": self.failures}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fmu", type=Path)
    parser.add_argument("--examples", type=int, default=12, help="hypothesis examples per variable, mode and kind")
    args = parser.parse_args(argv)
    report = Fuzzer(args.fmu, args.examples).all()
    print(json.dumps(report))
    return 1 if report["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
