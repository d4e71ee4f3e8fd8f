"""FMI 2.0 Co-Simulation adapter of the controller switch: ``fmus/ControlSwitch.fmu``."""

from __future__ import annotations

from typing import Any

from pythonfmu import Boolean, DefaultExperiment, Integer

from fmu_common.slave import DriveSlave, Enumeration

from . import law as switch


class ControlSwitch(DriveSlave):
    """Passes the PID command before t_switch and the backstepping command after it, or follows ``select``."""

    description = "Switch between the PID and the adaptive backstepping command, by time or by a select input"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=1e-3)
    enumerations = (
        Enumeration("SelectMode", "What selects the active controller", (
            ("time", "PID before t_switch, backstepping from t_switch on"),
            ("input", "Follow the select input: 0 PID, 1 backstepping"),
        ), first=0),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add("t_switch", 50.0, causality="parameter", variability="tunable", unit="s",
                 description="Switching instant from PID to backstepping [s]", rule=switch.LIMITS["t_switch"])
        self.add("T_blend", 0.0, causality="parameter", variability="tunable", unit="s",
                 description="Duration of a linear blend after t_switch; 0 switches hard [s]",
                 rule=switch.LIMITS["T_blend"])
        self.add("select_mode", switch.SELECT_MODE_TIME, causality="parameter", enumeration="SelectMode",
                 description="0 switch at t_switch, 1 follow the select input")
        self.add("u_pid", 0.0, causality="input", unit="V", description="PID command [V]")
        self.add("u_abc", 0.0, causality="input", unit="V", description="Adaptive backstepping command [V]")
        self.add("select", 0, causality="input", kind=Integer,
                 description="Active controller in select_mode 1: 0 PID, 1 backstepping")
        self.add("u", causality="output", unit="V", description="Applied command u_a [V]",
                 depends_on=("u_pid", "u_abc", "select"), getter=lambda: self._output()[0])
        self.add("active", causality="output", kind=Integer, description="Active controller: 0 PID, 1 backstepping",
                 depends_on=("select",), getter=lambda: self._output()[1])
        self.add("pid_active", causality="output", kind=Boolean, description="True while the PID is active",
                 depends_on=("select",), getter=lambda: self._output()[1] == switch.ACTIVE_PID)
        self.add("abc_active", causality="output", kind=Boolean,
                 description="True while the backstepping controller is active",
                 depends_on=("select",), getter=lambda: self._output()[1] == switch.ACTIVE_ABC)

    def _output(self) -> tuple[float, int]:
        # Once per instant for the four outputs (self.now, inlined: read at every step).
        out = self._now.get("out")
        if out is None:
            out = self._now["out"] = switch.switch_output(self.time + switch.TIME_TOLERANCE, self.u_pid, self.u_abc,
                                                          self.t_switch, self.T_blend, self.select_mode, self.select)
        return out

    def step(self, t: float, h: float) -> None:
        """Stateless: the communication time is the only thing that advances."""
