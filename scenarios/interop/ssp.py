"""SSP 1.0 export of a scenario: SystemStructure.ssd, the FMUs and the parameter values (SSV).

The same :class:`~scenarios.catalog.Scenario` that wires the project's master is written as
a System of FMU Components with the connectors that are connected or parametrized, the
Connections, and one ParameterBinding (an ``.ssv`` file) per component, so a third-party
SSP tool (libcosim, OMSimulator, FMPy's ``simulate_ssp``) loads the same system.
"""

from __future__ import annotations

import zipfile
from collections import defaultdict
from pathlib import Path
from typing import Any
from xml.etree.ElementTree import Element, SubElement, register_namespace, tostring

from fmpy import read_model_description

from ..catalog import Scenario
from ..paths import FMU_DIR, fmu_name, fmu_path

SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
#: OMSimulator's annotation namespace (the URI OMSimulator itself writes).
OMS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
#: The Open Simulation Platform's (libcosim's) annotation namespace.
OSP = "http://opensimulationplatform.com/SSP/OSPAnnotations"
_TYPES = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean", "String": "String"}
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
#: OMSimulator's signal filter in the archive (the signals its result file records).
SIGNAL_FILTER = "resources/signalFilter.xml"
# The standard's prefixes: libcosim's SSP parser matches element names with them literally
# ("ssd:SystemStructureDescription"), so ElementTree's default ns0/ns1 would not load there.
# OMSimulator (pugixml) reads its annotation with the literal prefix oms: too.
for _prefix, _uri in (("ssc", SSC), ("ssd", SSD), ("ssv", SSV), ("oms", OMS), ("osp", OSP)):
    register_namespace(_prefix, _uri)


def _xml(root: Element) -> bytes:
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="utf-8")


def _ssv(name: str, values: dict[str, Any], types: dict[str, str]) -> bytes:
    root = Element(f"{{{SSV}}}ParameterSet", {"version": "1.0", "name": name})
    params = SubElement(root, f"{{{SSV}}}Parameters")
    for var, value in sorted(values.items()):
        p = SubElement(params, f"{{{SSV}}}Parameter", name=var)
        kind = _TYPES[types[var]]
        if kind == "Boolean":
            text = str(bool(value)).lower()
        elif kind == "Real":
            text = repr(float(value))
        elif kind == "String":
            text = str(value)
        else:
            text = str(int(value))
        SubElement(p, f"{{{SSV}}}{kind}", value=text)
    return _xml(root)


def _signal_filter(model: str, signals: list[str]) -> bytes:
    """OMSimulator's signal filter: the signals its result file records (by default every variable of every FMU)."""
    root = Element(f"{{{OMS}}}SignalFilter", version="1.0")
    for ref in signals:
        SubElement(root, f"{{{OMS}}}Variable", name=f"{model}.{model}.{ref}")  # model.system.component.variable
    return _xml(root)


def _oms_annotation(parent: Element, **simulation: str) -> Element:
    """OMSimulator's own annotation (``type="org.openmodelica"``); other tools ignore it."""
    annotations = SubElement(parent, f"{{{SSD}}}Annotations")
    annotation = SubElement(annotations, f"{{{SSC}}}Annotation", type="org.openmodelica")
    oms = SubElement(annotation, f"{{{OMS}}}Annotations")
    return SubElement(oms, f"{{{OMS}}}SimulationInformation", **simulation)


#: libcosim's worker threads in the exported SSP: none, the calling thread steps every FMU. The
#: project's FMUs are pythonfmu FMUs: they share one interpreter lock, so a pool can never step
#: two at once and only adds two hand-overs per FMU and step (INTEROP.md, "libcosim's thread pool").
WORKER_THREADS = 0


