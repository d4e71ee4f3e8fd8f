"""Self-contained FMUs (scenarios/build/self_contained.py): they run where no Python is installed at all.

Python must be truly absent, not merely not preloaded. So the C hosts (the project's own,
fmusim, OMSimulator) run in a child process under ``env -i``, inside a mount namespace
(``unshare -m``, as root) whose mounts hide every Python installation of the machine: a tmpfs
over each installation's folder (pyenv, the venv, /usr/lib/python3*, an SDK's bundled Python,
the Windows Pythons of the Wine test beds, /tmp and /var/tmp) and, where a libpython or a python
executable sits among other files (/usr/lib/x86_64-linux-gnu, /usr/bin), an overlay that whites
it out. What is hidden is found on the machine (:func:`python_installations`), not listed by
hand; that the hiding works is proven by the FMU without its bundle, which must fail there.

The normal FMUs' results are the reference: FMPy (``fmpy.simulate_fmu``) in this process, and
the same C host on the same script.
"""

from __future__ import annotations

import glob
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from scenarios.build import FMUS, self_contained
from scenarios.build.fmus import python_record
from scenarios.interop.hosts import fmusim
from scenarios.interop.omsimulator import omsimulator
from tests import c_host, wine

ROOT = Path(__file__).resolve().parent.parent
NAMES = [s.model_identifier for s in FMUS]
PAPER = ["DrivePlant", "BacksteppingController", "PIDController", "ControlSwitch", "ReferenceGenerator"]
#: Inputs of the compared runs (anything not named keeps its start value).
INPUTS = {"DrivePlant": {"u_a": 3.0, "M_load": 0.01}, "ClosedLoop": {"M_load": 0.01}}
STEPS, H = 300, 1e-3  # 0.3 s of each
SYSTEM_PREFIXES = {Path("/"), Path("/usr"), Path("/usr/local")}


# ------------------------------------------------------------------------------------------ hiding Python
@dataclass(frozen=True)
class Hiding:
    """What a namespace hides: folders (a tmpfs over each) and single files (whited out by an overlay)."""

    folders: tuple[Path, ...]
    files: tuple[Path, ...]

    def script(self, keep: Path) -> str:
        """The shell script that hides it all (``keep``, under /tmp, stays visible), then runs ``env -i "$@"``."""
        lines = ["set -e", "PATH=/usr/sbin:/usr/bin:/sbin:/bin", "mount --make-rprivate /",
                 # /tmp and /var/tmp: a fresh tmpfs each, with the test's own folder put back
                 f"mount --bind {shlex.quote(str(keep))} /mnt", "mount -t tmpfs tmpfs /tmp",
                 f"mkdir -p {shlex.quote(str(keep))}", f"mount --bind /mnt {shlex.quote(str(keep))}", "umount /mnt",
                 "mount -t tmpfs tmpfs /var/tmp"]
        # what lies under /tmp or /var/tmp (a checkout's venv there) is gone with them already
        fresh = (Path("/tmp"), Path("/var/tmp"))
        lines += [f"mount -t tmpfs -o size=64k tmpfs {shlex.quote(str(d))}" for d in self.folders
                  if not any(d.is_relative_to(t) for t in fresh)]
        by_parent: dict[Path, list[str]] = {}
        for f in self.files:
            if any(f.is_relative_to(t) for t in fresh):
                continue
            by_parent.setdefault(f.parent, []).append(f.name)
        for i, (parent, names) in enumerate(sorted(by_parent.items())):
            upper, work = f"/tmp/.hide{i}/u", f"/tmp/.hide{i}/w"
            lines += [f"mkdir -p {upper} {work}"]
            lines += [f"mknod {upper}/{shlex.quote(n)} c 0 0" for n in names]  # an overlay's whiteout
            lines += [f"mount -t overlay overlay -o lowerdir={parent},upperdir={upper},workdir={work} {parent}"]
        lines += ['if [ -n "$HIDDEN_CWD" ]; then cd "$HIDDEN_CWD"; fi', 'exec env -i "$@"']
        return "\n".join(lines)


