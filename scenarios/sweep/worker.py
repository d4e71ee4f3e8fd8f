"""What a worker does: run one :class:`~scenarios.sweep.plan.RunSpec` into one result row.

The FMU files travel with the sweep (:class:`FmuBundle`, scattered once to each worker), so
a worker needs only the project installed, not the client's ``fmus/`` folder. Each worker
process writes the bundle into its own scratch folder once, and keeps a few
:class:`~scenarios.master.Master` objects, keyed by the scenario's wiring and the ordering,
loaded across its runs: a run then costs only its simulation. Nothing here imports Dask
except to find the worker's scratch folder, so the same function runs in-process too.
"""

from __future__ import annotations

import dataclasses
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

import numpy as np

from ..master import Master
from ..report.metrics import phase_metrics
from ..results import RunResult
from .plan import RunSpec

#: Masters kept loaded per worker process (one per wiring and ordering; every study so far needs one).
MAX_MASTERS = 4

OK, DIVERGED, FAILED = "ok", "diverged", "failed"

_masters: OrderedDict[tuple, Master] = OrderedDict()
_fmu_dirs: dict[str, Path] = {}
_own_scratch: Path | None = None


@dataclass(frozen=True)
class FmuBundle:
    """The FMU files of a sweep, by model identifier, with a digest of their contents."""

    files: dict[str, bytes]
    digest: str

    @classmethod
    def from_dir(cls, models: set[str] | list[str], fmu_dir: Path) -> FmuBundle:
        """Read ``<fmu_dir>/<model>.fmu`` for each model."""
        files = {m: (Path(fmu_dir) / f"{m}.fmu").read_bytes() for m in sorted(models)}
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


def _scratch() -> Path:
    """The worker's scratch folder: a Dask worker's local directory (Dask removes it), else a
    temporary folder of this process (removed by :func:`release`)."""
    global _own_scratch
    try:
        from distributed import get_worker

        return Path(get_worker().local_directory)
    except ValueError:  # not inside a Dask worker
        if _own_scratch is None:
            _own_scratch = Path(tempfile.mkdtemp(prefix="drive-fmus-sweep-"))
        return _own_scratch


def loaded_masters() -> int:
    """Masters this process keeps loaded."""
    return len(_masters)


def release() -> None:
    """Unload this process's masters and forget its FMU folders (removing its own temporary one)."""
    global _own_scratch
    while _masters:
        _masters.popitem()[1].close()
    _fmu_dirs.clear()
    if _own_scratch is not None:
        shutil.rmtree(_own_scratch, ignore_errors=True)
        _own_scratch = None


def _master(spec: RunSpec, fmus: FmuBundle) -> Master:
    """This process's loaded master for the spec's wiring and ordering (built on first use)."""
    sc = spec.scenario
    key = (fmus.digest, tuple(sc.components.items()), tuple(sc.connections), spec.ordering)
    if key in _masters:
        _masters.move_to_end(key)
        return _masters[key]
    if fmus.digest not in _fmu_dirs:
        _fmu_dirs[fmus.digest] = fmus.materialize(_scratch())
    folder = _fmu_dirs[fmus.digest]
    master = Master(sc.components, list(sc.connections), ordering=spec.ordering, fmu_dir=folder,
                    extract_dir=folder / ".extracted")
    _masters[key] = master
    while len(_masters) > MAX_MASTERS:
        _masters.popitem(last=False)[1].close()
    return master


def identity(spec: RunSpec) -> dict[str, Any]:
    """The columns that say which run a row is: id, study, scenario, its settings and the varied values."""
    return {"run_id": spec.run_id, "study": spec.study, "scenario": spec.scenario.name, "variant": spec.variant,
            "stop_time": spec.scenario.stop_time, "step": spec.step, "ordering": spec.ordering,
            "seed": spec.seed, "sample": spec.sample, **{k: float(v) for k, v in spec.values.items()},
            "parameters": json.dumps(spec.parameters, sort_keys=True)}


def metric_columns(spec: RunSpec, result: RunResult | None) -> dict[str, float]:
    """``<phase>.<metric>`` for every phase of the scenario (NaN where undefined or without a result)."""
    t = result.time if result is not None else np.empty(0)
    data = result.data if result is not None else {}
    cols = {}
    for phase in spec.scenario.phases:
        m = phase_metrics(t, data, phase)
        cols |= {f"{phase.label}.{k}": v for k, v in dataclasses.asdict(m).items() if k != "phase"}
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
        master = _master(spec, fmus)
        result = master.run(spec.scenario.stop_time, spec.step, record=list(spec.scenario.record),
                            parameters=spec.parameters)
        if result.stopped is None:
            status, reason = OK, None
        else:
            status, reason = (DIVERGED if result.stopped.startswith("diverged") else FAILED), result.stopped
    except Exception as exc:  # a sweep records every failure as data and goes on
        status, reason = FAILED, f"{type(exc).__name__}: {exc}"
    return row(spec, status, reason, result, time.perf_counter() - started, time.process_time() - cpu)
