"""FMI 2.0 Co-Simulation adapter of the drive's sensors: ``fmus/Sensors.fmu``."""

from __future__ import annotations

from typing import Any

from pythonfmu import Boolean, DefaultExperiment, Integer

from fmu_common.slave import DriveSlave

from . import law as sensors

_REALS = {
    "offset1": ("rad", "Zero offset of the motor encoder, added to q1 before quantization"),
    "offset2": ("rad", "Zero offset of the load encoder, added to q2 before quantization"),
    "angle_noise": ("rad", "Std of white angle noise added to q1 and q2 before quantization (vibration)"),
    "tacho_gain_error": ("1", "Tachometer gain error eps: it reads (1 + eps)*omega1"),
    "tacho_noise_psd": ("rad2/s", "One-sided noise density S of the tachometer, (rad/s)^2/Hz"),
    "tacho_tau": ("s", "Time constant of the tachometer's first-order filter; 0: none"),
    "T_sample": ("s", "Sampling period; a sample is taken at the first communication point at or after each instant"),
}
_INTEGERS = {
    "cpr1": "Lines per revolution of the motor encoder (quantum 2*pi/(4*cpr1) rad)",
    "cpr2": "Lines per revolution of the load encoder (quantum 2*pi/(4*cpr2) rad)",
    "delay_steps": "Communication steps from a sample to the outputs (sampling and computation), >= 1",
    "seed": "Seed of the measurement noise (same seed, same noise)",
}


class Sensors(DriveSlave):
    """Quadrature encoders on q1 and q2, an optional tachometer on omega1, sampled, held and delayed."""

    description = ("Drive sensors: quadrature encoders on the motor and load angles, optional tachometer on the "
                   "motor speed, seeded noise, sample and hold, a delay of whole steps (no direct feedthrough)")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        defaults = sensors.SensorParameters()
        for name, text in _INTEGERS.items():
            self.add(name, getattr(defaults, name), causality="parameter", kind=Integer, description=text,
                     rule=sensors.LIMITS[name])
        self.add_parameters(_REALS, defaults, limits=sensors.LIMITS)
        self.add("tacho", defaults.tacho, causality="parameter", kind=Boolean,
                 description="True: a tachometer is fitted on omega1 (omega1_m); false: omega1_m reads 0")
        for name, unit, text in (("q1", "rad", "True motor angle q1"), ("q2", "rad", "True load angle q2"),
                                 ("omega1", "rad/s", "True motor speed omega1 (for the tachometer)")):
            self.add(name, 0.0, causality="input", unit=unit, description=f"{text} [{unit}]")
        self.state = sensors.initial_state(0.0, 0.0, 0.0, 0.0, defaults)
        held = lambda: self.state.held  # noqa: E731 - the sample shown at the outputs
        self.add("count1", causality="output", kind=Integer, depends_on=(),
                 getter=lambda: sensors.wrapped(held().count1),
                 description="Motor encoder count floor((q1 + offset1)/quantum), as a 32-bit counter (wraps)")
        self.add("count2", causality="output", kind=Integer, depends_on=(),
                 getter=lambda: sensors.wrapped(held().count2),
                 description="Load encoder count floor((q2 + offset2)/quantum), as a 32-bit counter (wraps)")
        self.add("q1_m", causality="output", unit="rad", depends_on=(),
                 getter=lambda: sensors.decoded_angle(held().count1, self.cpr1),
                 description="Measured motor angle: the middle of the count's interval, (count1 + 1/2)*quantum [rad]")
        self.add("q2_m", causality="output", unit="rad", depends_on=(),
                 getter=lambda: sensors.decoded_angle(held().count2, self.cpr2),
                 description="Measured load angle (count2 + 1/2)*quantum [rad]")
        self.add("omega1_m", causality="output", unit="rad/s", depends_on=(), getter=lambda: held().omega1,
                 description="Tachometer reading of omega1; 0 without tachometer [rad/s]")
        self.add("t_sample", causality="output", unit="s", depends_on=(), getter=lambda: held().t,
                 description="When the sample at the outputs was taken [s]")

    def params(self) -> sensors.SensorParameters:
        """The parameters as currently set."""
        return self.parameters_as(sensors.SensorParameters)

    def initialize(self) -> None:
        self.state = sensors.initial_state(self.time, self.q1, self.q2, self.omega1, self.params())

    def step(self, t: float, h: float) -> None:
        self.state = sensors.step(self.state, t, h, self.q1, self.q2, self.omega1, self.params())
