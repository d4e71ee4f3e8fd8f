"""Where the master's recorded rows go, block by block, while a run goes on.

The master hands its recorder blocks of rows (at most :data:`BLOCK` at a time, after it checked
them for divergence), so a run's memory is what its recorder keeps, not its length:

* :class:`InMemory` keeps every row (the default: a :class:`~scenarios.results.RunResult`
  with the whole arrays);
* the streaming recorders of :mod:`scenarios.streaming` write the rows to a file as they come
  and keep only what was asked for (metrics, a decimated copy for the figure).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from .results import RunResult

#: Rows per block: the master checks this many for divergence at once.
BLOCK = 256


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
