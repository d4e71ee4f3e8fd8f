"""Export the project's FMUs in the layout of the FMI cross-check, and check it with FMPy's tools.

    python -m scenarios crosscheck --out DIR [--no-check]

For each FMU of ``fmus/`` this writes

    DIR/fmus/2.0/cs/linux64/PythonFMU/<pythonfmu version>/<Model>/
        <Model>.fmu  <Model>_in.csv (when the FMU has inputs)  <Model>_ref.csv  <Model>_ref.opt

after the cross-check rules: CSV files with a quoted header, time first, the input file with
every input (a repeated time is a discontinuity), the reference with every output and at
most 1000 samples, and ``_ref.opt`` with StartTime, StopTime, StepSize and RelTol. The
reference is the project's own simulation: ``fmpy.simulate_fmu`` with the same input file,
communication step ``StepSize`` (= the output interval the cross-check tool picks) and the
FMU's default parameters (the cross-check sets none).

``--check`` (the default) then runs, each in a child process,

* ``python -m fmpy.cross_check --fmus_dir DIR/fmus --simulate --report DIR/report.html``:
  validates each modelDescription (with variable names),
  the option and CSV files, simulates each FMU with FMPy and compares it with its
  reference (a band of 10 % of the signal's range); the HTML report must show every cell
  green ("valid", "available", "100 %"), which :func:`check_crosscheck` reads;
* ``python -m fmpy.cross_check.validate_vendor_repo DIR``: the vendor-repository checks
  (layout, file sizes, CSV names, the ``passed`` results); it exits with the number of
  problems.

(``--result_dir`` is left out: FMPy then plots every result with plotly and kaleido, which
need a browser; the report has the same verdicts.)
"""

from __future__ import annotations

import html
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from ..paths import FMU_DIR, require

TOOL = "PythonFMU"
START, STOP, STEP = 0.0, 1.5, 2e-3  # 751 samples: the tool's own output interval for 1.5 s is 2 ms
REL_TOL = 1e-6


@dataclass(frozen=True)
class Profile:
    """Input trajectories of one FMU: ``(time, value)`` breakpoints per input, linear in between."""

    inputs: dict[str, tuple[tuple[float, float], ...]]


def _const(v: float) -> tuple[tuple[float, float], ...]:
    return ((START, v), (STOP, v))


PROFILES: dict[str, Profile] = {
    # a voltage step, its reversal (through the backlash gap) and a load torque step
    "DrivePlant": Profile({
        "u_a": ((0.0, 0.0), (0.1, 0.0), (0.1, 3.0), (0.8, 3.0), (0.8, -3.0), (STOP, -3.0)),
        "M_load": ((0.0, 0.0), (1.2, 0.0), (1.2, 0.02), (STOP, 0.02)),
    }),
    "ReferenceGenerator": Profile({}),
    # a speed ramp below the reference, then inactive (tracking u_track)
    "PIDController": Profile({
        "r": _const(10.0),
        "omega1": ((0.0, 0.0), (STOP, 12.0)),
        "omega2": ((0.0, 0.0), (STOP, 11.0)),
        "u_track": ((0.0, 0.0), (1.0, 0.0), (1.0, 2.0), (STOP, 2.0)),
        "active": ((0.0, 1.0), (1.0, 1.0), (1.0, 0.0), (STOP, 0.0)),
    }),
    "BacksteppingController": Profile({
        "omega2": ((0.0, 0.0), (STOP, 10.0)),
        "x2": ((0.0, 0.0), (STOP, 0.03)),
        "x3": _const(0.5),
        "y_d": _const(10.0),
        "dy_d": _const(0.0),
        "d2y_d": _const(0.0),
        "d3y_d": _const(0.0),
        "enable": _const(1.0),
    }),
    "ControlSwitch": Profile({
        "u_pid": ((0.0, 0.0), (STOP, 5.0)),
        "u_abc": ((0.0, 5.0), (STOP, 0.0)),
        "select": _const(0.0),
    }),
}


def _number(start: str | None) -> float:
    if start is None:
        return 0.0
    text = str(start).lower()
    return 1.0 if text == "true" else 0.0 if text == "false" else float(start)


def _write_inputs(path: Path, profile: Profile) -> None:
    names = list(profile.inputs)
    times = sorted({t for series in profile.inputs.values() for t, _ in series})
    rows: list[list[float]] = []
    for t in times:
        # at a discontinuity: one row with the values before, one with the values after
        before, after = [], []
        for name in names:
            points = profile.inputs[name]
            at = [v for tt, v in points if tt == t]
            if at:
                before.append(at[0])
                after.append(at[-1])
            else:
                v = _interp(points, t)
                before.append(v)
                after.append(v)
        rows.append([t, *before])
        if after != before:
            rows.append([t, *after])
    with path.open("w") as f:
        f.write(",".join(f'"{n}"' for n in ["time", *names]) + "\n")
        for row in rows:
            f.write(",".join(repr(float(v)) for v in row) + "\n")


def _interp(points: tuple[tuple[float, float], ...], t: float) -> float:
    for (t0, v0), (t1, v1) in zip(points, points[1:], strict=False):
        if t0 <= t <= t1 and t1 > t0:
            return v0 + (v1 - v0) * (t - t0) / (t1 - t0)
    return points[-1][1]


