"""Sensors.fmu through fmpy, against the plain functions it adapts."""

from __future__ import annotations

import math

import pytest
from fmpy import read_model_description

from fmu_common.drive import encoder_quantum
from sensors_fmu import law as sl
from tests.fmu_util import Instance

H = 1e-3
NOISY = {"tacho": True, "angle_noise": 3e-4, "tacho_noise_psd": 1e-6, "seed": 11, "delay_steps": 2,
         "offset1": 0.1, "cpr2": 1024}
OUTPUTS = ("q1_m", "q2_m", "omega1_m", "t_sample")


def _inputs(t: float) -> tuple[float, float, float]:
    return 5.0 * t + 0.2 * math.sin(30 * t), 5.0 * t, 5.0 + 6.0 * math.cos(30 * t)


def _drive(inst: Instance, k0: int, k1: int) -> list[tuple]:
    rows = []
    for k in range(k0, k1):
        t = k * H
        q1, q2, w1 = _inputs(t)
        inst.fmu.setReal([inst.vr["q1"], inst.vr["q2"], inst.vr["omega1"]], [q1, q2, w1])
        inst.fmu.doStep(t, H)
        rows.append((*inst.get(*OUTPUTS), *inst.fmu.getInteger([inst.vr["count1"], inst.vr["count2"]])))
    return rows


def test_the_fmu_is_the_law(fmus):
    inst = Instance(fmus["Sensors"])
    inst.init({**NOISY, "q1": _inputs(0.0)[0], "q2": _inputs(0.0)[1], "omega1": _inputs(0.0)[2]})
    p = sl.SensorParameters(**{**sl.SensorParameters().__dict__, **NOISY})
    state = sl.initial_state(0.0, *_inputs(0.0)[:2], _inputs(0.0)[2], p)
    got = _drive(inst, 0, 300)
    for k, row in enumerate(got):
        state = sl.step(state, k * H, H, *_inputs(k * H), p)
        s = state.held
        want = (sl.decoded_angle(s.count1, p.cpr1), sl.decoded_angle(s.count2, p.cpr2), s.omega1, s.t,
                sl.wrapped(s.count1), sl.wrapped(s.count2))
        assert row == want, k
    inst.free()


def test_saved_state_reproduces_the_same_noise(fmus):
    inst = Instance(fmus["Sensors"], "a")
    inst.init(NOISY)
    _drive(inst, 0, 100)
    saved = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(saved)
    first = _drive(inst, 100, 300)
    assert len({r[2] for r in first}) > 100  # the tachometer's noise really moves
    inst.fmu.setFMUstate(saved)
    assert _drive(inst, 100, 300) == first
    other = Instance(fmus["Sensors"], "b")  # a new instance, from the serialized bytes
    other.init({"seed": 99})
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    assert _drive(other, 100, 300) == first
    inst.free()
    other.free()


def test_outputs_have_no_direct_feedthrough(fmus):
    md = read_model_description(fmus["Sensors"])
    assert {u.variable.name: u.dependencies for u in md.outputs} == {
        n: [] for n in ("count1", "count2", "q1_m", "q2_m", "omega1_m", "t_sample")}
    inst = Instance(fmus["Sensors"])
    inst.init({"q1": 1.0})
    before = inst.get(*OUTPUTS)
    inst.fmu.setReal([inst.vr["q1"]], [2.0])  # a new input is seen only through the next sample
    assert inst.get(*OUTPUTS) == before
    inst.fmu.doStep(0.0, H)
    assert inst.get("q1_m")[0] == pytest.approx(1.0, abs=encoder_quantum(4096))  # the sample of t = 0
    inst.fmu.doStep(H, H)
    assert inst.get("q1_m")[0] == pytest.approx(2.0, abs=encoder_quantum(4096))
    inst.free()


@pytest.mark.parametrize(("name", "value"), [("cpr1", 0), ("delay_steps", 0), ("T_sample", 0.0)])
def test_non_physical_parameters_are_refused(fmus, name, value):
    inst = Instance(fmus["Sensors"])
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    with pytest.raises(Exception, match="status 3"):
        inst.set(name, value)
    assert any(name in m for m in inst.errors())
    inst.fmu.exitInitializationMode()  # the default was kept: the instance is usable
    inst.fmu.doStep(0.0, H)
    inst.initialized = True
    inst.free()
