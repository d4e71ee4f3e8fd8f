"""Run a sweep's runs on dask.distributed and store each row as it finishes.

pythonfmu FMUs hold the GIL while they step, so threads would not run in parallel: every
worker is a process with one thread. By default :func:`connect` starts a ``LocalCluster``;
with a scheduler address the same runs go to an existing cluster. The FMU files are
scattered once to every worker with the tasks (:class:`~scenarios.sweep.worker.FmuBundle`),
so remote workers need the project installed but no shared folder.

Ctrl-C (or SIGTERM) stops a sweep cleanly: the rows already finished are kept (also those
finished but not yet collected), the other tasks are cancelled, and a local cluster is shut
down. The store then holds everything a rerun needs to resume. The signal only sets a flag
(:func:`stop_requests`) that the collecting loop polls every 50 ms: an exception raised asynchronously
inside Dask's ``sync`` calls (collecting, cancelling, closing the cluster) would leave Dask's
event loop with a broken callback and its traceback in the log. A second Ctrl-C raises
``KeyboardInterrupt`` at once (a forced stop).
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from distributed import Client, Future, LocalCluster, as_completed
from tqdm import tqdm

from ..paths import FMU_DIR
from . import worker
from .plan import RunSpec
from .store import ResultStore


@dataclass
class Counts:
    """Runs by status, for the progress bar and the final line."""

    ok: int = 0
    diverged: int = 0
    failed: int = 0
    interrupted: bool = False

    def add(self, status: str) -> None:
        """Count one row of ``status``."""
        setattr(self, status, getattr(self, status) + 1)

    @property
    def total(self) -> int:
        """Runs counted."""
        return self.ok + self.diverged + self.failed

    def __str__(self) -> str:
        return f"ok={self.ok} diverged={self.diverged} failed={self.failed}"


#: How long a sweep waits for the scheduler of ``--scheduler`` [s].
CONNECT_TIMEOUT = 5.0


@contextmanager
def connect(workers: int | None = None, scheduler: str | None = None) -> Iterator[Client]:
    """A Dask client: on the cluster at ``scheduler`` (``tcp://host:port``), else on a new
    ``LocalCluster`` of ``workers`` single-threaded processes, shut down on exit."""
    if scheduler:
        try:  # a scheduler that is not there: one line after CONNECT_TIMEOUT, not Dask's 30 s and traceback
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as exc:
            raise RuntimeError(f"--scheduler {scheduler}: no Dask scheduler answers there within "
                               f"{CONNECT_TIMEOUT:g} s ({type(exc).__name__})") from None
        with client:
            yield client
        return
    # SIGINT ignored while the worker processes start, which inherit it: Ctrl-C in a terminal
    # reaches the whole group, and is the client's to handle. The scheduler's web server on a
    # free port, so that two sweeps on one machine do not clash.
    with _sigint_ignored():
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
    try:
        with Client(cluster) as client:
            try:
                yield client
            finally:
                with contextlib.suppress(Exception):  # a cluster already gone has nothing to say
                    client.run(_quiet_at_shutdown, on_error="ignore")
    finally:
        cluster.close()


def _quiet_at_shutdown() -> None:
    """In each worker, before the cluster closes: no log of its heartbeat to a scheduler that closed first.

    distributed's shutdown races there and logs the failure with a traceback (dask/distributed#7105),
    which is not the user's to read; the runs' own errors come back through their futures.
    """
    logging.getLogger("distributed.worker").setLevel(logging.CRITICAL)


@contextmanager
def _signal_handler(signum: int, handler: Any) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        yield
        return
    previous = signal.signal(signum, handler)
    try:
        yield
    finally:
        signal.signal(signum, previous)


def _sigint_ignored() -> contextlib.AbstractContextManager[None]:
    return _signal_handler(signal.SIGINT, signal.SIG_IGN)


@dataclass
class StopRequest:
    """Set by Ctrl-C or SIGTERM (a plain flag: a handler must not take a lock the loop may hold)."""

    requested: bool = False


@contextmanager
def stop_requests() -> Iterator[StopRequest]:
    """A :class:`StopRequest` that Ctrl-C or SIGTERM (a batch system's stop) sets while the block runs.

    The first signal sets it; a second one raises ``KeyboardInterrupt`` (a forced stop).
    """
    stop = StopRequest()

    def handler(_signum: int, _frame: Any) -> None:
        if stop.requested:
            raise KeyboardInterrupt
        stop.requested = True

    with _signal_handler(signal.SIGINT, handler), _signal_handler(signal.SIGTERM, handler):
        yield stop


def _row_of(future: Future, spec: RunSpec) -> dict[str, Any]:
    try:
        return future.result()
    except Exception as exc:  # the task itself died (e.g. its worker process crashed: KilledWorker)
        return worker.row(spec, worker.FAILED, f"{type(exc).__name__}: {exc}", None, float("nan"), where="?")


def execute(specs: list[RunSpec], store: ResultStore, client: Client, progress: bool | None = None,
            done: Counts | None = None, total: int | None = None,
            on_rows: Callable[[list[dict[str, Any]]], None] | None = None,
            stop: StopRequest | None = None) -> Counts:
    """Run ``specs`` on ``client``'s cluster, appending each batch of finished rows to ``store``.

    Parameters
    ----------
    specs : list of RunSpec
        The runs to do now (a resumed sweep passes only those without a row).
    store : ResultStore
        Where the rows go, as they finish.
    client : distributed.Client
    progress : bool or None
        Show a tqdm bar (ETA, counts by status); None: only on a terminal.
    done : Counts, optional
        Rows already in the store, shown in the bar's counts.
    total : int, optional
        Runs of the whole sweep, for the bar (default ``len(specs)`` plus ``done``).
    on_rows : callable, optional
        Called with each stored batch (tests use it to follow a sweep).
    stop : StopRequest, optional
        Stop when it is requested (see :func:`stop_requests`, which the caller holds around
        the cluster's lifetime); default: Ctrl-C and SIGTERM during this call.

    Returns
    -------
    Counts
        The runs done now, by status; ``interrupted`` after Ctrl-C or SIGTERM.
    """
    counts = Counts()
    if not specs:
        return counts
    before = done or Counts()
    bundle, futures = _submit(specs, client)
    total = total or len(specs) + before.total
    bar = tqdm(total=total, initial=before.total, unit="run", disable=None if progress is None else not progress,
               mininterval=0.5, dynamic_ncols=True)
    rows = _Rows(store, futures, before, counts, bar, on_rows)
    try:
        with stop_requests() if stop is None else contextlib.nullcontext(stop) as requested:
            pending = as_completed([f for f, _ in futures.values()])
            while not pending.is_empty() and not requested.requested:
                if pending.has_ready():
                    rows.keep(pending.next_batch(block=False))
                else:
                    time.sleep(0.05)  # polled: the signal handler only sets the flag
            if requested.requested:
                counts.interrupted = True
                # rows that finished while we waited are kept too; the rest is cancelled
                rows.keep([f for f, _ in futures.values() if f.status in ("finished", "error")])
                client.cancel([f for f, _ in futures.values() if f.key not in rows.collected], force=True)
    finally:
        bar.close()
        bundle.release()
    return counts


def _submit(specs: list[RunSpec], client: Client) -> tuple[Future, dict[str, tuple[Future, RunSpec]]]:
    """The FMUs the runs need, scattered to every worker once, and a task per run: (bundle, key -> (future, spec))."""
    models = {m for s in specs for m in s.scenario.components.values()}
    bundle = client.scatter(worker.FmuBundle.from_dir(models, FMU_DIR), broadcast=True, hash=False)
    token = secrets.token_hex(4)  # task keys unique on a shared scheduler
    futures = {}
    for spec in specs:
        f = client.submit(worker.run, spec, bundle, key=f"sweep-{spec.run_id}-{token}", pure=False)
        futures[f.key] = (f, spec)
    return bundle, futures


class _Rows:
    """The rows of finished tasks: each stored once, counted (``counts``), shown on the bar, passed to ``on_rows``."""

    def __init__(self, store: ResultStore, futures: dict[str, tuple[Future, RunSpec]], before: Counts,
                 counts: Counts, bar: tqdm, on_rows: Callable[[list[dict[str, Any]]], None] | None) -> None:
        self.store, self.futures, self.before, self.counts, self.bar, self.on_rows = (
            store, futures, before, counts, bar, on_rows)
        self.collected: set[str] = set()
        bar.set_postfix_str(str(self.tally()), refresh=False)

    def tally(self) -> Counts:
        """The sweep's counts: stored before this call, and since."""
        before, counts = self.before, self.counts
        return Counts(before.ok + counts.ok, before.diverged + counts.diverged, before.failed + counts.failed)

    def keep(self, batch: list[Future]) -> None:
        """Store the rows of ``batch`` not stored yet."""
        rows = [_row_of(f, self.futures[f.key][1]) for f in batch if f.key not in self.collected]
        if not rows:
            return
        self.store.append(rows)
        self.collected.update(f.key for f in batch)
        for r in rows:
            self.counts.add(r["status"])
        if self.on_rows:
            self.on_rows(rows)
        self.bar.set_postfix_str(str(self.tally()), refresh=False)
        self.bar.update(len(rows))