def _write_result(path: Path, result) -> None:
    names = result.dtype.names
    with path.open("w") as f:
        f.write(",".join(f'"{n}"' for n in names) + "\n")
        for row in result:
            f.write(",".join(repr(float(row[n])) for n in names) + "\n")


def export_crosscheck(out_dir: Path, fmu_dir: Path = FMU_DIR, tool: str = TOOL, version: str | None = None,
                      models: list[str] | None = None) -> list[Path]:
    """Write the cross-check folders of ``models`` (default: every profiled FMU) under ``out_dir/fmus``.

    Returns the model folders. The FMUs must be built (``python -m scenarios build``).
    """
    import fmpy
    from fmpy.util import read_csv

    if version is None:
        import pythonfmu

        version = pythonfmu.__version__
    out_dir = Path(out_dir)
    folders = []
    for model in models or list(PROFILES):
        source = Path(fmu_dir) / f"{model}.fmu"
        if not source.exists():
            raise FileNotFoundError(f"{source} not found: run `python -m scenarios build`")
        folder = out_dir / "fmus" / "2.0" / "cs" / "linux64" / tool / version / model
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        fmu = folder / f"{model}.fmu"
        shutil.copyfile(source, fmu)
        md = fmpy.read_model_description(str(fmu))
        inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        profile = PROFILES[model]
        unknown = sorted(set(profile.inputs) - set(inputs))
        if unknown:
            raise ValueError(f"{model}: the profile sets {unknown}, which are not inputs of the FMU")
        # an input the profile does not drive holds its start value (the input file lists every input)
        starts = {v.name: _number(v.start) for v in md.modelVariables if v.causality == "input"}
        profile = Profile({n: profile.inputs.get(n, _const(starts[n])) for n in inputs})
        signals = None
        if inputs:
            in_csv = folder / f"{model}_in.csv"
            _write_inputs(in_csv, profile)
            signals = read_csv(str(in_csv))
        (folder / f"{model}_ref.opt").write_text(
            f"StartTime,{START!r}\nStopTime,{STOP!r}\nStepSize,{STEP!r}\nRelTol,{REL_TOL!r}\n")
        result = fmpy.simulate_fmu(str(fmu), validate=False, start_time=START, stop_time=STOP, step_size=STEP,
                                   output_interval=STEP, input=signals, output=outputs)
        _write_result(folder / f"{model}_ref.csv", result)
        folders.append(folder)
    return folders


def check_crosscheck(out_dir: Path, timeout: float = 600.0) -> list[str]:
    """Run FMPy's cross-check and vendor-repository validation on ``out_dir``; return the problems (none: passed)."""
    require("scipy", "FMPy's cross-check")
    out_dir = Path(out_dir).resolve()
    report = out_dir / "report.html"
    problems: list[str] = []
    # No --result_dir: FMPy then plots each result with plotly + kaleido (a browser), which the
    # project does not need; the report carries the same pass/fail verdicts.
    run = subprocess.run([sys.executable, "-m", "fmpy.cross_check", "--fmus_dir", str(out_dir / "fmus"), "--simulate",
                          "--report", str(report)],
                         capture_output=True, text=True, timeout=timeout, cwd=out_dir)
    if run.returncode != 0:
        problems.append(f"fmpy.cross_check exited with {run.returncode}: {run.stderr.strip()[-2000:]}")
    if not report.exists():
        return problems + ["fmpy.cross_check wrote no report"]
    text = report.read_text()
    rows = re.findall(r"<tr><td>(.*?)</td>(.*?)</tr>", text, flags=re.S)
    expected = sorted(p.parent.name for p in (out_dir / "fmus").rglob("*.fmu"))
    if len(rows) != len(expected):
        problems.append(f"report has {len(rows)} models, expected {len(expected)} ({', '.join(expected)})")
    for where, cells in rows:
        # every cell green; grey "n/a" only for the input file of an FMU without inputs
        labels = re.findall(r'<td class="status"[^>]*>\s*<span class="label label-(\w+)"(?: title="([^"]*)")?>([^<]*)<',
                            cells)
        names = ["modelDescription", "ref.opt", "in.csv", "ref.csv", "documentation", "simulation", "result"]
        for name, (kind, title, label) in zip(names, labels, strict=False):
            if kind == "success" or (name == "in.csv" and kind == "default" and label == "n/a"):
                continue
            problems.append(f"{Path(where).name}: {name} {label} ({kind}) {html.unescape(title)}".strip())
        if len(labels) != len(names):
            problems.append(f"{Path(where).name}: {len(labels)} report cells, expected {len(names)}")
        if "100 %" not in cells:
            problems.append(f"{Path(where).name}: result is not 100 % inside the reference band")
    vendor = subprocess.run([sys.executable, "-m", "fmpy.cross_check.validate_vendor_repo", str(out_dir)],
                            capture_output=True, text=True, timeout=timeout, cwd=out_dir)
    if vendor.returncode != 0:
        problems.append(f"validate_vendor_repo found {vendor.returncode} problems:\n{vendor.stdout.strip()}")
    counts = re.search(r"Validated (\d+) FMUs and (\d+) results", vendor.stdout)
    if not counts or int(counts.group(1)) != len(expected):
        problems.append(f"validate_vendor_repo did not validate {len(expected)} FMUs: "
                        f"{counts.group(0) if counts else vendor.stdout.strip()[-500:]}")
    return problems
