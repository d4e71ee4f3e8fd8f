"""Several FMUs' Python slaves as one FMU: the engine, in-process, inside a DriveSlave.

:class:`CompositeSlave` holds the slaves of its members (the project's FMU classes) and steps
them with :class:`~fmu_common.cosim.engine.Engine` over :class:`InProcess`, the backend that
calls the slaves' own FMI methods in this process: the same calls, in the same order, with the
same values as the master's Gauss-Seidel run of the same wiring (no FMI crossing between them).

What a host sees:

* every parameter of every member, named ``member.parameter`` (its unit, description and
  rule; the member checks it, and logs a refusal under ``instance.member``);
* the composite's own inputs, each feeding one or more members' inputs (a pseudo-member
  ``host`` in the wiring, which holds them);
* the members' signals listed as outputs, named ``member.variable``, with their real input
  dependencies (through the members' feedthrough);
* the whole state (every member's, the engine's values between the calls, the internal time)
  for fmi2GetFMUstate and its serialization.

Time: an internal fixed step ``h`` (a parameter); a host steps the composite by any whole
multiple of it (its clock is t0 + k·h: a step ending within 1e-6·h of a grid point goes to that
point, so the ulps a host's added-up time drifts by do not matter). Within ``doStep(t, H)``: the
values of the current time are evaluated (unless a read of an output has done it already since
the inputs were set), then for each internal step
the members' inputs are set, every member steps, and the values of the next time are evaluated
(the last one when an output is read or at the next doStep, after the host set its inputs).
A member that refuses a call inside a step, or in the evaluation a read of the outputs makes,
stops the composite there: that doStep (or read) answers fmi2Error, no member steps on a
half-evaluated loop, and the instance must be reset (or a saved state set) to go on.
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from pythonfmu import Boolean, Integer, Real, String

from .. import rules
from ..slave import STATUS_WORD_VR, STEPPING, DriveSlave, Enumeration
from .engine import Batch, CallFailedError, Engine
from .schedule import Signal, Wiring, schedule

#: The pythonfmu variable class each setter takes (an Enumeration is an Integer).
_VARIABLE_TYPES = {"real": Real, "integer": Integer, "boolean": Boolean}

#: The pseudo-member that holds the composite's own inputs (its "outputs" feed the members).
HOST = "host"
_KIND_OF = {Real: "Real", Integer: "Integer", Boolean: "Boolean"}


class InProcess:
    """The engine's calls on the members in this process.

    A read calls the members' getters, as their ``get_real`` would; a set stores finite values
    as their ``set_real`` would (an input is settable while initializing and stepping, and
    needs only to be finite), and drops their per-instant caches; a value it would refuse goes
    through the member's own setter, which logs the refusal. A doStep is the member's
    :meth:`~fmu_common.slave.DriveSlave.advance` (the composite checked the step for all).
    A call's status is what the member recorded in its status word, the composite's (the members
    write fmi2Error into it with their log line). Each batch also
    says how to do its call inline, for the engine's generated code.
    """

    def __init__(self, members: Mapping[str, DriveSlave], host: Mapping[str, Any]) -> None:
        self.members, self.host = members, host

    def batches(self, comp: str, names: Sequence[str], setter: bool) -> list[Batch]:
        if comp == HOST:
            return [self._host_read(list(names))]
        slave = self.members[comp]
        by_name = {v.name: v for v in slave.vars.values()}
        groups: dict[str, list[str]] = {}
        for n in names:
            groups.setdefault(_KIND_OF[type(by_name[n])], []).append(n)
        if setter:
            return [self._set(slave, kind, group, [by_name[n].value_reference for n in group])
                    for kind, group in groups.items()]
        return [self._get(kind, group, [by_name[n].getter for n in group]) for kind, group in groups.items()]

    def _host_read(self, names: list[str]) -> Batch:
        """The composite's own inputs, from its attributes."""
        values, buffer = self.host, [0.0] * len(names)

        def read() -> int:
            buffer[:] = [values[n] for n in names]
            return 0

        def inline(p: str, _: list[str] | None) -> tuple[list[str], dict[str, Any], bool]:
            return [f"{p}buf[{j}] = {p}values[{n!r}]" for j, n in enumerate(names)], {f"{p}values": values}, False

        return Batch("Real", tuple(names), buffer, read, f"read {names}", inline=inline)

    @staticmethod
    def _get(kind: str, names: list[str], getters: list[Callable[[], Any]]) -> Batch:
        buffer = [0.0] * len(names)

        def read() -> int:
            buffer[:] = [g() for g in getters]
            return 0

        def inline(p: str, _: list[str] | None) -> tuple[list[str], dict[str, Any], bool]:
            return ([f"{p}buf[{j}] = {p}g{j}()" for j in range(len(names))],
                    {f"{p}g{j}": g for j, g in enumerate(getters)}, False)

        return Batch(kind, tuple(names), buffer, read, f"get{kind} {names}", inline=inline)

    def _set(self, slave: DriveSlave, kind: str, names: list[str], vrs: list[int]) -> Batch:
        state, now = slave.__dict__, slave._now
        checked = getattr(slave, f"set_{kind.lower()}")
        buffer = [0.0] * len(names)

        def write() -> int:
            for j, name in enumerate(names):
                value = buffer[j]
                if kind == "Real" and value - value != 0.0:  # not finite: the member refuses it, with its log line
                    checked(vrs, buffer)
                    return slave._status_word[0]
                state[name] = value
            now.clear()
            return 0

        def inline(p: str, values: list[str] | None) -> tuple[list[str], dict[str, Any], bool]:
            # the values as locals when they come from their cells (write() takes them from the buffer)
            first = [f"{p}v{j} = {v}" for j, v in enumerate(values)] if values else []
            refs = [f"{p}v{j}" for j in range(len(names))] if values else [f"{p}buf[{j}]" for j in range(len(names))]
            stores = [f"{p}state[{n!r}] = {r}" for n, r in zip(names, refs, strict=True)] + [f"{p}now.clear()"]
            used = {f"{p}state": state, f"{p}now": now}
            if kind != "Real":
                return first + stores, used, False
            # All finite when their sum is (an overflow of the sum takes write(), which sets them all).
            fill = [f"    {p}buf[{j}] = {r}" for j, r in enumerate(refs)] if values else []
            return [*first, f"x = {' + '.join(refs)}", "if x - x == 0.0:", *("    " + line for line in stores),
                    "else:", *fill, f"    status = {p}call()"], used, True

        return Batch(kind, tuple(names), buffer, write, f"set{kind} {names}", inline=inline)

    def stepper(self, comp: str) -> Callable[[float, float], int] | None:
        if comp == HOST:
            return None
        member = self.members[comp]  # its status word is the composite's
        advance = member.advance
        return lambda t, h: member._status_word[0] if advance(t, h) else max(member._status_word[0], 3)


