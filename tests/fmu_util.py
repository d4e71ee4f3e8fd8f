"""Running an FMU through fmpy's low-level API, with its log captured."""

from __future__ import annotations

from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

_EXTRACTED: dict[Path, str] = {}


class Instance:
    """One FMU instance with its modelDescription, value references by name and captured log."""

    def __init__(self, path: Path, name: str = "instance", logging_on: bool = False) -> None:
        if path not in _EXTRACTED:
            _EXTRACTED[path] = extract(path)
        self.md = read_model_description(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.log: list[tuple[int, str]] = []
        self.initialized = False

        def logger(_env, _name, status, _category, message):
            self.log.append((status, message.decode().replace("%%", "%")))

        self._logger = fmi2CallbackLoggerTYPE(logger)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = self._logger
        self.callbacks.allocateMemory = defaultCallbacks.allocateMemory
        self.callbacks.freeMemory = defaultCallbacks.freeMemory
        # No fmpy.logging.addLoggerProxy here: it keeps one global Python callback for the whole
        # process, which the next Instance would replace (and a freed one would crash the host).
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=_EXTRACTED[path],
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=logging_on)

    def init(self, start: dict[str, float] | None = None, t0: float = 0.0) -> None:
        self.initialized = True
        self.fmu.setupExperiment(startTime=t0)
        self.fmu.enterInitializationMode()
        for k, v in (start or {}).items():
            self.set(k, v)
        self.fmu.exitInitializationMode()

    def set(self, name: str, value) -> None:
        var = next(v for v in self.md.modelVariables if v.name == name)
        if var.type == "Real":
            self.fmu.setReal([self.vr[name]], [float(value)])
        elif var.type == "Boolean":
            self.fmu.setBoolean([self.vr[name]], [bool(value)])
        else:
            self.fmu.setInteger([self.vr[name]], [int(value)])

    def get(self, *names: str) -> list[float]:
        return self.fmu.getReal([self.vr[n] for n in names])

    def errors(self) -> list[str]:
        return [m for s, m in self.log if s >= 3]

    def free(self) -> None:
        if self.initialized:  # fmi2Terminate is for an initialized instance
            self.fmu.terminate()
        self.fmu.freeInstance()
