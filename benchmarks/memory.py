"""Long runs: peak memory and cost per step of ``python -m scenarios run paper``, as a user runs it.

Run: ``python benchmarks/memory.py [--stop-times 100 300 1000 3600] [--interval-run 1000]`` (needs the
FMUs: ``python -m scenarios build``). Prints figures, asserts nothing; the targets beside them.

For each stop time T, the command ``python -m scenarios run paper --stop-time T --no-plot`` in a child
process, every signal of the scenario recorded at every step and streamed to its CSV: its peak RSS
(``getrusage(RUSAGE_CHILDREN).ru_maxrss``, as GNU ``time -v`` reports it), its CPU and wall
time per simulated step (start-up included; on a shared machine the CPU time is the steadier), and
the CSV's size. Then the same run of ``--interval-run`` seconds with
``--output-interval 0.01``: its CSV against the full one, and whether the metrics are the same.

Targets (issue "Long runs"): peak RSS <= 200 MB at 1000 s and flat from 100 s to 3600 s; no more
per step than a run kept in memory; the CSV at 0.01 s about a tenth of the full one, same metrics.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_CHILD = ("import resource, subprocess, sys, time; t = time.perf_counter(); "
          "subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL); "
          "r = resource.getrusage(resource.RUSAGE_CHILDREN); "
          "print(r.ru_maxrss, r.ru_utime + r.ru_stime, time.perf_counter() - t)")


def run(stop_time: float, out: Path, *extra: str) -> tuple[float, float, float]:
    """Peak RSS [MB], CPU time and wall time [s] of one ``run paper`` in a child process."""
    cmd = [sys.executable, "-c", _CHILD, sys.executable, "-m", "scenarios", "run", "paper", "--stop-time",
           f"{stop_time:g}", "--no-plot", "--no-progress", "--out", str(out), *extra]
    rss_kb, cpu, wall = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT).stdout.split()
    return int(rss_kb) / 1024, float(cpu), float(wall)


def metrics(out: Path) -> list:
    return json.loads((out / "paper_metrics.json").read_text())["metrics"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop-times", type=float, nargs="+", default=[100.0, 300.0, 1000.0, 3600.0])
    parser.add_argument("--interval-run", type=float, default=1000.0, help="stop time of the --output-interval run")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        print("python -m scenarios run paper --stop-time T --no-plot (every signal, every step, streamed to CSV)")
        print(f"  {'T [s]':>7} {'peak RSS [MB]':>14} {'CPU us/step':>12} {'wall us/step':>13} {'CSV [MB]':>9}")
        full = {}
        for T in args.stop_times:
            out = Path(tmp) / f"T{T:g}"
            rss, cpu, wall = run(T, out)
            size = (out / "paper.csv").stat().st_size / 1e6
            full[T] = out
            steps = round(T / 1e-3)
            print(f"  {T:7g} {rss:14.1f} {1e6 * cpu / steps:12.1f} {1e6 * wall / steps:13.1f} {size:9.1f}")
        T = args.interval_run
        if T not in full:
            full[T] = Path(tmp) / f"T{T:g}"
            run(T, full[T])
        thin = Path(tmp) / f"T{T:g}-dt"
        rss, _, _ = run(T, thin, "--output-interval", "0.01")
        ratio = (thin / "paper.csv").stat().st_size / (full[T] / "paper.csv").stat().st_size
        same = metrics(thin) == metrics(full[T])
        print(f"--output-interval 0.01 at {T:g} s: CSV {ratio:.3f} of the full one, peak RSS {rss:.1f} MB, "
              f"metrics {'identical' if same else 'DIFFERENT'}")
        print(f"(targets: peak RSS <= 200 MB at 1000 s, flat over T; CSV about 0.1; measured {time.strftime('%F')})")


if __name__ == "__main__":
    main()
