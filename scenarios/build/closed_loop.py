"""The closed loop as one FMU: what ``ClosedLoop.fmu`` and ``ClosedLoopExternalReference.fmu`` hold, from the catalog.

Both are the ``paper`` scenario's loop (:mod:`closed_loop_fmu`, stepped in-process by
:class:`fmu_common.cosim.composite.CompositeSlave` in the master's Gauss-Seidel order):

* ``ClosedLoop``: the reference, the plant, the PID, the backstepping controller and the switch.
  The load torque is the FMU's input ``M_load`` (into ``plant.M_load``), so that the host applies
  the disturbance; the reference's shape is set by its parameters (``ref.y0``, ...).
* ``ClosedLoopExternalReference``: the same without the reference; the inputs ``y_d``,
  ``dy_d``, ``d2y_d`` and ``d3y_d`` (the host supplies consistent derivatives) and ``M_load``.

Outputs: the ``paper`` scenario's recorded signals (those of its members). Start values: the
``paper`` scenario's parameters.
"""

from __future__ import annotations

import json
from typing import Any

from closed_loop_fmu.fmu import SPEC

from ..catalog import SCENARIOS

#: Model identifier -> kind of reference.
CLOSED_LOOPS = {"ClosedLoop": "internal", "ClosedLoopExternalReference": "external"}


def closed_loop_spec(model: str) -> dict[str, Any]:
    """The description ``closed_loop_fmu`` reads from its resources, for ``model``."""
    paper = SCENARIOS["paper"]
    external = CLOSED_LOOPS[model] == "external"
    ref = next(name for name, m in paper.components.items() if m == "ReferenceGenerator")
    plant = next(name for name, m in paper.components.items() if m == "DrivePlant")
    members = {name: m for name, m in paper.components.items() if not (external and name == ref)}
    inputs: dict[str, list[str]] = {}
    connections = []
    for src, dst in paper.connections:
        comp, var = src.split(".", 1)
        if dst == f"{plant}.M_load":
            inputs.setdefault("M_load", []).append(dst)  # the host applies the load torque
        elif comp == ref and external:
            inputs.setdefault(var, []).append(dst)
        else:
            connections.append([src, dst])
    parameters = {k: v for k, v in paper.variant_parameters().items() if k.split(".", 1)[0] in members}
    outputs = [r for r in paper.record if r.split(".", 1)[0] in members]
    description = ("The paper's closed loop as one FMU: " + ", ".join(f"{n} ({m})" for n, m in members.items())
                   + ", stepped in-process in Gauss-Seidel order; inputs " + ", ".join(inputs))
    return {"description": description, "members": members, "connections": connections, "inputs": inputs,
            "outputs": outputs, "parameters": parameters, "step": paper.step}


def closed_loop_resources(model: str) -> dict[str, str]:
    """The resource files of ``model``: its spec as JSON."""
    return {SPEC: json.dumps(closed_loop_spec(model), indent=1, sort_keys=True) + "\n"}
