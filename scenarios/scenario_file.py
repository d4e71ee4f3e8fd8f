"""A user's own scenario, from a file: TOML (read with :mod:`tomllib`) or a Python script.

    python -m scenarios run|check|sweep|libcosim --file my.toml

A TOML file gives the keys of :class:`~scenarios.catalog.Scenario`; with ``base`` it starts
from a catalog scenario and changes only what it gives::

    name = "paper-soft-gains"             # default: the file's name
    base = "paper"                        # optional: a scenario of `python -m scenarios list`
    description = "The paper's experiment with softer backstepping gains."
    stop_time = 100.0                     # [s]
    step = 1e-3                           # [s]
    criteria = ["ABC.settling_time <= 0", "ABC.saturated <= 0"]
    record = ["plant.omega2", "switch.u"] # default: the base's, or every connected output

    [components]                          # merged into the base's: a project FMU or a .fmu file
    plant = "DrivePlant"                  # (a path is taken relative to this file)

    [parameters]                          # start values, merged into the base's
    abc.c1 = 2.0                          # TOML's dotted keys: the same as "abc.c1" = 2.0

    [[phases]]                            # replace the base's phases
    label = "ABC"
    start = 50.0
    end = 100.0

    [variants]                            # replace the base's: label -> start values
    slow.abc.gamma1 = 0.5

``connections = [["ref.y_d", "pid.r"], ...]`` replaces the base's wiring. A String start
value that names a file next to the scenario file (a reference profile) is given to the FMU
as that file's absolute path.

A Python script builds the scenario from the public API and leaves it in a variable named
``scenario`` (see ``examples/``).

Every mistake is a :class:`~scenarios.validate.ScenarioError` of one line naming the file,
the key and what is allowed; :func:`~scenarios.validate.check_scenario` then checks the
result against the FMUs.
"""

from __future__ import annotations

import math
import runpy
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

from .catalog import SCENARIOS, Phase, Scenario
from .validate import ScenarioError

#: The keys of a scenario file, and what each holds.
KEYS = {
    "name": "a string", "base": "a scenario of `python -m scenarios list`", "description": "a string",
    "stop_time": "a time > 0 [s]", "step": "a step > 0 [s]", "components": "a table of component = FMU",
    "connections": "a list of [from, to] pairs", "parameters": "a table of start values",
    "phases": "an array of tables with label, start, end", "variants": "a table of label -> start values",
    "criteria": "a list of strings", "record": "a list of signal names",
}


