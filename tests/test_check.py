"""Scenarios in a user's CI: criteria, ``check``, JUnit XML and JSON, users' own scenario files, one-line errors.

The CI path end to end: ``check`` on a scenario that passes, one that fails and a user's TOML file, with the
JUnit XML parsed back and the exit codes asserted; every mistake a user can make answered in one line,
with no traceback.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from scenarios.catalog import SCENARIOS, Phase, Scenario, by_name
from scenarios.cli import main
from scenarios.criteria import CriterionError, judge, parse
from scenarios.report.metrics import METRIC_NAMES, PhaseMetrics
from scenarios.scenario_file import load_scenario
from scenarios.validate import ScenarioError, check_scenario

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def _metrics(phase: str, **values: float) -> PhaseMetrics:
    return PhaseMetrics(phase, **{n: values.get(n, 0.0) for n in METRIC_NAMES})


# ------------------------------------------------------------------------------------------------ criteria
def test_a_criterion_reads_a_metric_an_operator_and_a_limit_or_another_metric():
    c = parse(" ABC.rms_settled<0.05 ", ["PID", "ABC"], [""])
    assert (c.metric.phase, c.metric.metric, c.op, c.limit, c.variant) == ("ABC", "rms_settled", "<", 0.05, None)
    c = parse("tracking-4096:ABC.rms_settled <= 2*tracking-exact:ABC.rms_settled", ["PID", "ABC"],
              ["tracking-4096", "tracking-exact"])
    assert (c.variant, c.factor, c.reference.variant) == ("tracking-4096", 2.0, "tracking-exact")
    assert parse("diverges", ["PID"], [""]).outcome == "diverges"


@pytest.mark.parametrize("text, needle", [
    ("ABC.rms < 1", "no metric 'rms' (metrics: iae,"),
    ("XYZ.rms_settled < 1", "no phase 'XYZ' (phases: PID, ABC)"),
    ("nope:ABC.iae < 1", "no variant 'nope' (variants: none"),
    ("ABC.iae ~ 1", "is not a criterion"),
    ("ABC.iae < abc", "neither a number nor"),
    ("ABC.iae < nan", "not a number"),
])
def test_a_criterion_that_cannot_be_read_says_why_in_one_line(text, needle):
    with pytest.raises(CriterionError) as err:
        parse(text, ["PID", "ABC"], [""])
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_judge_passes_fails_skips_and_expects_every_run_to_complete_unless_it_diverges():
    crit = [parse(t, ["PID", "ABC"], ["a", "b"]) for t in ("ABC.iae < 1", "a:ABC.iae <= 0.5*b:ABC.iae", "b:diverges")]
    runs = {"a": (None, [_metrics("ABC", iae=0.4)]), "b": ("diverged at t = 3.000 s: x", [_metrics("ABC", iae=1.0)])}
    verdicts = {(v.criterion.text, v.variant): v for v in judge(crit, runs)}
    assert verdicts[("completes", "a")].passed and verdicts[("b:diverges", "b")].passed
    assert verdicts[("ABC.iae < 1", "a")].passed and not verdicts[("ABC.iae < 1", "b")].passed
    assert verdicts[("a:ABC.iae <= 0.5*b:ABC.iae", "a")].passed  # 0.4 <= 0.5
    # a variant that did not run: the criteria that read it are skipped, not failed
    only_a = judge(crit, {"a": runs["a"]})
    skipped = [v for v in only_a if v.passed is None]
    assert [v.criterion.text for v in skipped] == ["a:ABC.iae <= 0.5*b:ABC.iae"]
    assert "b did not run" in skipped[0].said()
    # a metric that is not a number (the phase did not end) fails its criterion
    nan = judge(crit[:1], {"a": (None, [_metrics("ABC", iae=math.nan)])})
    assert [v.passed for v in nan] == [True, False]


def test_every_catalog_scenario_declares_criteria_that_parse():
    for s in SCENARIOS.values():
        assert s.criteria, s.name
        for text in s.criteria:
            parse(text, [p.label for p in s.phases], s.labels)


def test_a_catalog_refuses_a_name_given_twice():
    assert list(by_name(SCENARIOS["paper"], SCENARIOS["rig"])) == ["paper", "rig"]
    with pytest.raises(ValueError, match="'paper'"):
        by_name(SCENARIOS["paper"], SCENARIOS["rig"], SCENARIOS["paper"])


# ------------------------------------------------------------------------------------------------ check, CLI
def _junit(path: Path) -> dict[str, dict[str, str]]:
    """{testcase name (classname/name): 'pass'|'failure'|'skipped'} of a JUnit XML file."""
    root = ET.parse(path).getroot()
    assert root.tag == "testsuites"
    out = {}
    for case in root.iter("testcase"):
        kind = "pass"
        for child in case:
            if child.tag in ("failure", "skipped"):
                kind = child.tag
        out[f"{case.get('classname')}/{case.get('name')}"] = kind
    return out


def test_check_passes_fails_and_writes_junit_and_json(fmus, tmp_path, capsys):
    junit, summary = tmp_path / "check.xml", tmp_path / "check.json"
    code = main(["check", "paper", "--stop-time", "4", "--no-plot", "--no-progress", "--out", str(tmp_path),
                 "--junit", str(junit), "--json", str(summary)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "PASS  paper: ABC.settling_time <= 0: ABC.settling_time = 0 s, limit <= 0" in out
    cases = _junit(junit)
    assert cases == {"paper/completes": "pass", "paper/ABC.settling_time <= 0": "pass",
                     "paper/ABC.saturated <= 0": "pass"}
    data = json.loads(summary.read_text())
    assert data["passed"] is True and data["counts"] == {"PASS": 3, "FAIL": 0, "SKIP": 0}
    # an --expect that the run cannot meet: exit 1, a failure in the XML with the figure and the limit
    code = main(["check", "paper", "--stop-time", "4", "--no-plot", "--no-progress", "--out", str(tmp_path),
                 "--expect", "PID.rms_settled < 1e-6", "--junit", str(junit)])
    out = capsys.readouterr().out
    assert code == 1
    assert "FAIL  paper: PID.rms_settled < 1e-6: PID.rms_settled = " in out and "check: 3 passed, 1 failed" in out
    failures = [c for c in ET.parse(junit).getroot().iter("failure")]
    assert len(failures) == 1 and "limit < 1e-06" in failures[0].get("message")


def test_check_of_a_scenario_that_must_diverge(fmus, tmp_path, capsys):
    code = main(["check", "paper-as-printed", "--stop-time", "4", "--no-plot", "--no-progress", "--out",
                 str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0 and "PASS  paper-as-printed: diverges: diverged at t = " in out


def test_check_of_a_users_toml_file_in_a_child_process(fmus, tmp_path):
    """As a user's CI runs it: a subprocess, the exit code, the XML parsed back."""
    junit = tmp_path / "junit.xml"
    proc = subprocess.run([sys.executable, "-m", "scenarios", "check", "--file",
                           str(EXAMPLES / "paper-other-gains.toml"), "--stop-time", "4", "--out", str(tmp_path),
                           "--junit", str(junit)],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    cases = _junit(junit)
    assert set(cases.values()) == {"pass"}
    assert "paper-other-gains.wide-backlash/ABC.settling_time <= 0" in cases
    assert (tmp_path / "paper-other-gains-T4" / "paper-other-gains.png").exists()  # the figure, for the artifacts


def test_the_examples_pytest_file_runs(fmus, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           str(EXAMPLES / "test_my_scenarios.py")], capture_output=True, text=True, cwd=tmp_path,
                          env={**os.environ, "DRIVE_FMUS_CHECK_STOP_TIME": "4",
                               "DRIVE_FMUS_CHECK_RESULTS": str(tmp_path / "results")})
    assert proc.returncode == 0, proc.stdout + proc.stderr