def system_structure(scenario: Scenario, parameters: dict[str, Any], stop_time: float,
                     fmu_dir: Path = FMU_DIR, step: float | None = None,
                     worker_threads: int | None = WORKER_THREADS,
                     record: list[str] | tuple[str, ...] | None = None) -> tuple[bytes, dict[str, bytes]]:
    """The SSD document and the SSV files (by archive path) of a scenario.

    ``record`` (default: the scenario's) is what OMSimulator's result file holds: its signal
    filter, without which it reads every variable of every FMU, one FMI call each, twice a step.
    Two tool annotations say how to run it, each ignored by the other tools:

    * the System carries OMSimulator's fixed-step master (``oms-ma``, step ``step``, default
      the scenario's): OMSimulator's command line needs it to build the system (without it:
      ``[NewSystem] internal error``);
    * the DefaultExperiment carries libcosim's fixed-step algorithm with the same base step,
      and ``worker_threads`` (:data:`WORKER_THREADS`; None: libcosim's default, one less than
      the cores).
    """
    mds = {c: read_model_description(str(fmu_path(m, fmu_dir))) for c, m in scenario.components.items()}
    used: dict[str, set[str]] = defaultdict(set)
    for src, dst in scenario.connections:
        for ref in (src, dst):
            comp, var = ref.split(".", 1)
            used[comp].add(var)
    by_comp: dict[str, dict[str, Any]] = defaultdict(dict)
    for ref, value in parameters.items():
        comp, var = ref.split(".", 1)
        by_comp[comp][var] = value
        used[comp].add(var)

    root = Element(f"{{{SSD}}}SystemStructureDescription", {"version": "1.0", "name": scenario.name})
    system = SubElement(root, f"{{{SSD}}}System", name=scenario.name, description=scenario.description)
    elements = SubElement(system, f"{{{SSD}}}Elements")
    ssv_files: dict[str, bytes] = {}
    for comp, model in scenario.components.items():
        variables = {v.name: v for v in mds[comp].modelVariables}
        element = SubElement(elements, f"{{{SSD}}}Component", name=comp, source=f"resources/{fmu_name(model)}",
                             type="application/x-fmu-sharedlibrary")
        connectors = SubElement(element, f"{{{SSD}}}Connectors")
        for var in sorted(used[comp], key=lambda n: variables[n].valueReference):
            v = variables[var]
            connector = SubElement(connectors, f"{{{SSD}}}Connector", name=var, kind=v.causality)
            SubElement(connector, f"{{{SSC}}}{_TYPES[v.type]}")
        if by_comp.get(comp):
            path = f"resources/{comp}.ssv"
            ssv_files[path] = _ssv(comp, by_comp[comp], {n: variables[n].type for n in by_comp[comp]})
            bindings = SubElement(element, f"{{{SSD}}}ParameterBindings")
            SubElement(bindings, f"{{{SSD}}}ParameterBinding", source=path)
    connections = SubElement(system, f"{{{SSD}}}Connections")
    for src, dst in scenario.connections:
        (sc, sv), (dc, dv) = src.split(".", 1), dst.split(".", 1)
        SubElement(connections, f"{{{SSD}}}Connection", startElement=sc, startConnector=sv, endElement=dc,
                   endConnector=dv)
    h = repr(float(step or scenario.step))
    master = _oms_annotation(system)
    SubElement(master, f"{{{OMS}}}FixedStepMaster", description="oms-ma", stepSize=h)
    experiment = SubElement(root, f"{{{SSD}}}DefaultExperiment", startTime="0", stopTime=repr(float(stop_time)))
    recorded = [r for r in (scenario.record if record is None else record) if r.split(".", 1)[0] in scenario.components]
    ssv_files[SIGNAL_FILTER] = _signal_filter(scenario.name, recorded)
    _oms_annotation(experiment, resultFile=f"{scenario.name}_res.mat", loggingInterval="0", bufferSize="10",
                    signalFilter=SIGNAL_FILTER)
    annotation = SubElement(experiment.find(f"{{{SSD}}}Annotations"), f"{{{SSC}}}Annotation",
                            type="com.opensimulationplatform")
    algorithm = {"baseStepSize": h, **({"numWorkerThreads": str(worker_threads)} if worker_threads is not None else {})}
    SubElement(SubElement(annotation, f"{{{OSP}}}Algorithm"), f"{{{OSP}}}FixedStepAlgorithm", **algorithm)
    return _xml(root), ssv_files


def export_ssp(scenario: Scenario, path: Path, parameters: dict[str, Any] | None = None,
               stop_time: float | None = None, fmu_dir: Path = FMU_DIR, step: float | None = None,
               worker_threads: int | None = WORKER_THREADS, record: list[str] | tuple[str, ...] | None = None) -> Path:
    """Write ``scenario`` (one variant's ``parameters``) as an ``.ssp`` archive at ``path``."""
    params = scenario.variant_parameters() if parameters is None else parameters
    ssd, ssvs = system_structure(scenario, params, stop_time or scenario.stop_time, fmu_dir, step, worker_threads,
                                 record)
    entries = {"SystemStructure.ssd": ssd, **ssvs}
    for model in sorted(set(scenario.components.values())):
        entries[f"resources/{fmu_name(model)}"] = fmu_path(model, fmu_dir).read_bytes()
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name in sorted(entries):
            z.writestr(zipfile.ZipInfo(name, date_time=_ZIP_DATE), entries[name])
    return path
