"""Sizes and instantiate times of the self-contained FMUs, against the normal ones (prints, asserts nothing).

    python benchmarks/self_contained.py                  # fmus/self-contained/ (built with fmus/ if missing)
    python benchmarks/self_contained.py --build          # rebuild them first
    python benchmarks/self_contained.py --cold --runs 5  # also with the page cache dropped before each run (root)

Sizes, per FMU: the file, and of it the interpreter of each platform (compressed, as in the FMU,
and uncompressed, as extracted); the normal FMU beside it.

Instantiate: the project's C host (``tests/hosts/fmu_host.c``) in a new process with no
environment (``env -i``), on the FMU extracted beforehand: ``--fmu`` (dlopen and
``fmi2Instantiate``), ``libpythons``, ``free``; wall time of the whole process [s], which bounds
the instantiate from above (exec, the FMU binary's load, the interpreter's start, the imports,
the free). The median and the worst of ``--runs``. "warm": the files in the page cache (a
second start); "cold": ``echo 3 > /proc/sys/vm/drop_caches`` before each run (needs root). Which
interpreter ran is printed (the bundle, or for the normal FMU the Python that built it).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from scenarios import build  # noqa: E402
from scenarios.build import self_contained  # noqa: E402
from scenarios.paths import FMU_DIR  # noqa: E402
from tests import c_host  # noqa: E402

MODELS = ["DrivePlant", "ClosedLoop"]


def _drop_caches() -> bool:
    try:
        subprocess.run(["sync"], check=True)
        Path("/proc/sys/vm/drop_caches").write_text("3\n")
        return True
    except OSError:
        return False


def instantiate_times(exe: Path, fmu: c_host.Extracted, runs: int, cold: bool) -> tuple[list[float], str]:
    """Wall times [s] of ``runs`` host processes that instantiate and free ``fmu``; the libpython they loaded."""
    times, loaded = [], ""
    for _ in range(runs):
        if cold and not _drop_caches():
            raise SystemExit("--cold needs root (/proc/sys/vm/drop_caches)")
        started = time.perf_counter()
        run = c_host.run(exe, [(fmu, "b")], ["libpythons", "free"], env={})
        times.append(time.perf_counter() - started)
        if run.answer("instantiate") != "ok":
            raise SystemExit(f"{fmu.model} did not instantiate:\n{run.stdout[-2000:]}")
        loaded = run.answer("libpythons")
    return times, loaded


def _mb(n: int) -> str:
    return f"{n / 1e6:6.2f} MB"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--build", action="store_true", help="rebuild fmus/ and fmus/self-contained/ first")
    parser.add_argument("--cold", action="store_true", help="also drop the page cache before each run (root)")
    parser.add_argument("--runs", type=int, default=5, help="host processes per measurement (default 5)")
    args = parser.parse_args(argv)
    folder = build.self_contained_dir(FMU_DIR)
    if args.build or any(not (folder / f"{m}.fmu").exists() for m in build.model_identifiers()):
        build.build_all(FMU_DIR, self_contained=True)

    print("sizes (in the FMU: compressed; extracted: uncompressed)")
    print(f"{'FMU':30s} {'normal':>9s} {'self-contained':>14s} {'linux64':>9s} {'win64':>9s} {'extracted':>10s}")
    for model in build.model_identifiers():
        path = folder / f"{model}.fmu"
        parts = self_contained.bundle_summary(path)
        with zipfile.ZipFile(path) as z:
            extracted = sum(i.file_size for i in z.infolist())
        print(f"{model:30s} {_mb((FMU_DIR / f'{model}.fmu').stat().st_size)} {_mb(parts['fmu']):>14s} "
              f"{_mb(parts.get('linux64', 0))} {_mb(parts.get('win64', 0))} {_mb(extracted):>10s}")

    with tempfile.TemporaryDirectory(prefix="bench_sc_") as tmp:
        exe = c_host.build(Path(tmp))
        if exe is None:
            raise SystemExit("needs gcc for the C host")
        modes = ["warm", "cold"] if args.cold else ["warm"]
        print(f"\ninstantiate: C host process, env -i, wall time [s] (median / worst of {args.runs})")
        for model in MODELS:
            for kind, fmu_path in (("normal", FMU_DIR / f"{model}.fmu"), ("self-contained", folder / f"{model}.fmu")):
                fmu = c_host.extract(fmu_path, Path(tmp) / kind / model)
                instantiate_times(exe, fmu, 1, cold=False)  # the first start, not counted
                for mode in modes:
                    times, loaded = instantiate_times(exe, fmu, args.runs, cold=mode == "cold")
                    where = loaded.replace(str(fmu.dir), "<FMU>")
                    print(f"  {model:12s} {kind:15s} {mode:5s} {statistics.median(times):.3f} / {max(times):.3f}"
                          f"   {where}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
