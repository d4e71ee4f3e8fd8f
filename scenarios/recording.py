"""Where the master's recorded rows go, block by block, while a run goes on.

The master hands its recorder blocks of rows (at most :data:`BLOCK` at a time, after it checked
them for divergence), so a run's memory is what its recorder keeps, not its length:

* :class:`InMemory` keeps every row (the default: a :class:`~scenarios.results.RunResult`
  with the whole arrays);
* :class:`Strided` passes on every n-th row and the last (FMPy's ``output_interval``);
* the streaming recorders of :mod:`scenarios.streaming` write the rows to a file as they come
  and keep only what was asked for (metrics, a decimated copy for the figure).
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from .results import RunResult

#: Rows per block: the master checks this many for divergence at once.
BLOCK = 256
#: Relative tolerance of "a whole multiple of the step".
STEP_TOLERANCE = 1e-9


def stride_of(output_interval: float, step: float) -> int:
    """Steps per recorded row: ``output_interval / step``, which must be a whole number >= 1 (ValueError)."""
    stride = round(output_interval / step) if math.isfinite(output_interval) and output_interval > 0 else 0
    if stride < 1 or abs(stride * step - output_interval) > STEP_TOLERANCE * max(step, output_interval):
        raise ValueError(f"{output_interval!r} s is not a whole multiple of the step {step:g} s")
    return stride


class Recorder(Protocol):
    """Takes a run's recorded rows as they come."""

    def start(self, names: list[str]) -> None:
        """A run with these recorded signals begins."""

    def add(self, times: np.ndarray, rows: np.ndarray) -> None:
        """A block of rows: ``rows[i]`` (one value per signal) at ``times[i]``. The arrays are reused: copy."""

    def finish(self, stopped: str | None, extra: dict[str, Any]) -> RunResult:
        """The run ended (``stopped``: why it ended early, or None); what it produced."""


class InMemory:
    """Keeps every row: the run's result holds the whole signals."""

    def start(self, names: list[str]) -> None:
        self.names = list(names)
        self.times: list[np.ndarray] = []
        self.blocks: list[np.ndarray] = []

    def add(self, times: np.ndarray, rows: np.ndarray) -> None:
        self.times.append(times.copy())
        self.blocks.append(rows.copy())

    def finish(self, stopped: str | None, extra: dict[str, Any]) -> RunResult:
        time = np.concatenate(self.times) if self.times else np.empty(0)
        rows = np.concatenate(self.blocks) if self.blocks else np.empty((0, len(self.names)))
        return RunResult(time, {n: rows[:, i].copy() for i, n in enumerate(self.names)}, stopped, extra)


class Strided:
    """Passes every ``stride``-th row (from the first) and the run's last row on to ``inner``.

    The master steps and checks every step; what is kept is decimated here, with FMPy's meaning
    of ``output_interval``: rows at 0, Δ, 2Δ, ... and at the end (also an early end).
    """

    def __init__(self, inner: Recorder, stride: int) -> None:
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        self.inner, self.stride = inner, stride

    def start(self, names: list[str]) -> None:
        self.k = 0  # index of the next row
        self.last: tuple[np.ndarray, np.ndarray] | None = None  # the last row seen, if not passed on
        self.inner.start(names)

    def add(self, times: np.ndarray, rows: np.ndarray) -> None:
        n = len(times)
        if n == 0:
            return
        first = (-self.k) % self.stride  # index in this block of its first row to pass on
        if first < n:
            self.inner.add(times[first::self.stride], rows[first::self.stride])
        passed_last = (n - 1 - first) % self.stride == 0 and first < n
        self.last = None if passed_last else (times[n - 1:].copy(), rows[n - 1:].copy())
        self.k += n

    def finish(self, stopped: str | None, extra: dict[str, Any]) -> RunResult:
        if self.last is not None:
            self.inner.add(*self.last)
        return self.inner.finish(stopped, extra)