# ------------------------------------------------------------------------------------------------ users' files
def _toml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "my.toml"
    path.write_text(text)
    return path


def test_a_toml_scenario_with_a_base_changes_only_what_it_gives(fmus, tmp_path):
    s = load_scenario(_toml(tmp_path, 'base = "paper"\nstop_time = 20.0\ncriteria = ["ABC.iae < 1"]\n'
                                      '[parameters]\nabc.c2 = 90.0\n[variants]\none = {}\ntwo.plant.delta = 0.01\n'))
    assert s.name == "my" and s.stop_time == 20.0 and s.parameters["abc.c2"] == 90.0
    assert s.parameters["switch.t_switch"] == 10.0 and s.phases[1] == Phase("ABC", 10.0, 20.0)  # scaled
    assert s.variants == (("one", {}), ("two", {"plant.delta": 0.01})) and s.criteria == ("ABC.iae < 1",)
    assert s.components == SCENARIOS["paper"].components and s.connections == SCENARIOS["paper"].connections
    check_scenario(s, "my.toml")


@pytest.mark.parametrize("text, needle", [
    ('base = "papr"', "my.toml: base: no scenario 'papr' (scenarios: paper,"),
    ('base = "paper"\nstop_tme = 3', "my.toml: unknown key stop_tme (keys: name, base,"),
    ('base = "paper"\nstop_time = -3', "my.toml: stop_time: give a finite number > 0, not -3"),
    ('base = "paper"\n[parameters]\nplnt.delta = 0.01', "my.toml: parameters: 'plnt.delta': no component 'plnt'"),
    ('base = "paper"\n[parameters]\nplant.dlta = 0.01', "DrivePlant has no variable 'dlta' (parameters or inputs:"),
    ('base = "paper"\n[parameters]\nplant.delta = true', "'plant.delta' is Real: give a number, not True"),
    ('base = "paper"\n[parameters]\nabc.track = 1', "'abc.track' is Boolean: give true or false, not 1"),
    ('base = "paper"\n[parameters]\nplant.omega2 = 1.0', "'plant.omega2' is an output, not a parameter or an input"),
    ('base = "paper"\n[components]\nplant = "DrivePlnt"', "components.plant: 'DrivePlnt' is neither a project FMU"),
    ('base = "paper"\n[components]\nplant = "nowhere.fmu"', "components.plant: no FMU file"),
    ('base = "paper"\nconnections = [["ref.y_d", "pid.r"], ["plant.omega2"]]', "connections[1]: give a pair"),
    ('base = "paper"\nconnections = [["ref.y_d", "pid.rr"]]', "connections[0] (to): 'pid.rr': PIDController has no "
                                                              "variable 'rr' (inputs:"),
    ('base = "paper"\nconnections = [["pid.r", "plant.u_a"]]', "connections[0] (from): 'pid.r' is an input, not an "
                                                               "output"),
    ('base = "paper"\nconnections = [["switch.pid_active", "plant.u_a"]]', "'switch.pid_active' is Boolean and "
                                                                           "'plant.u_a' is Real"),
    ('base = "paper"\ncriteria = ["ABC.rms < 1"]', "my.toml: criteria: 'ABC.rms < 1': no metric 'rms'"),
    ('base = "paper"\nrecord = ["plant.omega9"]', "my.toml: record: 'plant.omega9': DrivePlant has no variable"),
    ('base = "paper"\n[[phases]]\nlabel = "X"\nstart = 5.0\nend = 500.0', "phases[0] 'X': 5 to 500 s is not a window"),
    ('stop_time = 1.0', "my.toml: without 'base', give components, connections, phases"),
    ('base = "paper"\nstop_time = ', "my.toml: not valid TOML"),
])
def test_a_mistake_in_a_users_file_is_one_line_naming_the_file_the_key_and_what_is_allowed(fmus, tmp_path, text,
                                                                                         needle):
    path = _toml(tmp_path, text)
    with pytest.raises(ScenarioError) as err:
        check_scenario(load_scenario(path), str(path))
    message = str(err.value)
    assert needle in message and "\n" not in message, message
    assert str(path) in message


