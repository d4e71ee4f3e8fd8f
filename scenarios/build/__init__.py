"""The FMU build (``python -m scenarios build``): the project's pythonfmu FMUs, then the containers.

:mod:`scenarios.build.fmus` builds each pythonfmu FMU (vendored code, the binary of fmu_common/native, readme);
:mod:`scenarios.build.container` embeds them in the closed-loop containers. The output goes
to :data:`scenarios.paths.FMU_DIR` (``fmus/``).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from ..paths import FMU_DIR
from .container import CONTAINERS, build_closed_loop
from .fmus import FMUS, FmuSpec, build_fmu, compile_binaries

__all__ = ["CONTAINERS", "FMUS", "FmuSpec", "build_all", "missing_fmus", "model_identifiers"]


def model_identifiers() -> list[str]:
    """Every FMU the build makes: the pythonfmu FMUs, then the containers."""
    return [s.model_identifier for s in FMUS] + list(CONTAINERS)


def build_all(dest: Path = FMU_DIR, names: list[str] | None = None) -> list[Path]:
    """Build the FMUs (all, or those named) into ``dest``, then the closed-loop containers; returns their paths."""
    specs = [s for s in FMUS if names is None or s.model_identifier in names]
    built = []
    if specs:
        with tempfile.TemporaryDirectory(prefix="binaries_") as tmp:
            binaries = compile_binaries(Path(tmp))
            built = [build_fmu(spec, dest, binaries) for spec in specs]
    # the containers embed the FMUs above, as built in dest
    built += [build_closed_loop(dest, kind, fmu_dir=dest) for name, kind in CONTAINERS.items()
              if names is None or name in names]
    return built


def missing_fmus(dest: Path = FMU_DIR) -> list[str]:
    """Model identifiers whose FMU is not in ``dest``."""
    return [n for n in model_identifiers() if not (dest / f"{n}.fmu").exists()]
