"""What a worker does: run one :class:`~scenarios.sweep.plan.RunSpec` into one result row.

The FMU files travel with the sweep (:class:`FmuBundle`, scattered once to each worker), so
a worker needs only the project installed, not the client's ``fmus/`` folder. Each worker
process writes the bundle into its own scratch folder once, and keeps a few
:class:`~scenarios.master.Master` objects, keyed by the scenario's wiring and the ordering,
loaded across its runs: a run then costs only its simulation. Nothing here imports Dask
except to find the worker's scratch folder, so the same function runs in-process too.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import socket
import tempfile
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..master import Master
from ..paths import fmu_path
from ..report.metrics import METRIC_NAMES, READ
from ..results import RunResult
from ..streaming import StreamRecorder
from .plan import RunSpec

#: Masters kept loaded per worker process (one per wiring and ordering; every study so far needs one).
MAX_MASTERS = 4

OK, DIVERGED, FAILED = "ok", "diverged", "failed"


def bundle_key(model: str) -> str:
    """The name of a component's FMU in a bundle: its model identifier, or for a user's ``.fmu``
    file its stem and a hash of its path (two files of one name stay apart)."""
    if not model.endswith(".fmu"):
        return model
    return f"{Path(model).stem}-{hashlib.sha256(model.encode()).hexdigest()[:8]}"


@dataclass(frozen=True)
class FmuBundle:
    """The FMU files of a sweep, by :func:`bundle_key`, with a digest of their contents."""

    files: dict[str, bytes]
    digest: str

    @classmethod
    def from_dir(cls, models: set[str] | list[str], fmu_dir: Path) -> FmuBundle:
        """Read each model's FMU: ``<fmu_dir>/<model>.fmu``, or the model's own ``.fmu`` path."""
        files = {bundle_key(m): fmu_path(m, fmu_dir).read_bytes() for m in sorted(models)}
        h = hashlib.sha256()
        for name, data in files.items():
            h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
        return cls(files, h.hexdigest()[:16])

    def materialize(self, root: Path) -> Path:
        """Write the files under ``root/fmus-<digest>/`` (once) and return that folder."""
        folder = Path(root) / f"fmus-{self.digest}"
        for name, data in self.files.items():
            path = folder / f"{name}.fmu"
            if not path.exists():
                folder.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".tmp{os.getpid()}")
                tmp.write_bytes(data)
                tmp.replace(path)  # whole or absent, if two processes share the root
        return folder


class WorkerProcess:
    """What one worker process keeps across its runs: its loaded masters and its FMU folders.

    A Dask worker process runs many runs; loading the FMUs once per wiring is what makes a run
    cost only its simulation. There is one per process (:data:`PROCESS`), since the FMUs'
    libraries are per process too.
    """

    def __init__(self) -> None:
        self.masters: OrderedDict[tuple, Master] = OrderedDict()
        self.fmu_dirs: dict[str, Path] = {}
        self.own_scratch: Path | None = None

    def scratch(self) -> Path:
        """A Dask worker's local directory (Dask removes it), else a temporary folder of this
        process (removed by :meth:`release`)."""
        try:
            from distributed import get_worker

            return Path(get_worker().local_directory)
        except ValueError:  # not inside a Dask worker
            if self.own_scratch is None:
                self.own_scratch = Path(tempfile.mkdtemp(prefix="drive-fmus-sweep-"))
            return self.own_scratch

    def master(self, spec: RunSpec, fmus: FmuBundle) -> Master:
        """The loaded master for the spec's wiring and ordering (built on first use)."""
        sc = spec.scenario
        key = (fmus.digest, tuple(sc.components.items()), tuple(sc.connections), spec.ordering)
        if key in self.masters:
            self.masters.move_to_end(key)
            return self.masters[key]
        if fmus.digest not in self.fmu_dirs:
            self.fmu_dirs[fmus.digest] = fmus.materialize(self.scratch())
        folder = self.fmu_dirs[fmus.digest]
        components = {comp: bundle_key(model) for comp, model in sc.components.items()}
        master = Master(components, list(sc.connections), ordering=spec.ordering, fmu_dir=folder,
                        extract_dir=folder / ".extracted")
        self.masters[key] = master
        while len(self.masters) > MAX_MASTERS:
            self.masters.popitem(last=False)[1].close()
        return master

    def release(self) -> None:
        """Unload the masters and forget the FMU folders (removing the process's own temporary one)."""
        while self.masters:
            self.masters.popitem()[1].close()
        self.fmu_dirs.clear()
        if self.own_scratch is not None:
            shutil.rmtree(self.own_scratch, ignore_errors=True)
            self.own_scratch = None


