"""FMI 2.0 Co-Simulation adapter of the adaptive backstepping controller: ``fmus/BacksteppingController.fmu``."""

from __future__ import annotations

from typing import Any

from pythonfmu import Boolean, DefaultExperiment, Integer

from fmu_common import rig, rules
from fmu_common.slave import DriveSlave, Enumeration

from . import law as bs
from . import sampled
from .sampled import BacksteppingLaw, Reference

_PLANT = rig.KNOWN_VARIABLES
_GAINS = {
    "c1": ("s", "Step-1 gain c1"),
    "c2": ("1/s", "Step-2 gain c2"),
    "c3": ("1/s", "Step-3 gain c3"),
    "gamma": ("1", "Adaptation gain gamma of theta1_hat"),
    "beta": ("1/s4", "Adaptation gain beta of theta2_hat"),
    "a": ("1/rad", "Smoothing a of the dead zone in the design model"),
    "b": ("s/rad", "Smoothing b of the friction in the design model"),
    "theta1_max": ("rad", "Projection bound of theta1_hat; a*theta1_max < 1"),
    "kappa": ("1", "Step-1 friction regressor tanh(b*(x1 - kappa*z1)): 0 tanh(b*omega2), 1 tanh(b*y_d)"),
}
_INPUTS = (
    ("omega2", "rad/s", "Load speed x1 = omega2"),
    ("x2", "rad", "Shaft twist x2 = q1 - q2"),
    ("x3", "rad/s", "Twist rate x3 = omega1 - omega2"),
    ("y_d", "rad/s", "Load speed reference y_d"),
    ("dy_d", "rad/s2", "First derivative of y_d"),
    ("d2y_d", "rad/s3", "Second derivative of y_d"),
    ("d3y_d", "rad/s4", "Third derivative of y_d"),
)


