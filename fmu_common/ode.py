"""Classical Runge-Kutta integration, for every model of the project that has no closed form.

The plant's smooth models and the backstepping controller's prediction over the loop delay step
with :func:`rk4`, the observer's prediction (three per doStep) with :func:`inline_rk4`, the
same loop with the right-hand side written into it. It runs on the hot path of their doSteps,
so the step of an n-state system is written out once as straight-line code over scalars (as
:func:`collections.namedtuple` writes its classes): no list per stage, about a third of the cost
of a loop over sequences. The arithmetic is the textbook form, term by term::

    k1 = f(x), k2 = f(x + (dt/2)·k1), k3 = f(x + (dt/2)·k2), k4 = f(x + dt·k3)
    x  = x + (dt/6)·(k1 + 2·k2 + 2·k3 + k4)
"""

from __future__ import annotations

import types
from collections.abc import Callable, Mapping, Sequence
from typing import Any

Rhs = Callable[..., Sequence[float]]  # f(x0, x1, ...) -> (dx0/dt, dx1/dt, ...)

_STEPPERS: dict[int, Callable[..., tuple[float, ...]]] = {}
_INLINE_CODE: dict[tuple, types.CodeType] = {}


def _loop(n: int, head: str, stage: Callable[[str, str], list[str]], each: str = "_", per_step: Sequence[str] = (),
          over: str = "range(_steps)") -> list[str]:
    """The RK4 loop of an n-state system after the line ``head``; ``stage(k, x)`` sets k0.. from the state x.

    The loop runs ``for <each> in <over>:``, the statements ``per_step`` first in each step. Its
    own names begin with an underscore (a right-hand side written into it uses none such).
    """
    xs = ", ".join(f"_x{i}" for i in range(n))

    def at(scale: str, k: str) -> str:
        return ", ".join(f"_x{i} + {scale} * {k}{i}" for i in range(n))

    return [head,
            "    _half, _sixth = 0.5 * _dt, _dt / 6.0",
            f"    for {each} in {over}:",
            *("        " + line for line in per_step),
            *("        " + line for line in stage("_a", xs)),
            *("        " + line for line in stage("_b", at("_half", "_a"))),
            *("        " + line for line in stage("_c", at("_half", "_b"))),
            *("        " + line for line in stage("_d", at("_dt", "_c"))),
            *(f"        _x{i} = _x{i} + _sixth * (_a{i} + 2.0 * _b{i} + 2.0 * _c{i} + _d{i})" for i in range(n)),
            f"    return ({xs},)"]


def _names(k: str, n: int) -> str:
    return ", ".join(f"{k}{i}" for i in range(n)) + ","


def _stepper(n: int) -> Callable[..., tuple[float, ...]]:
    """The RK4 loop of an n-state system: ``stepper(f, x0, ..., x_{n-1}, dt, steps)``."""
    found = _STEPPERS.get(n)
    if found is None:
        xs = ", ".join(f"_x{i}" for i in range(n))
        lines = _loop(n, f"def stepper(_f, {xs}, _dt, _steps):", lambda k, x: [f"{_names(k, n)} = _f({x})"])
        namespace: dict[str, object] = {}
        exec(compile("\n".join(lines), f"<rk4 of {n} states>", "exec"), namespace)  # noqa: S102 - built from n alone
        found = _STEPPERS[n] = namespace["stepper"]  # type: ignore[assignment]
    return found


def rk4(f: Rhs, x: Sequence[float], dt: float, n: int = 1) -> tuple[float, ...]:
    """``x`` after ``n`` classical RK4 steps of ``dt`` of ``x' = f(x)`` (``f`` autonomous: inputs held).

    Parameters
    ----------
    f : callable
        Right-hand side, called with the state's values as separate arguments; returns their
        derivatives (units of x per s).
    x : sequence of float
        The state at the start.
    dt : float
        Step [s].
    n : int
        Number of steps.
    """
    return _stepper(len(x))(f, *x, dt, n)


def inline_rk4(states: Sequence[str], body: Sequence[str], derivatives: str, inputs: Sequence[str],
               constants: Mapping[str, Any], step_input: str | None = None,
               per_step: Sequence[str] = ()) -> Callable[..., tuple[float, ...]]:
    """:func:`rk4` with the right-hand side written into each stage: no call per stage (a third less time).

    The right-hand side is source: the statements ``body`` and the expression ``derivatives``
    (a tuple, one per state), over the names ``states`` (the stage's state), ``inputs`` (held
    over the call) and ``constants`` (the function's globals: numbers and functions), none of
    which begins with an underscore (the loop's own names do). The same operations in the same
    order as :func:`rk4` with ``f`` written as that function: the same floats, bit for bit.

    With ``step_input``, an input held over one step only: the stepper takes its values, one per
    step, instead of a number of steps, and runs the statements ``per_step`` at the start of each
    step (what the stages need of it), as one :func:`rk4` step per value would.

    Returns
    -------
    callable
        ``stepper(x0, ..., x_{n-1}, dt, steps, *inputs)``: the state after ``steps`` steps of ``dt``
        [s] (with ``step_input``: ``steps`` is the sequence of its values).
    """
    taken = [name for name in (*states, *inputs, *constants, *([step_input] if step_input else []))
             if name.startswith("_")]
    if taken:
        raise ValueError(f"names beginning with an underscore are the RK4 loop's own: {taken}")
    n = len(states)
    key = (tuple(states), tuple(body), derivatives, tuple(inputs), step_input, tuple(per_step))
    code = _INLINE_CODE.get(key)
    if code is None:
        xs = ", ".join(f"_x{i}" for i in range(n))
        head = f"def stepper({xs}, _dt, _steps, {', '.join(inputs)}):"
        lines = _loop(n, head, lambda k, x: [f"{', '.join(states)} = {x}", *body, f"{_names(k, n)} = {derivatives}"],
                      *((step_input, per_step, "_steps") if step_input else ()))
        module = compile("\n".join(lines), f"<rk4 of {', '.join(states)}>", "exec")
        code = _INLINE_CODE[key] = next(c for c in module.co_consts if isinstance(c, types.CodeType))
    return types.FunctionType(code, dict(constants))
