"""The win64 FMUs under Wine: in FMPy on the official Windows CPython, and in a C host with no Python.

The test bed (tests/wine.py) is built once, from PyPI, where Wine and MinGW-w64 are installed;
otherwise these tests skip and say what to install. The FMUs' win64 binary is the project's
(fmu_common/native, cross-compiled with MinGW-w64): the same search for a Python, the same
statuses and log lines as on Linux.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from fmpy import simulate_fmu

from scenarios.build import FMUS
from scenarios.catalog import SCENARIOS
from tests import c_host, wine
from tests.closed_loop import COMPARED, max_scaled_difference, run_master
from tests.test_runtime import script

pytestmark = [pytest.mark.slow, pytest.mark.skipif(wine.missing() is not None,
                                                   reason=f"Windows tests need Wine: {wine.missing()}")]
NAMES = [s.model_identifier for s in FMUS]
ROOT = wine.ROOT


@pytest.fixture(scope="module")
def bed():
    return wine.setup()


@pytest.fixture(scope="module")
def host_exe(tmp_path_factory):
    return c_host.build(tmp_path_factory.mktemp("win_host"), "win64")


def _host(bed, exe, fmus, commands, **env):
    return c_host.run(exe, fmus, commands, env=bed.env(**env), wine=["wine"])


def test_every_fmu_validates_and_simulates_in_fmpy_on_windows(bed, fmus, tmp_path):
    """fmpy validate (no problems) and fmpy simulate (the default experiment, 0.2 s) on the Windows Python."""
    script = tmp_path / "simulate.py"
    script.write_text('''
import json, sys
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu
out = {}
for path in sys.argv[1:]:
    problems = validate_fmu(path)
    res = simulate_fmu(path, stop_time=0.2, output_interval=1e-3)
    out[path] = {"problems": problems, "names": list(res.dtype.names),
                 "rows": [list(map(float, r)) for r in res.tolist()]}
print(json.dumps(out))
''')
    paths = [wine.windows_path(fmus[n]) for n in NAMES]
    proc = bed.python([wine.windows_path(script), *paths], timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads(proc.stdout.strip().splitlines()[-1])
    for name, path in zip(NAMES, paths, strict=True):
        got = results[path]
        assert got["problems"] == [], (name, got["problems"])
        linux = simulate_fmu(str(fmus[name]), stop_time=0.2, output_interval=1e-3)
        assert got["names"] == list(linux.dtype.names)
        want = np.array([list(map(float, r)) for r in linux.tolist()])
        assert np.max(np.abs(np.array(got["rows"]) - want)) <= 1e-12 * max(1.0, np.max(np.abs(want))), name


def test_paper_on_the_windows_python_matches_linux(bed, fmus, tmp_path):
    """The master (on FMPy) runs the five win64 FMUs in the Windows Python: 20 s of `paper`, within 1e-9 of Linux."""
    stop = 20.0
    script = tmp_path / "paper.py"
    script.write_text(f'''
import json, sys
sys.path.insert(0, {wine.windows_path(ROOT)!r})
from scenarios.catalog import SCENARIOS
from scenarios.master import Master
scenario = SCENARIOS["paper"].shortened({stop!r})
master = Master(scenario.components, list(scenario.connections), scenario.variant_parameters(),
                extract_dir=sys.argv[1])
res = master.run(scenario.stop_time, scenario.step, record={list(COMPARED)!r})
print(json.dumps({{"stopped": res.stopped, "data": {{k: v.tolist() for k, v in res.data.items()}}}}))
''')
    proc = bed.python([wine.windows_path(script), wine.windows_path(tmp_path / "extracted")], timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    windows = json.loads(proc.stdout.strip().splitlines()[-1])
    assert windows["stopped"] is None
    linux = run_master(SCENARIOS["paper"].shortened(stop), "gauss-seidel")
    data = {k: np.array(v) for k, v in windows["data"].items()}
    assert max_scaled_difference(data, linux.data, COMPARED) <= 1e-9


@pytest.mark.parametrize("search", ["DRIVE_FMU_PYTHON", "PATH", "registry"])
def test_a_c_host_with_no_python_runs_every_win64_fmu(bed, host_exe, host, extracted, search):
    """The C host has no Python in its process: each FMU starts the Windows CPython itself, found three ways."""
    env = {"DRIVE_FMU_PYTHON": bed.dll} if search == "DRIVE_FMU_PYTHON" else {}
    if search == "PATH":
        env["WINEPATH"] = wine.windows_path(bed.python_dir)
    key = r"HKCU\Software\Python\PythonCore\3.11\InstallPath"
    if search == "registry":
        assert bed.run(["reg", "add", key, "/ve", "/d", wine.windows_path(bed.python_dir), "/f"]).returncode == 0
    try:
        # all seven in one process: one interpreter for them
        run = _host(bed, host_exe, [(extracted[n], n) for n in NAMES],
                    [*(c for n in NAMES for c in script(extracted[n], n)[:-1]), "pythons"], **env)
        assert run.answer("pythons") == "1", run.stdout[-3000:]
        for name in NAMES:
            fmu = extracted[name]
            assert run.answer("instantiate", name) == "ok" and run.answer("run", name) == "0", run.stdout[-3000:]
            want = np.array(c_host.run(host, [(fmu, "l")], script(fmu)).rows["l"])
            got = np.array(run.rows[name])
            assert np.max(np.abs(got - want)) <= 1e-12 * max(1.0, np.max(np.abs(want))), name
    finally:
        if search == "registry":
            bed.run(["reg", "delete", key, "/f"])


def test_bad_input_is_an_error_with_a_log_line_on_windows(bed, host_exe, extracted):
    """pythonfmu's own win64 binary answered OK to these; the project's answers fmi2Error, as on Linux."""
    plant = extracted["DrivePlant"]
    vr = plant.vr
    run = _host(bed, host_exe, [(plant, "w")],
                ["init", "exit", f"real:{vr['u_a']}=nan", f"real:{vr['delta']}=0.03", "dostep:0:-1",
                 "dostep:0:0.001", f"get:{vr['omega1']}", "get:999999", "free"], DRIVE_FMU_PYTHON=bed.dll)
    answers = {c: a for _, c, a in run.statuses}
    assert answers[f"real:{vr['u_a']}=nan"] == "3"  # an input must be finite
    assert answers[f"real:{vr['delta']}=0.03"] == "3"  # a fixed parameter while stepping
    assert answers["dostep:0:-1"] == "3"
    assert answers["dostep:0:0.001"] == "0" and answers[f"get:{vr['omega1']}"].startswith("0 ")  # still usable
    assert answers["get:999999"].startswith("3 ")
    errors = [m for _, s, m in run.log if s == 3]
    assert len(errors) == 4 and "u_a = nan" in errors[0] and "h = -1.0" in errors[2], errors


def test_no_python_on_windows_is_null_and_one_log_line(bed, host_exe, extracted):
    run = _host(bed, host_exe, [(extracted["DrivePlant"], "w")], ["init"])
    assert run.returncode == 2 and run.answer("instantiate") == "NULL"
    (line,) = run.log
    assert "python311.dll: not found" in line[2] and "DRIVE_FMU_PYTHON" in line[2]
