"""Run a scenario's SSP with OMSimulator's command line (OpenModelica's co-simulation engine).

    OMSimulator paper.ssp --stopTime=20 --resultFile=paper_res.csv

OMSimulator cannot be installed with pip; it builds from source (OpenModelica/OMSimulator with
its OMSimulator-3rdParty submodule: ``cmake -S . -B build -DCMAKE_BUILD_TYPE=Release
-DCMAKE_INSTALL_PREFIX=<prefix> && cmake --build build --target install -j2``; everything it
needs is vendored in 3rdParty, plus Debian's libicu-dev). Checked with the master branch of
November 2025 (commit acb56d9, 3rdParty 1168b8e); the release v2.1.3 refuses these SSP files
(``[getResourceNode] Failed to find node ""``). :func:`omsimulator` finds the binary through
the ``OMSIMULATOR`` environment variable or ``PATH``.

What OMSimulator needs from the SSP, and gets from :mod:`scenarios.interop.ssp` and the FMUs:

* its system annotation (``oms:FixedStepMaster description="oms-ma"`` with the step), which
  its command line needs to build the system;
* the FMUs' ``InitialUnknowns`` with their real ``dependencies`` (an omitted attribute means
  "every input", and OMSimulator then sees an algebraic loop through the controllers).

Its command line takes the stop time from ``--stopTime`` (default 1 s; the SSD's
DefaultExperiment is ignored) and exits with 0 even when initialization fails, so
:func:`run_omsimulator` reads the log for ``error:``. Its fixed-step master transfers the
connections in the dependency order of the declared outputs: Gauss-Seidel, as the project's
master. The result CSV has two rows per time (before and after the transfers of the
connections), and at the stop time more, after it stepped the FMUs once more (a controller's
next command shows there): the second row of each time is the one that corresponds to the
master's record.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..catalog import Scenario
from ..paths import FMU_DIR
from ..results import RunResult, read_csv
from .ssp import export_ssp


class OMSimulatorError(RuntimeError):
    """OMSimulator is missing, refused the system or failed."""


def omsimulator() -> str | None:
    """Path of OMSimulator's command line (``$OMSIMULATOR``, else ``PATH``), or ``None``."""
    return os.environ.get("OMSIMULATOR") or shutil.which("OMSimulator")


def run_omsimulator(scenario: Scenario, record: list[str] | tuple[str, ...], parameters: dict[str, Any] | None = None,
                    step: float | None = None, fmu_dir: Path = FMU_DIR, timeout: float = 900.0) -> RunResult:
    """Export ``scenario`` as SSP, run it with OMSimulator's command line, return the ``record`` signals.

    Times are OMSimulator's (one row per step, the last of its two rows per time).
    """
    binary = omsimulator()
    if binary is None:
        raise OMSimulatorError("OMSimulator not found: set OMSIMULATOR or put it on PATH (see the module docstring)")
    params = scenario.variant_parameters() if parameters is None else parameters
    with tempfile.TemporaryDirectory() as tmp:
        ssp = export_ssp(scenario, Path(tmp) / f"{scenario.name}.ssp", params, fmu_dir=fmu_dir, step=step,
                         record=record)
        result = Path(tmp) / "res.csv"
        proc = subprocess.run([binary, str(ssp), f"--stopTime={scenario.stop_time!r}", f"--resultFile={result}"],
                              capture_output=True, text=True, timeout=timeout, cwd=tmp)
        log = proc.stdout + proc.stderr
        errors = [line for line in log.splitlines() if line.startswith("error:")]
        if proc.returncode != 0 or errors or not result.exists():
            tail = "\n".join((errors or log.strip().splitlines())[-10:])
            raise OMSimulatorError(f"OMSimulator exited with {proc.returncode}:\n{tail}")
        time, data = read_csv(result)
    starts = np.nonzero(np.r_[True, time[1:] != time[:-1]])[0]
    ends = np.r_[starts[1:], len(time)]
    rows = np.where(ends - starts > 1, starts + 1, starts)  # the second row of each time (or its only one)
    prefix = f"{scenario.name}.{scenario.name}."
    missing = [r for r in record if prefix + r not in data]
    if missing:
        raise OMSimulatorError(f"OMSimulator's result has no {', '.join(missing)}")
    return RunResult(time[rows], {r: data[prefix + r][rows] for r in record}, None, {"engine": "OMSimulator"})
