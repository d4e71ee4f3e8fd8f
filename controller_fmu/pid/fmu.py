"""FMI 2.0 Co-Simulation adapter of the speed PID: ``fmus/PIDController.fmu``."""

from __future__ import annotations

import math
from typing import Any

from pythonfmu import Boolean, DefaultExperiment

from fmu_common.slave import DriveSlave, Enumeration

from . import law as pid

_GAINS = {
    "Kp": ("V.s/rad", "Proportional gain Kp"),
    "Ki": ("V/rad", "Integral gain Ki"),
    "Kd": ("V.s2/rad", "Derivative gain Kd (on the measurement)"),
    "Tf": ("s", "Derivative filter time constant Tf"),
    "u_min": ("V", "Lower output limit"),
    "u_max": ("V", "Upper output limit"),
    "Tt": ("s", "Anti-windup and tracking time constant Tt"),
}


class PIDController(DriveSlave):
    """Speed PID with output limits, back-calculation anti-windup and bumpless transfer."""

    description = "Speed PID on motor or load speed, with anti-windup and a tracking input for bumpless transfer"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)
    constraints = pid.CONSTRAINTS
    enumerations = (
        Enumeration("MeasuredSpeed", "Speed fed back to the PID", (
            ("motor_speed", "omega1, motor speed"),
            ("load_speed", "omega2, load speed"),
        ), first=0),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        defaults = pid.PidGains()
        self.add_parameters(_GAINS, defaults, variability="tunable", limits=pid.LIMITS)
        self.add("measured", defaults.measured, causality="parameter", enumeration="MeasuredSpeed",
                 description="Measured speed: 0 motor speed omega1, 1 load speed omega2")
        self.add("r", 0.0, causality="input", unit="rad/s", description="Speed reference y_d [rad/s]")
        self.add("omega1", 0.0, causality="input", unit="rad/s", description="Measured motor speed omega1 [rad/s]")
        self.add("omega2", 0.0, causality="input", unit="rad/s", description="Measured load speed omega2 [rad/s]")
        self.add("u_track", 0.0, causality="input", unit="V",
                 description="Voltage applied to the plant; tracked while inactive (bumpless transfer) [V]")
        self.add("active", True, causality="input", kind=Boolean,
                 description="True while the PID drives the plant; false: its integrator tracks u_track")
        self.state = pid.PidState()
        speeds = ("r", "omega1", "omega2")
        self.add("u", causality="output", unit="V", description="Command u_a, limited to [u_min, u_max] [V]",
                 depends_on=speeds, getter=self._output)
        self.add("e", causality="output", unit="rad/s", description="Speed error r - y [rad/s]",
                 depends_on=speeds, getter=lambda: self.r - self._measurement())
        self.add("integrator", causality="output", unit="V", description="Integrator state I [V]", depends_on=(),
                 getter=lambda: self.state.integrator)

    def gains(self) -> pid.PidGains:
        """The parameters as currently set."""
        return self.__dict__.get("_cache_params") or self.parameters_as(pid.PidGains)

    def _measurement(self) -> float:
        return pid.select_measurement(self.omega1, self.omega2, self.gains())

    def _output(self) -> float:
        g = self.gains()
        return pid.pid_output(self.state, self.r, pid.select_measurement(self.omega1, self.omega2, g), self.u_track,
                              self.active, g)

    def initialize(self) -> None:
        self.state = pid.initial_pid_state(y0=self._measurement())

    def step(self, t: float, h: float) -> None:
        g = self.gains()
        state = pid.pid_step(self.state, self.r, pid.select_measurement(self.omega1, self.omega2, g), self.u_track,
                             self.active, h, g)
        if not all(map(math.isfinite, state)):
            raise ValueError(f"the PID state became non-finite ({state}): the gains or inputs overflow")
        self.state = state
