"""The scenarios, as data: components, wiring, parameters, phases and variants.

One description drives the project's master (:mod:`scenarios.master`), the SSP export
(:mod:`scenarios.interop.ssp`), the containers (:mod:`scenarios.build.container`) and the
sweeps.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from fmu_common import rig

COMPONENTS: dict[str, str] = {
    "plant": "DrivePlant",
    "ref": "ReferenceGenerator",
    "pid": "PIDController",
    "abc": "BacksteppingController",
    "switch": "ControlSwitch",
}

CONNECTIONS: tuple[tuple[str, str], ...] = (
    ("ref.y_d", "pid.r"),
    ("plant.omega1", "pid.omega1"),
    ("plant.omega2", "pid.omega2"),
    ("switch.u", "pid.u_track"),
    ("switch.pid_active", "pid.active"),
    ("plant.omega2", "abc.omega2"),
    ("plant.x2", "abc.x2"),
    ("plant.x3", "abc.x3"),
    ("ref.y_d", "abc.y_d"),
    ("ref.dy_d", "abc.dy_d"),
    ("ref.d2y_d", "abc.d2y_d"),
    ("ref.d3y_d", "abc.d3y_d"),
    ("switch.abc_active", "abc.enable"),
    ("switch.u", "abc.u_applied"),
    ("pid.u", "switch.u_pid"),
    ("abc.u_a", "switch.u_abc"),
    ("switch.u", "plant.u_a"),
    ("ref.M_load", "plant.M_load"),
)

RECORD: tuple[str, ...] = (
    "plant.omega1", "plant.omega2", "plant.q1", "plant.q2", "plant.x2", "plant.Ts", "plant.stick",
    "ref.y_d", "ref.M_load", "switch.u", "switch.active", "pid.u", "abc.u_a",
    "abc.theta1_hat", "abc.theta2_hat", "abc.z1", "abc.z2", "abc.z3", "abc.V",
)


@dataclass(frozen=True)
class Phase:
    """A time window with one active controller, for the metrics."""

    label: str
    start: float
    end: float


@dataclass(frozen=True)
class Scenario:
    """A closed-loop experiment on the drive."""

    name: str
    description: str
    stop_time: float
    parameters: dict[str, Any]
    phases: tuple[Phase, ...]
    variants: tuple[tuple[str, dict[str, Any]], ...] = (("", {}),)
    step: float = 1e-3
    components: dict[str, str] = field(default_factory=lambda: dict(COMPONENTS))
    connections: tuple[tuple[str, str], ...] = CONNECTIONS
    record: tuple[str, ...] = RECORD

    def variant_parameters(self, label: str = "", overrides: dict[str, Any] | None = None) -> dict[str, Any]:
        """Parameters of one variant: the scenario's, the variant's, then ``overrides``, with the monitoring truth.

        A backstepping controller's monitoring truth (``theta1_true``, ``theta2_true``, for its
        output V) follows the plant's δ, α and J2, so a variant that changes the plant changes
        the truth with it; explicit values are kept.
        """
        params = {**self.parameters, **dict(self.variants)[label], **(overrides or {})}
        theta1, theta2 = true_theta(params)
        truth = {f"{c}.{k}": v for c, m in self.components.items() if m == "BacksteppingController"
                 for k, v in (("theta1_true", theta1), ("theta2_true", theta2))}
        return {**truth, **params}

    def shortened(self, stop_time: float) -> Scenario:
        """The scenario over ``stop_time`` seconds, with its phases and switch instant scaled to fit."""
        if stop_time == self.stop_time:
            return self
        k = stop_time / self.stop_time
        params = dict(self.parameters)
        if "switch.t_switch" in params:
            params["switch.t_switch"] = params["switch.t_switch"] * k
        phases = tuple(Phase(p.label, p.start * k, p.end * k) for p in self.phases)
        return replace(self, stop_time=stop_time, parameters=params, phases=phases)


#: The plant's parameters that define the unknowns θ1 = δ and θ2 = α/J2 of the controller.
_PLANT_DEFAULTS = {"plant.delta": rig.DELTA, "plant.alpha": rig.ALPHA, "plant.J2": rig.J2}


def true_theta(params: dict[str, Any]) -> tuple[float, float]:
    """The plant's θ1 = δ [rad] and θ2 = α/J2 [rad/s²] under ``params`` (rig defaults otherwise).

    The plant is the component ``plant``, as in every scenario of the catalog.
    """
    p = {k: float(params.get(k, v)) for k, v in _PLANT_DEFAULTS.items()}
    return p["plant.delta"], p["plant.alpha"] / p["plant.J2"]


def _switched(t_switch: float, stop: float) -> tuple[Phase, ...]:
    return (Phase("PID", 0.0, t_switch), Phase("ABC", t_switch, stop))


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            "paper",
            "The paper's experiment (Fig. 3): y_d = 10 rad/s, PID for 50 s, then the corrected adaptive "
            "backstepping for 50 s.",
            100.0,
            {"ref.y0": 10.0, "switch.t_switch": 50.0},
            _switched(50.0, 100.0),
        ),
        Scenario(
            "paper-as-printed",
            "As 'paper', with the control law (38) and adaptation law (41) exactly as printed.",
            100.0,
            {"ref.y0": 10.0, "switch.t_switch": 50.0, "abc.variant": 1},
            _switched(50.0, 100.0),
        ),
        Scenario(
            "tracking",
            "A sine reference y_d = 10*sin(2*pi*t/10) rad/s that reverses through zero speed, crossing the "
            "backlash gap and the stiction: PID for 50 s, then adaptive backstepping.",
            100.0,
            {"ref.y0": 0.0, "ref.amplitude": 10.0, "ref.period": 10.0, "switch.t_switch": 50.0},
            _switched(50.0, 100.0),
        ),
        Scenario(
            "disturbance",
            "y_d = 10 rad/s with a load torque step of 0.03 N·m on 20-45 s (PID) and on 70-95 s (backstepping).",
            100.0,
            {"ref.y0": 10.0, "ref.M_step": 0.03, "ref.t_load": 20.0, "ref.load_period": 50.0,
             "switch.t_switch": 50.0},
            _switched(50.0, 100.0),
        ),
        Scenario(
            "backlash-width",
            "The paper's experiment for several backlash half-widths delta (0 to 0.03 rad); the controller's "
            "estimate is bounded by theta1_max = 0.03 rad (a*theta1_max < 1).",
            100.0,
            {"ref.y0": 10.0, "switch.t_switch": 50.0},
            _switched(50.0, 100.0),
            variants=tuple((f"delta={d:g}", {"plant.delta": d}) for d in (0.0, 0.01, 0.02, 0.03)),
        ),
    )
}
