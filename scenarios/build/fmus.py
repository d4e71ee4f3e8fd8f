"""Build the project's pythonfmu FMUs: vendoring, status shim, post-processing.

Each FMU is built by pythonfmu, then post-processed once here:

* **unique module names**: pythonfmu puts an FMU's ``resources/`` on the host's
  ``sys.path``. The project's packages are vendored into each FMU under a
  prefixed name (``driveplant_fmu_common``, ...) with their imports rewritten,
  so two FMUs in one process never share (or shadow) each other's code.
* **status shim**: ``fmu_common/status_shim.c`` is compiled and becomes the
  FMU's linux64 binary; pythonfmu's binary sits next to it (see the shim).
* **reproducibility**: fixed zip timestamps and order; the GUID is a hash of
  the modelDescription (see ``fmu_common.slave``).
* the FMU's readme, followed by ``fmu_common/README.md`` (what the shared FMI layer
  does), goes to ``documentation/``, its run-time requirements to
  ``resources/requirements.txt``.
"""

from __future__ import annotations

import html
import re
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from ..paths import ROOT

# Folders of the packages that are not run-time code.
_NOT_BUNDLED = {"__pycache__", "derivation"}
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
# pythonfmu 0.7's binary releases the entry module once too often; a function defined in
# the module keeps its namespace alive. Without one, the module is cleared after the first
# instantiation and the next fmi2Instantiate in the process fails ("no attribute").
_ENTRY = '''"""pythonfmu entry module of {cls}: the model lives in {module}."""
from {module} import {cls} as _Model


class {cls}(_Model):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
'''


@dataclass(frozen=True)
class FmuSpec:
    """One FMU of the project: its adapter class, the code it ships and its readme."""

    model_identifier: str
    module: str  # dotted module of the adapter class
    packages: tuple[str, ...]  # dotted project packages vendored into the FMU (with their parents' __init__)
    readme: str  # path relative to ROOT
    requirements: tuple[str, ...] = ("numpy>=2.0",)


def _spec(model: str, package: str) -> FmuSpec:
    folder = package.replace(".", "/")
    return FmuSpec(model, f"{package}.fmu", ("fmu_common", package), f"{folder}/README.md")


FMUS: tuple[FmuSpec, ...] = (
    _spec("DrivePlant", "plant_fmu"),
    _spec("BacksteppingController", "controller_fmu.backstepping"),
    _spec("PIDController", "controller_fmu.pid"),
    _spec("ControlSwitch", "controller_fmu.switch"),
    _spec("ReferenceGenerator", "reference_fmu"),
    _spec("Sensors", "sensors_fmu"),
    _spec("DriveObserver", "controller_fmu.observer"),
)


def _prefix(spec: FmuSpec) -> str:
    return spec.model_identifier.lower() + "_"


def _tops(spec: FmuSpec) -> list[str]:
    return sorted({pkg.split(".")[0] for pkg in spec.packages})


def _rewrite_imports(source: str, spec: FmuSpec) -> str:
    names = "|".join(_tops(spec))
    pattern = re.compile(rf"^(\s*)(from|import)(\s+)({names})\b", re.MULTILINE)
    return pattern.sub(lambda m: f"{m[1]}{m[2]}{m[3]}{_prefix(spec)}{m[4]}", source)


def _vendor(spec: FmuSpec, into: Path) -> list[Path]:
    """Copy the run-time packages under prefixed names; returns the top-level package folders."""
    sources: set[Path] = set()
    for pkg in spec.packages:
        parts = pkg.split(".")
        for depth in range(1, len(parts)):  # the parents' __init__, not their other modules
            sources.add(ROOT.joinpath(*parts[:depth], "__init__.py"))
        for src in ROOT.joinpath(*parts).rglob("*.py"):
            if not _NOT_BUNDLED & set(src.relative_to(ROOT).parts):
                sources.add(src)
    for src in sorted(sources):
        rel = src.relative_to(ROOT)
        out = into / f"{_prefix(spec)}{rel.parts[0]}" / Path(*rel.parts[1:])
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(_rewrite_imports(src.read_text(), spec))
    return [into / f"{_prefix(spec)}{top}" for top in _tops(spec)]


def compile_shim(out_dir: Path) -> Path:
    """Compile the FMI status shim (linux64)."""
    out = out_dir / "status_shim.so"
    cmd = ["gcc", "-O2", "-shared", "-fPIC", "-fvisibility=hidden", "-Wall", "-Wextra", "-Wno-unused-parameter",
           "-o", str(out), str(ROOT / "fmu_common" / "status_shim.c"), "-ldl"]
    subprocess.run(cmd, check=True)
    return out


#: Appended to every FMU's readme in its documentation/: what the shared FMI layer does.
COMMON_README = "fmu_common/README.md"


def _documentation(spec: FmuSpec, into: Path) -> Path:
    docs = into / "documentation"
    docs.mkdir()
    text = (ROOT / spec.readme).read_text().rstrip() + "\n\n" + (ROOT / COMMON_README).read_text()
    (docs / "README.md").write_text(text)
    (docs / "index.html").write_text(
        f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{spec.model_identifier}</title></head>\n"
        f"<body><pre>{html.escape(text)}</pre></body></html>\n"
    )
    return docs


def build_fmu(spec: FmuSpec, dest: Path, shim: Path) -> Path:
    """Build one FMU into ``dest`` and return its path."""
    with tempfile.TemporaryDirectory(prefix=f"build_{spec.model_identifier}_") as tmp_name:
        tmp = Path(tmp_name)
        src = tmp / "src"
        src.mkdir()
        folders = _vendor(spec, src)
        cls = spec.model_identifier
        script = src / f"{cls}.py"
        script.write_text(_ENTRY.format(cls=cls, module=f"{_prefix(spec)}{spec.module}"))
        raw = tmp / "raw"
        cmd = [sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(raw),
               "--doc", str(_documentation(spec, tmp)), "--handle-state", "--serialize-state",
               *map(str, folders)]
        result = subprocess.run(cmd, cwd=src, capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"pythonfmu build of {cls} failed:\n{result.stdout}\n{result.stderr}")
        dest.mkdir(parents=True, exist_ok=True)
        target = dest / f"{cls}.fmu"
        _postprocess(raw / f"{cls}.fmu", target, spec, shim)
    return target


def _postprocess(raw: Path, target: Path, spec: FmuSpec, shim: Path) -> None:
    entries: dict[str, bytes] = {}
    with zipfile.ZipFile(raw) as zin:
        for info in zin.infolist():
            if not info.is_dir():
                entries[info.filename] = zin.read(info)
    binary = f"binaries/linux64/{spec.model_identifier}.so"
    entries["binaries/linux64/libpythonfmu-export.so"] = entries.pop(binary)
    entries[binary] = shim.read_bytes()
    entries["resources/requirements.txt"] = ("\n".join(spec.requirements) + "\n").encode()
    tmp_target = target.with_suffix(".fmu.part")
    with zipfile.ZipFile(tmp_target, "w", compression=zipfile.ZIP_DEFLATED) as zout:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if name.endswith((".so", ".dll")) else 0o644) << 16
            zout.writestr(info, entries[name])
    tmp_target.replace(target)
