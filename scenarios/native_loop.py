"""The master's step loop in C (``master_loop.c``): its build, and the programs it runs.

:class:`scenarios.master.Master` runs the engine of :mod:`fmu_common.cosim.engine` over the
FMUs' FMI calls. :func:`loop` compiles the same loop in C once (gcc, cached beside the
extracted FMUs) and :func:`program` translates the engine's compiled parts into its ops: the
same FMI calls, in the same order, with the same values, so results are identical bit for bit
(``tests/test_master.py``). Without a C compiler :func:`loop` returns None and the master runs
the engine's Python loop.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fmu_common.cosim.engine import Part

SOURCE = Path(__file__).with_name("master_loop.c")
CALL, COPY_REAL, COPY_INT, RING, IF_CHANGED, STEP = range(1, 7)
#: doSteps per call of the loop at most: Python handles a Ctrl-C between calls (some 0.1 s).
MAX_STEPS = 1024


class Op(ctypes.Structure):
    """One op of ``master_loop.c`` (its ``op_t``)."""

    _fields_ = [("code", ctypes.c_int64), ("fn", ctypes.c_void_p), ("comp", ctypes.c_void_p),
                ("dst", ctypes.c_void_p), ("src", ctypes.c_void_p), ("ring", ctypes.c_void_p),
                ("n", ctypes.c_int64), ("pos", ctypes.c_int64)]


class Rec(ctypes.Structure):
    """One recorded value (its ``rec_t``)."""

    _fields_ = [("src", ctypes.c_void_p), ("is_int", ctypes.c_int64)]


_LOOPS: dict[str, Any] = {}


def loop(cache_dir: Path) -> Any | None:
    """``master_loop`` of the compiled library (built into ``cache_dir`` on first use), or None.

    None when gcc is missing, the build fails or ``cache_dir`` cannot hold the library (read-only,
    not a folder): the master then runs the engine's Python loop.
    """
    digest = hashlib.sha256(SOURCE.read_bytes()).hexdigest()[:16]
    if digest not in _LOOPS:
        _LOOPS[digest] = _load(Path(cache_dir) / f"master_loop-{digest}.so")
    return _LOOPS[digest]


def _load(target: Path) -> Any | None:
    tmp = None
    try:
        if not target.exists():
            if shutil.which("gcc") is None:
                return None
            target.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".master_loop-", suffix=".so", dir=target.parent)
            os.close(fd)
            subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-Wall", "-Wextra", "-o", tmp, str(SOURCE)],
                           check=True, capture_output=True)
            os.replace(tmp, target)  # atomic: concurrent workers see a whole library or none
        f = ctypes.PyDLL(str(target)).master_loop  # the GIL stays held: the FMUs' calls take it at once
    except (OSError, subprocess.CalledProcessError):
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        return None
    f.restype = ctypes.c_int
    p64 = ctypes.POINTER(ctypes.c_int64)
    f.argtypes = [ctypes.POINTER(Op), ctypes.c_int64, ctypes.POINTER(Op), ctypes.c_int64, ctypes.POINTER(Op),
                  ctypes.c_int64, ctypes.POINTER(Rec), ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, p64,
                  ctypes.POINTER(ctypes.c_int), ctypes.c_int64, ctypes.c_double, ctypes.c_int64,
                  ctypes.c_int, p64, ctypes.c_int64, ctypes.c_int64, ctypes.c_void_p, p64]
    return f


def _address(buf: Any, i: int) -> int:
    return ctypes.addressof(buf) + i * ctypes.sizeof(buf._type_)


def _is_int(buf: Any) -> bool:
    return buf._type_ is not ctypes.c_double


@dataclass
class Program:
    """A C op array and, per op, what to say when it fails (component, message)."""

    ops: Any
    n: int
    failures: list[tuple[str, str] | None]
    keep: list[Any]  # ctypes objects the ops point into


def program(parts: Sequence[Part]) -> Program | None:
    """The C program of the engine's compiled ``parts`` (FMI backend), or None if it has an op C lacks.

    A part's batch carries ``native = (function, fmi2Component)`` and ctypes ``vrs`` and
    ``buffer`` arrays; its copies read ctypes arrays; a delayed copy's ring is a prefilled deque.
    """
    out: list[Op] = []
    failures: list[tuple[str, str] | None] = []
    keep: list[Any] = []
    for part in parts:
        batch = part.batch
        fn, comp, vrs = batch.native
        buf = batch.buffer
        if part.sent is not None:
            last = (ctypes.c_int * len(part.copies))()
            keep.append(last)
            out.append(Op(IF_CHANGED, None, None, None, None, ctypes.addressof(last), len(part.copies), 0))
            failures.append(None)
        for copy in part.copies:
            src_buf, src_i = copy.source
            if copy.ring is not None:
                if _is_int(buf) or _is_int(src_buf):
                    return None  # a delayed Integer or Boolean: the Python loop
                values = (ctypes.c_double * copy.ring.maxlen)(*([copy.ring[0]] * copy.ring.maxlen))
                keep.append(values)
                out.append(Op(RING, None, None, _address(buf, copy.index), _address(src_buf, src_i),
                              ctypes.addressof(values), copy.ring.maxlen, 0))
            else:
                if _is_int(buf) != _is_int(src_buf):
                    return None
                out.append(Op(COPY_INT if _is_int(buf) else COPY_REAL, None, None, _address(buf, copy.index),
                              _address(src_buf, src_i), None, 0, 0))
            failures.append(None)
        out.append(Op(CALL, fn, comp, ctypes.addressof(vrs), ctypes.addressof(buf), None, len(batch.names), 0))
        failures.append((part.comp, batch.what))
    return Program((Op * max(1, len(out)))(*out), len(out), failures, keep)


def step_program(steps: Sequence[tuple[str, int, int]]) -> Program:
    """The doStep of each component, in order: ``(name, fmi2DoStep address, fmi2Component)``."""
    ops = [Op(STEP, fn, comp, None, None, None, 0, 0) for _name, fn, comp in steps]
    return Program((Op * max(1, len(ops)))(*ops), len(ops), [(name, "doStep") for name, _f, _c in steps], [])


def record_program(sources: Sequence[tuple[Any, int]]) -> Any:
    """The recorded values: (array, index) of each, in the recorded order."""
    recs = [Rec(_address(buf, i), _is_int(buf)) for buf, i in sources]
    return (Rec * max(1, len(recs)))(*recs)
