"""The FMUs' run-time environment on Linux: each finds and starts its own Python, in any host.

A C host of the project's own (tests/hosts/fmu_host.c) loads the FMUs in a child process with
no environment at all (as ``env -i``), or with ``DRIVE_FMU_PYTHON`` pointing at one library:
the interpreters of every supported version found on the machine, one without numpy, an
unsupported one, nothing. A Python host brings its own interpreter, and no second one comes in.
"""

from __future__ import annotations

import glob
import os
import re
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from scenarios.build import FMUS
from tests import c_host
from tests.fmu_util import Instance

NAMES = [s.model_identifier for s in FMUS]
STEPS, H = 5, 1e-3
#: Inputs set before the steps (so that the outputs move); anything not named keeps its start value.
INPUTS = {
    "DrivePlant": {"u_a": 3.0, "M_load": 0.01},
    "BacksteppingController": {"omega2": 9.0, "x2": 0.03, "x3": 0.1, "y_d": 10.0},
    "PIDController": {"r": 10.0, "omega1": 9.0, "omega2": 8.5},
    "ControlSwitch": {"u_pid": 1.0, "u_abc": 2.0},
    "ReferenceGenerator": {},
    "Sensors": {"q1": 0.5, "q2": 0.4, "omega1": 3.0},
    "DriveObserver": {"q1_m": 0.01, "q2_m": 0.005, "u_a": 2.0},
    "ClosedLoop": {"M_load": 0.01},
    "ClosedLoopExternalReference": {"y_d": 10.0, "dy_d": 1.0},
}


def _pyenv_libraries() -> dict[str, str]:
    """version -> a shared libpython of that CPython on this machine (pyenv's builds)."""
    found = {}
    for path in sorted(glob.glob(os.path.expanduser("~/.pyenv/versions/3.*/lib/libpython3.*.so.1.0"))):
        minor = re.match(r"libpython3\.(\d+)", Path(path).name)[1]
        found.setdefault(f"3.{minor}", path)
    return found


LIBRARIES = _pyenv_libraries()
SYSTEM_LIBPYTHON = next(iter(sorted(glob.glob("/usr/lib/x86_64-linux-gnu/libpython3.1[1-3].so.1.0"))), None)


def script(fmu: c_host.Extracted, instance: str | None = None) -> list[str]:
    """Initialize with INPUTS, run STEPS steps recording every Real output, free; for ``instance`` if named."""
    sets = [f"real:{fmu.vr[k]}={v!r}" for k, v in INPUTS[fmu.model].items()]
    commands = ["init", *sets, "exit", f"run:{H}:{STEPS}:" + ",".join(str(fmu.vr[o]) for o in fmu.outputs), "free"]
    return commands if instance is None else [f"@{instance}:{c}" for c in commands]


def _fmpy_rows(fmu_path: Path, fmu: c_host.Extracted) -> list[list[float]]:
    """The same script through FMPy in this process: the reference."""
    inst = Instance(fmu_path, "ref")
    inst.init(INPUTS[fmu.model])
    rows = [[0.0, *inst.get(*fmu.outputs)]]
    for k in range(STEPS):
        inst.fmu.doStep(k * H, H)
        rows.append([(k + 1) * H, *inst.get(*fmu.outputs)])
    inst.free()
    return rows


@pytest.mark.parametrize("name", NAMES)
def test_a_c_host_with_no_environment_runs_every_fmu(fmus, host, extracted, name):
    """No LD_PRELOAD, no PYTHONHOME, no PYTHONPATH, no PATH: the FMU's results are FMPy's, bit for bit."""
    fmu = extracted[name]
    run = c_host.run(host, [(fmu, "c")], script(fmu), env={})
    assert run.returncode == 0 and run.answer("instantiate") == "ok", run.stdout[-2000:]
    assert run.answer("run") == "0" and not [m for _, s, m in run.log if s >= 2], run.log
    assert run.rows["c"] == _fmpy_rows(fmus[name], fmu)


@pytest.mark.parametrize("version", sorted(LIBRARIES))
def test_drive_fmu_python_chooses_the_interpreter(fmus, host, extracted, version):
    """Each CPython minor version on the machine runs the FMUs (built by this one), isolated from its packages."""
    lib = LIBRARIES[version]
    minor = int(version.split(".")[1])
    plant = extracted["DrivePlant"]
    run = c_host.run(host, [(plant, "c")], [*script(plant)[:-1], "pythons", "free"],
                     env={"DRIVE_FMU_PYTHON": lib, "PYTHONPATH": "/nonexistent", "PYTHONHOME": "/nonexistent"})
    if 11 <= minor <= 13:
        assert run.answer("instantiate") == "ok", run.stdout[-2000:]
        assert run.answer("pythons") == "1"
        assert run.rows["c"] == _fmpy_rows(fmus["DrivePlant"], plant)  # libm's tanh and exp, the same arithmetic
    else:  # refused before anything ran, with the reason
        assert run.returncode == 2 and run.answer("instantiate") == "NULL"
        (line,) = [m for _, _, m in run.log]
        assert f"version {version}, not 3.11-3.13" in line and "DRIVE_FMU_PYTHON" in line


