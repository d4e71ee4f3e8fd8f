"""The project's FMI 2.0 layer over pythonfmu, shared by every FMU.

pythonfmu 0.7 leaves gaps that this base class closes once:

* **modelDescription**: it writes no units, no ``UnitDefinitions``, no ``min``/``max``, no
  output ``dependencies`` (so every output reads as direct feedthrough) and no
  ``InitialUnknowns``. :meth:`DriveSlave.to_xml` adds them from the metadata given to
  :meth:`DriveSlave.add`, plus enumeration types and a GUID that is a hash of the interface,
  so builds are reproducible.
* **checks**: every ``fmi2Set*`` value is checked against the rules its variable was
  declared with (:mod:`fmu_common.rules`: finite, range, enumeration items; the FMU's
  :attr:`DriveSlave.constraints` between parameters), and against the FMI state machine
  (what may be set in which mode). A refused value is logged with the variable, the value
  and the rule, answers fmi2Error, and the variable keeps its old value: the instance stays
  usable.
* **status**: pythonfmu's binary answers fmi2Fatal on any Python exception (and then
  releases its Python objects twice when the instance is freed) and fmi2Discard when
  ``do_step`` returns False; it cannot answer fmi2Error. So no exception ever leaves the
  methods pythonfmu calls here (see "native boundary" below): failures become fmi2Error,
  which the slave writes into a status word owned by the FMU's binary
  (``native/shim.c``), which returns it with the call.
* **state**: its get/set FMU state saves only registered variables. Here the whole instance
  state (integrator, modes, held inputs, time, the FMI mode) is saved.

Subclasses declare variables with :meth:`add`, their parameter rules through ``rule=`` and
:attr:`constraints`, and implement :meth:`initialize` and :meth:`step`.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import inspect
import math
import pickle
import sys
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any
from xml.etree.ElementTree import Element, SubElement, tostring

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from . import rules
from .units import UNITS

#: Reserved value reference, not in any modelDescription (must match native/shim.c): right after
#: fmi2Instantiate and fmi2Reset the FMU's binary sets it, through fmi2SetString, to the key under
#: which it left a writable view of the status word it keeps for the instance, in the module
#: :data:`STATUS_WORDS`. See the "native boundary" section.
STATUS_WORD_VR = 2147480001
STATUS_WORDS = "_drive_fmu_status"
#: What the shim calls directly, without pythonfmu's binary between (the order of its ``N_DIRECT``
#: entries): the hot calls, and the log queue it looks at after each (see the native boundary).
DIRECT_CALLS = ("get_real", "set_real", "do_step", "get_integer", "set_integer", "get_boolean", "set_boolean",
                "log_queue")

# FMI 2.0 Co-Simulation modes of an instance (what the host called last).
INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED = "instantiated", "initialization mode", "stepping", "terminated"
_BEFORE_STEPPING = frozenset({INSTANTIATED, INITIALIZATION})
# A step must continue the last one, up to this relative tolerance on the time.
_TIME_TOLERANCE = 1e-9
_INF = math.inf

_KINDS = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
_CAUSALITY = {c.name: c for c in Fmi2Causality}
_VARIABILITY = {v.name: v for v in Fmi2Variability}
_INITIAL = {i.name: i for i in Fmi2Initial}
# pythonfmu's own bookkeeping: not model state. Attributes named _fmi* (this layer's tables),
# _cache* (derived from the parameters), _memo (see memoized) and _now (derived per instant) are
# not state either.
_NOT_STATE = frozenset(
    {"vars", "log_queue", "instance_name", "resources", "visible", "guid", "author", "license",
     "version", "copyright", "modelName", "description", "default_experiment", "_meta", "_status_word",
     "_errors", "_now", "_memo"}
)


@dataclass(frozen=True)
class VariableInfo:
    """What pythonfmu does not keep about a variable."""

    unit: str | None
    depends_on: tuple[str, ...] | None
    initial_depends_on: tuple[str, ...] | None
    enumeration: str | None
    rule: rules.Range | frozenset[int] | None


@dataclass(frozen=True)
class Enumeration:
    """An FMI enumeration type: item names and descriptions, values first, first + 1, ..."""

    name: str
    description: str
    items: tuple[tuple[str, str], ...]
    first: int = 1

    @property
    def values(self) -> frozenset[int]:
        """The admissible values."""
        return frozenset(range(self.first, self.first + len(self.items)))


@dataclass(frozen=True)
class _Setter:
    """How one settable value reference is set: its name, where and what it may be."""

    name: str
    modes: frozenset[str]  # FMI modes in which it may be set
    check: Callable[[Any], str | None] | None  # why a value is refused (None: admissible)
    parameter: bool
    refusal: str  # why it cannot be set in the other modes


def _finite(value: float) -> str | None:
    # v - v is 0.0 for every finite float, NaN for ±inf and NaN: one operation on the hot path
    return None if value - value == 0.0 else "must be a finite number"


def _checker(kind: str, rule: rules.Range | frozenset[int] | None) -> Callable[[Any], str | None] | None:
    if kind == "Real" and rule is None:
        return _finite
    if kind in ("Real", "Integer") and rule is not None:
        return lambda value: rules.value_problem(value, rule)
    return None


class DriveSlave(Fmi2Slave):
    """Base class of every FMU of the project (abstract: no model of its own)."""

    author = "drive FMUs project"
    version = "0.1.0"
    license = "MIT"
    enumerations: tuple[Enumeration, ...] = ()
    #: Rules between parameters, checked at exitInitializationMode and at a set while stepping.
    constraints: tuple[rules.Constraint, ...] = ()
    #: Put before a variable's name in a refusal: ``"abc."`` for a member of a composite FMU, whose
    #: host knows the variable as ``abc.J1``.
    name_prefix: str = ""
    #: A refused step leaves the state as it was (step() computes first and assigns last); a
    #: composite's may not (a member may refuse after others stepped).
    step_is_atomic: bool = True
    # Built on first use, after the subclass declared its variables.
    _fmi_getters: dict[str, dict[int, Callable[[], Any]]] | None = None

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._meta: dict[str, VariableInfo] = {}
        self._status_word: Any = [0]  # replaced by a view of the binary's word (set_string)
        self._errors = 0  # errors logged so far: a call failed when it logged one
        self._now: dict[str, Any] = {}
        self.fmi_mode = INSTANTIATED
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
        initial_depends_on: Sequence[str] | None = None,
        getter: Callable[[], Any] | None = None,
        rule: rules.Range | frozenset[int] | None = None,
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
            pythonfmu's ``Real``, ``Integer``, ``Boolean`` or ``String`` (a String has no rule: any
            text is stored; an FMU checks what it means in :meth:`parameter_problems`).
        enumeration : str, optional
            Name of an :class:`Enumeration` of the class (Integer-backed; its items are the rule).
        depends_on : sequence of str, optional
            For outputs: the inputs the output reads directly (empty: none).
        initial_depends_on : sequence of str, optional
            For outputs: the inputs it reads at initialization, when they differ from
            ``depends_on`` (an output computed in doStep that starts as a function of the inputs).
        getter : callable, optional
            Computes the value when read (outputs).
        rule : Range or frozenset of int, optional
            What a host may set (besides being finite): a :class:`rules.Range` (written to
            the modelDescription as ``min``/``max``) or the admissible Integers.
        """
        if enumeration is not None:
            kind = Integer
            rule = next(e for e in self.enumerations if e.name == enumeration).values
        if kind is Real and unit not in UNITS:
            raise ValueError(f"{name}: Real variable needs a unit from units.UNITS, got {unit!r}")
        if variability is None:
            if causality == "parameter":
                variability = "fixed"
            else:
                variability = "continuous" if kind is Real else "discrete"
        initial = {"parameter": "exact", "input": None, "output": "calculated"}[causality]
        if start is not None:
            if kind in (Real, Integer) and rules.value_problem(start, rule):  # a Boolean, a String: any value
                raise ValueError(f"{name}: start value {start!r} breaks its own rule")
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
            initial_depends_on=None if causality != "output" else tuple(
                depends_on if initial_depends_on is None else initial_depends_on),
            enumeration=enumeration,
            rule=rule,
        )

    def add_parameters(self, table: dict[str, tuple[str, str]], defaults: object, variability: str = "fixed",
                       limits: dict[str, rules.Range | frozenset[int]] | None = None) -> None:
        """Declare Real parameters ``name -> (unit, text)``, start values from ``defaults``, rules from ``limits``."""
        for name, (unit, text) in table.items():
            self.add(name, float(getattr(defaults, name)), causality="parameter", variability=variability,
                     unit=unit, description=f"{text} [{unit}]", rule=(limits or {}).get(name))

    def parameters_as(self, cls: type, key: str = "_cache_params") -> Any:
        """The dataclass ``cls`` filled from the attributes of the same names (rebuilt after a change)."""
        value = self.__dict__.get(key)
        if value is None:
            value = self.__dict__[key] = cls(**{n: getattr(self, n) for n in cls.__dataclass_fields__})
        return value

    # ------------------------------------------------------------------ model hooks
    def parameter_problems(self) -> list[str]:
        """Extra checks of the parameters at exitInitializationMode, beyond the declared rules."""
        return []

    def initialize(self) -> None:
        """Compute the initial state from the parameters (after they were checked)."""

    def step(self, t: float, h: float) -> None:
        """Advance the model from ``t`` to ``t + h``; raise ``ValueError`` to reject the step.

        Implementations compute the new state first and assign it last, so that a
        rejected step leaves the state unchanged.
        """
        raise NotImplementedError

    # ------------------------------------------------------------------ derived data
    def cached(self, key: str, factory: Callable[[], Any]) -> Any:
        """Data derived from the parameters (``key`` starts with ``_cache``), built on first use after a change."""
        value = self.__dict__.get(key)
        if value is None:
            value = self.__dict__[key] = factory()
        return value

    def memoized(self, key: Any, factory: Callable[[], Any], size: int = 8) -> Any:
        """Data derived from the parameter values ``key`` (hashable), kept by this instance across state restores.

        For what is costly to build and depends on nothing but ``key`` (the plant's propagators):
        not FMU state, never shared with other instances, at most ``size`` keys at a time.
        """
        memo = self.__dict__.setdefault("_memo", {})
        value = memo.get(key)
        if value is None:
            if len(memo) >= size:
                memo.clear()
            value = memo[key] = factory()
        return value

    def now(self, key: str, factory: Callable[[], Any]) -> Any:
        """Data derived from the inputs, parameters and state (an evaluation of a law), once per instant.

        Dropped at every set, step and state restore: outputs read after the same inputs
        share one evaluation.
        """
        value = self._now.get(key)
        if value is None:
            value = self._now[key] = factory()
        return value

    def clear_caches(self) -> None:
        """Drop derived data: parameters changed or a state was restored."""
        for key in [k for k in self.__dict__ if k.startswith("_cache")]:
            del self.__dict__[key]
        self._now.clear()

    # ================================================================== native boundary
    # Everything the FMU's binary (native/shim.c) and pythonfmu's binary rely on is in this section.
    # * Status: the shim keeps one status word per instance, clears it before each FMI call and
    #   returns the worse of it and the binary's status; error() writes it (no extra crossing)
    #   through a memoryview the shim made (a one-item list where no shim runs: tests in-process).
    # * No exception may leave a method pythonfmu calls: its binary answers fmi2Fatal and releases
    #   the instance's Python objects once then, and once more at fmi2FreeInstance (a double
    #   Py_DECREF: freed objects, heap corruption later). The methods below refuse bad calls
    #   themselves; __init_subclass__ also wraps every entry point, so that what escapes anyway
    #   becomes an fmi2Error with a log line and a harmless answer (_BOUNDARY).
    # * Direct calls: the shim calls the methods of DIRECT_CALLS itself, with the arguments
    #   pythonfmu would pass (lists of value references and values), and sends the log queue's
    #   messages through pythonfmu's binary when there are any; every other call goes through it.
    def error(self, message: str) -> None:
        """Log ``message`` with fmi2Error and make the current FMI call return fmi2Error."""
        self.log(f"{self.instance_name}: {message}", Fmi2Status.error)
        word = self._status_word
        if word[0] < 3:  # fmi2Error
            word[0] = 3
        self._errors += 1

    @property
    def _status(self) -> Fmi2Status:
        """Worst status recorded during the current FMI call (the shim clears the word before each)."""
        return Fmi2Status(self._status_word[0])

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

    def _guard(self, what: str, call: Callable[[], Any]) -> Any:
        # Python exceptions must not reach pythonfmu's binary (fmi2Fatal, objects released twice).
        try:
            return call()
        except Exception as exc:  # noqa: BLE001 - every failure becomes an fmi2Error
            self.error(f"{what} failed: {type(exc).__name__}: {exc}")
            return None

    def _allowed(self, call: str, *modes: str) -> bool:
        if self.fmi_mode in modes:
            return True
        self.error(f"{call} is not allowed in {self.fmi_mode} (allowed in {', '.join(modes)})")
        return False

    # ------------------------------------------------------------------ FMI calls: modes
    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        if not self._allowed("fmi2SetupExperiment", INSTANTIATED):
            return
        if not math.isfinite(start_time):
            self.error(f"fmi2SetupExperiment: start time {start_time!r} is not finite")
            return
        self.time = float(start_time)
        self._now.clear()  # outputs read before it were of another time

    def enter_initialization_mode(self) -> None:
        if self._allowed("fmi2EnterInitializationMode", INSTANTIATED):
            self.fmi_mode = INITIALIZATION

    def exit_initialization_mode(self) -> None:
        if not self._allowed("fmi2ExitInitializationMode", INITIALIZATION):
            return
        problems = self._guard("parameter check", lambda: self._rule_problems() + self.parameter_problems())
        if problems is None:
            self.failed_reason = "the parameter check raised"
            return
        if problems:
            self.failed_reason = "; ".join(problems)
            for p in problems:
                self.error(f"non-physical parameter: {p}")
            return  # still in initialization mode: the host may correct and exit again
        self.clear_caches()
        errors = self._errors
        self._guard("initialization", self.initialize)
        if self._errors == errors:
            self.fmi_mode = STEPPING
        else:
            self.failed_reason = "initialization failed"

    def terminate(self) -> None:
        if self._allowed("fmi2Terminate", INITIALIZATION, STEPPING):
            self.fmi_mode = TERMINATED

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:  # the native boundary's guard, inline (see _escaped): no wrapper frame per step
            if self.fmi_mode != STEPPING:
                reason = f" ({self.failed_reason})" if self.failed_reason else ""
                self.error(f"doStep refused: the instance is in {self.fmi_mode}, not stepping{reason}")
                return False
            if not 0.0 < step_size < _INF:  # False for NaN too
                self.error(f"doStep refused: communication step size h = {step_size!r} must be finite and > 0")
                return False
            lag = current_time - self.time  # NaN when current_time is not finite: refused below
            if not (-_TIME_TOLERANCE <= lag <= _TIME_TOLERANCE
                    or abs(lag) <= _TIME_TOLERANCE * abs(current_time) < _INF):
                self.error(f"doStep refused: currentCommunicationPoint = {current_time!r} s does not continue the "
                           f"last step, which ended at {self.time!r} s")
                return False
            return self.advance(current_time, step_size)
        except BaseException as exc:  # noqa: BLE001
            return self._escaped("do_step", exc, False)

    do_step._never_raises = True  # type: ignore[attr-defined]

    def advance(self, current_time: float, step_size: float) -> bool:
        """The step of a doStep its caller checked (mode, step size, time): False, logged, if refused.

        For do_step and for a composite, which checks the step once for all its members.
        """
        try:
            self.step(current_time, step_size)
        except Exception as exc:  # noqa: BLE001
            unchanged = "; state unchanged" if self.step_is_atomic else ""
            self.error(f"doStep failed at t = {current_time:.9g} s, h = {step_size:.9g} s: {exc}{unchanged}")
            return False
        self.time = current_time + step_size
        self._now.clear()
        return True

    # ------------------------------------------------------------------ FMI calls: values
    def _tables(self) -> dict[str, dict[int, Callable[[], Any]]]:
        """Getters and setters by type and value reference (built once, after the declarations).

        Also, per FMI mode, the Real value references that need no check but finiteness (no
        range, not a parameter, settable in that mode) and the Boolean ones that need none:
        :meth:`set_real` and :meth:`set_boolean` set those at once (:meth:`_set_plain`).
        """
        getters: dict[str, dict[int, Callable[[], Any]]] = {k: {} for k in _KINDS}
        setters: dict[str, dict[int, _Setter]] = {k: {} for k in _KINDS}
        for vr, var in self.vars.items():
            kind = type(var).__name__
            getters[kind][vr] = var.getter
            info = self._meta[var.name]
            if var.causality == Fmi2Causality.output:
                modes, refusal = frozenset(), "is an output and cannot be set"
            elif var.causality == Fmi2Causality.parameter and var.variability != Fmi2Variability.tunable:
                modes, refusal = _BEFORE_STEPPING, "is a fixed parameter and cannot change after initialization"
            else:
                modes, refusal = _BEFORE_STEPPING | {STEPPING}, "cannot be set after fmi2Terminate"
            setters[kind][vr] = _Setter(var.name, modes, _checker(kind, info.rule),
                                        var.causality == Fmi2Causality.parameter, refusal)
        def plain(kind: str, check: Callable[[Any], str | None] | None) -> dict[str, dict[int, str]]:
            # per mode: the inputs of ``kind`` settable then whose only check is ``check``
            return {mode: {vr: e.name for vr, e in setters[kind].items()
                           if mode in e.modes and e.check is check and not e.parameter}
                    for mode in (INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED)}

        self._fmi_finite_only = plain("Real", _finite)
        self._fmi_unchecked_bool = plain("Boolean", None)
        self._fmi_setters = setters
        self._fmi_getters = getters
        self._fmi_real_getters = getters["Real"]
        return getters

    def _escaped(self, call: str, exc: BaseException, answer: Any) -> Any:
        # What _never_raising does, for the entry points that guard themselves (no extra frame
        # per call): log what escaped and give the harmless answer.
        try:
            self.error(f"{call} failed: {type(exc).__name__}: {exc}")
        except BaseException:  # noqa: BLE001, S110
            pass
        return answer

    def _get(self, vrs: list[int], kind: str, zero: Any) -> list[Any]:
        getters = (self._fmi_getters or self._tables())[kind]
        try:
            return [getters[vrs[0]]()] if len(vrs) == 1 else [getters[vr]() for vr in vrs]
        except Exception as exc:  # noqa: BLE001
            return self._get_failed(vrs, kind, zero, getters, exc)

    def _get_failed(self, vrs: list[int], kind: str, zero: Any, getters: dict[int, Callable[[], Any]],
                    exc: Exception) -> list[Any]:
        bad = [vr for vr in vrs if vr not in getters]
        if bad:
            self.error(f"get{kind}: {self._not_a(bad[0], kind)}")
        else:
            self.error(f"get{kind} failed: {type(exc).__name__}: {exc}")
        return [zero] * len(vrs)

    def _not_a(self, vr: int, kind: str) -> str:
        var = self.vars.get(vr)
        if var is None:
            return f"value reference {vr} is not a variable of this FMU"
        return f"value reference {vr} is {var.name}, a {type(var).__name__} variable, not a {kind}"

    def get_real(self, vrs: list[int]) -> list[float]:
        # The hot path of every host: _get inlined, and its own guard (see _escaped).
        try:
            getters = self._fmi_real_getters if self._fmi_getters is not None else self._tables()["Real"]
            try:
                if len(vrs) == 1:  # C hosts and containers ask for one variable per call
                    value = getters[vrs[0]]()
                    if value - value == 0.0:
                        return [value]
                    values = [value]
                else:
                    values = [getters[vr]() for vr in vrs]
            except Exception as exc:  # noqa: BLE001
                return self._get_failed(vrs, "Real", 0.0, getters, exc)
            total = sum(values)
            if total - total != 0.0 and not all(map(math.isfinite, values)):  # an overflow is an error
                bad = [(vr, v) for vr, v in zip(vrs, values, strict=True) if not math.isfinite(v)]
                self.error("getReal: " + ", ".join(f"{self.vars[vr].name} = {v!r}" for vr, v in bad)
                           + " is not finite (the model overflowed with these parameters or inputs)")
            return values
        except BaseException as exc:  # noqa: BLE001
            return self._escaped("get_real", exc, [0.0] * len(vrs))

    get_real._never_raises = True  # type: ignore[attr-defined]

    def get_integer(self, vrs: list[int]) -> list[int]:
        try:
            return self._get(vrs, "Integer", 0)
        except BaseException as exc:  # noqa: BLE001
            return self._escaped("get_integer", exc, [0] * len(vrs))

    get_integer._never_raises = True  # type: ignore[attr-defined]

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        try:
            return self._get(vrs, "Boolean", False)
        except BaseException as exc:  # noqa: BLE001
            return self._escaped("get_boolean", exc, [False] * len(vrs))

    get_boolean._never_raises = True  # type: ignore[attr-defined]

    def get_string(self, vrs: list[int]) -> list[str]:
        return self._get(vrs, "String", "")

    def _set(self, vrs: list[int], values: list[Any], kind: str) -> None:
        if self._fmi_getters is None:
            self._tables()
        table = self._fmi_setters[kind]
        mode = self.fmi_mode
        state = self.__dict__
        changed: list[tuple[str, Any]] = []  # parameters set, with their old values
        for vr, value in zip(vrs, values, strict=False):
            entry = table.get(vr)
            if entry is None:
                self.error(f"set{kind}: {self._not_a(vr, kind)} (ignored)")
                continue
            name = entry.name
            if mode not in entry.modes:
                self.error(f"set{kind}: {self.name_prefix}{name} {entry.refusal} (in {mode}; ignored)")
                continue
            if entry.check is not None:
                why = entry.check(value)
                if why:
                    shown = self.name_prefix + name
                    self.error(f"set{kind}: refused {shown} = {value!r}: {shown} {why}; kept {state[name]!r}")
                    continue
            if entry.parameter:
                changed.append((name, state[name]))
            state[name] = value
        self._now.clear()
        if changed:
            self.clear_caches()
            if mode == STEPPING:
                self._check_constraints(kind, changed)

    def _check_constraints(self, kind: str, changed: list[tuple[str, Any]]) -> None:
        names = {n for n, _ in changed}
        broken = self._guard("constraint check", lambda: [c for c in self.constraints
                                                          if names & set(c.names) and not c.check(self)])
        if broken is None or broken:
            what = "; ".join(c.text for c in broken or ())
            set_ = ", ".join(f"{self.name_prefix}{n} = {getattr(self, n)!r}" for n, _ in changed)
            for name, old in reversed(changed):
                setattr(self, name, old)
            self.clear_caches()
            self.error(f"set{kind}: refused {set_}: {what or 'the constraint check failed'} would not hold; "
                       f"kept {', '.join(f'{n} = {old!r}' for n, old in changed)}")

    def _rule_problems(self) -> list[str]:
        limits = {v.name: self._meta[v.name].rule for v in self.vars.values()
                  if v.causality != Fmi2Causality.output and isinstance(v, (Real, Integer))}
        return rules.problems(self, limits, self.constraints)

    def _set_plain(self, plain: dict[int, str], vrs: list[int], values: list[Any], finite: bool) -> bool:
        # Sets the values when every vr is in ``plain`` (no check but, with ``finite``, being
        # finite); else False, and _set sets them again value by value, with the checks.
        state = self.__dict__
        for vr, value in zip(vrs, values):  # noqa: B905 - equal lengths; strict= costs 0.3 µs a call
            name = plain.get(vr)
            if name is None or (finite and value - value != 0.0):  # v - v: NaN for ±inf and NaN
                return False
            state[name] = value
        self._now.clear()
        return True

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        # The hot path: inputs (and unbounded variables) that may be set in this mode and only
        # need to be finite are set at once when all are; anything else takes _set, value by
        # value, with every check and its log line. Its own guard (see _escaped).
        try:
            if self._fmi_getters is None:
                self._tables()
            plain = self._fmi_finite_only[self.fmi_mode]
            if len(vrs) == 1 == len(values):  # one variable per call (C hosts, containers): no loop
                name = plain.get(vrs[0])
                value = values[0]
                if name is not None and value - value == 0.0:
                    self.__dict__[name] = value
                    self._now.clear()
                    return
            elif len(vrs) == len(values) and self._set_plain(plain, vrs, values, True):
                return
            self._set(vrs, values, "Real")
        except BaseException as exc:  # noqa: BLE001
            self._escaped("set_real", exc, None)

    set_real._never_raises = True  # type: ignore[attr-defined]

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        try:
            self._set(vrs, values, "Integer")
        except BaseException as exc:  # noqa: BLE001
            self._escaped("set_integer", exc, None)

    set_integer._never_raises = True  # type: ignore[attr-defined]

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        try:
            if self._fmi_getters is None:
                self._tables()
            if len(vrs) == len(values) and self._set_plain(self._fmi_unchecked_bool[self.fmi_mode], vrs, values,
                                                           False):
                return
            self._set(vrs, values, "Boolean")
        except BaseException as exc:  # noqa: BLE001
            self._escaped("set_boolean", exc, None)

    set_boolean._never_raises = True  # type: ignore[attr-defined]

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        if len(vrs) == 1 and vrs[0] == STATUS_WORD_VR:  # the binary's status word (native boundary)
            words = sys.modules.get(STATUS_WORDS)
            word = None if words is None else words.__dict__.pop(values[0], None)
            if word is None:
                self.log(f"{self.instance_name}: no status word under {values[0]!r}: errors read as OK",
                         Fmi2Status.warning)
            else:
                self._status_word = word
                # the entry points the shim then calls itself (native boundary; order: DIRECT_CALLS)
                words.__dict__[f"direct {values[0]}"] = tuple(getattr(self, name) for name in DIRECT_CALLS)
            return
        self._set(vrs, values, "String")

    # ------------------------------------------------------------------ FMU state
    def _get_fmu_state(self) -> dict[str, Any]:
        try:
            return copy.deepcopy({k: v for k, v in self.__dict__.items()
                                  if k not in _NOT_STATE and not k.startswith(("_cache", "_fmi"))})
        except Exception as exc:  # noqa: BLE001
            self.error(f"getFMUstate failed: {type(exc).__name__}: {exc}")
            return {}

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        if not isinstance(state, dict) or "fmi_mode" not in state:
            self.error("setFMUstate: not a state of this FMU (state unchanged)")
            return
        # Copy again: the host may restore the same saved state several times.
        self.__dict__.update(copy.deepcopy(state))
        self.clear_caches()

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> dict[str, Any] | None:
        # No exception may reach pythonfmu: bytes that are not a state give None, which the
        # status shim refuses ("not a state serialized by this FMU").
        try:
            return pickle.loads(state)  # noqa: S301 - bytes produced by _fmu_state_to_bytes
        except Exception:  # noqa: BLE001
            return None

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
            if isinstance(var, Real) and child.get("start") is not None:
                # the shortest text that reads back as the same double (pythonfmu: %.16g, 0.07000000000000001)
                child.set("start", repr(float(child.get("start"))))
            if info.unit is not None and info.unit != "1":
                child.set("unit", info.unit)
            if info.enumeration is not None:
                child.tag = "Enumeration"
                child.set("declaredType", info.enumeration)
            if isinstance(info.rule, rules.Range):
                if info.rule.min is not None:
                    child.set("min", _number(info.rule.min, var))
                if info.rule.max is not None:
                    child.set("max", _number(info.rule.max, var))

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
            init_node = SubElement(structure, "InitialUnknowns")
            # At initialization the knowns are the inputs and the exact parameters: an output
            # there depends on the inputs it reads and (over-declared, harmlessly: parameters
            # are never connected) on every exact parameter.
            exact = [index[v.name] for v in variables if v.causality == Fmi2Causality.parameter]
            for var in outputs:
                info = self._meta[var.name]
                _unknown(out_node, index[var.name], [index[d] for d in info.depends_on])
                initial = {index[d] for d in info.initial_depends_on}
                _unknown(init_node, index[var.name], sorted(initial | set(exact)))

        interface = tostring(root, encoding="unicode").replace(root.get("guid"), "")
        digest = hashlib.sha256(interface.encode()).hexdigest()
        root.set("guid", "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, digest)) + "}")
        return root


def _unknown(parent: Element, index: int, deps: Iterable[int]) -> None:
    # dependencies and dependenciesKind always together and of equal length: FMI Library
    # (libcosim) crashes on lists that disagree.
    deps = list(deps)
    SubElement(parent, "Unknown", index=str(index), dependencies=" ".join(map(str, deps)),
               dependenciesKind=" ".join("dependent" for _ in deps))


def _number(value: float, var: Any) -> str:
    return str(int(value)) if isinstance(var, Integer) else repr(float(value))
