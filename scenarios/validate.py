"""A scenario checked against its FMUs' model descriptions, before anything runs.

Every mistake a user can make in a scenario (a file of their own, ``--set``, ``--record``,
``--delay``, ``--expect``) is found here and said in one line: where it is (the file and the
key, or the option), what is wrong, and what is allowed. The master checks the same things
again as it loads the FMUs (:class:`~scenarios.master.MasterError`), as a guard of the
engine; this module is what a user reads.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from .catalog import Scenario
from .criteria import CriterionError
from .criteria import parse as parse_criterion
from .paths import FMU_DIR, fmu_path
from .recording import STEP_TOLERANCE


class ScenarioError(ValueError):
    """A scenario that cannot run as written; the message is one line, for the user."""


@dataclass(frozen=True)
class Variable:
    """What a scenario may do with one variable of an FMU."""

    name: str
    type: str  # Real, Integer, Boolean, String, Enumeration
    causality: str
    variability: str


@lru_cache(maxsize=64)
def _variables(path: str, mtime_ns: int) -> dict[str, Variable]:
    from fmpy import read_model_description

    md = read_model_description(path)
    return {v.name: Variable(v.name, v.type, v.causality, v.variability) for v in md.modelVariables}


def variables_of(model: str, fmu_dir: Path = FMU_DIR, where: str = "") -> dict[str, Variable]:
    """The variables of a component's FMU (a model identifier of ``fmu_dir`` or a ``.fmu`` path)."""
    path = fmu_path(model, fmu_dir)
    if not path.is_file():
        if model.endswith(".fmu"):
            raise ScenarioError(f"{where}: no FMU file {path}")
        from .build import model_identifiers

        known = model_identifiers()
        if model in known:
            raise ScenarioError(f"{where}: {path} is not built yet (python -m scenarios build)")
        raise ScenarioError(f"{where}: '{model}' is neither a project FMU ({', '.join(known)}) nor a .fmu file")
    try:
        return _variables(str(path), path.stat().st_mtime_ns)
    except Exception as exc:  # a file that is not an FMU
        raise ScenarioError(f"{where}: {path} is not a readable FMU ({exc})") from None


#: The Python values a start value of each FMI type takes (a bool is not a number here).
def _fits(value: Any, fmi_type: str) -> bool:
    if fmi_type == "Boolean":
        return isinstance(value, bool)
    if isinstance(value, bool):
        return False
    if fmi_type in ("Integer", "Enumeration"):
        return isinstance(value, int) or (isinstance(value, float) and value.is_integer())
    if fmi_type == "Real":
        return isinstance(value, int | float) and not (isinstance(value, float) and math.isnan(value))
    return isinstance(value, str)


_EXAMPLE = {"Real": "a number", "Integer": "a whole number", "Enumeration": "a whole number",
            "Boolean": "true or false", "String": "a string"}


class Checker:
    """The variables of a scenario's components, for checking references to them.

    Parameters
    ----------
    scenario : Scenario
        The scenario; every variant's wiring counts (the rig's exact-state variants have no
        observer).
    source : str
        Where the scenario comes from, the start of every message (``my.toml``, ``paper``).
    fmu_dir : Path
        The folder of the project's FMUs.
    """

    def __init__(self, scenario: Scenario, source: str, fmu_dir: Path = FMU_DIR) -> None:
        self.scenario, self.source = scenario, source
        self.models: dict[str, str] = {}
        for label in scenario.labels:
            self.models.update(scenario.variant(label).components)
        self.variables = {comp: variables_of(model, fmu_dir, f"{source}: components.{comp}")
                          for comp, model in self.models.items()}

    def variable(self, ref: str, where: str, causalities: Iterable[str] = ()) -> Variable:
        """The variable ``comp.name`` (of one of ``causalities``, if given), or ScenarioError."""
        comp, dot, name = ref.partition(".")
        if not dot or not comp or not name:
            raise ScenarioError(f"{where}: '{ref}' is not of the form component.variable")
        if comp not in self.variables:
            raise ScenarioError(f"{where}: '{ref}': no component '{comp}' (components: {', '.join(self.variables)})")
        found = self.variables[comp].get(name)
        allowed = tuple(causalities)
        if found is None:
            names = [v.name for v in self.variables[comp].values() if not allowed or v.causality in allowed]
            kinds = " or ".join(f"{c}s" for c in allowed) if allowed else "variables"
            raise ScenarioError(f"{where}: '{ref}': {self.models[comp]} has no variable '{name}' "
                                f"({kinds}: {', '.join(names)})")
        if allowed and found.causality not in allowed:
            raise ScenarioError(f"{where}: '{ref}' is {_article(found.causality)} {found.causality}, "
                                f"not {' or '.join(_article(c) + ' ' + c for c in allowed)}")
        return found

    def start_value(self, ref: str, value: Any, where: str) -> None:
        """``ref = value`` as a start value: a parameter or an input, of the value's type."""
        var = self.variable(ref, where, ("parameter", "input"))
        if var.variability == "constant":
            raise ScenarioError(f"{where}: '{ref}' is a constant")
        if not _fits(value, var.type):
            raise ScenarioError(f"{where}: '{ref}' is {var.type}: give {_EXAMPLE.get(var.type, var.type)}, "
                                f"not {value!r}")

    def recordable(self, ref: str, where: str) -> Variable:
        """A variable whose values a run can record: a number or a Boolean."""
        var = self.variable(ref, where)
        if var.type == "String":
            raise ScenarioError(f"{where}: '{ref}' is a String: only numbers and Booleans are recorded")
        return var

    def connection(self, src: str, dst: str, where: str) -> None:
        """An output into an input of the same type."""
        out = self.variable(src, f"{where} (from)", ("output",))
        into = self.variable(dst, f"{where} (to)", ("input",))
        if "String" in (out.type, into.type):
            raise ScenarioError(f"{where}: '{src}' -> '{dst}': a String is a start value, not a connection")
        if out.type != into.type:
            raise ScenarioError(f"{where}: '{src}' is {out.type} and '{dst}' is {into.type}: a connection joins "
                                f"two variables of one type")


