"""The scenarios, as data: components, wiring, parameters, phases and variants.

One description drives the project's master (:mod:`scenarios.master`), the SSP export
(:mod:`scenarios.interop.ssp`), the closed loop as one FMU (:mod:`scenarios.build.closed_loop`),
the checks (:mod:`scenarios.acceptance`) and the sweeps.

Two wirings exist (:data:`WIRINGS`): ``exact``, where the controllers read the plant's true
ω1, ω2, x2 and x3, and ``measured`` (the rig), where the plant's angles and motor speed go
through the ``Sensors`` FMU (encoders, optional tachometer) to the ``DriveObserver``, whose
estimates both controllers read. A scenario has one wiring; a variant may name another.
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

#: The signals the reports read: the metrics (:mod:`scenarios.report.metrics`), the figures.
SPEED, REFERENCE, COMMAND = "plant.omega2", "ref.y_d", "switch.u"
ESTIMATES = ("abc.theta1_hat", "abc.theta2_hat")
OBSERVED_SPEED = "observer.omega2"
MOTOR_SPEED, LOAD_POSITION = "plant.omega1", "plant.q2"

RECORD: tuple[str, ...] = (
    "plant.omega1", "plant.omega2", "plant.q1", "plant.q2", "plant.x2", "plant.Ts", "plant.stick",
    "ref.y_d", "ref.M_load", "switch.u", "switch.active", "pid.u", "abc.u_a",
    "abc.theta1_hat", "abc.theta2_hat", "abc.z1", "abc.z2", "abc.z3", "abc.V",
)

#: The rig: the controllers read the observer's estimates, the observer the sensors and the applied voltage.
RIG_COMPONENTS: dict[str, str] = {**COMPONENTS, "sensors": "Sensors", "observer": "DriveObserver"}
_MEASURED = {"pid.omega1": "observer.omega1", "pid.omega2": "observer.omega2", "abc.omega2": "observer.omega2",
             "abc.x2": "observer.x2", "abc.x3": "observer.x3"}
RIG_CONNECTIONS: tuple[tuple[str, str], ...] = (
    ("plant.q1", "sensors.q1"),
    ("plant.q2", "sensors.q2"),
    ("plant.omega1", "sensors.omega1"),
    ("sensors.q1_m", "observer.q1_m"),
    ("sensors.q2_m", "observer.q2_m"),
    ("sensors.omega1_m", "observer.omega1_m"),
    ("sensors.t_sample", "observer.t_sample"),
    ("switch.u", "observer.u_a"),
    *((_MEASURED.get(dst, src), dst) for src, dst in CONNECTIONS),
)
RIG_RECORD: tuple[str, ...] = (
    *RECORD, "plant.x3", "sensors.q1_m", "sensors.q2_m",
    "observer.omega1", "observer.omega2", "observer.x2", "observer.x3", "observer.d1", "observer.d2",
)
#: Wiring name -> (components, connections, recorded signals).
WIRINGS: dict[str, tuple[dict[str, str], tuple[tuple[str, str], ...], tuple[str, ...]]] = {
    "exact": (COMPONENTS, CONNECTIONS, RECORD),
    "measured": (RIG_COMPONENTS, RIG_CONNECTIONS, RIG_RECORD),
}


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
    #: Variants wired otherwise than the scenario: label -> a key of :data:`WIRINGS`.
    variant_wiring: dict[str, str] = field(default_factory=dict)
    #: What the run reports besides the metrics: "" nothing, "rig" the rig's figure and encoder floor.
    report: str = ""
    #: What its runs must show (:mod:`scenarios.criteria`), e.g. ``"ABC.rms_settled < 0.05"``.
    criteria: tuple[str, ...] = ()

    def variant(self, label: str) -> Scenario:
        """The scenario of one variant alone, with that variant's wiring."""
        params = dict(self.variants)[label]
        comps, conns, record = (WIRINGS[self.variant_wiring[label]] if label in self.variant_wiring
                                else (self.components, self.connections, self.record))
        return replace(self, components=dict(comps), connections=conns, record=record, variants=((label, params),),
                       variant_wiring={})

    def applicable(self, values: dict[str, Any] | None) -> dict[str, Any]:
        """The entries of ``values`` (keyed ``comp.name``) whose component this wiring has.

        An override or a delay given for a whole scenario applies to the variants that have
        its component (``rig``'s exact-state variants have no sensors or observer).
        """
        return {k: v for k, v in (values or {}).items() if k.split(".", 1)[0] in self.components}

    def variant_parameters(self, label: str | None = None, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
        """Parameters of one variant (default: the first): the scenario's, the variant's, then ``overrides``.

        A backstepping controller's monitoring truth (``theta1_true``, ``theta2_true``, for its
        output V) follows the plant's δ, α and J2, so a variant that changes the plant changes
        the truth with it; explicit values are kept.
        """
        if label is None:
            label = self.variants[0][0]
        params = {**self.parameters, **dict(self.variants)[label], **(overrides or {})}
        theta1, theta2 = true_theta(params)
        truth = {f"{c}.{k}": v for c, m in self.components.items() if m == "BacksteppingController"
                 for k, v in (("theta1_true", theta1), ("theta2_true", theta2))}
        return {**truth, **params}

    def shortened(self, stop_time: float) -> Scenario:
        """The scenario over ``stop_time`` seconds, with its phases and switch instant scaled to fit.

        The description gets a note of it: its own times are those of the full run.
        """
        if stop_time == self.stop_time:
            return self
        k = stop_time / self.stop_time
        params = dict(self.parameters)
        if "switch.t_switch" in params:
            params["switch.t_switch"] = params["switch.t_switch"] * k
        phases = tuple(Phase(p.label, p.start * k, p.end * k) for p in self.phases)
        note = f" [Run over {stop_time:g} s instead of {self.stop_time:g} s: every time above scaled by {k:g}.]"
        return replace(self, stop_time=stop_time, parameters=params, phases=phases,
                       description=self.description + note)

    @property
    def labels(self) -> list[str]:
        """The variants' labels ("" for the one unnamed variant)."""
        return [label for label, _ in self.variants]


#: The plant's parameters that define the unknowns θ1 = δ and θ2 = α/J2 of the controller.
_PLANT_DEFAULTS = {"plant.delta": rig.DELTA, "plant.alpha": rig.ALPHA, "plant.J2": rig.J2}


def true_theta(params: dict[str, Any]) -> tuple[float, float]:
    """The plant's θ1 = δ [rad] and θ2 = α/J2 [rad/s²] under ``params`` (rig defaults otherwise).

    The plant is the component ``plant``, as in every scenario of the catalog.
    """
    p = {k: float(params.get(k, v)) for k, v in _PLANT_DEFAULTS.items()}
    return p["plant.delta"], p["plant.alpha"] / p["plant.J2"]


#: The paper's experiment: PID for T_SWITCH s, then the backstepping up to T_STOP [s].
T_SWITCH, T_STOP = 50.0, 100.0
SWITCHED: dict[str, Any] = {"switch.t_switch": T_SWITCH}
#: The phases of the metrics: one per controller.
SWITCHED_PHASES = (Phase("PID", 0.0, T_SWITCH), Phase("ABC", T_SWITCH, T_STOP))


#: The references of the paper's experiment and of the tracking scenario.
PAPER_REFERENCE: dict[str, Any] = {"ref.y0": 10.0}
TRACKING_REFERENCE: dict[str, Any] = {"ref.y0": 0.0, "ref.amplitude": 10.0, "ref.period": 10.0}


def encoders(cpr: int) -> dict[str, Any]:
    """Parameters of a rig with two encoders of ``cpr`` lines: the sensors', and the observer's noise model."""
    return {f"{c}.{n}": cpr for c in ("sensors", "observer") for n in ("cpr1", "cpr2")}


#: The twist through the observer, as the backstepping controller reads it on encoders: the
#: observer's twist takes its corrections through a 1 s low-pass (its quantization does not reach
#: the twist loop), and the controller trims the twist's slow bias off with an integral of the
#: speed error (T_i = 0.3 s). README.md, "What the rig shows"; observer_fmu/README.md.
OBSERVED_TWIST: dict[str, Any] = {"observer.twist_tau": 1.0, "abc.twist_trim_time": 0.3}


#: The rig's encoders [lines per revolution], the first the bars'.
RIG_LINES = (4096, 1024)


def _rig_variants() -> tuple[tuple[str, dict[str, Any]], ...]:
    variants = []
    for name, ref in (("paper", PAPER_REFERENCE), ("tracking", TRACKING_REFERENCE)):
        variants.append((f"{name}-exact", dict(ref)))
        variants += [(f"{name}-{cpr}", {**ref, **encoders(cpr), **OBSERVED_TWIST}) for cpr in RIG_LINES]
    return tuple(variants)


#: The backstepping holds y_d within ±1 % (the metrics' BAND) from the switch on, unsaturated.
HOLDS_THE_BAND = ("ABC.settling_time <= 0", "ABC.saturated <= 0")
#: Share of saturated samples a criterion allows [%].
SATURATED_PERCENT = 1.0
#: Encoder lines of the rig's bars.
BAR_CPR = RIG_LINES[0]
#: The rig's bars (issue 13), at BAR_CPR lines: (1) after the switch, ω2's p-p at constant speed is
#: no larger under the backstepping than under the PID; (2) its RMS error on tracking is at most
#: twice that on the exact state; (3) fewer than 1 % of its samples are saturated.
RIG_BARS = (
    f"paper-{BAR_CPR}:ABC.peak_to_peak <= paper-{BAR_CPR}:PID.peak_to_peak",
    f"tracking-{BAR_CPR}:ABC.rms_settled <= 2*tracking-exact:ABC.rms_settled",
    f"paper-{BAR_CPR}:ABC.saturated < {SATURATED_PERCENT:g}",
    f"tracking-{BAR_CPR}:ABC.saturated < {SATURATED_PERCENT:g}",
)
#: The variants the rig's bars read.
BAR_VARIANTS = (f"paper-{BAR_CPR}", f"tracking-{BAR_CPR}", "tracking-exact")

def by_name(*entries: Any) -> dict[str, Any]:
    """A catalog: the ``entries`` (scenarios, studies) keyed by their ``name``, in their order.

    Raises ValueError for a name given twice (a later entry would silently replace the first).
    """
    catalog: dict[str, Any] = {}
    for entry in entries:
        if entry.name in catalog:
            raise ValueError(f"two entries are named {entry.name!r}")
        catalog[entry.name] = entry
    return catalog


SCENARIOS: dict[str, Scenario] = by_name(
    Scenario(
        "paper",
        "The paper's experiment (Fig. 3): y_d = 10 rad/s, PID for 50 s, then the corrected adaptive "
        "backstepping for 50 s.",
        T_STOP,
        {**PAPER_REFERENCE, **SWITCHED},
        SWITCHED_PHASES,
        criteria=HOLDS_THE_BAND,
    ),
    Scenario(
        "paper-as-printed",
        "As 'paper', with the control law (38) and adaptation law (41) exactly as printed.",
        T_STOP,
        {**PAPER_REFERENCE, **SWITCHED, "abc.variant": 1},
        SWITCHED_PHASES,
        criteria=("diverges",),
    ),
    Scenario(
        "tracking",
        "A sine reference y_d = 10*sin(2*pi*t/10) rad/s that reverses through zero speed, crossing the "
        "backlash gap and the stiction: PID for 50 s, then adaptive backstepping.",
        T_STOP,
        {**TRACKING_REFERENCE, **SWITCHED},
        SWITCHED_PHASES,
        criteria=("ABC.rms_settled < 0.05", f"ABC.saturated < {SATURATED_PERCENT:g}"),
    ),
    Scenario(
        "disturbance",
        "y_d = 10 rad/s with a load torque step of 0.03 N·m on 20-45 s (PID) and on 70-95 s (backstepping).",
        T_STOP,
        {**PAPER_REFERENCE, "ref.M_step": 0.03, "ref.t_load": 20.0, "ref.load_period": 50.0,
         **SWITCHED},
        SWITCHED_PHASES,
        criteria=("ABC.recovery < 0.2", "ABC.saturated <= 0"),
    ),
    Scenario(
        "backlash-width",
        "The paper's experiment for several backlash half-widths delta (0 to 0.03 rad); the controller's "
        "estimate is bounded by theta1_max = 0.03 rad (a*theta1_max < 1).",
        T_STOP,
        {**PAPER_REFERENCE, **SWITCHED},
        SWITCHED_PHASES,
        variants=tuple((f"delta={d:g}", {"plant.delta": d}) for d in (0.0, 0.01, 0.02, 0.03)),
        criteria=HOLDS_THE_BAND,
    ),
    Scenario(
        "rig",
        "'paper' and 'tracking' on a rig's sensors: encoders of 4096 and 1024 lines on q1 and q2, no "
        "tachometer, sampled at 1 kHz with one step of delay; both controllers read the DriveObserver's "
        "estimates. The -exact variants are the same runs on the plant's true state.",
        T_STOP,
        {**SWITCHED},
        SWITCHED_PHASES,
        variants=_rig_variants(),
        components=dict(RIG_COMPONENTS),
        connections=RIG_CONNECTIONS,
        record=RIG_RECORD,
        variant_wiring={"paper-exact": "exact", "tracking-exact": "exact"},
        report="rig",
        criteria=RIG_BARS,
    ),
)
