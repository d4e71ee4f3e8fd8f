"""The master's step loop in C (``master_loop.c``): its build, and the programs it runs.

:class:`scenarios.master.Master` can generate each step as straight-line Python over ctypes;
:func:`loop` compiles the same loop in C once (gcc, cached beside the extracted FMUs) and
:func:`program`, :func:`step_program` and :func:`record_program` translate the master's ops
into its programs: the same FMI calls, in the same order, with the same values, so results
are identical bit for bit. A step of ``paper`` costs about 90 µs here in this loop against
122 µs in the generated Python (19 FMI calls a step; the FMUs' own Python also runs faster
with less other code between their calls). Without a C compiler :func:`loop` returns None
and the master runs the generated Python.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SOURCE = Path(__file__).with_name("master_loop.c")
CALL, COPY_REAL, COPY_INT, RING, IF_CHANGED, STEP = range(1, 7)
#: doSteps per call of the loop at most: Python handles a Ctrl-C between calls (some 0.1 s here).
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
    not a folder): the master then runs its generated Python step.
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
                  ctypes.POINTER(ctypes.c_int), ctypes.c_int64, ctypes.c_int64, ctypes.c_double, ctypes.c_int64,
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
    failures: list[tuple[Any, str] | None]
    keep: list[Any]  # ctypes objects the ops point into


def program(ops: list[tuple], function: Any, handle: Any) -> Program | None:
    """The C program of the master's ``ops`` (as :meth:`Master._compile` takes them), or None if unsupported.

    ``function(comp, name)`` gives the FMU's raw function ``name``; ``handle(comp)`` its fmi2Component.
    An op is ``("get" | "set", comp, parts)``, a part ``(f, vrs, n, buf, what, copies, sent)``
    with copies ``(j, src_buf, src_i, ring)`` (``ring`` a prefilled deque of a delayed
    connection) and ``sent`` the last values of a change-only set.
    """
    out: list[Op] = []
    failures: list[tuple[Any, str] | None] = []
    keep: list[Any] = []
    for _kind, comp, parts in ops:
        c = handle(comp)
        for f, vrs, n, buf, what, copies, sent in parts:
            fn = ctypes.cast(function(comp, f.__name__), ctypes.c_void_p).value
            if sent is not None:
                last = (ctypes.c_int * len(copies))()
                keep.append(last)
                out.append(Op(IF_CHANGED, None, None, None, None, ctypes.addressof(last), len(copies), 0))
                failures.append(None)
            for j, src_buf, src_i, ring in copies:
                if ring is not None:
                    if _is_int(buf) or _is_int(src_buf):
                        return None  # a delayed Integer or Boolean: the Python loop
                    values = (ctypes.c_double * ring.maxlen)(*([ring[0]] * ring.maxlen))
                    keep.append(values)
                    out.append(Op(RING, None, None, _address(buf, j), _address(src_buf, src_i),
                                  ctypes.addressof(values), ring.maxlen, 0))
                else:
                    if _is_int(buf) != _is_int(src_buf):
                        return None
                    out.append(Op(COPY_INT if _is_int(buf) else COPY_REAL, None, None, _address(buf, j),
                                  _address(src_buf, src_i), None, 0, 0))
                failures.append(None)
            out.append(Op(CALL, fn, c, ctypes.addressof(vrs), ctypes.addressof(buf), None, n, 0))
            failures.append((comp, what))
    return Program((Op * max(1, len(out)))(*out), len(out), failures, keep)


def step_program(comps: list[Any], function: Any, handle: Any) -> Program:
    """The doStep of each component, in order."""
    ops = [Op(STEP, ctypes.cast(function(comp, "fmi2DoStep"), ctypes.c_void_p).value, handle(comp), None, None, None,
              0, 0) for comp in comps]
    return Program((Op * max(1, len(ops)))(*ops), len(ops), [(comp, "doStep") for comp in comps], [])


def record_program(sources: list[tuple[Any, int]]) -> Any:
    """The recorded values: (array, index) of each, in the recorded order."""
    recs = [Rec(_address(buf, i), _is_int(buf)) for buf, i in sources]
    return (Rec * max(1, len(recs)))(*recs)
