"""FMI 2.0 Co-Simulation adapter of the closed loop as one FMU: ``fmus/ClosedLoop.fmu`` and
``fmus/ClosedLoopExternalReference.fmu``.

The members are the project's FMU classes, stepped in-process by
:class:`fmu_common.cosim.composite.CompositeSlave`; which members, their wiring, the outputs
shown and the start values come from ``resources/closed_loop.json``, which the build writes
from the scenario catalog (``scenarios/build/closed_loop.py``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pythonfmu import DefaultExperiment

from controller_fmu.backstepping.fmu import BacksteppingController
from controller_fmu.pid.fmu import PIDController
from controller_fmu.switch.fmu import ControlSwitch
from fmu_common.cosim.composite import CompositeSlave
from plant_fmu.fmu import DrivePlant
from reference_fmu.fmu import ReferenceGenerator

#: The FMU classes a closed loop may hold, by model identifier.
MODELS = {cls.__name__: cls for cls in (DrivePlant, ReferenceGenerator, PIDController, BacksteppingController,
                                        ControlSwitch)}
#: The closed loop's description, in its resources.
SPEC = "closed_loop.json"


class _ClosedLoop(CompositeSlave):
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        spec = json.loads((Path(kwargs["resources"]) / SPEC).read_text())
        self.members = {name: MODELS[model] for name, model in spec["members"].items()}
        self.connections = [tuple(c) for c in spec["connections"]]
        self.inputs = spec["inputs"]
        self.outputs = spec["outputs"]
        self.start_values = spec["parameters"]
        self.step_size = spec["step"]
        super().__init__(**kwargs)
        self.description = spec["description"]


class ClosedLoop(_ClosedLoop):
    """The paper's closed loop: reference, plant, PID, backstepping, switch (input: the load torque)."""


class ClosedLoopExternalReference(_ClosedLoop):
    """The paper's closed loop without its reference: y_d and its derivatives are inputs."""
