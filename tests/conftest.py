"""Shared fixtures: the FMUs are built once per test session, into fmus/; the C host and the FMUs unzipped for it."""

from __future__ import annotations

from pathlib import Path

import pytest

from scenarios import build
from tests import c_host


@pytest.fixture(scope="session")
def fmus() -> dict[str, Path]:
    """Build every FMU of the project (as ``python -m scenarios build`` does) and return their paths."""
    paths = build.build_all()
    return {p.stem: p for p in paths}


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    """The project's C host (tests/hosts/fmu_host.c) built for linux64; the test skips without gcc."""
    exe = c_host.build(tmp_path_factory.mktemp("host"))
    if exe is None:
        pytest.skip("no C compiler (gcc: apt install gcc)")
    return exe


@pytest.fixture(scope="module")
def extracted(fmus, tmp_path_factory) -> dict[str, c_host.Extracted]:
    """Every FMU of the session, unzipped for the C host."""
    return c_host.extract_all(fmus, tmp_path_factory.mktemp("extracted"))
