"""Classical Runge-Kutta integration, for every model of the project that has no closed form.

The plant's smooth models, the backstepping controller's prediction over the loop delay and the
observer's prediction all step with :func:`rk4`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

Rhs = Callable[[Sequence[float]], Sequence[float]]


def rk4(f: Rhs, x: Sequence[float], dt: float, n: int = 1) -> tuple[float, ...]:
    """``x`` after ``n`` classical RK4 steps of ``dt`` of ``x' = f(x)`` (``f`` autonomous: inputs held).

    Parameters
    ----------
    f : callable
        Right-hand side: a sequence of floats to a sequence of the same length (units of x per s).
    x : sequence of float
        The state at the start.
    dt : float
        Step [s].
    n : int
        Number of steps.
    """
    half, sixth = 0.5 * dt, dt / 6.0
    x = tuple(x)
    for _ in range(n):
        k1 = f(x)
        k2 = f([a + half * b for a, b in zip(x, k1)])  # noqa: B905 - equal lengths, strict= costs per call
        k3 = f([a + half * b for a, b in zip(x, k2)])  # noqa: B905
        k4 = f([a + dt * b for a, b in zip(x, k3)])  # noqa: B905
        x = tuple([a + sixth * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)])  # noqa: B905
    return x