def _scan() -> list[Path]:
    """Every libpython, stdlib landmark (lib/python3.X/os.py) and python3X.dll on this file system."""
    prune = ["/proc", "/sys", "/dev", "/run", "/tmp", "/var/tmp", str(ROOT / "fmus")]
    cmd = ["find", "/", "-xdev", "(", *sum((["-path", p, "-o"] for p in prune), []), "-name", ".extracted", "-o",
           "-name", "__pycache__", "-o", "-name", ".git", "-o", "-name", "node_modules", ")", "-prune", "-o", "(",
           "-name", "libpython[0-9]*", "-o", "-path", "*/lib/python[0-9]*/os.py", "-o", "-iname", "python[0-9]*.dll",
           ")", "-print"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    return [Path(line) for line in proc.stdout.splitlines()]


def _real(path: Path) -> Path:
    """``path`` with its folder resolved (/lib -> /usr/lib), its own name kept (a symlink is hidden as itself)."""
    return Path(os.path.realpath(path.parent)) / path.name


def python_installations() -> Hiding:
    """Every Python installation of the machine, and every libpython and python executable outside them."""
    folders: set[Path] = {Path.home() / ".pyenv", Path(sys.prefix), Path(sys.base_prefix)}
    files: set[Path] = set()
    for path in _scan():
        path = _real(path)
        if path.name == "os.py":  # <prefix>/lib/python3.X/os.py
            stdlib, prefix = path.parent, path.parent.parent.parent
            folders.add(stdlib if prefix in SYSTEM_PREFIXES else prefix)
        elif path.suffix.lower() == ".dll":  # a Windows Python (the Wine test beds)
            folders.add(path.parent)
        elif re.match(r"libpython\d[\d.]*[dmu]*\.(so|a|dylib)", path.name):
            lib = path.parent
            prefix = lib.parent
            if lib.name in ("lib", "lib64") and glob.glob(str(lib / "python[0-9]*")) and prefix not in SYSTEM_PREFIXES:
                folders.add(prefix)
            else:
                files.add(path)
    for pattern in ("/usr/lib/python[0-9]*", "/usr/lib64/python[0-9]*", "/usr/local/lib/python[0-9]*",
                    "/usr/share/python[0-9]*"):
        folders.update(Path(p) for p in glob.glob(pattern))
    ldconfig = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout
    files.update(_real(Path(p)) for p in re.findall(r"=> (\S*/libpython\S+)", ldconfig))
    for pattern in ("/usr/bin/python*", "/usr/local/bin/python*", "/usr/bin/pydoc*", "/usr/bin/idle*"):
        files.update(_real(Path(p)) for p in glob.glob(pattern))
    folders = {Path(os.path.realpath(f)) for f in folders if f.exists()} - SYSTEM_PREFIXES
    folders = {f for f in folders if not any(f != g and f.is_relative_to(g) for g in folders)}
    files = {f for f in files if not any(f.is_relative_to(g) for g in folders)}
    return Hiding(tuple(sorted(folders)), tuple(sorted(files)))


def _namespace_refused() -> str | None:
    """Why the tests cannot hide Python here, or None."""
    if os.geteuid() != 0:
        return "hiding Python needs root (unshare -m and mounts in a mount namespace); run the tests as root"
    if shutil.which("unshare") is None:
        return "unshare not found (util-linux: apt install util-linux)"
    probe = subprocess.run(["unshare", "-m", "sh", "-c", "mount -t tmpfs tmpfs /mnt"], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"mount namespaces are refused here (unshare -m): {probe.stderr.strip()}"
    return None


NAMESPACE_REFUSED = _namespace_refused()
needs_namespace = pytest.mark.skipif(NAMESPACE_REFUSED is not None, reason=str(NAMESPACE_REFUSED))


@dataclass(frozen=True)
class Hidden:
    """Runs commands in a mount namespace where no Python exists, under ``env -i``."""

    hiding: Hiding
    keep: Path  # the tests' folder, still visible

    def prefix(self, env: dict[str, str] | None = None) -> list[str]:
        """The command prefix: ``unshare -m sh -c SCRIPT sh VAR=VALUE ...`` (what follows it is run)."""
        assignments = [f"{k}={v}" for k, v in (env or {}).items()]
        return [shutil.which("unshare") or "unshare", "-m", "sh", "-c", self.hiding.script(self.keep), "sh",
                *assignments]

    def run(self, args: list[str], env: dict[str, str] | None = None, cwd: Path | None = None,
            timeout: float = 600) -> subprocess.CompletedProcess:
        """Run ``args`` there, with ``env`` as its whole environment, in ``cwd``."""
        outer = {"HIDDEN_CWD": str(cwd)} if cwd else {}
        return subprocess.run([*self.prefix(env), *args], env=outer, capture_output=True, text=True, timeout=timeout,
                              stdin=subprocess.DEVNULL)


# ------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def built(fmus, tmp_path_factory):
    """The self-contained FMUs, built from the session's normal ones into a folder of their own."""
    if _no_shared_libpython() is not None:
        pytest.skip(_no_shared_libpython())
    for tool in ("strip", "objdump"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} not found (binutils: apt install binutils)")
    dest = tmp_path_factory.mktemp("self-contained")
    paths = self_contained.build_self_contained(fmus, dest)
    return {p.stem: p for p in paths}


@pytest.fixture(scope="module")
def bundled(built, tmp_path_factory):
    """The self-contained FMUs, unzipped for the C host (``extracted``: the normal ones)."""
    return c_host.extract_all(built, tmp_path_factory.mktemp("sc_extracted"))


@pytest.fixture(scope="module")
def hidden(tmp_path_factory):
    if NAMESPACE_REFUSED is not None:
        pytest.skip(NAMESPACE_REFUSED)
    keep = tmp_path_factory.getbasetemp()
    hiding = python_installations()
    assert not any(keep.is_relative_to(f) for f in hiding.folders), "the tests' folder would be hidden"
    return Hidden(hiding, keep)


def without_bundle(fmu: c_host.Extracted, into: Path) -> c_host.Extracted:
    """A copy of an extracted self-contained FMU without its interpreter (resources/python/)."""
    shutil.copytree(fmu.dir, into)
    shutil.rmtree(into / "resources" / self_contained.BUNDLE)
    return c_host.Extracted(into, fmu.model, fmu.guid, fmu.vr, fmu.outputs)


def simulate_commands(fmu: c_host.Extracted, steps: int = STEPS) -> list[str]:
    """INPUTS set in initialization mode, then fmpy.simulate_fmu's steps, every Real output recorded."""
    sets = [f"real:{fmu.vr[k]}={v!r}" for k, v in INPUTS.get(fmu.model, {}).items()]
    return ["init", *sets, "exit", f"simulate:{H!r}:{steps}:" + ",".join(str(fmu.vr[o]) for o in fmu.outputs),
            "state", "free"]


def fmpy_rows(fmu_path: Path, outputs: tuple[str, ...], steps: int = STEPS) -> np.ndarray:
    """fmpy.simulate_fmu of the normal FMU, in this process: time and every Real output, one row per step."""
    md = read_model_description(str(fmu_path))
    res = simulate_fmu(str(fmu_path), stop_time=steps * H, step_size=H, output_interval=H,
                       start_values=INPUTS.get(md.coSimulation.modelIdentifier, {}), output=list(outputs))
    return np.array([[row[0], *row[1:]] for row in res.tolist()])


# ------------------------------------------------------------------------------------------ the build
def test_the_record_is_what_the_binary_reads(built):
    """resources/drive_fmu_python.txt: the normal FMU's lines, then per platform "bundled" and "search"."""
    with zipfile.ZipFile(built["DrivePlant"]) as z:
        record = z.read("resources/drive_fmu_python.txt").decode()
        names = set(z.namelist())
    minor = f"{sys.version_info.major}.{sys.version_info.minor}"
    tag = minor.replace(".", "")
    assert f"bundled linux64 {minor} python/linux64/libpython{minor}.so.1.0\n" \
           f"search python/linux64/python{tag}.zip:python/linux64/lib-dynload\n" in record
    for line in record.splitlines():
        if line.startswith("bundled "):
            _, platform, _, path = line.split(" ", 3)
            assert f"resources/{path}".replace("\\", "/") in names, line
    if "bundled win64" in record:
        assert "bundled win64 3.11 python\\win64\\python311.dll\nsearch python\\win64\\python311.zip;python\\win64\n" \
            in record
    assert record.startswith(python_record())  # the normal FMU's lines first


def test_size_licence_and_version_are_recorded(built):
    """At most 10 MB each; the PSF licence of each interpreter and its version in documentation/."""
    for name, path in built.items():
        size = path.stat().st_size
        assert size <= self_contained.MAX_FMU_SIZE, (name, size)
        with zipfile.ZipFile(path) as z:
            doc = z.read("documentation/python.md").decode()
            licence = z.read("documentation/licenses/python-linux64-LICENSE.txt").decode()
            assert "PYTHON SOFTWARE FOUNDATION LICENSE VERSION 2" in licence
            assert f"linux64: CPython {sys.version.split()[0]}" in doc
            if "resources/python/win64/python311.dll" in z.namelist():
                assert "win64: CPython 3.11.9" in doc
                assert "PYTHON SOFTWARE FOUNDATION LICENSE VERSION 2" in z.read(
                    "documentation/licenses/python-win64-LICENSE.txt").decode()


def test_the_normal_fmu_is_inside_unchanged(fmus, built):
    """Every entry of the normal FMU is in the self-contained one, byte for byte, except the record it extends."""
    for name in NAMES:
        with zipfile.ZipFile(fmus[name]) as a, zipfile.ZipFile(built[name]) as b:
            theirs = set(b.namelist())
            for entry in a.namelist():
                assert entry in theirs, (name, entry)
                if entry != "resources/drive_fmu_python.txt":
                    assert a.read(entry) == b.read(entry), (name, entry)


def test_the_modules_are_recorded_not_listed(built):
    """The zip holds what the FMUs import (pickle for the FMU state, math, xml for pythonfmu), not the whole library."""
    with zipfile.ZipFile(built["DrivePlant"]) as z:
        tag = f"{sys.version_info.major}{sys.version_info.minor}"
        stdlib = zipfile.ZipFile(io.BytesIO(z.read(f"resources/python/linux64/python{tag}.zip")))
        names = set(stdlib.namelist())
        dynload = {n.split("/")[-1].split(".")[0] for n in z.namelist() if "/lib-dynload/" in n}
    assert {"pickle.pyc", "copy.pyc", "encodings/__init__.pyc", "encodings/utf_8.pyc", "xml/etree/ElementTree.pyc",
            "hashlib.pyc"} <= names
    assert {"math", "_pickle", "_struct", "_sha256"} <= dynload  # _sha256: hashlib's fallback without libcrypto
    assert "tkinter/__init__.pyc" not in names and "asyncio/__init__.pyc" not in names and "numpy" not in str(names)
    assert stdlib.infolist()[0].compress_type == zipfile.ZIP_STORED  # read at start-up without zlib


def test_a_python_without_its_shared_library_is_refused_in_one_line(monkeypatch):
    real = sysconfig.get_config_var
    monkeypatch.setattr(sysconfig, "get_config_var", lambda name: 0 if name == "Py_ENABLE_SHARED" else real(name))
    with pytest.raises(ValueError, match="--enable-shared") as info:
        self_contained.shared_libpython()
    assert "\n" not in str(info.value)


def _no_shared_libpython() -> str | None:
    try:
        self_contained.shared_libpython()
    except ValueError as exc:
        return str(exc)
    return None


@pytest.mark.slow
@pytest.mark.skipif(_no_shared_libpython() is not None, reason=str(_no_shared_libpython()))
def test_the_command_line_builds_them(tmp_path):
    """`python -m scenarios build --self-contained DrivePlant --out DIR`: DIR/DrivePlant.fmu and DIR/self-contained/."""
    proc = subprocess.run([sys.executable, "-m", "scenarios", "build", "--self-contained", "DrivePlant", "--out",
                           str(tmp_path)], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "DrivePlant.fmu").exists() and (tmp_path / "self-contained" / "DrivePlant.fmu").exists()
    assert sorted(p.name for p in (tmp_path / "self-contained").iterdir()) == ["DrivePlant.fmu"]
    assert "self-contained/DrivePlant.fmu" in proc.stdout


# ------------------------------------------------------------------------------------------ no Python at all
@needs_namespace
@pytest.mark.slow
def test_hiding_leaves_no_python(hidden):
    """Inside the namespace: no libpython for the loader, no pyenv, no venv, no python executable."""
    probe = hidden.run(["sh", "-c", "ls /usr/lib/x86_64-linux-gnu | grep -c '^libpython' || true; "
                                    "ls -A $0 | wc -l; command -v python3 || echo none", str(Path.home() / ".pyenv")])
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.split() == ["0", "0", "none"], probe.stdout


@needs_namespace
@pytest.mark.slow
@pytest.mark.parametrize("name", ["DrivePlant", "ClosedLoop"])
def test_a_c_host_with_no_python_on_the_machine_gives_fmpys_results(fmus, host, bundled, hidden, name):
    """The project's C host, Python hidden, env -i: the self-contained FMU's results are FMPy's, bit for bit.

    The C host steps on fmpy.simulate_fmu's grid (from n*H, of (n+1)*H - n*H), and the arithmetic is
    the same (the same CPython, the same libm), so the bits are the same.
    """
    fmu = bundled[name]
    run = c_host.run(host, [(fmu, "c")], [*simulate_commands(fmu)[:-1], "pythons", "libpythons", "free"],
                     prefix=hidden.prefix())
    assert run.returncode == 0 and run.answer("instantiate") == "ok", run.stdout[-3000:]
    assert run.answer("run") == "0" and run.answer("state").startswith("0 ") and run.answer("pythons") == "1"
    assert run.answer("libpythons").startswith(str(fmu.dir / "resources" / "python" / "linux64")), run.stdout[-500:]
    assert not [m for _, s, m in run.log if s >= 2], run.log
    got = np.array(run.rows["c"])
    want = fmpy_rows(fmus[name], fmu.outputs)
    assert got.shape == want.shape == (STEPS + 1, 1 + len(fmu.outputs))
    assert np.array_equal(got, want), np.max(np.abs(got - want))


@needs_namespace
@pytest.mark.slow
def test_without_its_bundle_it_fails_there_with_one_line(host, bundled, hidden, tmp_path):
    """The proof that the hiding works: the same FMU without resources/python/ finds no Python."""
    bare = without_bundle(bundled["DrivePlant"], tmp_path / "bare")
    run = c_host.run(host, [(bare, "c")], ["init"], prefix=hidden.prefix())
    assert run.returncode == 2 and run.answer("instantiate") == "NULL", run.stdout[-3000:]
    (line,) = run.log
    assert line[1] == 3 and "cannot start Python" in line[2] and "the FMU's own interpreter: not found" in line[2]
    assert "libpython3.11.so.1.0: not found" in line[2] and "set DRIVE_FMU_PYTHON" in line[2], line
    assert "undefined symbol" not in run.stdout and "\n" not in line[2]


@needs_namespace
@pytest.mark.slow
def test_the_interpreter_takes_nothing_from_the_environment(host, bundled, hidden, tmp_path):
    """PYTHONPATH, PYTHONHOME, a user site and PYTHONSTARTUP that would break any interpreter: not taken in."""
    trap = tmp_path / "trap"
    for module in ("math.py", "pickle.py", "encodings/__init__.py", "usercustomize.py", "sitecustomize.py"):
        (trap / module).parent.mkdir(parents=True, exist_ok=True)
        (trap / module).write_text("raise SystemExit('the environment was taken in')\n")
    (trap / "lib" / "python3.11" / "site-packages").mkdir(parents=True)
    (trap / "lib" / "python3.11" / "site-packages" / "usercustomize.py").write_text("raise SystemExit(1)\n")
    env = {"PYTHONPATH": str(trap), "PYTHONHOME": str(trap), "PYTHONUSERBASE": str(trap), "HOME": str(trap),
           "PYTHONSTARTUP": str(trap / "math.py")}
    plant = bundled["DrivePlant"]
    run = c_host.run(host, [(plant, "c")], simulate_commands(plant, 5), prefix=hidden.prefix(env))
    assert run.answer("instantiate") == "ok" and run.answer("run") == "0", run.stdout[-3000:]


@needs_namespace
@pytest.mark.slow
def test_five_self_contained_fmus_share_one_interpreter(host, bundled, hidden):
    """The five FMUs of `paper` in one C host, loaded one after the other and at once: one libpython."""
    for parallel in (False, True):
        run = c_host.run(host, [(bundled[n], n) for n in PAPER],
                         [*(f"@{n}:{c}" for n in PAPER for c in ["init", "exit", "dostep:0:0.001"]), "pythons"],
                         prefix=hidden.prefix(), parallel=parallel)
        assert [a for _, c, a in run.statuses if c == "instantiate"] == ["ok"] * 5, run.stdout[-3000:]
        assert [a for _, c, a in run.statuses if c == "dostep:0:0.001"] == ["0"] * 5, run.stdout[-3000:]
        assert run.answer("pythons") == "1"


def _bad_input(fmu: c_host.Extracted) -> list[str]:
    """A sample of the reliability suite: a non-physical parameter (below its min), NaN input, a negative step,
    a step that does not continue the last one, unknown references, the FMU state."""
    variables = read_model_description(str(fmu.dir)).modelVariables
    below = [f"real:{v.valueReference}={float(v.min) - 1.0!r}" for v in variables
             if v.causality == "parameter" and v.type == "Real" and v.min is not None][:1]
    nan = [f"real:{v.valueReference}=nan" for v in variables if v.causality == "input" and v.type == "Real"][:1]
    return ["init", *below, *nan, "exit", "dostep:0:-1", "dostep:0:0.001", "dostep:5:0.001", "get:999999",
            "real:999999=1", *(f"get:{fmu.vr[o]}" for o in fmu.outputs[:2]), "state", "free"]


@needs_namespace
@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_bad_input_gives_the_statuses_of_the_normal_fmu(host, bundled, extracted, hidden, name):
    """The same script on the normal FMU (its building Python) and on the self-contained one (Python hidden)."""
    fmu, normal = bundled[name], extracted[name]
    commands = _bad_input(fmu)
    want = c_host.run(host, [(normal, "c")], commands)
    got = c_host.run(host, [(fmu, "c")], commands, prefix=hidden.prefix())
    assert got.answer("instantiate") == want.answer("instantiate") == "ok", got.stdout[-3000:]
    assert got.statuses == want.statuses
    assert [(s, m) for _, s, m in got.log] == [(s, m) for _, s, m in want.log]
    assert any(s == 3 for _, s, _ in got.log)  # bad input was refused, with a line


# ------------------------------------------------------------------------------------------ other hosts
FMUSIM = fmusim()
OMSIMULATOR = omsimulator()


@needs_namespace
@pytest.mark.slow
@pytest.mark.skipif(FMUSIM is None, reason="fmusim not found (set FMUSIM; it builds from modelica/Reference-FMUs "
                                           "v0.0.39: scenarios/interop/hosts.py)")
@pytest.mark.parametrize("name", ["DrivePlant", "ClosedLoop"])
def test_fmusim_with_no_python_on_the_machine(fmus, built, hidden, name, tmp_path):
    """fmusim runs the self-contained FMU as it is (it unzips it itself): FMPy's results, to its 16 digits."""
    from scenarios.results import read_csv

    out = tmp_path / "fmusim.csv"
    starts = [a for k, v in INPUTS[name].items() for a in ("--start-value", k, repr(v))]
    proc = hidden.run([FMUSIM, "--interface-type", "cs", "--stop-time", repr(STEPS * H), "--output-interval", repr(H),
                       *starts, "--output-file", str(out), str(built[name])])
    assert proc.returncode == 0 and out.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]
    time, data = read_csv(out)
    outputs = tuple(data)
    want = fmpy_rows(fmus[name], outputs)
    got = np.column_stack([time, *(data[o] for o in outputs)])
    assert got.shape == want.shape
    # fmusim writes %.16g: within half a unit of the 16th digit of FMPy's
    scale = np.maximum(np.abs(want), 1e-300)
    assert np.max(np.abs(got - want) / scale) <= 1e-15, np.max(np.abs(got - want) / scale)


@needs_namespace
@pytest.mark.slow
@pytest.mark.skipif(OMSIMULATOR is None, reason="OMSimulator not found (set OMSIMULATOR; it builds from source: "
                                                "scenarios/interop/omsimulator.py)")
def test_omsimulator_runs_paper_ssp_of_self_contained_fmus_on_one_interpreter(built, hidden, tmp_path):
    """paper.ssp of the five self-contained FMUs, Python hidden: the master's results, one libpython loaded."""
    from scenarios.catalog import SCENARIOS
    from scenarios.interop.ssp import export_ssp
    from scenarios.results import read_csv
    from tests.closed_loop import COMPARED, max_scaled_difference, run_master

    scenario = SCENARIOS["paper"].shortened(1.0)
    ssp = export_ssp(scenario, tmp_path / "paper.ssp", fmu_dir=built["DrivePlant"].parent)
    work = tmp_path / "oms"
    work.mkdir()
    proc = hidden.run([OMSIMULATOR, str(ssp), f"--stopTime={scenario.stop_time!r}", f"--resultFile={work}/res.csv"],
                      env={"LD_DEBUG": "files"}, cwd=work)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0 and not [line for line in log.splitlines() if line.startswith("error:")], log[-3000:]
    loaded = set(re.findall(r"file=(\S*libpython3[^\s\[]*)", log))
    assert len(loaded) == 1, loaded  # five FMUs, each with its own libpython: one of them loaded, once
    time, data = read_csv(work / "res.csv")
    starts = np.nonzero(np.r_[True, time[1:] != time[:-1]])[0]
    ends = np.r_[starts[1:], len(time)]
    rows = np.where(ends - starts > 1, starts + 1, starts)  # as scenarios.interop.omsimulator reads it
    prefix = f"{scenario.name}.{scenario.name}."
    oms = {r: data[prefix + r][rows] for r in COMPARED}
    gs = run_master(scenario)
    assert max_scaled_difference(oms, gs.data, COMPARED) <= 1e-8  # its CSV has 12 significant digits


# ------------------------------------------------------------------------------------------ Python hosts
PYENV = {m[1]: p for p in sorted(glob.glob(os.path.expanduser("~/.pyenv/versions/3.*/bin/python3.*")))
         if (m := re.search(r"/python(3\.\d+)$", p))}

#: A host in a few lines of ctypes, for a Python without FMPy: instantiate (logger printing), one step.
_CTYPES_HOST = r'''
import ctypes, sys
lib = ctypes.CDLL(sys.argv[1])
LOG = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
class Callbacks(ctypes.Structure):
    _fields_ = [("logger", LOG), ("alloc", ctypes.c_void_p), ("free", ctypes.c_void_p), ("step", ctypes.c_void_p),
                ("env", ctypes.c_void_p)]
libc = ctypes.CDLL(None)
log = LOG(lambda env, name, status, category, message: print("log", status, message.decode()))
memory = [ctypes.cast(f, ctypes.c_void_p) for f in (libc.calloc, libc.free)]
callbacks = Callbacks(log, *memory, None, None)
lib.fmi2Instantiate.restype = ctypes.c_void_p
c = lib.fmi2Instantiate(b"p", 1, sys.argv[2].encode(), b"file://" + sys.argv[3].encode(), ctypes.byref(callbacks), 0, 0)
print("instantiate", "ok" if c else "NULL")
if c:
    lib.fmi2SetupExperiment.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_double, ctypes.c_int,
                                        ctypes.c_double]
    lib.fmi2EnterInitializationMode.argtypes = lib.fmi2ExitInitializationMode.argtypes = [ctypes.c_void_p]
    lib.fmi2DoStep.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
    statuses = [lib.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), lib.fmi2EnterInitializationMode(c),
                lib.fmi2ExitInitializationMode(c), lib.fmi2DoStep(c, 0.0, 1e-3, 1)]
    print("statuses", statuses)
maps = open("/proc/self/maps").read().splitlines()
print("libpython", sorted({line.split()[-1] for line in maps if "/libpython3" in line}))
'''


def _ctypes_host(python: str, fmu: c_host.Extracted) -> subprocess.CompletedProcess:
    return subprocess.run([python, "-I", "-c", _CTYPES_HOST, str(fmu.dir / "binaries" / "linux64" / f"{fmu.model}.so"),
                           fmu.guid, str(fmu.dir / "resources")], capture_output=True, text=True, timeout=300, env={})


@pytest.mark.slow
def test_in_fmpy_the_host_interpreter_runs_it_not_the_bundle(built):
    """FMPy in this Python: the self-contained FMU runs on the host's interpreter; its bundle is never loaded."""
    code = f'''
import sys
sys.path.insert(0, {str(ROOT)!r})
from fmpy import simulate_fmu
simulate_fmu(sys.argv[1], stop_time=0.01, output_interval=1e-3)
maps = open("/proc/self/maps").read().splitlines()
print(sorted({{line.split()[-1] for line in maps if "/libpython3" in line}}))
'''
    proc = subprocess.run([sys.executable, "-c", code, str(built["ClosedLoop"])], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    own = os.path.realpath(os.path.join(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")))
    assert eval(proc.stdout.strip().splitlines()[-1]) == [own]  # noqa: S307 - our own print of a list


@pytest.mark.slow
@pytest.mark.skipif("3.12" not in PYENV, reason="needs a CPython 3.12 with its shared library (pyenv install 3.12)")
def test_a_312_host_runs_the_fmu_built_with_311(bundled):
    """The FMU's Python code is version-independent (.py, tested on 3.11-3.13): a 3.12 host's interpreter runs it."""
    proc = _ctypes_host(PYENV["3.12"], bundled["DrivePlant"])
    assert "instantiate ok" in proc.stdout and "statuses [0, 0, 0, 0]" in proc.stdout, proc.stdout + proc.stderr
    (libs,) = [line for line in proc.stdout.splitlines() if line.startswith("libpython")]
    assert "libpython3.12" in libs and "libpython3.11" not in libs  # the host's, not the bundle


@pytest.mark.slow
@pytest.mark.skipif("3.10" not in PYENV, reason="needs a CPython 3.10 with its shared library (pyenv install 3.10)")
def test_a_310_host_is_refused_in_one_line(bundled):
    """A Python the FMU does not support is in the process: one log line, NULL, and no second interpreter."""
    proc = _ctypes_host(PYENV["3.10"], bundled["DrivePlant"])
    assert "instantiate NULL" in proc.stdout, proc.stdout + proc.stderr
    (line,) = [line for line in proc.stdout.splitlines() if line.startswith("log ")]
    assert "the process already runs Python 3.10" in line and "needs 3.11-3.13" in line
    (libs,) = [line for line in proc.stdout.splitlines() if line.startswith("libpython")]
    assert "libpython3.11" not in libs


@pytest.mark.slow
@pytest.mark.skipif("3.12" not in PYENV, reason="needs a CPython 3.12 with its shared library (pyenv install 3.12)")
def test_drive_fmu_python_still_comes_first(host, bundled):
    """DRIVE_FMU_PYTHON names another interpreter: that one runs the self-contained FMU, not the bundle."""
    lib = next(iter(glob.glob(os.path.expanduser("~/.pyenv/versions/3.12*/lib/libpython3.12.so.1.0"))))
    plant = bundled["DrivePlant"]
    run = c_host.run(host, [(plant, "c")], [*simulate_commands(plant, 5)[:-1], "libpythons", "free"],
                     env={"DRIVE_FMU_PYTHON": lib})
    assert run.answer("instantiate") == "ok" and run.answer("run") == "0", run.stdout[-3000:]
    assert run.answer("libpythons") == os.path.realpath(lib)


# ------------------------------------------------------------------------------------------ Windows, under Wine
needs_wine = pytest.mark.skipif(wine.missing() is not None, reason=f"Windows tests need Wine: {wine.missing()}")


@pytest.fixture(scope="module")
def clean_wine(tmp_path_factory):
    """A new Wine prefix with no Python in it (not the test bed's), and the C host cross-compiled with MinGW-w64."""
    bed = wine.WinePython(tmp_path_factory.mktemp("clean_wine"))
    wine.make_prefix(bed)
    exe = c_host.build(bed.root, "win64")
    return bed, exe


def _wine_env(bed: wine.WinePython) -> dict[str, str]:
    return {"WINEPREFIX": str(bed.prefix), "WINEDEBUG": "-all", "DISPLAY": "", "HOME": str(bed.root),
            "WINEDLLOVERRIDES": "mscoree,mshtml="}


@needs_wine
@needs_namespace
@pytest.mark.slow
@pytest.mark.parametrize("name", ["DrivePlant", "ClosedLoop"])
def test_windows_with_no_python_anywhere_matches_linux(host, bundled, hidden, clean_wine, name):
    """Wine, a clean prefix, no WINEPATH, every Python (Linux and Windows) hidden: the win64 bundle runs.

    Its results match the Linux ones to 1e-12 (Windows' C runtime has its own exp and tanh).
    """
    bed, exe = clean_wine
    fmu = bundled[name]
    if not (fmu.dir / "binaries" / "win64").exists():
        pytest.skip("the FMUs have no win64 binary (MinGW-w64 was missing at the build)")
    commands = [*simulate_commands(fmu)[:-1], "pythons", "libpythons", "free"]
    run = c_host.run(exe, [(fmu, "w")], commands, wine=["wine"], prefix=hidden.prefix(_wine_env(bed)), timeout=900)
    assert run.answer("instantiate") == "ok", run.stdout[-3000:]
    assert run.answer("run") == "0" and run.answer("state").startswith("0 ") and run.answer("pythons") == "1"
    assert run.answer("libpythons").lower() == "python311.dll"
    assert not [m for _, s, m in run.log if s >= 2], run.log
    linux = c_host.run(host, [(fmu, "l")], commands, prefix=hidden.prefix())
    got, want = np.array(run.rows["w"]), np.array(linux.rows["l"])
    assert got.shape == want.shape
    scale = max(1.0, float(np.max(np.abs(want))))
    assert np.max(np.abs(got - want)) <= 1e-12 * scale, np.max(np.abs(got - want)) / scale


@needs_wine
@needs_namespace
@pytest.mark.slow
def test_windows_without_its_bundle_fails_there_with_one_line(bundled, hidden, clean_wine, tmp_path):
    bed, exe = clean_wine
    plant = bundled["DrivePlant"]
    if not (plant.dir / "binaries" / "win64").exists():
        pytest.skip("the FMUs have no win64 binary (MinGW-w64 was missing at the build)")
    bare = without_bundle(plant, tmp_path / "bare")
    run = c_host.run(exe, [(bare, "w")], ["init"], wine=["wine"], prefix=hidden.prefix(_wine_env(bed)), timeout=900)
    assert run.returncode == 2 and run.answer("instantiate") == "NULL", run.stdout[-3000:]
    (line,) = run.log
    assert "the FMU's own interpreter: not found" in line[2] and "python311.dll: not found" in line[2], line


@needs_wine
@pytest.mark.slow
def test_the_win64_bundle_holds_what_the_windows_run_imports(built, bundled, tmp_path):
    """The recording run under Wine, on the test bed's full Windows CPython: every module it loads from a file
    is in the win64 bundle (or is an optional extension module whose fallback is there)."""
    bed = wine.setup()
    with zipfile.ZipFile(built["ClosedLoop"]) as z:
        bundle = {n.split("/")[-1] for n in z.namelist() if n.startswith("resources/python/win64/")}
        stdlib = zipfile.ZipFile(io.BytesIO(z.read("resources/python/win64/python311.zip")))
        pycs = {n[:-4].removesuffix("/__init__").replace("/", ".") for n in stdlib.namelist()}
    optional = set()
    missing = set()
    for name in NAMES:
        resources = wine.windows_path(bundled[name].dir / "resources")
        python = ["wine", str(bed.python_dir / "python.exe")]
        first = self_contained.record_imports(resources, python=python, env=bed.env())
        assert first.get("pickle", "").lower().endswith("python311.zip\\pickle.pyc"), first.get("pickle")
        assert first.get("nt") == "built-in" and "ntpath" in first  # it ran on Windows
        optional |= {n for n, o in first.items() if o.lower().endswith(".pyd")
                     and f"{n}.pyd" not in bundle}
        for recorded in (first, self_contained.record_imports(resources, blocked=optional, python=python,
                                                              env=bed.env())):
            for module, origin in recorded.items():
                if origin in ("built-in", "frozen", "-") or origin.lower().startswith(resources.lower()):
                    continue
                if origin.lower().endswith(".pyd"):
                    if f"{module}.pyd" not in bundle and module not in optional:
                        missing.add(module)
                elif module not in pycs:
                    missing.add(module)
    assert not missing, sorted(missing)
    assert optional <= {"_hashlib", "_ssl", "_ctypes", "_sqlite3"}, optional  # only those needing a third-party DLL


# ------------------------------------------------------------------------------------------ the hiding itself
@pytest.mark.slow
def test_hiding_finds_the_pythons_of_this_machine():
    """This venv and the Python it comes from are folders to hide; the loader's libpythons are files to hide."""
    hiding = python_installations()
    for path in (sys.prefix, sys.base_prefix):
        assert any(Path(os.path.realpath(path)).is_relative_to(f) for f in hiding.folders), path
    ldconfig = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout
    for lib in re.findall(r"=> (\S*/libpython\S+)", ldconfig):
        real = _real(Path(lib))
        assert real in hiding.files or any(real.is_relative_to(f) for f in hiding.folders), lib
