"""The FMUs' readmes describe the FMUs as they are."""

from __future__ import annotations

from scenarios.build.docs import begin, variables_markdown
from scenarios.build.fmus import FMUS
from scenarios.paths import ROOT


def test_variable_tables_are_current() -> None:
    """Each readme's generated tables equal what the FMU class declares (`python -m scenarios docs`)."""
    for spec in FMUS:
        text = (ROOT / spec.readme).read_text()
        assert variables_markdown(spec) in text, f"{spec.readme} is out of date: run `python -m scenarios docs`"


def test_tables_name_every_variable() -> None:
    """The generator is not vacuous: every declared variable has its row, with its rule where it has one."""
    spec = next(s for s in FMUS if s.model_identifier == "DrivePlant")
    section = variables_markdown(spec)
    assert section.startswith(begin("DrivePlant"))
    for name in ("J1", "delta", "u_a", "M_load", "omega1", "Ir", "stick"):
        assert f"| `{name}` |" in section
    assert "| `J1` | parameter, fixed | Real | kg.m2 | 0.001 | > 0 |" in section
    assert "| `delta` | parameter, fixed | Real | rad | 0.02 | ≥ 0 |" in section
    assert "| `Ir` | Real | A | `u_a` |" in section
    assert "a*delta < 1 with the smooth shaft" in section