@pytest.mark.skipif(SYSTEM_LIBPYTHON is None, reason="no system libpython3.11-3.13 (Debian: apt install libpython3.11)")
def test_the_standard_search_finds_the_system_python_without_numpy(fmus, host, extracted, tmp_path):
    """An FMU without the record of the Python that built it falls back to the standard names (the loader's path).

    Debian's system Python has no numpy; the FMUs need none.
    """
    plant = c_host.extract(fmus["DrivePlant"], tmp_path / "plant")
    (plant.dir / "resources" / "drive_fmu_python.txt").unlink()
    check = subprocess.run(["/usr/bin/python3", "-c", "import numpy"], capture_output=True)
    run = c_host.run(host, [(plant, "c")], [*script(plant)[:-1], "pythons", "free"], env={})
    assert run.answer("instantiate") == "ok", run.stdout[-2000:]
    assert run.answer("pythons") == "1" and check.returncode != 0  # the system's, which has no numpy
    assert run.rows["c"] == _fmpy_rows(fmus["DrivePlant"], plant)


def test_no_python_is_null_and_one_log_line(host, extracted):
    plant = extracted["DrivePlant"]
    run = c_host.run(host, [(plant, "c")], ["init"], env={"DRIVE_FMU_PYTHON": "/nonexistent/libpython3.12.so.1.0"})
    assert run.returncode == 2 and run.answer("instantiate") == "NULL"  # no crash: the host went on
    (line,) = run.log
    assert line[1] == 3 and "DRIVE_FMU_PYTHON=/nonexistent/libpython3.12.so.1.0: not found" in line[2]
    assert "set DRIVE_FMU_PYTHON" in line[2] and "undefined symbol" not in run.stdout


def test_without_a_logger_the_line_goes_to_stderr(host, extracted):
    plant = extracted["DrivePlant"]
    run = c_host.run(host, [(plant, "c")], [], env={"DRIVE_FMU_PYTHON": "/nonexistent"}, logger=False)
    assert run.returncode == 2 and run.log == []
    assert "c: cannot start Python: DRIVE_FMU_PYTHON=/nonexistent: not found" in run.stdout  # stderr


def test_five_fmus_started_at_once_share_one_interpreter(host, extracted):
    """Five FMUs (five copies of the binary) instantiated from five threads at once: one Python starts."""
    names = ["DrivePlant", "BacksteppingController", "PIDController", "ControlSwitch", "ReferenceGenerator"]
    for _ in range(3):
        run = c_host.run(host, [(extracted[n], n) for n in names], ["pythons"], env={}, parallel=True)
        answers = [a for _, c, a in run.statuses if c == "instantiate"]
        assert answers == ["ok"] * len(names), run.stdout[-2000:]
        assert run.answer("pythons") == "1"


@pytest.mark.skipif(len(LIBRARIES) < 2, reason="needs a second CPython's libpython (pyenv)")
def test_a_python_host_brings_no_second_interpreter(fmus):
    """In FMPy the FMUs use the host's interpreter, whatever DRIVE_FMU_PYTHON says."""
    own = f"{sys.version_info.major}.{sys.version_info.minor}"
    other = next(lib for v, lib in LIBRARIES.items() if v != own)
    code = f'''
import sys
sys.path.insert(0, {str(Path(__file__).resolve().parent.parent)!r})
from tests.fmu_util import Instance
for path in sys.argv[1:]:
    Instance(__import__("pathlib").Path(path), "x").init()
maps = open("/proc/self/maps").read().splitlines()
print(sorted({{line.split()[-1] for line in maps if "/libpython3" in line}}))
'''
    proc = subprocess.run([sys.executable, "-c", code, *map(str, fmus.values())], capture_output=True, text=True,
                          env={**os.environ, "DRIVE_FMU_PYTHON": other}, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    own_lib = os.path.realpath(os.path.join(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")))
    assert eval(proc.stdout.strip().splitlines()[-1]) == [own_lib]  # noqa: S307 - our own print of a list
