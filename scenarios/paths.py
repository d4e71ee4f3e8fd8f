"""Where the project's files are: the repository root and the built FMUs."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: Build output of ``python -m scenarios build``: one ``<model identifier>.fmu`` per FMU.
FMU_DIR = ROOT / "fmus"
#: Extraction folders of the FMUs, reused while an FMU file is unchanged.
EXTRACT_DIR = FMU_DIR / ".extracted"
