"""The FMU build (``python -m scenarios build``): every FMU of the project into ``fmus/``.

:mod:`scenarios.build.fmus` builds each pythonfmu FMU (vendored code, the binary of
``fmu_common/native``, readme); :mod:`scenarios.build.closed_loop` writes what the closed loop as
one FMU holds, from the catalog. The output goes to :data:`scenarios.paths.FMU_DIR` (``fmus/``);
with ``self_contained``, :mod:`scenarios.build.self_contained` also writes each FMU with its own
interpreter inside into ``fmus/self-contained/``.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from ..paths import FMU_DIR
from .fmus import FMUS, FmuSpec, build_fmu, compile_binaries
from .self_contained import FOLDER, build_self_contained, shared_libpython

__all__ = ["FMUS", "FmuSpec", "build_all", "missing_fmus", "model_identifiers", "self_contained_dir"]


def model_identifiers() -> list[str]:
    """Every FMU the build makes."""
    return [s.model_identifier for s in FMUS]


def self_contained_dir(dest: Path = FMU_DIR) -> Path:
    """Where the self-contained builds of the FMUs in ``dest`` go: ``dest/self-contained/``."""
    return Path(dest) / FOLDER


def build_all(dest: Path = FMU_DIR, names: list[str] | None = None, self_contained: bool = False) -> list[Path]:
    """Build the FMUs (all, or those named) into ``dest``; returns their paths.

    With ``self_contained``, their self-contained builds too, into :func:`self_contained_dir`
    (returned after the normal ones). The modules those carry are recorded over every FMU of the
    project, so the FMUs not named are built as well, into a temporary folder.
    """
    specs = [s for s in FMUS if names is None or s.model_identifier in names]
    if not specs:
        return []
    if self_contained:
        shared_libpython()  # a CPython without its shared library: refused in one line, before building
    with tempfile.TemporaryDirectory(prefix="binaries_") as tmp:
        binaries = compile_binaries(Path(tmp))
        built = [build_fmu(spec, dest, binaries) for spec in specs]
        if not self_contained:
            return built
        others = [build_fmu(spec, Path(tmp) / "others", binaries) for spec in FMUS if spec not in specs]
        every = {p.stem: p for p in [*built, *others]}
        return built + build_self_contained(every, self_contained_dir(dest), [p.stem for p in built])


def missing_fmus(dest: Path = FMU_DIR) -> list[str]:
    """Model identifiers whose FMU is not in ``dest``."""
    return [n for n in model_identifiers() if not (dest / f"{n}.fmu").exists()]