def _article(word: str) -> str:
    return "an" if word[:1] in "aeiou" else "a"


def check_scenario(scenario: Scenario, source: str | None = None, fmu_dir: Path = FMU_DIR,
                   overrides: Mapping[str, Any] | None = None, record: Iterable[str] | None = None,
                   delays: Mapping[str, int] | None = None, expect: Iterable[str] = ()) -> Checker:
    """Check ``scenario`` and the options of a run against its FMUs; ScenarioError with one line if not.

    ``source`` names the scenario in the messages (default: its name). ``overrides`` are
    ``--set`` values, ``record`` ``--record`` names, ``delays`` ``--delay`` inputs, ``expect``
    ``--expect`` criteria; each must name what some variant of the scenario has.
    """
    where = source or scenario.name
    if not scenario.variants:
        raise ScenarioError(f"{where}: variants: a scenario needs at least one")
    if not (math.isfinite(scenario.stop_time) and scenario.stop_time > 0):
        raise ScenarioError(f"{where}: stop_time: {scenario.stop_time!r} is not a finite time > 0 [s]")
    if not (math.isfinite(scenario.step) and scenario.step > 0):
        raise ScenarioError(f"{where}: step: {scenario.step!r} is not a finite step > 0 [s]")
    checker = Checker(scenario, where, fmu_dir)
    for label in scenario.labels:
        one = scenario.variant(label)
        for i, (src, dst) in enumerate(one.connections):
            checker.connection(src, dst, f"{where}: connections[{i}]")
    for ref, value in scenario.parameters.items():
        checker.start_value(ref, value, f"{where}: parameters")
    for label, params in scenario.variants:
        for ref, value in params.items():
            checker.start_value(ref, value, f"{where}: variants.{label}" if label else f"{where}: variants")
    for ref in scenario.record:
        checker.recordable(ref, f"{where}: record")
    for i, phase in enumerate(scenario.phases):
        if not (0.0 <= phase.start < phase.end <= scenario.stop_time * (1 + STEP_TOLERANCE)):
            raise ScenarioError(f"{where}: phases[{i}] '{phase.label}': {phase.start:g} to {phase.end:g} s is not "
                                f"a window 0 <= start < end <= stop_time ({scenario.stop_time:g} s)")
    for ref, value in (overrides or {}).items():
        checker.start_value(ref, value, "--set")
    for ref in record or ():
        checker.recordable(ref, "--record")
    for ref, n in (delays or {}).items():
        checker.variable(ref, "--delay", ("input",))
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            raise ScenarioError(f"--delay: '{ref}={n}': a delay is a whole number of steps >= 0")
    phases = [p.label for p in scenario.phases]
    for text in scenario.criteria:
        _criterion(text, phases, scenario.labels, f"{where}: criteria")
    for text in expect:
        _criterion(text, phases, scenario.labels, "--expect")
    return checker


def _criterion(text: str, phases: list[str], variants: list[str], where: str) -> None:
    try:
        parse_criterion(text, phases, variants)
    except CriterionError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
