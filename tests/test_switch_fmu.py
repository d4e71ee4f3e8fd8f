"""ControlSwitch.fmu through fmpy, against the plain function it adapts."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import simulate_fmu

from controller_fmu.switch import law as switch
from tests.fmu_util import Instance


def test_switch_time_and_select_modes(fmus):
    res = simulate_fmu(fmus["ControlSwitch"], start_values={"u_pid": 1.0, "u_abc": 2.0, "t_switch": 0.5},
                       stop_time=1.0, step_size=1e-3, output_interval=1e-3)
    t = res["time"]
    assert np.all(res["u"][t < 0.5 - 1e-9] == 1.0) and np.all(res["u"][t >= 0.5 - 1e-9] == 2.0)
    assert np.all(res["active"][t >= 0.5 - 1e-9] == switch.ACTIVE_ABC)
    signals = np.array([(0.0, 0), (0.3, 0), (0.3, 1), (1.0, 1)], dtype=[("time", float), ("select", np.int32)])
    res = simulate_fmu(fmus["ControlSwitch"], input=signals,
                       start_values={"u_pid": 1.0, "u_abc": 2.0, "select_mode": 1}, stop_time=1.0,
                       step_size=1e-3, output_interval=1e-3)
    assert res["u"][0] == 1.0 and res["u"][-1] == 2.0 and res["pid_active"][0] and not res["pid_active"][-1]


def test_switch_blend(fmus):
    inst = Instance(fmus["ControlSwitch"])
    inst.init({"u_pid": 0.0, "u_abc": 4.0, "t_switch": 0.1, "T_blend": 0.1})
    for k in range(150):
        inst.fmu.doStep(k * 1e-3, 1e-3)
    assert inst.get("u")[0] == pytest.approx(2.0, abs=1e-6)  # halfway through the blend
    inst.free()