class BacksteppingController(DriveSlave):
    """Adaptive backstepping load-speed controller with online estimates of delta and alpha/J2."""

    description = ("Adaptive backstepping load-speed control of the backlash drive: variant 0 corrected "
                   "(tuning functions, projection), variant 1 the paper's eqs. (38)+(41) as printed")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)
    constraints = bs.GAIN_CONSTRAINTS + sampled.CONSTRAINTS
    enumerations = (
        Enumeration("Variant", "Control and adaptation law", (
            ("corrected", "Chain-rule-correct design with tuning functions and projection (default)"),
            ("paper", "Eqs. (38) and (41) exactly as printed"),
        ), first=0),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        for name, (unit, text) in _PLANT.items():
            self.add(name, rig.KNOWN[name], causality="parameter", unit=unit, description=f"{text} [{unit}]",
                     rule=rules.POSITIVE)
        self.add_parameters(_GAINS, bs.BacksteppingGains(), variability="tunable", limits=bs.GAIN_LIMITS)
        self.add("u_max", rig.U_A_MAX, causality="parameter", variability="tunable", unit="V",
                 description="Output limit |u_a| <= u_max [V]", rule=sampled.LIMITS["u_max"])
        self.add("variant", 0, causality="parameter", enumeration="Variant",
                 description="0 corrected design (default), 1 the paper's law as printed")
        self.add("paper_reading", 0, causality="parameter", kind=Integer, rule=sampled.LIMITS["paper_reading"],
                 description="Variant 1 only: 0 eq. (38) literally, 1 with the tanh of eq. (37) (see readme)")
        self.add("theta1_0", 0.0, causality="parameter", unit="rad", description="Initial estimate of delta [rad]")
        self.add("theta2_0", 0.0, causality="parameter", unit="rad/s2",
                 description="Initial estimate of alpha/J2 [rad/s2]")
        self.add("theta1_true", rig.THETA1, causality="parameter", variability="tunable", unit="rad",
                 description="The plant's true theta1 = delta, used only for the monitoring output V [rad]")
        self.add("theta2_true", rig.THETA2, causality="parameter", variability="tunable", unit="rad/s2",
                 description="The plant's true theta2 = alpha/J2, used only for the monitoring output V [rad/s2]")
        for name, unit, text in _INPUTS:
            self.add(name, 0.0, causality="input", unit=unit, description=f"{text} [{unit}]")
        self.add("enable", True, causality="input", kind=Boolean,
                 description="True while this controller drives the plant; false: no adaptation (see track)")
        self.add("u_applied", 0.0, causality="input", unit="V",
                 description="Voltage applied to the plant by the active controller; tracked while disabled [V]")
        self.add("track", True, causality="parameter", variability="tunable", kind=Boolean,
                 description="While disabled: true, the estimates track the applied voltage (bumpless "
                             "hand-over); false, they stay frozen")
        self.add("loop_delay", 0, causality="parameter", kind=Integer, rule=sampled.LIMITS["loop_delay"],
                 description="Steps of delay between the switch output and the plant that this block cannot "
                             "see (a rig's computation delay, a sensor filter); 0 in simulation")
        self.add("adapt_min_speed", 1.0, causality="parameter", variability="tunable", unit="rad/s",
                 rule=sampled.LIMITS["adapt_min_speed"],
                 description="No adaptation while |omega2| is below this speed (gap and stiction); 0: never [rad/s]")
        self.add("twist_trim_time", 0.0, causality="parameter", unit="s", rule=sampled.LIMITS["twist_trim_time"],
                 description="Integral time T_i of the twist trim: the law reads x2 - b with db/dt = -(c1/T_i)*z1, "
                             "frozen as the adaptation; for a twist input with a slow bias (an observer). 0: none [s]")
        self.state = sampled.SampledState((0.0, 0.0), (0.0,), (0.0,), 0, False)
        inputs = tuple(n for n, _, _ in _INPUTS)
        # Computed in doStep for the next communication point, from a prediction over the loop
        # delay: no direct feedthrough, the same loop under every host ordering (sampled.py).
        self.add("u_a", causality="output", unit="V",
                 description="Command u_a, limited to +-u_max, computed at the last doStep for now [V]",
                 depends_on=(), initial_depends_on=inputs, getter=lambda: self.state.outputs[0])
        # What each error reads: z1 = x1 - y_d, z2 = x2 - alpha1(x1, x2, y_d, dy_d),
        # z3 = x3 - alpha2(x1, x2, y_d, dy_d, d2y_d); d3y_d enters u only.
        reads = {"z1": ("omega2", "y_d"), "z2": ("omega2", "x2", "y_d", "dy_d"),
                 "z3": ("omega2", "x2", "x3", "y_d", "dy_d", "d2y_d")}
        for name, unit, index in (("z1", "rad/s", 1), ("z2", "rad", 2), ("z3", "rad/s", 3)):
            self.add(name, causality="output", unit=unit, description=f"Backstepping error {name} [{unit}]",
                     depends_on=reads[name], getter=lambda i=index: self._evaluate()[i])
        self.add("V", causality="output", unit="1", depends_on=reads["z3"], getter=self._lyapunov,
                 description="Lyapunov function z1^2/(2a1) + z2^2/2 + z3^2/2 + xi1^2/(2gamma) + xi2^2/(2beta), "
                             "mixed units, xi from theta1_true and theta2_true")
        self.add("theta1_hat", causality="output", unit="rad", description="Estimate of theta1 = delta [rad]",
                 depends_on=(), getter=lambda: self.state.theta[0])
        self.add("theta2_hat", causality="output", unit="rad/s2", description="Estimate of theta2 = alpha/J2 [rad/s2]",
                 depends_on=(), getter=lambda: self.state.theta[1])
        self.add("twist_trim", causality="output", unit="rad", depends_on=(), getter=lambda: self.state.twist_trim,
                 description="Offset b taken off the twist input x2 (twist_trim_time; 0 without) [rad]")

    def law(self) -> BacksteppingLaw:
        """The controller as currently parameterized."""
        law = self.__dict__.get("_cache_law")  # read several times per step: no closure on the way
        if law is None:
            coeffs = bs.KnownCoefficients.from_plant(**{k: getattr(self, k) for k in _PLANT})
            gains = self.parameters_as(bs.BacksteppingGains, "_cache_gains")
            law = self.__dict__["_cache_law"] = BacksteppingLaw(
                coeffs, gains, self.variant, self.paper_reading, self.u_max, self.loop_delay, self.adapt_min_speed,
                self.twist_trim_time)
        return law

    def _x(self) -> tuple[float, float, float]:
        return self.omega2, self.x2 - self.state.twist_trim, self.x3

    def _ref(self) -> Reference:
        # the reference's values as a tuple: a Reference to the block (it reads them by position)
        return self.y_d, self.dy_d, self.d2y_d, self.d3y_d  # type: ignore[return-value]

    def _evaluate(self) -> sampled.Evaluation:
        # One evaluation serves all outputs read for the same inputs and estimates (self.now, inlined).
        out = self._now.get("eval")
        if out is None:
            st = self.state
            out = self._now["eval"] = self.law().evaluate((self.omega2, self.x2 - st.twist_trim, self.x3), st.theta,
                                                          self._ref())
        return out

    def _lyapunov(self) -> float:
        law = self.law()
        out = self._evaluate()
        xi1 = self.theta1_true - self.state.theta[0]
        xi2 = self.theta2_true - self.state.theta[1]
        return bs.lyapunov(out[1], out[2], out[3], xi1, xi2, law.coeffs, law.gains)

    def initialize(self) -> None:
        self.state = self.law().initial_state((self.theta1_0, self.theta2_0), self._x(), self._ref())

    def step(self, t: float, h: float) -> None:
        # the law at the inputs is already there when the outputs z, V were read (one evaluation);
        # the cached evaluation and block read inline (no call on the way when they are there)
        enable, st = self.enable, self.state
        out = (self._now.get("eval") or self._evaluate()) if enable else None
        law = self.__dict__.get("_cache_law") or self.law()
        self.state = law.step(st, (self.omega2, self.x2 - st.twist_trim, self.x3),
                              (self.y_d, self.dy_d, self.d2y_d, self.d3y_d),  # type: ignore[arg-type]
                              enable, self.u_applied, h, self.track, out)