def test_a_python_scenario_script(fmus, tmp_path):
    script = tmp_path / "mine.py"
    script.write_text("from scenarios import SCENARIOS\nfrom dataclasses import replace\n"
                      "scenario = replace(SCENARIOS['paper'], name='mine', criteria=('ABC.saturated <= 0',))\n")
    s = load_scenario(script)
    assert s.name == "mine" and s.criteria == ("ABC.saturated <= 0",)
    script.write_text("x = 1\n")
    with pytest.raises(ScenarioError, match="must leave a Scenario in a variable named 'scenario'"):
        load_scenario(script)
    script.write_text("raise RuntimeError('boom')\n")
    with pytest.raises(ScenarioError, match="the script failed: RuntimeError: boom"):
        load_scenario(script)


def test_a_scenario_of_the_users_own_fmus_without_a_base(fmus, tmp_path):
    """Components as .fmu files beside the scenario, a wiring of its own: the reference into the PID, the plant."""
    import shutil

    for m in ("DrivePlant", "ReferenceGenerator", "PIDController"):
        shutil.copy(fmus[m], tmp_path / f"My{m}.fmu")
    path = _toml(tmp_path, '''
stop_time = 2.0
criteria = ["PID.settling_time < 1.9"]
connections = [["ref.y_d", "pid.r"], ["plant.omega1", "pid.omega1"], ["plant.omega2", "pid.omega2"],
               ["pid.u", "plant.u_a"], ["pid.u", "pid.u_track"]]
[components]
plant = "MyDrivePlant.fmu"
ref = "MyReferenceGenerator.fmu"
pid = "MyPIDController.fmu"
[parameters]
ref.y0 = 10.0
[[phases]]
label = "PID"
start = 0.0
end = 2.0
''')
    s = load_scenario(path)
    assert s.components["plant"] == str(tmp_path / "MyDrivePlant.fmu")
    assert s.record == ("ref.y_d", "plant.omega1", "plant.omega2", "pid.u")
    code = main(["check", "--file", str(path), "--no-plot", "--no-progress", "--out", str(tmp_path / "out")])
    assert code == 0


