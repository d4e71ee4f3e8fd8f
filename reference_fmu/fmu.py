"""FMI 2.0 Co-Simulation adapter of the scenario signals: ``fmus/ReferenceGenerator.fmu``."""

from __future__ import annotations

from typing import Any

from pythonfmu import DefaultExperiment, String

from fmu_common.slave import DriveSlave

from . import law as reference
from . import profile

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


_PROFILE = ("Path of a CSV speed profile (header, then rows time [s], y_d [rad/s]): y_d is the natural cubic "
            "spline through them, without y0; empty: the sine. Read at fmi2ExitInitializationMode; relative to "
            "the working directory")


class ReferenceGenerator(DriveSlave):
    """Speed reference y_d = y0 + A*sin(2*pi*(t - t_ref)/T), or a CSV profile, with exact derivatives; a load torque.

    The profile (a fixed String parameter, :mod:`reference_fmu.profile`) is read and fitted at
    fmi2ExitInitializationMode, which refuses a file that cannot be used (fmi2Error, one log
    line with the file and the line; the instance stays in initialization mode), and held for
    the run (it is part of the FMU state): a change of the file afterwards has no effect.
    """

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
        # Declared last: the value references of the variables above are those of the FMU before it.
        self.add("profile", reference.ReferenceParameters().profile, causality="parameter", kind=String,
                 description=_PROFILE)
        self._profile: tuple[str, profile.CubicProfile] | None = None  # (path, its spline) read at exit

    def params(self) -> reference.ReferenceParameters:
        """The parameters as currently set."""
        return self.parameters_as(reference.ReferenceParameters)

    def parameter_problems(self) -> list[str]:
        """The profile file, read and fitted here (once per exitInitializationMode), if one is set."""
        self._profile = None
        if self.profile:
            try:
                self._profile = (self.profile, profile.load_profile(self.profile))
            except profile.ProfileError as exc:
                return [str(exc)]
        return []

    def _spline(self) -> profile.CubicProfile | None:
        # The spline read at exitInitializationMode; before it (outputs read in initialization
        # mode) the file as it is now: a file that cannot be used makes that read an fmi2Error.
        path = self.profile
        if not path:
            return None
        loaded = self._profile
        return loaded[1] if loaded is not None and loaded[0] == path else profile.load_profile(path)

    def _signals(self) -> tuple[float, float, float, float]:
        # Once per instant for the four outputs (self.now, inlined: read at every step).
        signals = self._now.get("signals")
        if signals is None:
            if self.profile:
                signals = profile.profile_signals(self.time, self._spline())
            else:
                signals = reference.reference_signals(self.time, self.params())
            self._now["signals"] = signals
        return signals

    def step(self, t: float, h: float) -> None:
        """Stateless: the communication time is the only thing that advances."""
