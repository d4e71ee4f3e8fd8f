"""Where the project's files are: the repository root and the built FMUs."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: Build output of ``python -m scenarios build``: one ``<model identifier>.fmu`` per FMU.
FMU_DIR = ROOT / "fmus"
#: Extraction folders of the FMUs, reused while an FMU file is unchanged.
EXTRACT_DIR = FMU_DIR / ".extracted"


def fmu_path(model: str, fmu_dir: Path = FMU_DIR) -> Path:
    """The file of a scenario's component: a model identifier of ``fmu_dir``, or the path of an ``.fmu``."""
    return Path(model) if model.endswith(".fmu") else Path(fmu_dir) / f"{model}.fmu"


def fmu_name(model: str) -> str:
    """The component's FMU as a file name (``DrivePlant.fmu``)."""
    return Path(model).name if model.endswith(".fmu") else f"{model}.fmu"


def require(module: str, what: str, extra: str = "interop") -> None:
    """Refuse in one line (RuntimeError) when ``module``, which ``what`` needs, is not installed."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise RuntimeError(f"{what} needs the package {module}, of the extra [{extra}]: "
                           f"pip install -e '.[{extra}]'")
