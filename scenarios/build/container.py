"""The closed loop as one FMU: the project's FMUs in an FMI 2.0 Co-Simulation container.

    python -m scenarios build ClosedLoop ClosedLoopExternalReference

:func:`build_closed_loop` embeds the FMUs with `fmu-manipulation-toolbox
<https://github.com/grouperenault/fmu_manipulation_toolbox>`_ 2.x (its ``AssemblyNode`` API)
and wires them as the ``paper`` scenario, with the ReferenceGenerator's two roles split:

* the **speed reference** stays inside (``reference="internal"``, the default, five FMUs):
  the ReferenceGenerator computes y_d and its first three derivatives exactly, as the
  backstepping law needs them; its shape is set by the container parameters ``y0``,
  ``amplitude``, ``period`` and ``t_ref``. With ``reference="external"`` (four FMUs, file
  ``ClosedLoopExternalReference.fmu``) the container's inputs are ``y_d``, ``dy_d``,
  ``d2y_d`` and ``d3y_d`` instead, and the host must supply consistent derivatives.
* the **load torque** is always a container input, ``M_load`` (plant.M_load), so the host
  applies the disturbance.

Outputs: the Fig. 3 signals ``omega1`` (motor speed) and ``q2`` (load position), plus
``omega2``, ``u_a`` (the switch's applied command), ``theta1_hat``, ``theta2_hat`` and, with
the internal reference, ``y_d``. Parameters: ``t_switch`` (and the reference's), with the
``paper`` scenario's values as start values (t_switch = 50 s, y0 = 10 rad/s); every other
parameter of the embedded FMUs keeps its default.

Ordering: the container steps its FMUs in its default *parallel* (mono-thread) mode, a
**Jacobi** scheme: at each internal step (1 ms) every FMU gets its inputs from the outputs
read after the previous step, then every FMU does ``doStep``, then every output is read.
Before the first step the container propagates the links once in initialization mode in a
topological order of the FMUs (a loop is cut before its first FMU in the configuration:
the FMUs are listed ref, plant, pid, abc, switch so that only inputs no connected output
depends on directly are cut), and reads all outputs after ``exitInitializationMode``. A
host reading an output after ``doStep`` gets it as the embedded FMU has it, computed from the
inputs of the step just done. That is :class:`scenarios.master.Master` with ``ordering="jacobi"``
and, for the container's time ``t_k = k * h``, ``Master.jacobi_time_grid = "kh"``: the two
agree bit for bit (with the default nanosecond grid of libcosim, to ~5e-11 on a
well-conditioned loop; INTEROP.md has the figures).

The container's binary is fmu-manipulation-toolbox's (linux64 and win64); the embedded
pythonfmu FMUs still need the run-time environment of the README (libpython preloaded in a
non-Python host, numpy importable).
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ..catalog import CONNECTIONS, SCENARIOS
from ..paths import FMU_DIR

#: Embedded FMUs in configuration order (the order decides where the container cuts a loop
#: of links during its initialization, see the module docstring).
MEMBERS: tuple[tuple[str, str], ...] = (
    ("ref", "ReferenceGenerator"),
    ("plant", "DrivePlant"),
    ("pid", "PIDController"),
    ("abc", "BacksteppingController"),
    ("switch", "ControlSwitch"),
)
OUTPUTS: tuple[tuple[str, str], ...] = (
    ("plant.omega1", "omega1"),
    ("plant.q2", "q2"),
    ("plant.omega2", "omega2"),
    ("switch.u", "u_a"),
    ("abc.theta1_hat", "theta1_hat"),
    ("abc.theta2_hat", "theta2_hat"),
)
REFERENCE_PARAMETERS = ("y0", "amplitude", "period", "t_ref")
EXTERNAL_REFERENCE = ("y_d", "dy_d", "d2y_d", "d3y_d")
# Internal step: the communication step users run. Under the container's Jacobi ordering the
# backstepping loop holds at 1 ms (its output has no feedthrough and its prediction covers the
# switch's extra step: controller_fmu/backstepping/README.md). A host steps the container at
# any multiple of it.
STEP = 1e-3
#: Container model identifier -> kind of reference (see the module docstring).
CONTAINERS = {"ClosedLoop": "internal", "ClosedLoopExternalReference": "external"}
NAMES = {kind: name for name, kind in CONTAINERS.items()}


class ContainerError(RuntimeError):
    """The container could not be built."""


def _fmu_name(model: str) -> str:
    return f"{model}.fmu"


def build_closed_loop(dest: Path = FMU_DIR, reference: str = "internal", parameters: dict[str, Any] | None = None,
                      fmu_dir: Path = FMU_DIR, step: float = STEP) -> Path:
    """Build the closed-loop container and return its path.

    ``dest`` is a folder (the FMU is ``dest/ClosedLoop.fmu``, or
    ``ClosedLoopExternalReference.fmu`` with ``reference="external"``) or an ``.fmu`` path.
    ``parameters`` (``"comp.param" -> value``) default to the ``paper`` scenario's; they
    become start values, of the container's parameters where exposed. Needs the project's
    FMUs in ``fmu_dir`` (``python -m scenarios build``).
    """
    from fmpy.validation import validate_fmu
    from fmu_manipulation_toolbox.assembly import AssemblyError, AssemblyNode
    from fmu_manipulation_toolbox.container import FMUContainerError

    if reference not in NAMES:
        raise ContainerError(f"reference must be 'internal' or 'external', got {reference!r}")
    dest = Path(dest)
    target = dest if dest.suffix == ".fmu" else dest / f"{NAMES[reference]}.fmu"
    members = [(c, m) for c, m in MEMBERS if reference == "internal" or c != "ref"]
    model_of = dict(members)
    params = dict(SCENARIOS["paper"].variant_parameters() if parameters is None else parameters)
    if reference == "external":
        params = {k: v for k, v in params.items() if not k.startswith("ref.")}

    node = AssemblyNode(target.name, step_size=step, mt=False, sequential=False,  # parallel mode: Jacobi
                        auto_link=False, auto_input=False, auto_output=False, auto_parameter=False)
    for _comp, model in members:
        node.add_fmu(_fmu_name(model))
    for src, dst in CONNECTIONS:
        (sc, sv), (dc, dv) = src.split(".", 1), dst.split(".", 1)
        if src == "ref.M_load":
            continue  # replaced by the container input M_load
        if sc == "ref" and reference == "external":
            node.add_input(sv, _fmu_name(model_of[dc]), dv)  # fan-out: y_d feeds pid.r and abc.y_d
            continue
        node.add_link(_fmu_name(model_of[sc]), sv, _fmu_name(model_of[dc]), dv)
    node.add_input("M_load", _fmu_name(model_of["plant"]), "M_load")
    exposed = {"switch.t_switch": "t_switch"}
    if reference == "internal":
        exposed.update({f"ref.{p}": p for p in REFERENCE_PARAMETERS})
    for ref, name in exposed.items():
        comp, var = ref.split(".", 1)
        node.add_input(name, _fmu_name(model_of[comp]), var)
    for ref, value in params.items():
        comp, var = ref.split(".", 1)
        if comp not in model_of:
            raise ContainerError(f"unknown component '{comp}' in parameter {ref}")
        node.add_start_value(_fmu_name(model_of[comp]), var, _text(value))
    outputs = list(OUTPUTS) + ([("ref.y_d", "y_d")] if reference == "internal" else [])
    for ref, name in outputs:
        comp, var = ref.split(".", 1)
        node.add_output(_fmu_name(model_of[comp]), var, name)

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for _comp, model in members:
            source = Path(fmu_dir) / _fmu_name(model)
            if not source.exists():
                raise ContainerError(f"{source} not found: run `python -m scenarios build`")
            shutil.copyfile(source, work / source.name)
        try:
            with _quiet_unexposed_outputs():
                node.make_fmu(work, fmi_version=2)
        except (AssemblyError, FMUContainerError) as exc:
            raise ContainerError(f"fmu-manipulation-toolbox refused the container: {exc}") from exc
        built = work / target.name
        if not built.exists():
            raise ContainerError(f"fmu-manipulation-toolbox wrote no {target.name}")
        # The toolbox's own verdict is its exceptions; the result must also validate as FMI 2.0.
        problems = validate_fmu(str(built))
        if problems:
            raise ContainerError(f"{target.name} does not validate: {'; '.join(map(str, problems))}")
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(built), target)
    return target


class _UnexposedOutputs(logging.Filter):
    """Drops the toolbox's "Output '...' is not connected" warnings: by design the container
    exposes only :data:`OUTPUTS`, so the embedded FMUs' other outputs are all listed (some
    fifteen lines per build). Every other message, the loop-cut warning included, passes."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.levelno == logging.WARNING and record.getMessage().startswith("Output '")
                    and record.getMessage().endswith("' is not connected"))


@contextmanager
def _quiet_unexposed_outputs() -> Iterator[None]:
    logger, quiet = logging.getLogger("fmu_manipulation_toolbox"), _UnexposedOutputs()
    logger.addFilter(quiet)
    try:
        yield
    finally:
        logger.removeFilter(quiet)


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    return repr(float(value))
