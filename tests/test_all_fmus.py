"""Checks every FMU of the project must pass, in the spirit of the FMI Reference FMUs' tests."""

from __future__ import annotations

import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from scenarios.build import FMUS
from tests.fmu_util import Instance

NAMES = [s.model_identifier for s in FMUS]


@pytest.mark.parametrize("name", NAMES)
def test_validate(fmus, name):
    assert validate_fmu(str(fmus[name])) == []


@pytest.mark.parametrize("name", NAMES)
def test_descriptions_units_and_structure(fmus, name):
    md = read_model_description(fmus[name])
    declared = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.unit is not None:
            assert v.unit in declared
    for u in md.outputs:
        # an explicit list, possibly empty, with a kind per entry (FMI Library crashes otherwise)
        assert u.dependencies is not None and len(u.dependencies) == len(u.dependenciesKind)
        assert all(d.causality == "input" for d in u.dependencies)
    # InitialUnknowns: every output, with the inputs it reads and (at most) the exact parameters
    knowns = {v.name for v in md.modelVariables if v.causality in ("input", "parameter")}
    outputs = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    assert {u.variable.name for u in md.initialUnknowns} == set(outputs)
    for u in md.initialUnknowns:
        assert u.dependencies is not None and len(u.dependencies) == len(u.dependenciesKind)
        deps = {d.name for d in u.dependencies}
        # an output computed in doStep may read inputs at initialization only (BacksteppingController.u_a)
        assert outputs[u.variable.name] <= deps <= knowns
    assert md.defaultExperiment is not None and md.defaultExperiment.stepSize is not None
    with zipfile.ZipFile(fmus[name]) as z:
        assert "documentation/index.html" in z.namelist()


@pytest.mark.parametrize("name", NAMES)
def test_simulate_with_defaults(fmus, name):
    """fmpy's defaults (the DefaultExperiment's step, no inputs): every step recorded, every output finite."""
    md = read_model_description(fmus[name])
    result = simulate_fmu(fmus[name], stop_time=1.0)
    assert len(result) == round(1.0 / float(md.defaultExperiment.stepSize)) + 1
    outputs = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    assert outputs and all(np.all(np.isfinite(result[n])) for n in outputs)


def test_module_names_are_unique_per_fmu(fmus):
    tops: dict[str, set[str]] = {}
    for name, path in ((n, fmus[n]) for n in NAMES):  # the pythonfmu FMUs (containers embed FMUs)
        with zipfile.ZipFile(path) as z:
            tops[name] = {n.split("/")[1] for n in z.namelist() if n.startswith("resources/") and n.count("/") > 1}
    for a in tops:
        for b in tops:
            if a < b:
                # pythonfmu bundles its own package in every FMU; everything else is per FMU
                assert tops[a] & tops[b] <= {"pythonfmu"}, (a, b, tops[a] & tops[b])


