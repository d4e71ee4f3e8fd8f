"""PIDController.fmu through fmpy, against the plain functions it adapts."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import simulate_fmu

from controller_fmu.pid import law as pid
from tests.fmu_util import Instance


def test_pid_with_input_file_matches_functions(fmus):
    t = np.array([0.0, 0.2, 0.2, 1.0])
    signals = np.array(list(zip(t, [0.0, 0.0, 10.0, 10.0], [1.0, 1.0, 2.0, 2.0], strict=True)),
                       dtype=[("time", float), ("r", float), ("omega1", float)])
    res = simulate_fmu(fmus["PIDController"], input=signals, stop_time=1.0, step_size=1e-3, output_interval=1e-3)
    g = pid.PidGains()
    state = pid.initial_pid_state(1.0)
    for k in range(1000):
        tk = k * 1e-3
        r, y = (0.0, 1.0) if tk < 0.2 - 1e-9 else (10.0, 2.0)
        state = pid.pid_step(state, r, y, 0.0, True, 1e-3, g)
    assert res["integrator"][-1] == pytest.approx(state.integrator, abs=1e-12)
    assert res["u"][-1] == pytest.approx(pid.pid_output(state, 10.0, 2.0, 0.0, True, g), abs=1e-12)


def test_pid_tracks_while_inactive(fmus):
    inst = Instance(fmus["PIDController"])
    inst.init({"r": 10.0, "omega1": 9.0, "u_track": 3.0, "active": False})
    for k in range(3000):
        inst.fmu.doStep(k * 1e-3, 1e-3)
    assert inst.get("u")[0] == pytest.approx(3.0, abs=1e-6)  # bumpless: the output is the applied voltage
    inst.free()
