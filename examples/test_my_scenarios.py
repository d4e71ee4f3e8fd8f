"""Copy this file into your project's tests: your scenarios, judged against their criteria, in your CI.

    pip install "drive-fmus @ git+https://..."   # or: pip install -e path/to/drive-fmus
    pytest test_my_scenarios.py --junitxml=pytest.xml

Each scenario runs as ``python -m scenarios check`` runs it; its files (CSV, metrics, figure) and a
JUnit XML of its criteria go to ``check-results/`` beside this file (or ``$DRIVE_FMUS_CHECK_RESULTS``),
for the CI to keep as artifacts. Set ``DRIVE_FMUS_CHECK_STOP_TIME`` (seconds) for shortened runs, the
switch scaled with them.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from scenarios import RunSettings, check, load_scenario

HERE = Path(__file__).resolve().parent
#: Your scenario files (TOML or Python), next to this file.
SCENARIO_FILES = sorted(HERE.glob("*.toml")) + sorted(HERE.glob("*/*.toml"))
RESULTS = Path(os.environ.get("DRIVE_FMUS_CHECK_RESULTS", HERE / "check-results"))
STOP_TIME = float(os.environ.get("DRIVE_FMUS_CHECK_STOP_TIME", "0")) or None


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.stem)
def test_scenario_meets_its_criteria(path: Path) -> None:
    result = check([(load_scenario(path), str(path))], RunSettings(stop_time=STOP_TIME), out_root=RESULTS,
                   junit=RESULTS / f"{path.stem}.xml")
    assert result.passed, "\n".join(line for r in result.reports for line in r.lines() if not line.startswith("PASS"))
