"""DriveObserver.fmu through fmpy, against the plain functions it adapts."""

from __future__ import annotations

import math

import pytest
from fmpy import read_model_description

from fmu_common import rig
from observer_fmu import law as ob
from tests.fmu_util import Instance

H = 1e-3
OUTPUTS = ("omega1", "omega2", "x2", "x3", "q1", "q2", "d1", "d2", "innovation1", "innovation2")


def _measured(k: int) -> tuple[float, float, float, float, float]:
    """q1_m, q2_m, omega1_m, t_sample (one step old, held for two), u_a at step k."""
    t = max(k - 1, 0) * H
    t_sample = 2 * H * (t // (2 * H))
    q = 4.0 * t_sample + 0.01 * math.sin(50 * t_sample)
    return q + 0.03, q, 4.0, t_sample, 2.0 + math.sin(7 * k * H)


@pytest.mark.parametrize("twist_tau", [0.0, 0.05])
def test_the_fmu_is_the_law(fmus, twist_tau):
    inst = Instance(fmus["DriveObserver"])
    q1, q2, w1, _, _ = _measured(0)
    inst.init({"q1_m": q1, "q2_m": q2, "omega1_m": w1, "delta": 0.015, "twist_tau": twist_tau})
    p = ob.ObserverParameters(delta=0.015, twist_tau=twist_tau)
    observer = ob.Observer(p)
    state = observer.initial_state(q1, q2, t_sample=rig.SAMPLE_PERIOD)
    names = ("q1_m", "q2_m", "omega1_m", "t_sample", "u_a")
    for k in range(400):
        values = _measured(k)
        inst.fmu.setReal([inst.vr[n] for n in names], list(values))
        inst.fmu.doStep(k * H, H)
        state = observer.step(state, k * H, H, values[4], values[:3], values[3])
        e = ob.estimates(state.x, state.twist_lag)
        want = [e[n] for n in OUTPUTS[:8]] + list(state.innovation[:2])
        assert inst.get(*OUTPUTS) == want, k
        assert inst.fmu.getBoolean([inst.vr["boosted"]])[0] == state.boosted
    inst.free()


def test_outputs_have_no_direct_feedthrough(fmus):
    md = read_model_description(fmus["DriveObserver"])
    assert all(u.dependencies == [] for u in md.outputs)
    inst = Instance(fmus["DriveObserver"])
    inst.init()
    before = inst.get(*OUTPUTS)
    inst.fmu.setReal([inst.vr["u_a"], inst.vr["q1_m"]], [5.0, 1.0])
    assert inst.get(*OUTPUTS) == before  # inputs act through doStep only
    inst.free()


def test_an_old_sample_is_refused_with_the_state_unchanged(fmus):
    inst = Instance(fmus["DriveObserver"])
    inst.init({"max_lag": 2})
    for k in range(10):
        inst.fmu.doStep(k * H, H)
    before = inst.get(*OUTPUTS)
    inst.fmu.setReal([inst.vr["t_sample"]], [5 * H])  # new, but 5 steps old: beyond max_lag
    with pytest.raises(Exception, match="status 3"):
        inst.fmu.doStep(10 * H, H)
    assert any("not in the history" in m for m in inst.errors()), inst.log
    assert inst.get(*OUTPUTS) == before
    inst.free()
