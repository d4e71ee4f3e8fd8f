"""The project's small C host (``tests/hosts/fmu_host.c``): built with gcc or MinGW-w64, run as a child process.

It loads extracted FMUs as any C host does, with nothing of Python in its process, and runs a
script of FMI calls (see the C file). :func:`run` parses what it prints.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from fmpy import read_model_description

SOURCE = Path(__file__).with_name("hosts") / "fmu_host.c"
COMPILERS = {"linux64": ("gcc", ["-ldl", "-lm", "-lpthread"]), "win64": ("x86_64-w64-mingw32-gcc", ["-lpsapi"])}


def build(out_dir: Path, platform: str = "linux64") -> Path | None:
    """Compile the host for ``platform`` into ``out_dir``; None when its compiler is missing."""
    compiler, libs = COMPILERS[platform]
    if shutil.which(compiler) is None:
        return None
    exe = Path(out_dir) / ("fmu_host.exe" if platform == "win64" else "fmu_host")
    subprocess.run([compiler, "-O2", "-Wall", "-o", str(exe), str(SOURCE), *libs], check=True)
    return exe


@dataclass(frozen=True)
class Extracted:
    """An FMU unzipped for the host: its folder, model identifier, GUID and value references by name."""

    dir: Path
    model: str
    guid: str
    vr: dict[str, int]
    outputs: tuple[str, ...]  # its Real outputs


def extract(fmu: Path, into: Path) -> Extracted:
    """Unzip ``fmu`` into ``into`` (a fresh folder)."""
    into.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(fmu) as z:
        z.extractall(into)
    md = read_model_description(str(fmu))
    outputs = tuple(v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real")
    return Extracted(into, md.coSimulation.modelIdentifier, md.guid,
                     {v.name: v.valueReference for v in md.modelVariables}, outputs)


def extract_all(fmus: dict[str, Path], root: Path) -> dict[str, Extracted]:
    """Unzip every FMU of ``fmus`` (model identifier -> path) into a folder of its own below ``root``."""
    return {name: extract(path, root / name) for name, path in fmus.items()}


@dataclass
class Run:
    """What the host printed: per command its status (and value), the rows of ``run:``, the log lines."""

    returncode: int
    stdout: str
    statuses: list[tuple[str, str, str]] = field(default_factory=list)  # (instance, command, answer)
    rows: dict[str, list[list[float]]] = field(default_factory=dict)  # instance -> rows of its run:
    log: list[tuple[str, int, str]] = field(default_factory=list)  # (instance, status, message)

    def answer(self, command: str, instance: str | None = None) -> str:
        """The answer to the first ``command`` (of ``instance``, or any), e.g. ``"instantiate"`` -> ``"ok"``."""
        return next(a for i, c, a in self.statuses if c == command and instance in (None, i))


def windows_path(path: Path) -> str:
    """A Linux path as Wine's Z: drive sees it."""
    return "Z:" + str(path).replace("/", "\\")


def run(exe: Path, fmus: list[tuple[Extracted, str]], commands: list[str], env: dict[str, str] | None = None,
        wine: list[str] | None = None, parallel: bool = False, logger: bool = True, timeout: float = 300,
        prefix: list[str] | None = None) -> Run:
    """Run the host on ``fmus`` (each with its instance name) and ``commands``.

    ``env`` is the whole environment of the child (default: none at all); ``wine`` the command
    that runs a Windows executable; ``prefix`` a command that runs the whole (e.g. in a mount
    namespace).
    """
    args: list[str] = [*(prefix or []), *(wine or []), str(exe)]
    if parallel:
        args.append("--parallel")
    if not logger:
        args.append("--no-logger")
    for fmu, name in fmus:
        folder = windows_path(fmu.dir) if wine else str(fmu.dir)
        args += ["--fmu", folder, fmu.model, fmu.guid, name]
    proc = subprocess.run(args + commands, env={} if env is None else env, capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)
    result = Run(proc.returncode, proc.stdout + proc.stderr)
    for line in proc.stdout.splitlines():
        if line.startswith("row "):
            _, name, *values = line.split()
            result.rows.setdefault(name, []).append([float(v) for v in values])
        elif line.startswith("log "):
            _, name, status, message = line.split(" ", 3)
            result.log.append((name, int(status), message))
        elif (m := re.match(r"(\S+) (\S+) -> (.*)$", line)):
            result.statuses.append((m[1], m[2], m[3]))
    return result
