"""A run's recorded rows streamed to disk as they come, with its metrics and a copy for the figure.

:class:`StreamRecorder` is the recorder of ``python -m scenarios run``: each block of rows
(:mod:`scenarios.recording`) is written to the CSV (and to Parquet, where asked) at once, the
per-phase metrics take it (:class:`~scenarios.report.metrics.Metrics`), and an
:class:`Envelope` keeps a bounded copy of the plotted signals for the figure. Its memory does
not grow with the run.
A run that stops early, diverges or is interrupted leaves a valid file with every row up to
there (the master hands over what it recorded, then finishes the recorder).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from .catalog import Phase
from .recording import BLOCK, Recorder, Strided
from .report.metrics import Metrics
from .results import RunResult, csv_header, csv_lines

#: Buckets the envelope keeps for the figure: a run of more rows is kept as each bucket's min
#: and max (a 100 s run at 1 kHz in buckets of 2 rows, so every row is still drawn).
KEEP = 1 << 16
#: Rows per Parquet row group.
ROW_GROUP = 1 << 16


class Envelope:
    """At most ``capacity`` buckets of rows: each the min and max of every signal over ``width`` rows.

    Rows are kept as they are (width 1) until ``capacity`` is reached; then neighbouring buckets
    merge (the width doubles), so a long run's figure still shows every excursion.
    """

    def __init__(self, n_signals: int, capacity: int = KEEP) -> None:
        self.capacity, self.width = capacity, 1
        self.t0, self.t1 = np.empty(capacity), np.empty(capacity)
        self.lo, self.hi = np.empty((capacity, n_signals)), np.empty((capacity, n_signals))
        self.n = 0  # buckets filled
        self.pending = 0  # rows in the bucket being filled (fewer than width)
        self.p_t0 = self.p_t1 = 0.0
        self.p_lo, self.p_hi = np.empty(n_signals), np.empty(n_signals)

    def add(self, times: np.ndarray, rows: np.ndarray) -> None:
        """Take a block of rows (``rows[i]`` at ``times[i]``)."""
        i, n = 0, len(times)
        while i < n:
            if self.n == self.capacity:
                self._merge()
            w = self.width
            if self.pending or n - i < w:  # into the bucket being filled
                take = min(w - self.pending, n - i)
                seg = rows[i:i + take]
                if self.pending == 0:
                    self.p_t0 = times[i]
                    self.p_lo[:], self.p_hi[:] = seg.min(axis=0), seg.max(axis=0)
                else:
                    np.minimum(self.p_lo, seg.min(axis=0), out=self.p_lo)
                    np.maximum(self.p_hi, seg.max(axis=0), out=self.p_hi)
                self.p_t1, self.pending, i = times[i + take - 1], self.pending + take, i + take
                if self.pending == w:
                    j = self.n
                    self.t0[j], self.t1[j], self.lo[j], self.hi[j] = self.p_t0, self.p_t1, self.p_lo, self.p_hi
                    self.n, self.pending = j + 1, 0
                continue
            k = min((n - i) // w, self.capacity - self.n)  # whole buckets at once
            seg = rows[i:i + k * w].reshape(k, w, -1)
            j = self.n
            self.t0[j:j + k], self.t1[j:j + k] = times[i:i + k * w:w], times[i + w - 1:i + k * w:w]
            self.lo[j:j + k], self.hi[j:j + k] = seg.min(axis=1), seg.max(axis=1)
            self.n, i = j + k, i + k * w

    def _merge(self) -> None:
        half = self.n // 2
        self.t0[:half], self.t1[:half] = self.t0[0:2 * half:2], self.t1[1:2 * half:2]
        self.lo[:half] = np.minimum(self.lo[0:2 * half:2], self.lo[1:2 * half:2])
        self.hi[:half] = np.maximum(self.hi[0:2 * half:2], self.hi[1:2 * half:2])
        self.n, self.width = half, self.width * 2  # a bucket being filled stays one of the new width

    def series(self) -> tuple[np.ndarray, np.ndarray]:
        """Times and rows to plot: the rows themselves (width 1), else each bucket's min then max."""
        n = self.n
        if self.width == 1:
            return self.t0[:n].copy(), self.lo[:n].copy()
        t0, t1, lo, hi = self.t0[:n], self.t1[:n], self.lo[:n], self.hi[:n]
        if self.pending:
            t0, t1 = np.append(t0, self.p_t0), np.append(t1, self.p_t1)
            lo, hi = np.vstack([lo, self.p_lo]), np.vstack([hi, self.p_hi])
        times = np.column_stack([t0, t1]).ravel()
        return times, np.stack([lo, hi], axis=1).reshape(2 * len(t0), -1)


