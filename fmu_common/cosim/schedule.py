"""The order of a fixed-step co-simulation step: which values to read and set, FMU by FMU, from the wiring.

Per communication step [t_k, t_k + h]:

* **Gauss-Seidel**: the outputs are evaluated in an order derived from the FMUs' declared
  dependencies. An input is set just before an output of its FMU that depends on it is read;
  inputs no output reads directly (``dependencies=""``) are set after all outputs at t_k are
  known. All inputs then hold over the step and every FMU does ``doStep(t_k, h)``.
* **Jacobi** (libcosim's fixed-step algorithm, fmusim): all outputs at t_k are read
  first, with the inputs the FMUs still hold from the previous step; then all connected inputs
  are set from those outputs and every FMU does ``doStep(t_k, h)``. At t = 0 the inputs are the
  initialization's: the connected inputs are propagated once in initialization mode, in the
  Gauss-Seidel order (the fixed point libcosim reaches with its N Jacobi iterations there).
* **delays** (either ordering): a connection into an input listed in ``delays`` delivers the
  value its source had N steps earlier (the first N steps get the initialization value).

A :class:`Schedule` is what an :class:`~fmu_common.cosim.engine.Engine` runs: ``evaluate``
(the values of t_k), then the recorded signals are read, then ``transfer`` (the inputs held
over the step), then every FMU's doStep. A cycle through direct feedthrough is an algebraic
loop and is refused.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

Signal = tuple[str, str]  # (component, variable)
ORDERINGS = ("gauss-seidel", "jacobi")


class WiringError(ValueError):
    """A wiring that cannot be scheduled: an algebraic loop, an input connected twice, a bad delay."""


@dataclass(frozen=True)
class Get:
    """Read these outputs of one component (into their cells)."""

    comp: str
    names: tuple[str, ...]


@dataclass(frozen=True)
class Set:
    """Set these inputs of one component from the cells of their sources (through a ring where delayed)."""

    comp: str
    names: tuple[str, ...]


Op = Get | Set


@dataclass(frozen=True)
class Wiring:
    """Components, what each output reads directly, connections and delays.

    Attributes
    ----------
    components : tuple of str
        Instance names, in the order their doSteps run.
    feedthrough : mapping
        ``comp -> output -> inputs it reads directly`` (the modelDescription's dependencies).
    connections : sequence of (Signal, Signal)
        ``(source output, destination input)``.
    delays : mapping
        ``destination input -> N`` extra steps of delay (N >= 1; 0 is no delay).
    """

    components: tuple[str, ...]
    feedthrough: Mapping[str, Mapping[str, frozenset[str]]]
    connections: tuple[tuple[Signal, Signal], ...]
    delays: Mapping[Signal, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        seen: dict[Signal, list[Signal]] = defaultdict(list)
        for src, dst in self.connections:
            seen[dst].append(src)
        for dst, srcs in seen.items():
            if len(srcs) > 1:
                raise WiringError(f"input {dst[0]}.{dst[1]} is connected more than once: {srcs}")
        for dst, n in self.delays.items():
            if dst not in seen:
                raise WiringError(f"delay on {dst[0]}.{dst[1]}, which is not connected")
            if int(n) != n or n < 0:
                raise WiringError(f"delay of {dst[0]}.{dst[1]} must be a whole number of steps >= 0, got {n!r}")

    @property
    def source(self) -> dict[Signal, Signal]:
        """destination input -> its source output."""
        return {dst: src for src, dst in self.connections}

    def delay(self, dst: Signal) -> int:
        return int(self.delays.get(dst, 0))


@dataclass(frozen=True)
class Schedule:
    """The ops of a step, and where each recorded signal is read (the op that reads it)."""

    ordering: str
    initialize: tuple[Op, ...]  # the connected inputs at initialization (Gauss-Seidel order)
    evaluate: tuple[Op, ...]  # the values of t_k
    transfer: tuple[Op, ...]  # the inputs held over [t_k, t_k + h]
    record: tuple[Signal, ...]


def evaluation_plan(wiring: Wiring) -> list[tuple[str, list[str], list[str]]]:
    """Levels of (component, inputs to set, outputs to read), from the declared dependencies."""
    source = wiring.source
    needed = {src for src, _ in wiring.connections}
    level: dict[Signal, int] = {}
    visiting: set[Signal] = set()

    def out_level(node: Signal) -> int:
        if node in level:
            return level[node]
        if node in visiting:
            raise WiringError(f"algebraic loop through {node[0]}.{node[1]}")
        visiting.add(node)
        comp, var = node
        deps = [source[(comp, i)] for i in wiring.feedthrough[comp].get(var, ()) if (comp, i) in source]
        level[node] = 1 + max((out_level(d) for d in deps), default=-1)
        visiting.discard(node)
        return level[node]

    plan: dict[int, dict[str, tuple[list, list]]] = defaultdict(lambda: defaultdict(lambda: ([], [])))
    for node in sorted(needed):
        plan[out_level(node)][node[0]][1].append(node[1])
    # an input goes with the first read of an output of its FMU that depends on it
    late = []
    for comp, var in sorted(source):
        readers = [level[(comp, o)] for o, ins in wiring.feedthrough[comp].items() if var in ins and (comp, o) in level]
        if readers:
            plan[min(readers)][comp][0].append(var)
        else:
            late.append((comp, var))
    steps = [(comp, sets, gets) for lv in sorted(plan) for comp, (sets, gets) in plan[lv].items()]
    by_comp: dict[str, list[str]] = defaultdict(list)
    for comp, var in late:
        by_comp[comp].append(var)
    steps += [(comp, vars_, []) for comp, vars_ in by_comp.items()]
    return steps


def schedule(wiring: Wiring, ordering: str = "gauss-seidel", record: Sequence[Signal] = ()) -> Schedule:
    """The :class:`Schedule` of ``wiring`` under ``ordering``, reading the ``record`` signals each step.

    Recorded signals ride on the plan's reads where their value there is final for t_k (no
    input of their FMU that they read is set later in the step); the others are read after the
    plan, and under Jacobi every read happens at once, recorded signals with the connected ones.
    """
    if ordering not in ORDERINGS:
        raise WiringError(f"unknown ordering '{ordering}' ({' or '.join(ORDERINGS)})")
    plan = evaluation_plan(wiring)
    late_inputs = {comp: set(sets) for comp, sets, gets in plan if not gets}
    last_read: dict[str, int] = {comp: i for i, (comp, _s, gets) in enumerate(plan) if gets}
    set_after = {(comp, i): {s for c, sets, _ in plan[i + 1:] if c == comp for s in sets} | late_inputs.get(comp, set())
                 for i, (comp, _s, _g) in enumerate(plan)}
    extra_now: dict[int, list[str]] = defaultdict(list)  # plan index -> recorded outputs read with it
    extra_end: dict[str, list[str]] = defaultdict(list)  # comp -> recorded, read after the plan
    connected_reads = {(c, v) for c, _s, gets in plan for v in gets}
    jacobi = ordering == "jacobi"
    for comp, var in dict.fromkeys(record):
        if (comp, var) in connected_reads:
            continue
        i = last_read.get(comp)
        deps = wiring.feedthrough[comp].get(var)
        if not jacobi and i is not None and deps is not None and not deps & set_after[(comp, i)]:
            extra_now[i].append(var)
        else:
            extra_end[comp].append(var)

    gauss_seidel: list[Op] = []
    for i, (comp, sets, gets) in enumerate(plan):
        if sets:
            gauss_seidel.append(Set(comp, tuple(sets)))
        names = gets + (extra_now.get(i, []) if not jacobi else [])
        if names:
            gauss_seidel.append(Get(comp, tuple(names)))
    if jacobi:
        reads: dict[str, list[str]] = defaultdict(list)
        for comp, _sets, gets in plan:
            reads[comp] += gets
        for comp, names in extra_end.items():
            reads[comp] += names
        evaluate = tuple(Get(c, tuple(names)) for c, names in reads.items() if names)
        transfer = tuple(Set(c, tuple(sets)) for c, sets, _ in plan if sets)
        initialize = tuple(gauss_seidel)
    else:
        evaluate = (*gauss_seidel, *(Get(c, tuple(names)) for c, names in extra_end.items()))
        transfer = ()
        initialize = evaluate
    return Schedule(ordering, initialize, evaluate, transfer, tuple(record))