# ------------------------------------------------------------------------------------------------ one-line errors
@pytest.mark.parametrize("args, needle", [
    (["run", "paper", "--set", "plnt.delta=0.03"], "--set: 'plnt.delta': no component 'plnt'"),
    (["run", "paper", "--set", "plant.delta=true"], "'plant.delta' is Real: give a number, not True"),
    (["run", "paper", "--variant", "nosuch"], "paper has no variant nosuch (variants: none: it has one unnamed"),
    (["run", "rig", "--variant", "nosuch"], "rig has no variant nosuch (variants: paper-exact, paper-4096,"),
    (["run", "paper", "--record", "plant.omega9"], "--record: 'plant.omega9': DrivePlant has no variable 'omega9'"),
    (["run", "paper", "--output-interval", "0.0015"], "--output-interval: 0.0015 s is not a whole multiple of the "
                                                      "step 0.001 s"),
    (["check", "paper", "--expect", "ABC.rms<1"], "--expect: 'ABC.rms<1': no metric 'rms'"),
    (["run", "paper", "--engine", "libcosim", "--delay", "plant.u_a=1"], "--delay: the delays are the master's"),
    (["run", "paper", "--engine", "libcosim", "--ordering", "jacobi"], "--ordering: libcosim has its own"),
    (["run", "--file", "nowhere.toml"], "nowhere.toml: no such file"),
    (["run"], "give a scenario's name (see `list`) or --file my.toml"),
    (["sweep", "paper", "--grid", "plnt.alpha=0:1:2"], "--grid: 'plnt.alpha': no component 'plnt'"),
    (["sweep", "paper", "--set", "plant.delta=true"], "'plant.delta' is Real: give a number, not True"),
])
def test_a_users_mistake_is_one_line_and_no_traceback(fmus, args, needle, capsys):
    code = main([*args, "--stop-time", "1", "--no-plot"])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err


def test_a_missing_extra_is_named_in_one_line(monkeypatch):
    import importlib.util

    from scenarios.paths import require

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "libcosimpy" else real(name, *a))
    with pytest.raises(RuntimeError) as err:
        require("libcosimpy", "libcosim")
    assert str(err.value) == ("libcosim needs the package libcosimpy, of the extra [interop]: "
                              "pip install -e '.[interop]'")


def test_a_shortened_scenario_says_so_in_its_description():
    s = SCENARIOS["paper"].shortened(20.0)
    assert "PID for 50 s" in s.description and "Run over 20 s instead of 100 s" in s.description


def test_runs_of_other_settings_keep_their_own_folder():
    from scenarios.run import RunSettings

    paper = SCENARIOS["paper"]
    assert RunSettings().folder(paper) == "paper"
    assert RunSettings(stop_time=100.0).folder(paper) == "paper"
    assert RunSettings(stop_time=20.0, ordering="jacobi").folder(paper) == "paper-T20-jacobi"
    a = RunSettings(overrides={"plant.delta": 0.01}).folder(paper)
    b = RunSettings(overrides={"plant.delta": 0.02}).folder(paper)
    assert a.startswith("paper-set-") and a != b


def test_public_api():
    import scenarios

    for name in ("Scenario", "Phase", "SCENARIOS", "RunSettings", "run_scenario", "check", "load_scenario"):
        assert getattr(scenarios, name) is not None
    assert scenarios.Scenario is Scenario


def test_a_progress_bar_on_a_terminal_and_none_in_a_ci_log(fmus, tmp_path, capsys):
    from scenarios.run import RunSettings, run_scenario

    run_scenario(SCENARIOS["paper"], tmp_path / "bar", RunSettings(stop_time=1.0), plot=False, progress=True)
    assert "s simulated" in capsys.readouterr().err  # what a terminal shows
    proc = subprocess.run([sys.executable, "-m", "scenarios", "run", "paper", "--stop-time", "1", "--no-plot",
                           "--out", str(tmp_path / "ci")], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0 and "simulated" not in proc.stderr  # stderr a pipe: no bar
