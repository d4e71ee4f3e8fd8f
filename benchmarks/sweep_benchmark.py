"""Sweep benchmark: throughput of 1 against 2 Dask workers, and the per-run overhead of a task.

Run: ``python benchmarks/sweep_benchmark.py [--runs N] [--stop-time T] [--repeats R]`` (builds the
FMUs if missing). Every figure goes through the sweep's own path (plan, scattered FMUs, tasks,
rows stored as they finish). Each cluster is warmed up first (every worker has unpacked and
loaded its FMUs), so the timed batch measures the steady state of a long sweep. The machine is
shared: the best of ``--repeats`` batches is printed, and figures compare only within one run.

* in-process: the same runs, one after the other, with a loaded master: the cost of a run;
* N workers: runs per second of a LocalCluster of N single-threaded worker processes;
* overhead per task: wall time per run of 1 worker minus the run's own time in the worker
  (scheduling, transfer of the spec and the row, the store's fsynced part file), and the
  same from runs of 10 steps, where a task is nearly all overhead.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from scenarios import build  # noqa: E402
from scenarios.paths import FMU_DIR  # noqa: E402
from scenarios.sweep import worker  # noqa: E402
from scenarios.sweep.execute import connect, execute  # noqa: E402
from scenarios.sweep.plan import RunSpec, plan  # noqa: E402
from scenarios.sweep.store import ResultStore  # noqa: E402
from scenarios.sweep.studies import Study, axis  # noqa: E402


def specs(n: int, stop_time: float, offset: float = 0.0) -> list[RunSpec]:
    """``n`` distinct runs of ``paper`` (δ from 0.01 rad up, shifted by ``offset`` so batches differ)."""
    study = Study("benchmark", "paper over delta", ("paper",),
                  grid={"plant.delta": axis(0.01 + offset, 0.02 + offset, n)})
    return plan(study, stop_time=stop_time)


def in_process(runs: list[RunSpec]) -> tuple[float, float]:
    """Median wall and CPU time of one run with a loaded master in this process [s]."""
    bundle = worker.FmuBundle.from_dir(set(runs[0].scenario.components.values()), FMU_DIR)
    try:
        worker.run(runs[0], bundle)  # loads the FMUs
        rows = [worker.run(s, bundle) for s in runs]
    finally:
        worker.release()
    return statistics.median(r["wall_time"] for r in rows), statistics.median(r["cpu_time"] for r in rows)


def cluster(n_workers: int, n_runs: int, stop_time: float, repeats: int) -> tuple[float, float, float]:
    """Of the fastest of ``repeats`` batches of ``n_runs`` on ``n_workers``: its wall time [s], and
    the mean wall and CPU time of its runs inside the workers [s]."""
    with tempfile.TemporaryDirectory(prefix="sweep-bench-") as tmp, connect(n_workers) as client:
        store = ResultStore(Path(tmp)).lock()
        # warm-up: several tasks per worker, so that every worker has its master loaded
        execute(specs(4 * n_workers, 0.01, offset=0.05), store, client, progress=False)
        batches = []
        for r in range(repeats):
            rows: list[dict] = []
            t0 = time.perf_counter()
            execute(specs(n_runs, stop_time, offset=0.001 * (r + 1)), store, client, progress=False,
                    on_rows=rows.extend)
            batches.append((time.perf_counter() - t0, rows))
    wall, rows = min(batches, key=lambda b: b[0])
    return wall, statistics.mean(r["wall_time"] for r in rows), statistics.mean(r["cpu_time"] for r in rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=16, help="runs per timed batch (default 16)")
    parser.add_argument("--stop-time", type=float, default=2.0, help="length of a run [s] (default 2)")
    parser.add_argument("--repeats", type=int, default=3, help="timed batches per cluster (default 3)")
    args = parser.parse_args()
    if build.missing_fmus():
        build.build_all()
    load = os.getloadavg()[0]  # before our own processes add to it
    steps = round(args.stop_time / 1e-3)
    print(f"paper, runs of {args.stop_time:g} s ({steps} steps of 1 ms), {args.runs} runs per batch, "
          f"best of {args.repeats} batches")
    alone, alone_cpu = in_process(specs(args.runs, args.stop_time))
    print(f"in-process, loaded master:  {alone:.3f} s per run (CPU {alone_cpu:.3f} s)")
    rate = {}
    for n in (1, 2):
        wall, inner, cpu = cluster(n, args.runs, args.stop_time, args.repeats)
        rate[n] = args.runs / wall
        print(f"{n} worker{'s' if n > 1 else ' '}:  {rate[n]:.2f} runs/s  ({wall / args.runs:.3f} s per run; in the "
              f"worker {inner:.3f} s, CPU {cpu:.3f} s)")
        if inner > 1.15 * cpu:  # a run's wall time well above its CPU time: it waited for a core
            print(f"           the runs waited for a core (wall/CPU {inner / cpu:.2f} in the workers): "
                  f"another process used this machine")
        if n == 1:
            overhead = wall / args.runs - inner
    speedup = rate[2] / rate[1]
    print(f"speed-up 2 workers / 1:    {speedup:.2f}x  (bar: >= 1.8x: {'met' if speedup >= 1.8 else 'NOT met'})")
    print(f"overhead per task, 1 worker: {overhead * 1e3:.0f} ms  (wall per run minus the run's time in the worker)")
    tiny_wall, tiny_inner, _ = cluster(1, args.runs, 0.01, args.repeats)
    print(f"tasks of 10 steps, 1 worker: {tiny_wall / args.runs * 1e3:.0f} ms per task, of which "
          f"{tiny_inner * 1e3:.0f} ms in the run")
    if load > 0.5:
        print(f"note: load average {load:.1f} at the start, on {os.cpu_count()} cores: other processes shared the "
              f"machine, and a shared core lowers the 2-worker figure most")

if __name__ == "__main__":
    main()
