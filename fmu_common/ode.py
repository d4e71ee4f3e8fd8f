"""Classical Runge-Kutta integration, for every model of the project that has no closed form.

The plant's smooth models, the backstepping controller's prediction over the loop delay and the
observer's prediction all step with :func:`rk4`. It runs on the hot path of their doSteps, so
the step of an n-state system is written out once per n as straight-line code over scalars (as
:func:`collections.namedtuple` writes its classes): no list per stage, about a third of the cost
of a loop over sequences. The arithmetic is the textbook form, term by term::

    k1 = f(x), k2 = f(x + (dt/2)·k1), k3 = f(x + (dt/2)·k2), k4 = f(x + dt·k3)
    x  = x + (dt/6)·(k1 + 2·k2 + 2·k3 + k4)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

Rhs = Callable[..., Sequence[float]]  # f(x0, x1, ...) -> (dx0/dt, dx1/dt, ...)

_STEPPERS: dict[int, Callable[..., tuple[float, ...]]] = {}


def _stepper(n: int) -> Callable[..., tuple[float, ...]]:
    """The RK4 loop of an n-state system: ``stepper(f, x0, ..., x_{n-1}, dt, steps)``."""
    found = _STEPPERS.get(n)
    if found is None:
        xs = ", ".join(f"x{i}" for i in range(n))

        def stage(scale: str, k: str) -> str:
            return ", ".join(f"x{i} + {scale} * {k}{i}" for i in range(n))

        def names(k: str) -> str:
            return ", ".join(f"{k}{i}" for i in range(n)) + ","

        lines = [f"def stepper(f, {xs}, dt, steps):",
                 "    half, sixth = 0.5 * dt, dt / 6.0",
                 "    for _ in range(steps):",
                 f"        {names('a')} = f({xs})",
                 f"        {names('b')} = f({stage('half', 'a')})",
                 f"        {names('c')} = f({stage('half', 'b')})",
                 f"        {names('d')} = f({stage('dt', 'c')})",
                 *(f"        x{i} = x{i} + sixth * (a{i} + 2.0 * b{i} + 2.0 * c{i} + d{i})" for i in range(n)),
                 f"    return ({xs},)"]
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
