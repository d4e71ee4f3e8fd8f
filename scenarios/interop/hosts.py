"""The run-time environment of a non-Python FMI host (C/C++ tools) for the project's pythonfmu FMUs.

pythonfmu's binary does not link libpython: a C/C++ host (libcosim, OMSimulator, fmusim,
Simulink, ...) must have it preloaded, and numpy must be importable by the embedded
interpreter. A Python host (FMPy, libcosimpy in a Python process) needs neither.
"""

from __future__ import annotations

import os
import shutil
import sysconfig

from ..paths import ROOT


def libpython() -> str:
    """Path of the shared libpython of this interpreter (what a non-Python host must preload)."""
    return os.path.join(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY"))


def host_environment(base: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a host that loads the FMUs: libpython preloaded, this Python's site-packages on the path."""
    env = dict(os.environ if base is None else base)
    lib = libpython()
    preload = [p for p in env.get("LD_PRELOAD", "").split(":") if p]
    if lib not in preload:
        env["LD_PRELOAD"] = ":".join([lib, *preload])
    paths = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], str(ROOT)]
    old = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths + old))
    return env


def fmusim() -> str | None:
    """Path of fmusim, the Reference-FMUs' C simulator (``$FMUSIM``, else ``PATH``), or ``None``.

    It builds from modelica/Reference-FMUs (tag v0.0.39): its build scripts fetch zlib,
    libxml2 and CVODE, then ``cmake -D FMI_VERSION=2 -D FMI_ARCHITECTURE=x86_64 -D WITH_FMUSIM=ON``
    and ``cmake --build . --target install``.
    """
    return os.environ.get("FMUSIM") or shutil.which("fmusim")
