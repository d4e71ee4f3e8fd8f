"""The FMU build (``python -m scenarios build``): every FMU of the project into ``fmus/``.

:mod:`scenarios.build.fmus` builds each pythonfmu FMU (vendored code, the binary of
``fmu_common/native``, readme); :mod:`scenarios.build.closed_loop` writes what the closed loop as
one FMU holds, from the catalog. The output goes to :data:`scenarios.paths.FMU_DIR` (``fmus/``).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from ..paths import FMU_DIR
from .fmus import FMUS, FmuSpec, build_fmu, compile_binaries

__all__ = ["FMUS", "FmuSpec", "build_all", "missing_fmus", "model_identifiers"]


def model_identifiers() -> list[str]:
    """Every FMU the build makes."""
    return [s.model_identifier for s in FMUS]


def build_all(dest: Path = FMU_DIR, names: list[str] | None = None) -> list[Path]:
    """Build the FMUs (all, or those named) into ``dest``; returns their paths."""
    specs = [s for s in FMUS if names is None or s.model_identifier in names]
    if not specs:
        return []
    with tempfile.TemporaryDirectory(prefix="binaries_") as tmp:
        binaries = compile_binaries(Path(tmp))
        return [build_fmu(spec, dest, binaries) for spec in specs]


def missing_fmus(dest: Path = FMU_DIR) -> list[str]:
    """Model identifiers whose FMU is not in ``dest``."""
    return [n for n in model_identifiers() if not (dest / f"{n}.fmu").exists()]
