"""A sweep's results on disk: append-only Parquet parts, safe against a kill.

Layout of a sweep's folder::

    parts/part-<ns>-<random>.parquet     rows as they finished (one file per batch of finished runs)
    parts/merged-<ns>-<random>.parquet   earlier parts merged by :meth:`ResultStore.compact`
    .lock                                held by the sweep writing here (flock: freed even by SIGKILL)

Every file is written under a temporary name, flushed with fsync, renamed into place (atomic
on POSIX) and the folder fsynced: after a kill at any instant a file is whole or absent, and
a row that reached the store stays. The run ids make a merge idempotent: rows are read
de-duplicated by ``run_id`` (a kill between a merge's rename and the removal of its inputs
leaves each row twice on disk, never lost).
"""

from __future__ import annotations

import fcntl
import os
import secrets
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq


class StoreLockedError(RuntimeError):
    """Another process is writing to the same sweep folder."""


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(table: pa.Table, path: Path) -> Path:
    """Write ``table`` to ``path`` whole or not at all (temporary name, fsync, rename, fsync of the folder)."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        pq.write_table(table, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)
    return path


class ResultStore:
    """The rows of one sweep folder.

    Parameters
    ----------
    folder : Path
        The sweep's output folder (created if missing); the parts go in ``folder/parts``.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.parts = self.folder / "parts"
        self.parts.mkdir(parents=True, exist_ok=True)
        self._lock_fd: int | None = None

    # ------------------------------------------------------------------ writer's lock
    def lock(self) -> ResultStore:
        """Take the folder for this process (released by :meth:`unlock` or the process's end)."""
        fd = os.open(self.folder / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise StoreLockedError(f"another sweep is writing to {self.folder}") from None
        self._lock_fd = fd
        for stale in self.parts.glob(".*.tmp"):  # a killed writer's unfinished file: its rows never landed
            stale.unlink(missing_ok=True)
        return self

    def unlock(self) -> None:
        """Release the folder."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> ResultStore:
        return self.lock()

    def __exit__(self, *exc: object) -> None:
        self.unlock()

    # ------------------------------------------------------------------ files
    def files(self) -> list[Path]:
        """The finished part files, oldest first (their names start with a time stamp)."""
        found = list(self.parts.glob("part-*.parquet")) + list(self.parts.glob("merged-*.parquet"))
        return sorted(found, key=lambda p: p.name.split("-", 1)[1])

    def _new_name(self, kind: str) -> Path:
        return self.parts / f"{kind}-{time.time_ns():020d}-{secrets.token_hex(4)}.parquet"

    def append(self, rows: list[dict[str, Any]]) -> Path | None:
        """Add finished rows as one new part file; returns it (None for no rows)."""
        if not rows:
            return None
        return write_atomic(pa.Table.from_pylist(rows), self._new_name("part"))

    # ------------------------------------------------------------------ reading
    def raw(self) -> pa.Table | None:
        """Every row on disk, duplicates included (None for an empty store)."""
        tables = [pq.read_table(p) for p in self.files()]
        if not tables:
            return None
        # columns differ between parts (a study's phases, a column that was all null): unify by name
        return pa.concat_tables(tables, promote_options="permissive")

    def table(self, ids: Iterable[str] | None = None) -> pa.Table | None:
        """The rows, one per run id (first written wins), in the order of ``ids`` if given
        (and only those), else in the order written."""
        raw = self.raw()
        if raw is None:
            return None
        index: dict[str, int] = {}
        for i, rid in enumerate(raw.column("run_id").to_pylist()):
            index.setdefault(rid, i)
        order = list(index.values()) if ids is None else [index[r] for r in ids if r in index]
        return raw.take(pa.array(order, type=pa.int64()))

    def rows(self, ids: Iterable[str] | None = None) -> list[dict[str, Any]]:
        """:meth:`table` as a list of dicts."""
        t = self.table(ids)
        return [] if t is None else t.to_pylist()

    def done(self) -> set[str]:
        """Ids of the runs that have a row."""
        return {rid for p in self.files() for rid in pq.read_table(p, columns=["run_id"]).column(0).to_pylist()}

    def compact(self) -> Path | None:
        """Merge every part into one file (the writer's lock held); returns it (None if nothing to merge)."""
        if self._lock_fd is None:
            raise StoreLockedError("compact() needs the store's lock")
        old = self.files()
        if len(old) < 2:
            return None
        merged = write_atomic(self.table(), self._new_name("merged"))
        for p in old:  # a kill here leaves duplicates, which table() drops
            p.unlink()
        _fsync_dir(self.parts)
        return merged
