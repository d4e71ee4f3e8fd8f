"""Third-party FMI hosts the tests and benchmarks run the FMUs in, when they are installed.

The FMUs need nothing of a host: each finds and starts its Python itself
(``fmu_common/native/python_runtime.c``).
"""

from __future__ import annotations

import os
import shutil


def fmusim() -> str | None:
    """Path of fmusim, the Reference-FMUs' C simulator (``$FMUSIM``, else ``PATH``), or ``None``.

    It builds from modelica/Reference-FMUs (tag v0.0.39): its build scripts fetch zlib,
    libxml2 and CVODE, then ``cmake -D FMI_VERSION=2 -D FMI_ARCHITECTURE=x86_64 -D WITH_FMUSIM=ON``
    and ``cmake --build . --target install``.
    """
    return os.environ.get("FMUSIM") or shutil.which("fmusim")