def load_scenario(path: Path) -> Scenario:
    """The scenario of a ``.toml`` file or a ``.py`` script; ScenarioError if it cannot be read."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"{path}: no such file")
    if path.suffix == ".py":
        return _from_script(path)
    if path.suffix != ".toml":
        raise ScenarioError(f"{path}: a scenario file is .toml or .py")
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return from_table(data, path)


def _from_script(path: Path) -> Scenario:
    try:
        names = runpy.run_path(str(path), run_name="__scenario__")
    except Exception as exc:  # the user's script failed: say where, in one line
        raise ScenarioError(f"{path}: the script failed: {type(exc).__name__}: {exc}") from None
    scenario = names.get("scenario")
    if not isinstance(scenario, Scenario):
        raise ScenarioError(f"{path}: the script must leave a Scenario in a variable named 'scenario'")
    return scenario


def from_table(data: dict[str, Any], path: Path) -> Scenario:
    """The scenario of a parsed TOML table from the file ``path`` (for its messages and relative paths)."""
    where = str(path)
    unknown = set(data) - set(KEYS)
    if unknown:
        raise ScenarioError(f"{where}: unknown key {', '.join(sorted(unknown))} (keys: {', '.join(KEYS)})")
    base_name = data.get("base")
    if base_name is not None:
        if base_name not in SCENARIOS:
            raise ScenarioError(f"{where}: base: no scenario '{base_name}' (scenarios: {', '.join(SCENARIOS)})")
        base = SCENARIOS[base_name]
        if "stop_time" in data and "phases" not in data:  # its phases and switch scale, as with --stop-time
            base = base.shortened(_positive(data["stop_time"], where, "stop_time"))
    else:
        missing = [k for k in ("components", "connections", "phases") if k not in data]
        if missing:
            raise ScenarioError(f"{where}: without 'base', give {', '.join(missing)}")
        base = Scenario("", "", 0.0, {}, (), components={}, connections=(), record=())
    folder = path.resolve().parent
    name = _string(data.get("name", path.stem), where, "name")
    changes: dict[str, Any] = {"name": name, "variant_wiring": {}}
    changes["description"] = _string(data.get("description", f"{base.description} (from {path.name})"),
                                     where, "description")
    for key in ("stop_time", "step"):
        if key in data:
            changes[key] = _positive(data[key], where, key)
    if "stop_time" not in data and base_name is None:
        raise ScenarioError(f"{where}: stop_time: give the run's length [s]")
    if "components" in data:
        table = _table(data["components"], where, "components")
        own = {c: _model(m, folder, where, f"components.{c}") for c, m in table.items()}
        changes["components"] = {**base.components, **own}
    if "connections" in data:
        changes["connections"] = _connections(data["connections"], where)
    if "parameters" in data:
        params = _start_values(data["parameters"], folder, where, "parameters")
        changes["parameters"] = {**base.parameters, **params}
    if "phases" in data:
        changes["phases"] = _phases(data["phases"], where)
    if "variants" in data:
        table = _table(data["variants"], where, "variants")
        changes["variants"] = tuple((label, _start_values(v, folder, where, f"variants.{label}"))
                                    for label, v in table.items()) or (("", {}),)
    elif base_name is not None:
        changes["variant_wiring"] = dict(base.variant_wiring)
    if "criteria" in data:
        changes["criteria"] = tuple(_strings(data["criteria"], where, "criteria"))
    if "record" in data:
        changes["record"] = tuple(_strings(data["record"], where, "record"))
    elif "connections" in data or "components" in data:
        # the base's signals where the wiring still has them, else every connected output
        comps = changes.get("components", base.components)
        kept = tuple(r for r in base.record if r.split(".", 1)[0] in comps)
        outputs = tuple(dict.fromkeys(src for src, _ in changes.get("connections", base.connections)))
        changes["record"] = kept if base_name is not None else outputs
    return replace(base, **changes)


def _string(value: Any, where: str, key: str) -> str:
    if not isinstance(value, str):
        raise ScenarioError(f"{where}: {key}: give a string, not {value!r}")
    return value


def _strings(value: Any, where: str, key: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ScenarioError(f"{where}: {key}: give a list of strings, not {value!r}")
    return value


def _positive(value: Any, where: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (math.isfinite(value) and value > 0):
        raise ScenarioError(f"{where}: {key}: give a finite number > 0, not {value!r}")
    return float(value)


def _table(value: Any, where: str, key: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ScenarioError(f"{where}: {key}: give a table, not {value!r}")
    return value


def _model(value: Any, folder: Path, where: str, key: str) -> str:
    model = _string(value, where, key)
    if model.endswith(".fmu"):
        path = Path(model) if Path(model).is_absolute() else folder / model
        return str(path)
    return model


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"abc": {"c1": 2}}`` (TOML's dotted keys) as ``{"abc.c1": 2}``."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _start_values(value: Any, folder: Path, where: str, key: str) -> dict[str, Any]:
    values = _flatten(_table(value, where, key))
    for ref, v in values.items():
        if "." not in ref:
            raise ScenarioError(f"{where}: {key}.{ref}: a start value is component.variable = value")
        if isinstance(v, list | tuple):
            raise ScenarioError(f"{where}: {key}.{ref}: give one value, not a list")
        if isinstance(v, str) and not Path(v).is_absolute() and (folder / v).is_file():
            values[ref] = str(folder / v)  # a file beside the scenario (a reference profile)
    return values


def _connections(value: Any, where: str) -> tuple[tuple[str, str], ...]:
    if not isinstance(value, list):
        raise ScenarioError(f"{where}: connections: give a list of [from, to] pairs")
    out = []
    for i, pair in enumerate(value):
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(p, str) for p in pair)):
            raise ScenarioError(f"{where}: connections[{i}]: give a pair [\"comp.output\", \"comp.input\"], "
                                f"not {pair!r}")
        out.append((pair[0], pair[1]))
    return tuple(out)


def _phases(value: Any, where: str) -> tuple[Phase, ...]:
    if not isinstance(value, list) or not value:
        raise ScenarioError(f"{where}: phases: give an array of tables [[phases]] with label, start, end")
    out = []
    for i, table in enumerate(value):
        if not isinstance(table, dict) or set(table) != {"label", "start", "end"}:
            raise ScenarioError(f"{where}: phases[{i}]: give exactly label, start and end, not {table!r}")
        start, end = table["start"], table["end"]
        if any(isinstance(x, bool) or not isinstance(x, int | float) for x in (start, end)):
            raise ScenarioError(f"{where}: phases[{i}]: start and end are times [s]")
        out.append(Phase(_string(table["label"], where, f"phases[{i}].label"), float(start), float(end)))
    return tuple(out)
