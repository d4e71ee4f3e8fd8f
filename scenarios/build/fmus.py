"""Build the project's pythonfmu FMUs: vendoring, status shim, post-processing.

Each FMU is built by pythonfmu, then post-processed once here:

* **unique module names**: pythonfmu puts an FMU's ``resources/`` on the host's
  ``sys.path``. The project's packages are vendored into each FMU under a
  prefixed name (``driveplant_fmu_common``, ...) with their imports rewritten,
  so two FMUs in one process never share (or shadow) each other's code.
* **the FMU's binary**: ``fmu_common/native/`` (the shim and the Python runtime) is compiled
  for linux64 with gcc and for win64 with MinGW-w64, and becomes the FMU's binary on each;
  pythonfmu's binary sits next to it (see ``shim.c``). Without MinGW-w64 the FMUs carry no
  win64 binary (pythonfmu's own, untested there and without the statuses, is not shipped).
* **the Python that built it**: ``resources/drive_fmu_python.txt`` records its shared library,
  which the binary tries after ``DRIVE_FMU_PYTHON`` (``native/python_runtime.c``).
* **reproducibility**: fixed zip timestamps and order; the GUID is a hash of
  the modelDescription (see ``fmu_common.slave``).
* the FMU's readme, followed by ``fmu_common/README.md`` (what the shared FMI layer
  does), goes to ``documentation/``. The FMUs need nothing but the standard library.
"""

from __future__ import annotations

import html
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..paths import ROOT
from .closed_loop import CLOSED_LOOPS, closed_loop_resources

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
    resources: Callable[[], dict[str, str]] | None = None  # files written into resources/: name -> text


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
    _spec("DriveObserver", "observer_fmu"),
    *(FmuSpec(model, "closed_loop_fmu.fmu", ("fmu_common", "plant_fmu", "reference_fmu", "controller_fmu.pid",
                                             "controller_fmu.backstepping", "controller_fmu.switch", "closed_loop_fmu"),
              "closed_loop_fmu/README.md", lambda model=model: closed_loop_resources(model))
      for model in CLOSED_LOOPS),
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


NATIVE = ROOT / "fmu_common" / "native"
#: FMI platform -> (compiler, file suffix, the name of pythonfmu's binary beside the shim, libraries).
PLATFORMS = {
    "linux64": ("gcc", ".so", "libpythonfmu-export.so", ["-fPIC", "-fvisibility=hidden", "-ldl", "-lpthread"]),
    "win64": ("x86_64-w64-mingw32-gcc", ".dll", "pythonfmu-export.dll", ["-static-libgcc", "-ladvapi32"]),
}
#: What to install when a platform's compiler is missing.
_COMPILER_PACKAGE = {"linux64": "gcc", "win64": "gcc-mingw-w64-x86-64 (Debian, Ubuntu)"}


def compile_binaries(out_dir: Path) -> dict[str, Path]:
    """Compile the FMU binary (``fmu_common/native``) for each platform whose compiler is here.

    linux64 needs gcc (an error without it); win64 is left out, with a line on stderr, without
    MinGW-w64.
    """
    built = {}
    sources = [str(NATIVE / "shim.c"), str(NATIVE / "python_runtime.c")]
    for platform, (compiler, suffix, _inner, flags) in PLATFORMS.items():
        if shutil.which(compiler) is None:
            if platform == "linux64":
                raise RuntimeError("gcc is needed to build the FMUs' binary (fmu_common/native)")
            print(f"note: the FMUs get no {platform} binary: {compiler} not found "
                  f"(install {_COMPILER_PACKAGE[platform]})", file=sys.stderr)
            continue
        out = out_dir / f"{platform}{suffix}"
        cmd = [compiler, "-O2", "-s", "-shared", "-Wall", "-Wextra", "-Wno-unused-parameter",
               "-Wno-format-truncation", "-o", str(out), *sources, *flags]
        subprocess.run(cmd, check=True)
        built[platform] = out
    return built


def python_record() -> str:
    """``resources/drive_fmu_python.txt``: the shared library of the Python that builds the FMU.

    Empty of entries when this Python has no shared library (built without ``--enable-shared``).
    """
    lines = ["# The CPython that built this FMU: its binary tries it after DRIVE_FMU_PYTHON.\n"]
    libdir, library = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")
    if sysconfig.get_config_var("Py_ENABLE_SHARED") and libdir and library:
        path = os.path.join(libdir, sysconfig.get_config_var("INSTSONAME") or library)
        if os.path.exists(path):
            lines.append(f"built linux64 {sys.version_info.major}.{sys.version_info.minor} {path}\n")
    return "".join(lines)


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


def build_fmu(spec: FmuSpec, dest: Path, binaries: dict[str, Path]) -> Path:
    """Build one FMU into ``dest`` and return its path."""
    with tempfile.TemporaryDirectory(prefix=f"build_{spec.model_identifier}_") as tmp_name:
        tmp = Path(tmp_name)
        src = tmp / "src"
        src.mkdir()
        folders = _vendor(spec, src)
        for name, text in (spec.resources() if spec.resources else {}).items():
            (src / name).write_text(text)
            folders.append(src / name)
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
        _postprocess(raw / f"{cls}.fmu", target, spec, binaries)
    return target


def _postprocess(raw: Path, target: Path, spec: FmuSpec, binaries: dict[str, Path]) -> None:
    entries: dict[str, bytes] = {}
    with zipfile.ZipFile(raw) as zin:
        for info in zin.infolist():
            if not info.is_dir():
                entries[info.filename] = zin.read(info)
    for platform, (_compiler, suffix, inner, _flags) in PLATFORMS.items():
        binary = f"binaries/{platform}/{spec.model_identifier}{suffix}"
        theirs = entries.pop(binary)
        if platform in binaries:
            entries[f"binaries/{platform}/{inner}"] = theirs
            entries[binary] = binaries[platform].read_bytes()
    entries["resources/drive_fmu_python.txt"] = python_record().encode()
    tmp_target = target.with_suffix(".fmu.part")
    with zipfile.ZipFile(tmp_target, "w", compression=zipfile.ZIP_DEFLATED) as zout:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if name.endswith((".so", ".dll")) else 0o644) << 16
            zout.writestr(info, entries[name])
    tmp_target.replace(target)
