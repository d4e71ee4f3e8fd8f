"""FMI 2.0 Co-Simulation adapter of the scenario signals: ``fmus/ReferenceGenerator.fmu``."""

from __future__ import annotations

from typing import Any

from pythonfmu import DefaultExperiment

from fmu_common.slave import DriveSlave

from . import signals as reference

_PARAMETERS = {
    "y0": ("rad/s", "Constant part of the speed reference y_d"),
    "amplitude": ("rad/s", "Amplitude A of the sine added to y_d"),
    "period": ("s", "Period T of the sine"),
    "t_ref": ("s", "Start time of the sine"),
    "M_step": ("N.m", "Load torque step height"),
    "t_load": ("s", "Time of the first load torque step"),
    "load_period": ("s", "Period of the load square wave; 0 gives a single step"),
}

# The signals are functions of time alone: no inputs, no feedthrough.
_OUTPUTS = (
    ("y_d", "rad/s", "Speed reference y_d", 0),
    ("dy_d", "rad/s2", "First derivative of y_d", 1),
    ("d2y_d", "rad/s3", "Second derivative of y_d", 2),
    ("d3y_d", "rad/s4", "Third derivative of y_d", 3),
)


class ReferenceGenerator(DriveSlave):
    """Speed reference y_d = y0 + A*sin(2*pi*(t - t_ref)/T) with exact derivatives, and a load torque."""

    description = "Speed reference with exact derivatives up to the third, and a load torque step or square wave"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_parameters(_PARAMETERS, reference.ReferenceParameters(), variability="tunable",
                            limits=reference.LIMITS)
        for name, unit, text, index in _OUTPUTS:
            self.add(name, causality="output", unit=unit, description=f"{text} [{unit}]", depends_on=(),
                     getter=lambda i=index: self._signals()[i])
        self.add("M_load", causality="output", unit="N.m", description="Load torque M_load [N.m]", depends_on=(),
                 getter=lambda: reference.load_torque(self.time, self.params()))

    def params(self) -> reference.ReferenceParameters:
        """The parameters as currently set."""
        return self.parameters_as(reference.ReferenceParameters)

    def _signals(self) -> tuple[float, float, float, float]:
        # Once per instant for the four outputs (self.now, inlined: read at every step).
        signals = self._now.get("signals")
        if signals is None:
            signals = self._now["signals"] = reference.reference_signals(self.time, self.params())
        return signals

    def step(self, t: float, h: float) -> None:
        """Stateless: the communication time is the only thing that advances."""