class _Files:
    """The rows' chosen columns to a CSV and/or a Parquet file, block by block."""

    def __init__(self, csv: Path | None, parquet: Path | None, columns: Sequence[str] | None) -> None:
        self.csv, self.parquet, self.columns = csv, parquet, columns

    def start(self, names: list[str]) -> None:
        self.names = list(self.columns) if self.columns is not None else list(names)
        self.index = [names.index(n) for n in self.names]
        self.whole = self.index == list(range(len(names)))
        self.rows = 0
        self._csv: IO[str] | None = None
        if self.csv is not None:
            self.csv.parent.mkdir(parents=True, exist_ok=True)
            self._csv = self.csv.open("w")
            self._csv.write(csv_header(self.names))
        self._parquet: Any = None
        self._group: list[np.ndarray] = []
        if self.parquet is not None:
            import pyarrow as pa
            import pyarrow.parquet as pq

            self.parquet.parent.mkdir(parents=True, exist_ok=True)
            schema = pa.schema([(n, pa.float64()) for n in ["time", *self.names]])
            self._parquet = pq.ParquetWriter(str(self.parquet), schema)

    def add(self, times: np.ndarray, rows: np.ndarray) -> None:
        chosen = rows if self.whole else rows[:, self.index]
        if self._csv is not None:
            self._csv.write(csv_lines(times, chosen))
            self._csv.flush()  # a run that is killed leaves every block written so far
        if self._parquet is not None:
            self._group.append(np.column_stack([times, chosen]))
            if sum(len(g) for g in self._group) >= ROW_GROUP:
                self._write_group()
        self.rows += len(times)

    def _write_group(self) -> None:
        import pyarrow as pa

        if self._group:
            table = np.concatenate(self._group)
            self._parquet.write_table(pa.Table.from_arrays([pa.array(table[:, i]) for i in range(table.shape[1])],
                                                           names=["time", *self.names]))
            self._group.clear()

    def finish(self, stopped: str | None, extra: dict[str, Any]) -> RunResult:
        if self._csv is not None:
            self._csv.close()
        if self._parquet is not None:
            self._write_group()
            self._parquet.close()
        return RunResult(np.empty(0), {}, stopped, extra)


class StreamRecorder:
    """The master's rows to a CSV (and a Parquet file), metrics online, an envelope for the figure.

    The master hands over every step's row; the metrics take them all (so they do not depend on
    the output interval), the files every ``stride``-th and the last (:class:`Strided`).

    Parameters
    ----------
    csv : Path, optional
        The CSV (FMI cross-check style: quoted header, time first), written as the run goes.
    parquet : Path, optional
        The same rows as Parquet (float64 columns, row groups of :data:`ROW_GROUP`).
    phases : sequence of Phase
        The phases whose metrics are computed (``RunResult.extra["metrics"]``).
    columns : sequence of str, optional
        The signals written to the files (default: all that the master records).
    stride : int
        Steps per written row (the output interval over the step).
    plot : sequence of str, optional
        The signals the envelope keeps for the figure (default: all); the result holds these.
    keep : int
        Rows the envelope keeps exactly (:data:`KEEP`).
    progress : callable, optional
        Called with the time of each block's last row [s].
    """

    def __init__(self, csv: Path | None = None, parquet: Path | None = None, phases: Sequence[Phase] = (),
                 columns: Sequence[str] | None = None, stride: int = 1, plot: Sequence[str] | None = None,
                 keep: int = KEEP, progress: Callable[[float], None] | None = None) -> None:
        self.phases, self.plot, self.keep, self.progress = tuple(phases), plot, keep, progress
        self.files = _Files(csv, parquet, columns)
        self._out: Recorder = Strided(self.files, stride) if stride > 1 else self.files

    def start(self, names: list[str]) -> None:
        self.names = list(names)
        self.metrics = Metrics(self.phases, self.names)
        self.plotted = [n for n in self.names if self.plot is None or n in self.plot]
        self._plot_index = [self.names.index(n) for n in self.plotted]
        self.envelope = Envelope(len(self.plotted), self.keep)
        self._out.start(self.names)

    def add(self, times: np.ndarray, rows: np.ndarray) -> None:
        self._out.add(times, rows)
        self.metrics.add(times, rows)
        self.envelope.add(times, rows[:, self._plot_index])
        if self.progress is not None and len(times):
            self.progress(float(times[-1]))

    def finish(self, stopped: str | None, extra: dict[str, Any]) -> RunResult:
        self._out.finish(stopped, {})
        times, rows = self.envelope.series()
        files = {k: v for k, v in (("csv", self.files.csv), ("parquet", self.files.parquet)) if v is not None}
        info = {**extra, "metrics": self.metrics.result(), "rows": self.files.rows,
                "decimation": self.envelope.width, "files": files}
        return RunResult(times, {n: rows[:, i].copy() for i, n in enumerate(self.plotted)}, stopped, info)


def replay(result: RunResult, recorder: Recorder) -> RunResult:
    """A whole result (from libcosim, say) through ``recorder``, block by block, as the master would."""
    names = list(result.data)
    recorder.start(names)
    rows = np.column_stack([result.data[n] for n in names]) if names else np.empty((len(result.time), 0))
    for i in range(0, len(result.time), BLOCK):
        recorder.add(result.time[i:i + BLOCK], rows[i:i + BLOCK])
    return recorder.finish(result.stopped, dict(result.extra))
