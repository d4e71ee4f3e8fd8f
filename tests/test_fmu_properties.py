"""Every settable variable of every FMU, in every mode, against bad and valid values (hypothesis).

The checks are generated from each FMU's modelDescription by :mod:`tests.fmu_fuzz`, which runs
in a child process per FMU: a crash (an abort, a segfault) is a failed test, not a dead run.
A new variable is covered without new test code.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from scenarios.build import FMUS

pytestmark = pytest.mark.slow  # about 15 s for the five FMUs


@pytest.mark.parametrize("name", [s.model_identifier for s in FMUS])
def test_setters_and_getters_of_every_variable(fmus, name):
    proc = subprocess.run([sys.executable, "-W", "ignore", "-m", "tests.fmu_fuzz", str(fmus[name])],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode in (0, 1), f"the child died with {proc.returncode}: {proc.stderr[-2000:]}"
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    counts = report["counts"]
    # every kind of check ran, many times
    assert counts["refused"] > 100 and counts["accepted"] > 100 and counts["getter"] > 50, counts
    assert counts["named"] >= counts["refused"] // 2 and counts["unchanged"] > 100, counts
    assert report["failures"] == [], "\n".join(report["failures"][:30])
