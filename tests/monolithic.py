"""The closed loop without FMI: the FMUs' plain functions stepped directly.

Same sampled-data semantics as the master's Gauss-Seidel ordering: at t_k the plant's
outputs, then the reference, the PID and the backstepping outputs, then the switch; the
applied command is held over [t_k, t_k + h] while the plant, the PID state and the
estimates advance. It is the reference the master is checked against
(``tests/test_master.py``) and the cost of the loop without the FMI plumbing
(``benchmarks/cosim_benchmark.py``).
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import numpy as np

from controller_fmu.backstepping import law as bs
from controller_fmu.backstepping.sampled import BacksteppingLaw, Reference
from controller_fmu.pid import law as pid
from controller_fmu.switch import law as switch
from fmu_common import rig
from plant_fmu.integrator import DriveIntegrator
from plant_fmu.law import DriveParameters
from reference_fmu import law as reference


def _pick(params: dict[str, Any], comp: str, names) -> dict[str, Any]:
    return {k.split(".", 1)[1]: v for k, v in params.items() if k.split(".", 1)[0] == comp
            and k.split(".", 1)[1] in names}


def simulate_closed_loop(params: dict[str, Any], stop_time: float, h: float) -> dict[str, np.ndarray]:
    """Signals of the closed loop at every step, keyed like the master's records."""
    p = DriveParameters(**_pick(params, "plant", {f.name for f in fields(DriveParameters)}))
    rp = reference.ReferenceParameters(**_pick(params, "ref", {f.name for f in fields(reference.ReferenceParameters)}))
    gains = pid.PidGains(**_pick(params, "pid", {f.name for f in fields(pid.PidGains)}))
    abc = {**rig.KNOWN, "variant": 0, "paper_reading": 0, "u_max": rig.U_A_MAX, "theta1_0": 0.0, "theta2_0": 0.0,
           "loop_delay": 0, "adapt_min_speed": BacksteppingLaw.adapt_min_speed}
    abc.update(_pick(params, "abc", set(abc) | {f.name for f in fields(bs.BacksteppingGains)}))
    bg = bs.BacksteppingGains(**{f.name: abc.get(f.name, getattr(bs.BacksteppingGains(), f.name))
                                 for f in fields(bs.BacksteppingGains)})
    law = BacksteppingLaw(bs.KnownCoefficients.from_plant(**{k: abc[k] for k in rig.KNOWN}), bg,
                          abc["variant"], abc["paper_reading"], abc["u_max"], abc["loop_delay"],
                          abc["adapt_min_speed"])
    sw = {"t_switch": 50.0, "T_blend": 0.0, "select_mode": 0}
    sw.update(_pick(params, "switch", set(sw)))

    integ = DriveIntegrator(p)
    y0 = np.array([params.get(f"plant.{n}", 0.0) for n in ("q1_0", "omega1_0", "q2_0", "omega2_0")])
    state = integ.initial_state(y0, 0.0, reference.load_torque(0.0, rp))
    pid_state = pid.initial_pid_state(pid.select_measurement(y0[1], y0[3], gains))
    block = law.initial_state((abc["theta1_0"], abc["theta2_0"]), (y0[3], y0[0] - y0[2], y0[1] - y0[3]),
                              Reference(*reference.reference_signals(0.0, rp)))
    track = bool(params.get("abc.track", True))
    n = round(stop_time / h)
    out: dict[str, list[float]] = {k: [] for k in ("plant.omega1", "plant.omega2", "plant.q2", "switch.u",
                                                   "abc.theta1_hat", "abc.theta2_hat", "pid.u", "abc.u_a")}
    for k in range(n + 1):
        # an FMU's time after doStep(t_k-1, h) is t_k-1 + h, which may differ from k*h by an ulp
        t = 0.0 if k == 0 else (k - 1) * h + h
        q1, w1, q2, w2 = state.x
        x = (w2, q1 - q2, w1 - w2)
        ref = Reference(*reference.reference_signals(t, rp))
        m_load = reference.load_torque(t, rp)
        y_meas = pid.select_measurement(w1, w2, gains)
        u_pid = pid.pid_output(pid_state, ref.yd, y_meas, 0.0, True, gains)
        u_abc = block.outputs[0]  # computed at the last step, for now (no feedthrough)
        u, active = switch.switch_output(t + switch.TIME_TOLERANCE, u_pid, u_abc, sw["t_switch"], sw["T_blend"],
                                         sw["select_mode"], 0)
        for key, v in (("plant.omega1", w1), ("plant.omega2", w2), ("plant.q2", q2), ("switch.u", u),
                       ("abc.theta1_hat", block.theta[0]), ("abc.theta2_hat", block.theta[1]), ("pid.u", u_pid),
                       ("abc.u_a", u_abc)):
            out[key].append(float(v))
        if k == n:
            break
        state, _ = integ.advance(state, u, m_load, h)
        pid_state = pid.pid_step(pid_state, ref.yd, y_meas, u, active == switch.ACTIVE_PID, h, gains)
        block = law.step(block, x, ref, active == switch.ACTIVE_ABC, u, h, track)
    return {k: np.array(v) for k, v in out.items()}
