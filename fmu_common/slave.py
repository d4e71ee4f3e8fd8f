"""The project's FMI 2.0 layer over pythonfmu, shared by every FMU.

pythonfmu 0.7 leaves gaps that this base class closes once:

* **modelDescription**: it writes no units, no ``UnitDefinitions``, no
  ``InitialUnknowns`` and no output ``dependencies`` (so every output reads as
  direct feedthrough). :meth:`DriveSlave.to_xml` adds them from the metadata
  given to :meth:`DriveSlave.add`, plus enumeration types and a GUID that is a
  hash of the interface, so builds are reproducible.
* **status**: its binary answers fmi2Fatal on any Python exception and
  fmi2Discard when ``do_step`` returns False; it cannot answer fmi2Error. The
  slave writes the worst status of the current call into a word owned by the
  build's status shim (``status_shim.c``), which returns it with the call.
  No exception ever leaves the methods pythonfmu calls (see "native boundary"
  below), so the host never sees a Fatal for bad input.
* **state**: its get/set FMU state saves only registered variables. Here the
  whole instance state (integrator, modes, held inputs, time) is saved.

Subclasses declare variables with :meth:`add`, implement
:meth:`parameter_problems`, :meth:`initialize` and :meth:`step`.
"""

from __future__ import annotations

import copy
import ctypes
import dataclasses
import functools
import hashlib
import inspect
import math
import pickle
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any
from xml.etree.ElementTree import Element, SubElement, tostring

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from .units import UNITS

#: Reserved value reference, not in any modelDescription (must match status_shim.c): right after
#: fmi2Instantiate and fmi2Reset the status shim sets it, through fmi2SetString, to the address
#: (hex text) of the status word it keeps for the instance. See the "native boundary" section.
STATUS_WORD_VR = 2147480001

_BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_CAUSALITY = {c.name: c for c in Fmi2Causality}
_VARIABILITY = {v.name: v for v in Fmi2Variability}
_INITIAL = {i.name: i for i in Fmi2Initial}
# pythonfmu's own bookkeeping: not model state.
_NOT_STATE = frozenset(
    {"vars", "log_queue", "instance_name", "resources", "visible", "guid", "author", "license",
     "version", "copyright", "modelName", "description", "default_experiment", "_meta", "_status_word"}
)


@dataclass(frozen=True)
class VariableInfo:
    """What pythonfmu does not keep about a variable."""

    unit: str | None
    depends_on: tuple[str, ...] | None
    enumeration: str | None
    minimum: float | None
    maximum: float | None


@dataclass(frozen=True)
class Enumeration:
    """An FMI enumeration type: item names and descriptions, values first, first + 1, ..."""

    name: str
    description: str
    items: tuple[tuple[str, str], ...]
    first: int = 1


