"""FMI 2.0 Co-Simulation adapter of the drive plant: ``fmus/DrivePlant.fmu``."""

from __future__ import annotations

import math
from typing import Any

from pythonfmu import Boolean, DefaultExperiment

from fmu_common.slave import DriveSlave, Enumeration

from . import law
from .integrator import DriveIntegrator, DriveState

_PARAMETERS = {
    "J1": ("kg.m2", "Motor inertia J1"),
    "J2": ("kg.m2", "Load inertia J2"),
    "C": ("N.m/rad", "Shaft stiffness C"),
    "delta": ("rad", "Backlash half-gap delta (gap width 2*delta)"),
    "alpha": ("N.m", "Coulomb friction torque alpha of the load"),
    "km": ("N.m/A", "Motor torque constant km"),
    "ke": ("V.s/rad", "Motor back-EMF constant ke"),
    "R": ("Ohm", "Armature resistance R"),
    "ka": ("1", "Amplifier gain ka (motor voltage u_r = ka*u_a)"),
    "u_max": ("V", "Amplifier limit on the motor voltage u_r"),
    "d_shaft": ("N.m.s/rad", "Viscous shaft damping, acting in contact only (default 0)"),
    "d_load": ("N.m.s/rad", "Viscous load friction (default 0)"),
    "a": ("1/rad", "Smoothing a of the tanh dead zone, eq. (7); needs a*delta < 1"),
    "b": ("s/rad", "Smoothing b of the tanh friction, eq. (8)"),
}


class DrivePlant(DriveSlave):
    """Two-mass DC drive with elastic shaft, backlash and Coulomb friction (paper eqs. 1-9)."""

    description = "Two-mass DC drive: DC motor, elastic shaft with backlash 2*delta, Coulomb friction on the load"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)
    constraints = law.CONSTRAINTS
    enumerations = (
        Enumeration("ShaftModel", "Shaft torque model", (
            ("dead_zone", "Dead zone of eq. (2), exact"),
            ("smooth", "C*[x2 - delta*tanh(a*x2)], eq. (7)"),
        )),
        Enumeration("FrictionModel", "Load friction model", (
            ("coulomb", "alpha*sign(omega2) with a stick phase, eq. (3)"),
            ("smooth", "alpha*tanh(b*omega2), eq. (8)"),
        )),
    )
    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_parameters(_PARAMETERS, law.DriveParameters(), limits=law.LIMITS)
        self.add("shaft_model", law.DEAD_ZONE, causality="parameter", enumeration="ShaftModel",
                 description="Shaft torque model: 1 dead zone (eq. 2), 2 smooth tanh (eq. 7)")
        self.add("friction_model", law.COULOMB, causality="parameter", enumeration="FrictionModel",
                 description="Load friction model: 1 Coulomb with stick (eq. 3), 2 smooth tanh (eq. 8)")
        for name, unit, text in (
            ("q1_0", "rad", "Initial motor angle q1(0)"),
            ("omega1_0", "rad/s", "Initial motor speed omega1(0)"),
            ("q2_0", "rad", "Initial load angle q2(0)"),
            ("omega2_0", "rad/s", "Initial load speed omega2(0)"),
        ):
            self.add(name, 0.0, causality="parameter", unit=unit, description=f"{text} [{unit}]")

        self.add("u_a", 0.0, causality="input", unit="V", description="Command voltage u_a into the amplifier [V]")
        self.add("M_load", 0.0, causality="input", unit="N.m",
                 description="External load torque M_load, opposing positive load speed [N.m]")

        self.state = DriveState((0.0, 0.0, 0.0, 0.0), (0, 0))
        self.events = 0
        for name, unit, text, attr in (
            ("omega1", "rad/s", "Motor speed omega1", 1),
            ("omega2", "rad/s", "Load speed omega2", 3),
            ("q1", "rad", "Motor angle q1", 0),
            ("q2", "rad", "Load angle q2", 2),
        ):
            self.add(name, causality="output", unit=unit, description=f"{text} [{unit}]", depends_on=(),
                     getter=lambda i=attr: self.state.x[i])
        self.add("x2", causality="output", unit="rad", description="Shaft twist x2 = q1 - q2 [rad]", depends_on=(),
                 getter=lambda: self.state.x[0] - self.state.x[2])
        self.add("x3", causality="output", unit="rad/s", description="Twist rate x3 = omega1 - omega2 [rad/s]",
                 depends_on=(), getter=lambda: self.state.x[1] - self.state.x[3])
        self.add("Ts", causality="output", unit="N.m", description="Shaft torque Ts [N.m]", depends_on=(),
                 getter=self._shaft_torque)
        self.add("Mf", causality="output", unit="N.m",
                 description="Load friction torque Mf; while stuck the static reaction, which reads M_load [N.m]",
                 depends_on=("M_load",), getter=self._friction_torque)
        self.add("Ir", causality="output", unit="A", description="Armature current Ir = (u_r - ke*omega1)/R [A]",
                 depends_on=("u_a",), getter=self._current)
        self.add("stick", causality="output", kind=Boolean,
                 description="True while the load is stuck by static friction (omega2 = 0)", depends_on=(),
                 getter=lambda: self.state.mode[1] == 0)
        self.add("energy", causality="output", unit="J", description="Stored kinetic and spring energy [J]",
                 depends_on=(), getter=lambda: law.energy(self.state.x, self.params()))

    # -- model
    def params(self) -> law.DriveParameters:
        """The parameters as currently set."""
        return self.parameters_as(law.DriveParameters)

    def initialize(self) -> None:
        y0 = (self.q1_0, self.omega1_0, self.q2_0, self.omega2_0)
        self.state = self._integrator().initial_state(y0, self.u_a, self.M_load)

    def step(self, t: float, h: float) -> None:
        # The integrator is looked up directly (no parameters read, no closure) on every step;
        # it is rebuilt only after clear_caches(), i.e. after a parameter change or a state restore.
        integ = self.__dict__.get("_cache_integrator") or self._integrator()
        state, events = integ.advance(self.state, self.u_a, self.M_load, h)
        if not all(map(math.isfinite, state.x)):
            raise ValueError(f"the state became non-finite ({state.x}): the inputs or parameters overflow")
        self.state, self.events = state, events

    def _integrator(self) -> DriveIntegrator:
        # An integrator holds only data derived from the parameters (its propagators), never a
        # trajectory: a restored FMU state with the same parameters finds it again (memoized).
        p = self.params()
        return self.cached("_cache_integrator", lambda: self.memoized(p, lambda: DriveIntegrator(p)))

    # -- outputs
    def _shaft_torque(self) -> float:
        q1, w1, q2, w2 = self.state.x
        return law.shaft_torque(q1 - q2, w1 - w2, self.params())

    def _friction_torque(self) -> float:
        p = self.params()
        if self.state.mode[1] == 0:
            return law.stick_friction_torque(self._shaft_torque(), self.M_load, p)
        return law.slip_friction_torque(self.state.x[3], p)

    def _current(self) -> float:
        return law.armature_current(self.u_a, self.state.x[1], self.params())
