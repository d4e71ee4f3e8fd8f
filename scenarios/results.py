"""Recorded signals of a run, from any engine (the master, libcosim, OMSimulator), and their CSV form."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class RunResult:
    """Recorded signals: ``data[name]`` arrays sampled at ``time``; ``stopped`` says why a run ended early."""

    time: np.ndarray
    data: dict[str, np.ndarray]
    stopped: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def csv_header(names: list[str]) -> str:
    """The CSV's first line: the quoted names, time first."""
    return ",".join(f'"{n}"' for n in ["time", *names]) + "\n"


def csv_lines(times: np.ndarray, rows: np.ndarray) -> str:
    """Rows of the CSV: time, then the values, each the shortest text that reads back as the same double."""
    table = np.column_stack([times, rows]).tolist()
    return "".join(",".join(map(repr, row)) + "\n" for row in table)


def write_csv(path: Path, result: RunResult) -> Path:
    """CSV after the FMI cross-check rules: quoted header, time first, one row per sample."""
    names = list(result.data)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        f.write(csv_header(names))
        if len(result.time):
            f.write(csv_lines(result.time, np.column_stack([result.data[n] for n in names])))
    return path


_BOOLEANS = {"true": 1.0, "false": 0.0}


def _number(text: str) -> float:
    value = _BOOLEANS.get(text.strip().lower())
    return float(text) if value is None else value


def read_csv(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Time and signals of a CSV with a (quoted) header and time in the first column (Booleans as 1 and 0)."""
    with path.open() as f:
        header = [h.strip().strip('"') for h in f.readline().split(",")]
    table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, converters=_number)
    return table[:, 0], {h: table[:, i] for i, h in enumerate(header) if i > 0}
