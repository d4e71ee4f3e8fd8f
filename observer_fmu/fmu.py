"""FMI 2.0 Co-Simulation adapter of the state observer: ``fmus/DriveObserver.fmu``."""

from __future__ import annotations

from typing import Any

from pythonfmu import Boolean, DefaultExperiment, Integer

from fmu_common import rig
from fmu_common.slave import DriveSlave

from . import law as obs

_MODEL = {
    **rig.KNOWN_VARIABLES,
    "u_max": ("V", "Amplifier limit on the motor voltage u_r = ka*u_a (known)"),
    "delta": ("rad", "Nominal backlash half-gap delta of the model's dead zone"),
    "alpha": ("N.m", "Nominal Coulomb friction alpha of the model"),
    "b": ("s/rad", "Smoothing b of the model's friction alpha*tanh(b*omega2)"),
}
_NOISE = {
    "tacho_std": ("rad/s", "Std of the tachometer's noise per sample (used with tacho)"),
    "torque_psd": ("N2.m2.s", "Base process noise: one-sided density of a white torque on each mass, (N.m)^2/Hz"),
    "drift_psd": ("N2.m2/s", "Base process noise: density of the rate of d1 + d2 (moves the speed), (N.m/s)^2/Hz"),
    "twist_drift_psd": ("N2.m2/s", "Base process noise: density of the rate of (d1 - d2)/2 (bends the shaft)"),
    "boost_torque_psd": ("N2.m2.s", "Torque noise density added while an innovation is outside the window"),
    "boost_drift_psd": ("N2.m2/s", "Drift noise density added while an innovation is outside the window"),
    "window": ("1", "Innovation window in encoder counts: beyond it the process noise is boosted"),
    "twist_tau": ("s", "Time constant of the low-pass through which the output twist x2 takes the filter's corrections "
                       "of the twist (0: at once)"),
}
_OUTPUTS = (
    ("omega1", "rad/s", "Estimated motor speed omega1"),
    ("omega2", "rad/s", "Estimated load speed omega2 (x1)"),
    ("x2", "rad", "Estimated shaft twist x2 = q1 - q2"),
    ("x3", "rad/s", "Estimated twist rate x3 = omega1 - omega2"),
    ("q1", "rad", "Estimated motor angle q1 (in the encoder's zero)"),
    ("q2", "rad", "Estimated load angle q2 (in the encoder's zero)"),
    ("d1", "N.m", "Estimated unknown torque on the motor (opposing its motion)"),
    ("d2", "N.m", "Estimated unknown torque on the load (load torque, friction and backlash errors)"),
)


class DriveObserver(DriveSlave):
    """Kalman observer of the drive's speeds and twist from the encoders and the applied voltage."""

    description = ("Observer of the two-mass drive: omega1, omega2, x2, x3 from the encoder angles and the applied "
                   "voltage; Kalman filter on the drive model with unknown torques, delay-compensated, outputs "
                   "without direct feedthrough")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        defaults = obs.ObserverParameters()
        self.add_parameters(_MODEL, defaults, limits=obs.LIMITS)
        for name, text in (("cpr1", "Lines per revolution of the motor encoder (quantization noise of the filter)"),
                           ("cpr2", "Lines per revolution of the load encoder (quantization noise of the filter)"),
                           ("max_lag", "Steps of history: the oldest sample (in steps before doStep) still used")):
            self.add(name, getattr(defaults, name), causality="parameter", kind=Integer, description=text,
                     rule=obs.LIMITS[name])
        self.add("tacho", defaults.tacho, causality="parameter", kind=Boolean,
                 description="True: correct with the tachometer reading omega1_m as well")
        self.add_parameters(_NOISE, defaults, limits=obs.LIMITS)
        for name, unit, text in (
            ("q1_m", "rad", "Measured motor angle (decoded encoder)"),
            ("q2_m", "rad", "Measured load angle (decoded encoder)"),
            ("omega1_m", "rad/s", "Measured motor speed (tachometer; used with tacho)"),
            ("t_sample", "s", "When the measurements were sampled"),
            ("u_a", "V", "Command applied to the amplifier over the step"),
        ):
            self.add(name, 0.0, causality="input", unit=unit, description=f"{text} [{unit}]")
        self.state = obs.Observer(defaults).initial_state(0.0, 0.0)
        for name, unit, text in _OUTPUTS:
            self.add(name, causality="output", unit=unit, description=f"{text} [{unit}]", depends_on=(),
                     getter=lambda n=name: self._estimates()[n])
        self.add("innovation1", causality="output", unit="rad", depends_on=(),
                 getter=lambda: self.state.innovation[0],
                 description="Innovation q1_m - q1 of the last correction, before it [rad]")
        self.add("innovation2", causality="output", unit="rad", depends_on=(),
                 getter=lambda: self.state.innovation[1],
                 description="Innovation q2_m - q2 of the last correction, before it [rad]")
        self.add("boosted", causality="output", kind=Boolean, depends_on=(), getter=lambda: self.state.boosted,
                 description="True when the last innovation left the window (process noise boosted)")

    def params(self) -> obs.ObserverParameters:
        """The parameters as currently set."""
        return self.parameters_as(obs.ObserverParameters)

    def observer(self) -> obs.Observer:
        """The observer of the parameters as currently set (kept while they are)."""
        found = self.__dict__.get("_cache_observer")  # every step: no closure on the way
        if found is None:
            found = self.__dict__["_cache_observer"] = obs.Observer(self.params())
        return found

    def _estimates(self) -> dict[str, float]:
        return self.now("estimates", lambda: obs.estimates(self.state.x, self.state.twist_lag))

    def initialize(self) -> None:
        w1 = self.omega1_m if self.tacho else 0.0
        self.state = self.observer().initial_state(self.q1_m, self.q2_m, w1, w1, rig.SAMPLE_PERIOD)

    def step(self, t: float, h: float) -> None:
        y = (self.q1_m, self.q2_m, self.omega1_m)
        self.state = self.observer().step(self.state, t, h, self.u_a, y, self.t_sample)
