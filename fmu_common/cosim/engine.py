"""A fixed-step co-simulation engine: runs a :class:`~fmu_common.cosim.schedule.Schedule` on a backend.

The backend says how a component's values are read and set and how it steps: through the FMI
API of a loaded FMU (the master, :mod:`scenarios.master`), or by calling the Python slaves of
the FMUs in-process (:class:`InProcess`, the ClosedLoop FMU). The engine owns what is the same
for both: the values between the calls (a *cell* per read signal, a ring per delayed
connection, the last values sent of a Boolean or Integer input, which is set only when it
changes), the order of the calls, their statuses, and the time loop.

The ops of a phase (initialize, evaluate, transfer) become one generated Python function,
straight-line code over their batches (one per variable type): the copies from the sources'
cells, the call, the status check, with no frame per op between them; a batch that says how to
do its call inline (the in-process backend's) is written out there too. ``trace`` (a callable)
sees every call as it is made, as FMPy's ``fmi_call_logger`` does. The master's C loop
(:mod:`scenarios.native_loop`) runs the same batches of the FMI backend without the interpreter
between them, and is tested against this engine bit for bit.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from .schedule import Get, Op, Schedule, Signal, Wiring

WARNING = 1  # fmi2Warning: a status worse than this is a failure
Trace = Callable[[str, str, Sequence[Any], int], None]  # (component, call, values, status)


class CallFailedError(RuntimeError):
    """A component refused a call: which one, and what."""

    def __init__(self, comp: str, what: str) -> None:
        super().__init__(f"{comp}: {what}")
        self.comp, self.what = comp, what


@dataclass
class Batch:
    """The values of one get or set call of one component: all of one type.

    ``buffer`` holds the values (a ctypes array for the FMI backend, a list in-process);
    ``call()`` reads them into it (get) or sends them from it (set) and returns the status;
    ``native`` is what the C loop needs of it (the FMI backend's function and arrays);
    ``inline(prefix, values)``, the statements that do what ``call()`` does, for the engine's
    generated code: the lines, the objects they name (names beginning with ``prefix``), and
    whether they may fail (then they set ``status`` when it is not 0; they may call
    ``<prefix>call``, the call itself, on a rare path). A get fills ``<prefix>buf``; a set sends
    ``values`` (an expression per value) or, when None, what is in ``<prefix>buf``.
    """

    kind: str  # "Real", "Integer" or "Boolean" (Enumeration: Integer)
    names: tuple[str, ...]
    buffer: Any
    call: Callable[[], int]
    what: str  # "fmi2GetReal ['omega2']", for the message of a failure
    native: Any = None
    inline: Callable[[str, list[str] | None], tuple[list[str], dict[str, Any], bool]] | None = None


class Backend(Protocol):
    """How the components' values are read and set, and how they step."""

    def batches(self, comp: str, names: Sequence[str], setter: bool) -> list[Batch]: ...

    def stepper(self, comp: str) -> Callable[[float, float], int] | None: ...


@dataclass
class Copy:
    """One value a set takes from a source cell: into ``buffer[index]``, through ``ring`` where delayed."""

    index: int
    source: tuple[Any, int]  # (buffer, index) of the source's last read
    ring: deque | None


@dataclass
class Part:
    """A compiled batch: where its values come from (sets), and the last values sent (change-only sets)."""

    comp: str
    batch: Batch
    copies: list[Copy] = field(default_factory=list)
    sent: list | None = None  # [last values sent] of a Boolean/Integer set without delay; [None]: never


class Engine:
    """Runs a schedule on a backend.

    Parameters
    ----------
    wiring, schedule :
        What is connected, and the order of the calls.
    backend : Backend
        The components' calls.
    trace : callable, optional
        Called with (component, call, values, status) after every get, set and doStep.
    """

    def __init__(self, wiring: Wiring, schedule: Schedule, backend: Backend, trace: Trace | None = None) -> None:
        self.wiring, self.schedule, self.backend, self.trace = wiring, schedule, backend, trace
        self.cells: dict[Signal, tuple[Any, int]] = {}  # where each signal's last read lands
        self.rings: dict[Signal, deque] = {}
        self._parts: dict[int, list[Part]] = {}  # id(op) -> its parts (an op of two phases: the same parts)
        self.initialize_parts = self._build(schedule.initialize)
        self._initial_cells = dict(self.cells)  # the rings start with what the initialization read
        self.evaluate_parts = self._build(schedule.evaluate)
        self.transfer_parts = self._build(schedule.transfer)
        self.record_cells = [self.cells[s] for s in schedule.record]
        self.steppers = [(comp, backend.stepper(comp)) for comp in wiring.components]
        self.evaluate = self._program(self.evaluate_parts)
        self.transfer = self._program(self.transfer_parts)
        self.do_steps = self._step_program()

    # ------------------------------------------------------------------ building
    def _build(self, ops: Sequence[Op]) -> list[Part]:
        """The parts of ``ops`` in order: a read registers its cells, a set copies from the cells registered then."""
        out = []
        for op in ops:
            if id(op) not in self._parts:
                self._parts[id(op)] = self._get_parts(op) if isinstance(op, Get) else self._set_parts(op)
            out += self._parts[id(op)]
        return out

    def _get_parts(self, op: Get) -> list[Part]:
        parts = []
        for batch in self.backend.batches(op.comp, op.names, setter=False):
            for j, name in enumerate(batch.names):
                self.cells[(op.comp, name)] = (batch.buffer, j)
            parts.append(Part(op.comp, batch))
        return parts

    def _set_parts(self, op: Op) -> list[Part]:
        source = self.wiring.source
        parts = []
        for batch in self.backend.batches(op.comp, op.names, setter=True):
            copies = []
            for j, name in enumerate(batch.names):
                dst = (op.comp, name)
                ring = None
                if self.wiring.delay(dst):  # one ring per input: Jacobi's initialization shares it
                    ring = self.rings.setdefault(dst, deque(maxlen=self.wiring.delay(dst) + 1))
                copies.append(Copy(j, self.cells[source[dst]], ring))
            # A Boolean or Integer input (enable, active) rarely changes: set only when it does.
            sent = [None] if batch.kind != "Real" and not any(c.ring is not None for c in copies) else None
            parts.append(Part(op.comp, batch, copies, sent))
        return parts

    def _program(self, parts: list[Part]) -> Callable[[], None]:
        """The parts as one generated function: copies, call, status check, each part in turn."""
        names: dict[str, Any] = {"CallFailedError": CallFailedError, "WARNING": WARNING, "trace": self.trace}
        lines = ["def run():", "    pass"]
        for j, part in enumerate(parts):
            lines += ["    " + line for line in self._part_source(part, f"p{j}_", names)]
        exec(compile("\n".join(lines), "<engine program>", "exec"), names)  # noqa: S102 - our own source
        return names["run"]

    def _part_source(self, part: Part, p: str, names: dict[str, Any]) -> list[str]:
        """One part's statements (its objects named with the prefix ``p`` in ``names``)."""
        batch, copies = part.batch, part.copies
        names.update({f"{p}buf": batch.buffer, f"{p}call": batch.call, f"{p}comp": part.comp, f"{p}what": batch.what})
        for k, c in enumerate(copies):
            names[f"{p}src{k}"] = c.source[0]
            names[f"{p}ring{k}"] = c.ring
        # A set whose values come straight from their cells: an inline call takes them from there (no
        # copy into the buffer first), unless a trace is to see the buffer.
        direct = (batch.inline is not None and self.trace is None and copies and part.sent is None
                  and all(c.ring is None for c in copies))
        if batch.inline is None:
            call, can_fail = [f"status = {p}call()"], True
        else:
            values = None
            if direct:
                values = [""] * len(copies)
                for k, c in enumerate(copies):
                    values[c.index] = f"{p}src{k}[{c.source[1]}]"
            inline, used, can_fail = batch.inline(p, values)
            names.update(used)
            call = ["status = 0", *inline] if can_fail or self.trace is not None else list(inline)
        if self.trace is not None:
            call.append(f"trace({p}comp, {p}what, list({p}buf), status)")
        if can_fail:
            call.append(f"if status > WARNING: raise CallFailedError({p}comp, {p}what)")
        if direct:
            return call
        if part.sent is not None:  # a Boolean or Integer set: only when a value changed
            names[f"{p}sent"] = part.sent
            new = "".join(f"{p}src{k}[{c.source[1]}], " for k, c in enumerate(copies))
            return [f"new = ({new})", f"if new != {p}sent[0]:",
                    *(f"    {p}buf[{c.index}] = new[{k}]" for k, c in enumerate(copies)),
                    *("    " + line for line in call), f"    {p}sent[0] = new"]
        out = [f"{p}buf[{c.index}] = {p}src{k}[{c.source[1]}]" for k, c in enumerate(copies) if c.ring is None]
        for k, c in enumerate(copies):
            if c.ring is not None:
                out += [f"{p}ring{k}.append({p}src{k}[{c.source[1]}])", f"{p}buf[{c.index}] = {p}ring{k}[0]"]
        return out + call

    # ------------------------------------------------------------------ running
    def propagate_initial_values(self) -> None:
        """The connected inputs at initialization (in initialization mode), then the rings filled with them."""
        self._program(self.initialize_parts)()
        for dst, ring in self.rings.items():
            src_buf, src_i = self._initial_cells[self.wiring.source[dst]]
            ring.clear()
            ring.extend([src_buf[src_i]] * (ring.maxlen - 1))

    def record(self) -> tuple:
        """The recorded signals' values now."""
        return tuple([b[i] for b, i in self.record_cells])

    def _step_program(self) -> Callable[[float, float], None]:
        """``do_steps(t, h)``: every component's doStep(t, h), in order, as one generated function."""
        names: dict[str, Any] = {"CallFailedError": CallFailedError, "WARNING": WARNING, "trace": self.trace}
        lines = ["def do_steps(t, h):", "    pass"]
        for j, (comp, step) in enumerate(self.steppers):
            if step is None:  # a component that does not step (the composite's own inputs)
                continue
            names[f"s{j}_step"], names[f"s{j}_comp"] = step, comp
            lines.append(f"    status = s{j}_step(t, h)")
            if self.trace is not None:
                lines.append(f"    trace(s{j}_comp, 'fmi2DoStep', (t, h), status)")
            lines.append(f"    if status > WARNING: raise CallFailedError(s{j}_comp, "
                         "f'doStep failed at t = {t:.3f} s')")
        exec(compile("\n".join(lines), "<engine steps>", "exec"), names)  # noqa: S102 - our own source
        return names["do_steps"]

    def steps(self, n_steps: int, time: Callable[[int], float], step: float | None = None,
              start: int = 0) -> Iterator[tuple[int, float]]:
        """The time loop from step ``start``: yields ``(k, t_k)`` after the evaluation of t_k (record then).

        After the yield the step continues: transfer, then doStep(t_k, h) with h = ``step``, or
        t_(k+1) − t_k without one, unless k is the last. The caller may stop iterating between
        two steps.
        """
        evaluate, transfer, do_steps = self.evaluate, self.transfer, self.do_steps
        for k in range(start, n_steps + 1):
            t = time(k)
            evaluate()
            yield k, t
            if k == n_steps:
                return
            transfer()
            do_steps(t, time(k + 1) - t if step is None else step)

    # ------------------------------------------------------------------ state
    def _buffers(self) -> list[Any]:
        seen: dict[int, Any] = {}
        for parts in self._parts.values():
            for p in parts:
                seen.setdefault(id(p.batch.buffer), p.batch.buffer)
        return list(seen.values())

    def state(self) -> dict[str, Any]:
        """What the engine holds between steps: the values in its buffers, the rings, the last values sent."""
        return {"buffers": [list(b) for b in self._buffers()],
                "rings": {dst: list(r) for dst, r in self.rings.items()},
                "sent": [p.sent[0] for ps in self._parts.values() for p in ps if p.sent is not None]}

    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state` returned (of an engine built from the same schedule)."""
        for buffer, values in zip(self._buffers(), state["buffers"], strict=True):
            buffer[:] = values
        for dst, values in state["rings"].items():
            self.rings[dst].clear()
            self.rings[dst].extend(values)
        sent = iter(state["sent"])
        for ps in self._parts.values():
            for p in ps:
                if p.sent is not None:
                    p.sent[0] = next(sent)