def test_all_fmus_in_one_process_run_their_own_code(fmus):
    """pythonfmu puts each FMU's resources/ on sys.path: the second FMU must not run the first's code."""
    code = (
        "import sys\n"
        "from tests.fmu_util import Instance\n"
        f"paths = {[str(fmus[n]) for n in NAMES]!r}\n"
        "insts = [Instance(__import__('pathlib').Path(p), f'i{k}') for k, p in enumerate(paths)]\n"
        "for i in insts:\n"
        "    i.init()\n"
        "    i.fmu.doStep(0.0, 1e-3)\n"
        "    print(i.md.modelName, type(i).__name__, sorted(i.vr)[:3])\n"
        "mods = sorted({m.split('.')[0] for m in sys.modules if m.split('.')[0].endswith(('_fmu_common',"
        " '_plant_fmu', '_controller_fmu'))})\n"
        "print(mods)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    for name in NAMES:
        assert name in out
        assert f"{name.lower()}_fmu_common" in out


#: Bad doStep arguments (t, h) and what the log must say: a step size that is not finite and > 0,
#: or a communication point that does not continue the last step.
_BAD_STEPS = [*((0.0, h, "step size") for h in (0.0, -1e-3, float("nan"), float("inf"))),
              *((t, 1e-3, "does not continue") for t in (float("nan"), float("inf"), -float("inf"), 0.5, -1e-3))]


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize(("t", "h", "said"), _BAD_STEPS)
def test_a_bad_step_is_an_error_for_every_fmu(fmus, name, t, h, said):
    inst = Instance(fmus[name])
    inst.init(MOVING[name])
    reals = _real_outputs(inst)
    before = inst.fmu.getReal(reals)
    with pytest.raises(Exception, match="status 3"):
        inst.fmu.doStep(t, h)
    assert any(said in m for m in inst.errors()), inst.log
    assert inst.fmu.getReal(reals) == before
    inst.fmu.doStep(0.0, 1e-3)  # the host can go on
    inst.free()


#: Start values under which every FMU's outputs move within the first 0.1 s, so that a state
#: test that restored nothing would fail.
MOVING = {
    "DrivePlant": {"u_a": 3.0},
    "BacksteppingController": {"omega2": 9.5, "x2": 0.045, "x3": 0.2, "y_d": 10.0, "theta1_0": 0.01, "theta2_0": 20.0},
    "PIDController": {"r": 10.0, "omega1": 9.0, "omega2": 9.0},
    "ControlSwitch": {"u_pid": 1.0, "u_abc": 2.0, "t_switch": 0.06, "T_blend": 0.03},
    "ReferenceGenerator": {"amplitude": 2.0, "period": 0.2, "M_step": 0.1, "t_load": 0.08},
    "Sensors": {"q1": 1.0, "q2": 0.5, "omega1": 3.0, "tacho": True, "angle_noise": 1e-3},
    "DriveObserver": {"u_a": 3.0, "q1_m": 0.01, "q2_m": -0.01},
    "ClosedLoop": {"switch.t_switch": 0.05, "ref.amplitude": 5.0, "ref.period": 0.4, "M_load": 0.01},
    "ClosedLoopExternalReference": {"switch.t_switch": 0.05, "y_d": 10.0, "dy_d": 1.0, "M_load": 0.01},
}


def _real_outputs(inst: Instance) -> list[int]:
    return [v.valueReference for v in inst.md.modelVariables if v.type == "Real" and v.causality == "output"]


@pytest.mark.parametrize("name", NAMES)
def test_state_round_trip_every_fmu(fmus, name):
    inst = Instance(fmus[name])
    inst.init(MOVING[name])
    reals = _real_outputs(inst)
    for k in range(50):
        inst.fmu.doStep(k * 1e-3, 1e-3)
    saved = inst.fmu.getFMUstate()
    at_save = inst.fmu.getReal(reals)
    for k in range(50, 100):
        inst.fmu.doStep(k * 1e-3, 1e-3)
    first = inst.fmu.getReal(reals)
    assert first != at_save  # the state moved: restoring it is a real test
    inst.fmu.setFMUstate(saved)
    assert inst.fmu.getReal(reals) == at_save
    for k in range(50, 100):
        inst.fmu.doStep(k * 1e-3, 1e-3)
    assert inst.fmu.getReal(reals) == first
    inst.free()


#: Other start values, for a second instance that must not disturb the first.
OTHER = {
    "DrivePlant": {"u_a": -2.0, "delta": 0.05},
    "BacksteppingController": {"omega2": 3.0, "x2": -0.03, "x3": 1.0, "y_d": 5.0, "theta1_0": 0.02, "theta2_0": 5.0},
    "PIDController": {"r": -4.0, "omega1": 2.0, "Kp": 1.0},
    "ControlSwitch": {"u_pid": -1.0, "u_abc": 3.0, "t_switch": 0.02},
    "ReferenceGenerator": {"amplitude": 5.0, "period": 0.05},
    "Sensors": {"q1": -2.0, "q2": 0.3, "omega1": -1.0, "tacho": True, "angle_noise": 2e-3, "seed": 7},
    "DriveObserver": {"u_a": -2.0, "J1": 2e-3},
    "ClosedLoop": {"switch.t_switch": 0.02, "plant.delta": 0.04, "ref.y0": -5.0},
    "ClosedLoopExternalReference": {"switch.t_switch": 0.08, "y_d": -3.0, "plant.alpha": 0.1},
}


@pytest.mark.parametrize("name", NAMES)
def test_instances_in_one_process_are_independent(fmus, name):
    """Two instances stepped in turn: the first stays bit-identical to an instance run alone."""
    reals = None
    runs = []
    for others in (0, 2):
        insts = [Instance(fmus[name], f"i{k}") for k in range(1 + others)]
        insts[0].init(MOVING[name])
        for other in insts[1:]:
            other.init(OTHER[name])
        reals = _real_outputs(insts[0])
        trace = []
        for k in range(100):
            for inst in insts:
                inst.fmu.doStep(k * 1e-3, 1e-3)
            trace.append(insts[0].fmu.getReal(reals))
        runs.append(trace)
        if others:
            assert insts[1].fmu.getReal(reals) != trace[-1]  # the others really ran something else
        for inst in insts:
            inst.free()
    assert runs[0] == runs[1]


#: Configurations in which every declared dependency can show (a dependency may hold only in
#: some: the PID reads omega2 only with measured = 1, the switch reads select only in mode 1,
#: the plant's Mf reads M_load only while the load is stuck).
PROBES = {
    "DrivePlant": [{"u_a": 3.0}, {"u_a": 0.0}],
    "BacksteppingController": [MOVING["BacksteppingController"],
                               {**MOVING["BacksteppingController"], "variant": 1}],
    "PIDController": [MOVING["PIDController"], {**MOVING["PIDController"], "measured": 1, "Kp": 0.05}],
    "ControlSwitch": [MOVING["ControlSwitch"], {**MOVING["ControlSwitch"], "select_mode": 1}],
}


def _outputs(inst: Instance) -> dict[str, object]:
    values: dict[str, object] = {}
    for kind, getter in (("Real", inst.fmu.getReal), ("Integer", inst.fmu.getInteger),
                         ("Enumeration", inst.fmu.getInteger), ("Boolean", inst.fmu.getBoolean)):
        out = [v for v in inst.md.modelVariables if v.causality == "output" and v.type == kind]
        values.update(zip((v.name for v in out), getter([v.valueReference for v in out]), strict=True))
    return values


def _perturbed(var, value):
    if var.type == "Real":
        return value + 0.01 * (1.0 + abs(value))
    if var.type == "Boolean":
        return not value
    return 1 - value if value in (0, 1) else value + 1


@pytest.mark.parametrize("name", [n for n in NAMES if n != "ReferenceGenerator"])
def test_outputs_read_exactly_their_declared_inputs(fmus, name):
    """Generated from the modelDescription: within a step, changing an input changes only the
    outputs that declare it (no under-declared feedthrough), and every declared dependency
    changes its output in some probed state (no over-declaration)."""
    md = read_model_description(fmus[name])
    declared = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    inputs = [v for v in md.modelVariables if v.causality == "input"]
    seen: set[tuple[str, str]] = set()
    for start in PROBES.get(name, [MOVING[name]]):
        inst = Instance(fmus[name])
        inst.init(start)
        for k in range(120):
            if k % 12 == 0:
                base = _outputs(inst)
                for var in inputs:
                    getter = {"Real": inst.fmu.getReal, "Boolean": inst.fmu.getBoolean}.get(var.type,
                                                                                           inst.fmu.getInteger)
                    value = getter([var.valueReference])[0]
                    inst.set(var.name, _perturbed(var, value))
                    now = _outputs(inst)
                    for out, before in base.items():
                        if now[out] != before:
                            assert var.name in declared[out], f"{out} reads {var.name} but does not declare it"
                            seen.add((out, var.name))
                    inst.set(var.name, value)
                    assert _outputs(inst) == base
            inst.fmu.doStep(k * 1e-3, 1e-3)
        assert not inst.errors()
        inst.free()
    declared_pairs = {(out, d) for out, deps in declared.items() for d in deps}
    assert declared_pairs - seen == set(), "declared but never shown"
