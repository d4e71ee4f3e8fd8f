"""The rules a value a host sets must satisfy, declared once per FMU next to its law.

Plain data and functions, no pythonfmu: a law module declares its parameters' rules (a
:class:`Range` per Real, the :class:`Constraint` between several of them) and uses
:func:`problems` for its own validation; the FMU layer (:mod:`fmu_common.slave`) applies the
same declarations to every ``fmi2Set*`` call and writes the ranges into the modelDescription
as ``min``/``max``.

Where each rule is applied:

* every Real is finite, always;
* a :class:`Range` (and an enumeration's items) at every set, in every mode: a value outside
  is refused and the variable keeps its old value;
* a :class:`Constraint` ties several parameters together, so it is checked when they are all
  known: at ``fmi2ExitInitializationMode``, and at a set during stepping (a tunable change
  that would break one is refused).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Range:
    """The admissible values of a Real: ``min <= x <= max``, strict where ``min_open``/``max_open``.

    ``min``/``max`` are written to the modelDescription (FMI 2.0 has no open bounds: an open
    end there is written as the bound itself, and the FMU refuses the bound).
    """

    min: float | None = None
    max: float | None = None
    min_open: bool = False
    max_open: bool = False

    def problem(self, value: float) -> str | None:
        """Why ``value`` is not admissible (``None`` when it is)."""
        if self.min is not None and (value <= self.min if self.min_open else value < self.min):
            return f"must be {'>' if self.min_open else '>='} {self.min:g}"
        if self.max is not None and (value >= self.max if self.max_open else value > self.max):
            return f"must be {'<' if self.max_open else '<='} {self.max:g}"
        return None


ANY = Range()
POSITIVE = Range(0.0, min_open=True)
NON_NEGATIVE = Range(0.0)


@dataclass(frozen=True)
class Constraint:
    """A rule between several parameters: ``check(values)`` is true when they are admissible.

    ``values`` has the parameters as attributes (the FMU instance, or the law's dataclass).
    ``text`` states the rule for the log, e.g. ``"u_min < u_max"``.
    """

    names: tuple[str, ...]
    text: str
    check: Callable[[Any], bool]


def is_finite_real(value: object) -> bool:
    """True for a finite int or float (not a bool or a string: neither is a meaningful gain)."""
    if isinstance(value, (bool, str, bytes)):
        return False
    try:
        return math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


def value_problem(value: object, rule: Range | frozenset[int] | None) -> str | None:
    """Why ``value`` breaks ``rule`` (a Range for Reals, a set of admissible Integers), or ``None``."""
    if isinstance(rule, frozenset):
        ok = isinstance(value, int) and not isinstance(value, bool) and value in rule
        return None if ok else f"must be one of {', '.join(map(str, sorted(rule)))}"
    if not is_finite_real(value):
        return "must be a finite number"
    return rule.problem(float(value)) if rule is not None else None  # type: ignore[arg-type]


def problems(values: Any, limits: dict[str, Range | frozenset[int]],
             constraints: Iterable[Constraint] = ()) -> list[str]:
    """One message per broken rule of ``values`` (attributes by name); empty when all hold.

    The constraints are only checked once every single value is admissible.
    """
    found = []
    for name, rule in limits.items():
        value = getattr(values, name)
        why = value_problem(value, rule)
        if why:
            found.append(f"{name} = {value!r} {why}")
    if not found:
        found += [f"{c.text} does not hold ({', '.join(f'{n} = {getattr(values, n)!r}' for n in c.names)})"
                  for c in constraints if not c.check(values)]
    return found