class DriveSlave(Fmi2Slave):
    """Base class of every FMU of the project (abstract: no ``do_step`` of its own model)."""

    author = "drive FMUs project"
    version = "0.1.0"
    license = "MIT"
    enumerations: tuple[Enumeration, ...] = ()

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._meta: dict[str, VariableInfo] = {}
        self._status_word = ctypes.c_int(Fmi2Status.ok)  # replaced by the shim's word (set_string)
        self.initialized = False
        self.failed_reason = ""
        self.time = 0.0

    # ------------------------------------------------------------------ declaration
    def add(
        self,
        name: str,
        start: Any = None,
        *,
        causality: str,
        description: str,
        unit: str | None = None,
        variability: str | None = None,
        kind: type = Real,
        enumeration: str | None = None,
        depends_on: Sequence[str] | None = None,
        getter: Callable[[], Any] | None = None,
        minimum: float | None = None,
        maximum: float | None = None,
    ) -> None:
        """Declare one FMI variable backed by the attribute ``name``.

        Parameters
        ----------
        name : str
            Variable and attribute name.
        start : Any
            Start value; also written to the attribute. ``None`` for outputs.
        causality : str
            ``"parameter"``, ``"input"`` or ``"output"``.
        description : str
            One-line description, with the symbol of the readme.
        unit : str, optional
            A unit of :data:`units.UNITS`; required for Real variables.
        variability : str, optional
            Defaults: parameters ``fixed``, Real inputs/outputs ``continuous``,
            others ``discrete``.
        kind : type
            pythonfmu's ``Real``, ``Integer`` or ``Boolean``.
        enumeration : str, optional
            Name of an :class:`Enumeration` of the class (Integer-backed).
        depends_on : sequence of str, optional
            For outputs: the inputs the output reads directly (empty: none).
        getter : callable, optional
            Computes the value when read (direct feedthrough outputs).
        minimum, maximum : float, optional
            Declared range of the variable.
        """
        if enumeration is not None:
            kind = Integer
        if kind is Real and unit not in UNITS:
            raise ValueError(f"{name}: Real variable needs a unit from units.UNITS, got {unit!r}")
        if variability is None:
            if causality == "parameter":
                variability = "fixed"
            else:
                variability = "continuous" if kind is Real else "discrete"
        initial = {"parameter": "exact", "input": None, "output": "calculated"}[causality]
        if start is not None:
            setattr(self, name, start)
        var = kind(
            name,
            causality=_CAUSALITY[causality],
            variability=_VARIABILITY[variability],
            initial=_INITIAL[initial] if initial else None,
            description=description,
            getter=getter,
        )
        self.register_variable(var, nested=False)
        self._meta[name] = VariableInfo(
            unit=unit if kind is Real else None,
            depends_on=None if causality != "output" else tuple(depends_on or ()),
            enumeration=enumeration,
            minimum=minimum,
            maximum=maximum,
        )

    def add_parameters(self, table: dict[str, tuple[str, str]], defaults: object, variability: str = "fixed",
                       minimum: dict[str, float] | None = None) -> None:
        """Declare Real parameters ``name -> (unit, text)`` with start values from the dataclass ``defaults``."""
        for name, (unit, text) in table.items():
            self.add(name, float(getattr(defaults, name)), causality="parameter", variability=variability,
                     unit=unit, description=f"{text} [{unit}]", minimum=(minimum or {}).get(name))

    def parameters_as(self, cls: type, key: str = "_cache_params") -> Any:
        """The dataclass ``cls`` filled from the attributes of the same names (rebuilt after a change)."""
        return self.cached(key, lambda: cls(**{f.name: getattr(self, f.name) for f in dataclasses.fields(cls)}))

    # ------------------------------------------------------------------ model hooks
    def parameter_problems(self) -> list[str]:
        """Return one message per non-physical parameter (empty when all are valid)."""
        return []

    def initialize(self) -> None:
        """Compute the initial state from the parameters (after they were checked)."""

    def step(self, t: float, h: float) -> None:
        """Advance the model from ``t`` to ``t + h``; raise ``ValueError`` to reject the step.

        Implementations compute the new state first and assign it last, so that a
        rejected step leaves the state unchanged.
        """
        raise NotImplementedError

    # ================================================================== native boundary
    # Everything the status shim (status_shim.c) and pythonfmu's binary rely on is in this section.
    # * Status: the shim keeps one status word per instance, clears it before each FMI call and
    #   returns the worse of it and the binary's status; error() writes it (no extra crossing).
    # * No exception may leave a method pythonfmu calls: its binary answers fmi2Fatal and releases
    #   the instance's Python objects once then, and once more at fmi2FreeInstance (a double
    #   Py_DECREF: freed objects, heap corruption later). __init_subclass__ wraps every such entry
    #   point; what escapes becomes an fmi2Error with a log line and a harmless answer (_BOUNDARY).
    #   Wrong-type and unknown value references are refused per variable by _get and _set.
    def error(self, message: str) -> None:
        """Log ``message`` with fmi2Error and make the current FMI call return fmi2Error."""
        self.log(f"{self.instance_name}: {message}", Fmi2Status.error)
        self._status_word.value = max(self._status_word.value, Fmi2Status.error)

    @property
    def _status(self) -> Fmi2Status:
        """Worst status recorded during the current FMI call (the shim clears the word before each)."""
        return Fmi2Status(self._status_word.value)

    def _guard(self, what: str, call: Callable[[], Any]) -> Any:
        # Python exceptions must not reach pythonfmu's binary (fmi2Fatal, instance torn down).
        try:
            return call()
        except Exception as exc:  # noqa: BLE001 - every failure becomes an fmi2Error
            self.error(f"{what} failed: {type(exc).__name__}: {exc}")
            return None

    def _get(self, vrs: list[int], kind: type, convert: Callable[[Any], Any], zero: Any) -> list[Any]:
        # pythonfmu reads len(vrs) items of the exact Python type back: one per reference, always.
        values = []
        for vr in vrs:
            var = self.vars.get(vr)
            if not isinstance(var, kind):
                what = "unknown value reference" if var is None else f"{var.name} is not a {kind.__name__} variable"
                self.error(f"get{kind.__name__}: {what} ({vr})")
                values.append(zero)
                continue
            try:
                values.append(convert(var.getter()))
            except Exception as exc:  # noqa: BLE001
                self.error(f"get{kind.__name__}: {var.name} failed: {type(exc).__name__}: {exc}")
                values.append(zero)
        return values

    def get_real(self, vrs: list[int]) -> list[float]:
        return self._get(vrs, Real, float, 0.0)

    def get_integer(self, vrs: list[int]) -> list[int]:
        return self._get(vrs, Integer, int, 0)

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        return self._get(vrs, Boolean, bool, False)

    def get_string(self, vrs: list[int]) -> list[str]:
        return self._get(vrs, String, str, "")

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        if len(vrs) == 1 and vrs[0] == STATUS_WORD_VR:
            self._status_word = ctypes.c_int.from_address(int(values[0], 16))
            return
        self._set(vrs, values, String, str)

    #: The methods pythonfmu's binary calls, and what each answers when it raised anyway.
    _BOUNDARY: dict[str, Callable[..., Any]] = {
        **dict.fromkeys(("setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "terminate",
                         "set_real", "set_integer", "set_boolean", "set_string", "_set_fmu_state",
                         "_get_fmu_state"), lambda *args: None),
        "do_step": lambda *args: False,
        "get_real": lambda vrs: [0.0] * len(vrs),
        "get_integer": lambda vrs: [0] * len(vrs),
        "get_boolean": lambda vrs: [False] * len(vrs),
        "get_string": lambda vrs: [""] * len(vrs),
        # staticmethods, called on the class: no instance to log with; the shim refuses these answers
        "_fmu_state_to_bytes": lambda state: b"",
        "_fmu_state_from_bytes": lambda data: None,
    }

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        for name, fallback in DriveSlave._BOUNDARY.items():
            raw = inspect.getattr_static(cls, name)
            static = isinstance(raw, staticmethod)
            func = raw.__func__ if static else raw
            if not getattr(func, "_never_raises", False):
                guarded = DriveSlave._never_raising(func, fallback, static)
                setattr(cls, name, staticmethod(guarded) if static else guarded)

    @staticmethod
    def _never_raising(func: Callable[..., Any], fallback: Callable[..., Any], static: bool) -> Callable[..., Any]:
        @functools.wraps(func)
        def entry(*args: Any) -> Any:
            try:
                return func(*args)
            except BaseException as exc:  # noqa: BLE001 - even a KeyboardInterrupt would be a Fatal
                if not static:
                    try:
                        args[0].error(f"{func.__name__} failed: {type(exc).__name__}: {exc}")
                    except BaseException:  # noqa: BLE001, S110
                        pass
                return fallback(*args[0 if static else 1:])

        entry._never_raises = True  # type: ignore[attr-defined]
        return entry
    # ============================================================== end of the native boundary

    # ------------------------------------------------------------------ FMI calls
    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        self.time = float(start_time)

    def exit_initialization_mode(self) -> None:
        problems = self._guard("parameter check", self.parameter_problems)
        if problems:
            self.failed_reason = "; ".join(problems)
            for p in problems:
                self.error(f"non-physical parameter: {p}")
            return
        if problems is None:
            self.failed_reason = "parameter check raised"
            return
        self._guard("initialization", self.initialize)
        self.initialized = self._status < Fmi2Status.error
        if not self.initialized:
            self.failed_reason = "initialization failed"

    def do_step(self, current_time: float, step_size: float) -> bool:
        if not self.initialized:
            reason = self.failed_reason or "no exitInitializationMode"
            self.error(f"doStep refused: the instance is not initialized ({reason})")
            return False
        if not (math.isfinite(step_size) and step_size > 0.0):
            self.error(f"doStep refused: communication step size h = {step_size!r} must be finite and > 0")
            return False
        if not math.isfinite(current_time):
            self.error(f"doStep refused: current time {current_time!r} is not finite")
            return False
        bad = [f"{n} = {getattr(self, n)!r}" for n in self._real_inputs() if not math.isfinite(getattr(self, n))]
        if bad:
            self.error(f"doStep refused at t = {current_time:.9g} s: non-finite input {', '.join(bad)}; "
                       "state unchanged")
            return False
        try:
            self.step(current_time, step_size)
        except Exception as exc:  # noqa: BLE001
            self.error(f"doStep failed at t = {current_time:.9g} s, h = {step_size:.9g} s: {exc}; state unchanged")
            return False
        self.time = current_time + step_size
        return True

    def _real_inputs(self) -> list[str]:
        return self.cached("_cache_real_inputs", lambda: [
            v.name for v in self.vars.values() if v.causality == Fmi2Causality.input and isinstance(v, Real)])

    def _set(self, vrs: list[int], values: list[Any], kind: type, convert: Callable[[Any], Any]) -> None:
        for vr, value in zip(vrs, values, strict=True):
            var = self.vars.get(vr)
            if not isinstance(var, kind):
                self.error(f"set: value reference {vr} is not a {kind.__name__} variable")
                continue
            name = var.name
            if var.causality == Fmi2Causality.parameter and self.initialized:
                if var.variability != Fmi2Variability.tunable:
                    self.error(f"set: parameter {name} is fixed and cannot change after initialization (ignored)")
                    continue
                old = getattr(self, name)
                setattr(self, name, convert(value))
                problems = self._guard("parameter check", self.parameter_problems)
                if problems is None or problems:
                    setattr(self, name, old)
                    self.error(f"set: rejected {name} = {value!r}: {'; '.join(problems or [])}; kept {old!r}")
                    continue
                self.clear_caches()
                continue
            if var.causality == Fmi2Causality.output:
                self.error(f"set: {name} is an output and cannot be set")
                continue
            setattr(self, name, convert(value))
            if var.causality == Fmi2Causality.parameter:
                self.clear_caches()

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        self._set(vrs, values, Real, float)

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._set(vrs, values, Integer, int)

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._set(vrs, values, Boolean, bool)

    # ------------------------------------------------------------------ FMU state
    def _get_fmu_state(self) -> dict[str, Any]:
        # Attributes named _cache* are derived data (matrix exponentials, ...), not state.
        return copy.deepcopy(
            {k: v for k, v in self.__dict__.items() if k not in _NOT_STATE and not k.startswith("_cache")}
        )

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        # Copy again: the host may restore the same saved state several times.
        self.__dict__.update(copy.deepcopy(state))
        self.clear_caches()

    def cached(self, key: str, factory: Callable[[], Any]) -> Any:
        """Derived data (``key`` starts with ``_cache``), built on first use after a change."""
        value = self.__dict__.get(key)
        if value is None:
            value = self.__dict__[key] = factory()
        return value

    def clear_caches(self) -> None:
        """Drop derived data: parameters changed or a state was restored."""
        for key in [k for k in self.__dict__ if k.startswith("_cache")]:
            del self.__dict__[key]

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> dict[str, Any]:
        return pickle.loads(state)  # noqa: S301 - bytes produced by _fmu_state_to_bytes

    # ------------------------------------------------------------------ modelDescription
    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        root = super().to_xml(model_options or {})
        if self._status >= Fmi2Status.error:  # a start value could not be read (the getters do not raise)
            raise RuntimeError("; ".join(m.msg for m in self.log_queue if m.status >= Fmi2Status.error))
        root.attrib.pop("generationDateAndTime", None)
        variables = list(self.vars.values())
        index = {v.name: i + 1 for i, v in enumerate(variables)}

        for node, var in zip(root.find("ModelVariables"), variables, strict=True):
            info = self._meta[var.name]
            child = node[0]
            if info.unit is not None and info.unit != "1":
                child.set("unit", info.unit)
            if info.enumeration is not None:
                child.tag = "Enumeration"
                child.set("declaredType", info.enumeration)
            if info.minimum is not None:
                child.set("min", f"{info.minimum:.16g}")
            if info.maximum is not None:
                child.set("max", f"{info.maximum:.16g}")

        position = list(root).index(root.find("CoSimulation")) + 1
        used = sorted({m.unit for m in self._meta.values() if m.unit not in (None, "1")})
        if used:
            unit_defs = Element("UnitDefinitions")
            for name in used:
                unit = SubElement(unit_defs, "Unit", name=name)
                SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})
            root.insert(position, unit_defs)
            position += 1
        if self.enumerations:
            types = Element("TypeDefinitions")
            for enum in self.enumerations:
                simple = SubElement(types, "SimpleType", name=enum.name, description=enum.description)
                etype = SubElement(simple, "Enumeration")
                for value, (item, text) in enumerate(enum.items, start=enum.first):
                    SubElement(etype, "Item", name=item, value=str(value), description=text)
            root.insert(position, types)

        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = [v for v in variables if v.causality == Fmi2Causality.output]
        if outputs:
            out_node = SubElement(structure, "Outputs")
            init_node = Element("InitialUnknowns")
            for var in outputs:
                deps = [str(index[d]) for d in self._meta[var.name].depends_on]
                # dependencies and dependenciesKind always together and of equal length:
                # FMI Library (libcosim) crashes on lists that disagree.
                SubElement(out_node, "Unknown", index=str(index[var.name]), dependencies=" ".join(deps),
                           dependenciesKind=" ".join("dependent" for _ in deps))
                # No dependencies attribute: at initialization an output may depend on every
                # input and exact parameter, which is what an omitted attribute says.
                SubElement(init_node, "Unknown", index=str(index[var.name]))
            structure.append(init_node)

        interface = tostring(root, encoding="unicode").replace(root.get("guid"), "")
        digest = hashlib.sha256(interface.encode()).hexdigest()
        root.set("guid", "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, digest)) + "}")
        return root