def _dependencies(wiring: Wiring, output: Signal, initial: Mapping[str, Mapping[str, frozenset[str]]]) -> set[str]:
    """The composite's inputs that ``output`` reads within one evaluation (through the members' feedthrough)."""
    source = wiring.source
    found, stack, seen = set(), [output], set()
    while stack:
        comp, var = stack.pop()
        if (comp, var) in seen:
            continue
        seen.add((comp, var))
        if comp == HOST:
            found.add(var)
            continue
        for inp in initial[comp].get(var, ()):
            if (comp, inp) in source:
                stack.append(source[(comp, inp)])
    return found


class CompositeSlave(DriveSlave):
    """A DriveSlave whose model is other DriveSlaves, wired and stepped in-process.

    Subclasses set :attr:`members` (name -> the member's class), :attr:`connections`,
    :attr:`inputs` (the composite's input -> the members' inputs it feeds; unit and description
    are the first one's), :attr:`outputs` (the members' signals shown), :attr:`start_values` (of
    members' parameters) and :attr:`step_size` (the default internal step), before ``__init__``.
    """

    members: Mapping[str, type[DriveSlave]] = {}
    connections: Sequence[tuple[str, str]] = ()
    inputs: Mapping[str, Sequence[str]] = {}
    outputs: Sequence[str] = ()
    start_values: Mapping[str, Any] = {}
    step_size: float = 1e-3
    step_is_atomic = False  # a member may refuse after others stepped (the module docstring)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._fmi_members: dict[str, DriveSlave] = {}
        for name, cls in self.members.items():
            member = cls(instance_name=f"{self.instance_name}.{name}", resources=self.resources)
            member.name_prefix = f"{name}."
            member.log_queue = self.log_queue  # their messages reach the host through this FMU's queue
            member._status_word = self._status_word
            self._fmi_members[name] = member
        self.enumerations = tuple(e for m in self._fmi_members.values() for e in m.enumerations)
        self._fmi_forward: dict[str, tuple[DriveSlave, int]] = {}  # the composite's name -> (member, its vr)
        self.add("h", self.step_size, causality="parameter", unit="s", rule=rules.POSITIVE,
                 description="Internal communication step of the members; a host steps by whole multiples [s]")
        for name, member in self._fmi_members.items():
            for var in member.vars.values():
                if var.causality.name == "parameter":
                    self._forward(name, member, var)
        for name, targets in self.inputs.items():
            comp, var = _split(targets[0])
            member = self._fmi_members[comp]
            source = next(v for v in member.vars.values() if v.name == var)
            feeds = ", ".join(targets)
            self.add(name, getattr(member, var), causality="input", unit=member._meta[var].unit,
                     description=f"{source.description}; into {feeds}")
        wiring_inputs = [((HOST, name), _split(dst)) for name, targets in self.inputs.items() for dst in targets]
        feed = {name: {o: frozenset(info.depends_on or ()) for o, info in m._meta.items()
                       if info.depends_on is not None} for name, m in self._fmi_members.items()}
        initial = {name: {o: frozenset(info.initial_depends_on or ()) for o, info in m._meta.items()
                          if info.initial_depends_on is not None} for name, m in self._fmi_members.items()}
        feed[HOST] = initial[HOST] = {name: frozenset() for name in self.inputs}
        self._fmi_wiring = Wiring((HOST, *self._fmi_members), feed,
                                  tuple((_split(s), _split(d)) for s, d in self.connections) + tuple(wiring_inputs))
        self._fmi_schedule = schedule(self._fmi_wiring, "gauss-seidel")
        engine = self._fmi_engine = Engine(self._fmi_wiring, self._fmi_schedule,
                                           InProcess(self._fmi_members, self.__dict__))
        # An output is read when a host asks, after the evaluation of the current time (which sets every
        # connected input; a host that reads none costs none of their getters): a signal the evaluation
        # read is its cell, the master's recorded value; any other, the member's getter then.
        for ref in self.outputs:
            comp, var = _split(ref)
            member = self._fmi_members[comp]
            source = next(v for v in member.vars.values() if v.name == var)
            info = member._meta[var]
            cell = engine.cells.get((comp, var))
            self.add(ref, causality="output", kind=type(source), unit=info.unit,
                     description=f"{member.__class__.__name__} {source.description}",
                     depends_on=sorted(_dependencies(self._fmi_wiring, (comp, var), feed)),
                     initial_depends_on=sorted(_dependencies(self._fmi_wiring, (comp, var), initial)),
                     getter=source.getter if cell is None else functools.partial(operator.getitem, *cell))
        shown = set(self.outputs)
        self._fmi_outputs = frozenset(vr for vr, v in self.vars.items() if v.name in shown)
        self._k = 0  # internal steps done
        self._evaluated = False  # the cells hold the values of the current time and inputs

    def _forward(self, name: str, member: DriveSlave, var: Any) -> None:
        """Declare the member's parameter ``var`` as ``name.var`` of this FMU, set and read through the member."""
        info = member._meta[var.name]
        ref = f"{name}.{var.name}"
        kind = type(var)
        enum = next((e for e in member.enumerations if e.name == info.enumeration), None)
        start = self.start_values.get(ref, var.getter())
        if ref in self.start_values:
            setattr(member, var.name, start)
        self.add(ref, causality="parameter", variability=var.variability.name, kind=kind, unit=info.unit,
                 enumeration=enum.name if isinstance(enum, Enumeration) else None,
                 rule=None if enum else info.rule, description=var.description,
                 getter=lambda m=member, n=var.name: getattr(m, n))
        self.__dict__.pop(ref, None)  # the value lives in the member
        self._fmi_forward[ref] = (member, var.value_reference)

    # ------------------------------------------------------------------ the composite's values
    # The reads evaluate the current time first when they ask for an output (the boundary's guard
    # of DriveSlave turns what escapes into fmi2Error, as for any entry point).
    def get_real(self, vrs: list[int]) -> list[float]:
        self._evaluate_for(vrs)
        return super().get_real(vrs)

    def get_integer(self, vrs: list[int]) -> list[int]:
        self._evaluate_for(vrs)
        return super().get_integer(vrs)

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        self._evaluate_for(vrs)
        return super().get_boolean(vrs)

    def _evaluate_for(self, vrs: list[int]) -> None:
        if not self._evaluated and not self._fmi_outputs.isdisjoint(vrs):
            self._evaluate()

    def _evaluate(self) -> None:
        # for a read of the outputs: a member that refuses a value stops the loop, as inside a step
        try:
            self._fmi_engine.evaluate()
        except CallFailedError as exc:
            self.error(self._stopped(exc, f"at t = {self.time:.9g} s"))
        self._evaluated = True

    def _stopped(self, exc: CallFailedError, where: str) -> str:
        """Stop the loop after a member's refusal: the instance goes on only after a reset or a saved state."""
        self.fmi_mode = "failed"
        self.failed_reason = f"{exc.comp} refused {exc.what}"
        return (f"{self.failed_reason}; the closed loop stopped {where}: reset the instance or set a saved state "
                "to go on")

    def _route(self, kind: str, vrs: list[int], values: list[Any]) -> None:
        """Set the members' parameters through them; the composite's own values (inputs, h) here.

        A value of the wrong type is this FMU's to refuse, under its name ``member.parameter``.
        """
        own_vrs, own_values = [], []
        for vr, value in zip(vrs, values, strict=True):
            var = self.vars.get(vr)
            fits = var is not None and isinstance(var, _VARIABLE_TYPES[kind])
            target = self._fmi_forward.get(var.name) if fits else None
            if target is None:
                own_vrs.append(vr)
                own_values.append(value)
            else:
                member, member_vr = target
                getattr(member, f"set_{kind}")([member_vr], [value])
        if own_vrs:
            getattr(super(), f"set_{kind}")(own_vrs, own_values)
        self._evaluated = False

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        try:
            self._route("real", vrs, values)
        except BaseException as exc:  # noqa: BLE001
            self._escaped("set_real", exc, None)

    set_real._never_raises = True  # type: ignore[attr-defined]

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        try:
            self._route("integer", vrs, values)
        except BaseException as exc:  # noqa: BLE001
            self._escaped("set_integer", exc, None)

    set_integer._never_raises = True  # type: ignore[attr-defined]

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        try:
            self._route("boolean", vrs, values)
        except BaseException as exc:  # noqa: BLE001
            self._escaped("set_boolean", exc, None)

    set_boolean._never_raises = True  # type: ignore[attr-defined]

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        if len(vrs) == 1 and vrs[0] == STATUS_WORD_VR:  # the members share the binary's word
            super().set_string(vrs, values)
            for member in self._fmi_members.values():
                member._status_word = self._status_word
            return
        # A member's String parameter (ref.profile) is set in the member, which checks it; any other
        # value reference is this FMU's (a wrong type is refused here, under the name member.parameter).
        own_vrs, own_values = [], []
        for vr, value in zip(vrs, values, strict=True):
            var = self.vars.get(vr)
            target = self._fmi_forward.get(var.name) if isinstance(var, String) else None
            if target is None:
                own_vrs.append(vr)
                own_values.append(value)
            else:
                member, member_vr = target
                member.set_string([member_vr], [value])
        if own_vrs:
            super().set_string(own_vrs, own_values)
        self._evaluated = False

    def _rule_problems(self) -> list[str]:
        # The members check their own parameters at their exitInitializationMode; here only the
        # composite's own values (h, the inputs).
        limits = {v.name: self._meta[v.name].rule for v in self.vars.values()
                  if v.causality.name != "output" and v.name not in self._fmi_forward
                  and isinstance(v, (Real, Integer))}
        return rules.problems(self, limits)

    # ------------------------------------------------------------------ modes
    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        super().setup_experiment(start_time, stop_time, tolerance)
        for member in self._fmi_members.values():
            member.setup_experiment(start_time, stop_time, tolerance)

    def enter_initialization_mode(self) -> None:
        super().enter_initialization_mode()
        for member in self._fmi_members.values():
            member.enter_initialization_mode()

    def initialize(self) -> None:
        # The members' connected inputs, then each member's own check and initialization.
        self._fmi_engine.propagate_initial_values()
        for name, member in self._fmi_members.items():
            member.exit_initialization_mode()
            if member.fmi_mode != STEPPING:
                raise ValueError(f"{name} stayed in initialization mode ({member.failed_reason})")
        self._start_time = self.time
        self._k = 0
        self._evaluated = False

    def terminate(self) -> None:
        super().terminate()
        for member in self._fmi_members.values():
            member.terminate()

    def step(self, t: float, h: float) -> None:
        # The internal clock is t0 + k·h_int: the step goes to the grid point nearest t + h (a host
        # that adds up its time ends a run with a step of 1e-13 s: no internal step then).
        grid = self.h
        target = round((t + h - self._start_time) / grid)
        if abs(self._start_time + target * grid - (t + h)) > 1e-6 * grid or target < self._k:
            raise ValueError(f"the step ends at t + h = {t + h!r} s, not on the grid of the internal step "
                             f"h = {grid!r} s (a host steps by whole multiples of it)")
        if target == self._k:  # a step that ends where this one is: nothing to do
            return
        engine = self._fmi_engine
        try:
            if not self._evaluated:
                engine.evaluate()
            while self._k < target:
                engine.transfer()
                engine.do_steps(self._start_time + self._k * grid, grid)
                self._k += 1
                if self._k < target:
                    engine.evaluate()
        except CallFailedError as exc:
            raise ValueError(self._stopped(exc, f"inside the step, at t = {self._start_time + self._k * grid:.9g} "
                                                "s")) from None
        self._evaluated = False

    # ------------------------------------------------------------------ state
    def _get_fmu_state(self) -> dict[str, Any]:
        try:
            return {"fmi_mode": self.fmi_mode, "time": self.time, "k": self._k, "evaluated": self._evaluated,
                    "start_time": self.__dict__.get("_start_time", 0.0), "h": self.h,
                    "inputs": {name: self.__dict__[name] for name in self.inputs},
                    "members": {name: m._get_fmu_state() for name, m in self._fmi_members.items()},
                    "engine": self._fmi_engine.state()}
        except Exception as exc:  # noqa: BLE001
            self.error(f"getFMUstate failed: {type(exc).__name__}: {exc}")
            return {}

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        if not isinstance(state, dict) or "members" not in state:
            self.error("setFMUstate: not a state of this FMU (state unchanged)")
            return
        for name, member in self._fmi_members.items():
            member._set_fmu_state(state["members"][name])
        self._fmi_engine.set_state(state["engine"])
        self.fmi_mode, self.time, self._k, self._evaluated = state["fmi_mode"], state["time"], state["k"], \
            state["evaluated"]
        self._start_time, self.h = state["start_time"], state["h"]
        self.__dict__.update(state["inputs"])
        self.clear_caches()


def _split(ref: str) -> Signal:
    comp, var = ref.split(".", 1)
    return comp, var