#: This process's worker state.
PROCESS = WorkerProcess()


def identity(spec: RunSpec) -> dict[str, Any]:
    """The columns that say which run a row is: id, study, scenario, its settings and the varied values."""
    return {"run_id": spec.run_id, "study": spec.study, "scenario": spec.scenario.name, "variant": spec.variant,
            "stop_time": spec.scenario.stop_time, "step": spec.step, "ordering": spec.ordering,
            "seed": spec.seed, "sample": spec.sample, **{k: float(v) for k, v in spec.values.items()},
            "parameters": json.dumps(spec.parameters, sort_keys=True)}


def metric_columns(spec: RunSpec, result: RunResult | None) -> dict[str, float]:
    """``<phase>.<metric>`` for every phase of the scenario (NaN where undefined or without a result)."""
    found = {m.phase: m for m in (result.extra.get("metrics", ()) if result is not None else ())}
    cols = {}
    for phase in spec.scenario.phases:
        m = found.get(phase.label)
        cols |= {f"{phase.label}.{k}": (getattr(m, k) if m is not None else math.nan) for k in METRIC_NAMES}
    return cols


def row(spec: RunSpec, status: str, reason: str | None, result: RunResult | None, wall_time: float,
        cpu_time: float = math.nan, where: str | None = None) -> dict[str, Any]:
    """The result row of a run.

    Parameters
    ----------
    spec : RunSpec
    status : str
        ``ok``, ``diverged`` or ``failed``.
    reason : str or None
        Why a run did not end ``ok``.
    result : RunResult or None
        The recorded signals, for the metrics (None when the run produced none).
    wall_time : float
        Wall-clock time of the run in the worker [s].
    cpu_time : float
        CPU time of the worker process during the run [s] (below ``wall_time`` when the
        machine is shared).
    where : str, optional
        ``host:pid`` of the worker (default: this process).
    """
    t_end = float(result.time[-1]) if result is not None and len(result.time) else math.nan
    return {**identity(spec), "status": status, "reason": reason, "t_end": t_end,
            **metric_columns(spec, result), "wall_time": wall_time, "cpu_time": cpu_time,
            "worker": where or f"{socket.gethostname()}:{os.getpid()}", "finished": time.time()}


def run(spec: RunSpec, fmus: FmuBundle) -> dict[str, Any]:
    """Simulate one run and return its row; any failure is recorded in the row, never raised.

    A run whose signals blow up is ``diverged`` (the master stops it, see
    :meth:`Master.run`); one that an FMU refuses (bad parameters, a failed step) or that raises
    is ``failed``; the reason says what happened, with the FMU's log line.
    """
    started, cpu = time.perf_counter(), time.process_time()
    result = None
    try:
        master = PROCESS.master(spec, fmus)
        sc = spec.scenario
        recorder = StreamRecorder(csv=Path(spec.signals) if spec.signals else None, phases=sc.phases,
                                  columns=spec.record, stride=spec.stride, plot=())
        result = master.run(sc.stop_time, spec.step, record=_recorded(spec), parameters=spec.parameters,
                            recorder=recorder)
        if result.stopped is None:
            status, reason = OK, None
        else:
            status, reason = (DIVERGED if result.stopped.startswith("diverged") else FAILED), result.stopped
    except Exception as exc:  # a sweep records every failure as data and goes on
        status, reason = FAILED, f"{type(exc).__name__}: {exc}"
    return row(spec, status, reason, result, time.perf_counter() - started, time.process_time() - cpu)


def _recorded(spec: RunSpec) -> list[str]:
    """The signals the master records: what the metrics read, and the files' columns."""
    comps = spec.scenario.components
    needed = [r for r in READ if r.split(".", 1)[0] in comps and r in _outputs(spec)]
    return list(dict.fromkeys([*(spec.record or spec.scenario.record), *needed]))


def _outputs(spec: RunSpec) -> set[str]:
    return {*spec.scenario.record, *(src for src, _ in spec.scenario.connections)}
