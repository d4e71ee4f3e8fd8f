"""ReferenceGenerator.fmu through fmpy, against the plain functions it adapts."""

from __future__ import annotations

import numpy as np
from fmpy import simulate_fmu

from reference_fmu.signals import ReferenceParameters, load_torque, reference_signals


def test_outputs_are_the_signals(fmus):
    start = {"y0": 1.0, "amplitude": 2.0, "period": 0.4, "t_ref": 0.1, "M_step": 0.02, "t_load": 0.3,
             "load_period": 0.2}
    res = simulate_fmu(fmus["ReferenceGenerator"], start_values=start, stop_time=1.0, step_size=1e-3,
                       output_interval=1e-3)
    p = ReferenceParameters(**start)
    for k, t in enumerate(res["time"]):
        want = reference_signals(float(t), p)
        got = (res["y_d"][k], res["dy_d"][k], res["d2y_d"][k], res["d3y_d"][k])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        assert res["M_load"][k] == load_torque(float(t), p)
