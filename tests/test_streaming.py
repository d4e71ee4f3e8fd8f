"""Long runs: rows streamed to disk block by block, metrics online, a bounded envelope for the figure.

The streamed CSV is the in-memory result's file bit for bit; the online metrics are the whole-array
oracle's (``tests/metrics_oracle.py``) to rounding; the output interval thins the files, not the
metrics; and a run's memory does not grow with its length (a child process's peak RSS).
"""

from __future__ import annotations

import math
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scenarios.catalog import SCENARIOS
from scenarios.master import Master
from scenarios.recording import InMemory, Strided
from scenarios.report.metrics import METRIC_NAMES, metrics_of
from scenarios.results import read_csv, write_csv
from scenarios.run import RunSettings, run_scenario
from scenarios.streaming import Envelope, StreamRecorder, replay
from tests.metrics_oracle import phase_metrics

ROOT = Path(__file__).resolve().parent.parent


def _close(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b or abs(a - b) <= 1e-12 * max(1.0, abs(a), abs(b))


@pytest.fixture(scope="module", params=["paper", "tracking"])
def streamed(fmus, request, tmp_path_factory):
    """A 20 s run streamed by ``run_scenario``, and the same run kept in memory by the master."""
    out = tmp_path_factory.mktemp(request.param)
    report = run_scenario(SCENARIOS[request.param], out, RunSettings(stop_time=20.0, formats=("csv", "parquet")),
                          plot=False, progress=False)
    sc = SCENARIOS[request.param].shortened(20.0)
    with Master(sc.components, list(sc.connections), sc.variant_parameters()) as m:
        memory = m.run(sc.stop_time, sc.step, record=list(sc.record))
    return sc, report, memory, out


@pytest.mark.slow
def test_the_streamed_csv_is_the_in_memory_file_bit_for_bit(streamed, tmp_path):
    sc, report, memory, out = streamed
    write_csv(tmp_path / "memory.csv", memory)
    assert (out / f"{sc.name}.csv").read_bytes() == (tmp_path / "memory.csv").read_bytes()
    assert report.results[""].extra["rows"] == len(memory.time) == 20001


@pytest.mark.slow
def test_the_parquet_file_holds_the_same_rows(streamed):
    import pyarrow.parquet as pq

    sc, _, memory, out = streamed
    table = pq.read_table(out / f"{sc.name}.parquet")
    assert table.column_names == ["time", *sc.record]
    assert np.array_equal(table.column("time").to_numpy(), memory.time)
    for name in sc.record:
        assert np.array_equal(table.column(name).to_numpy(), memory.data[name]), name


@pytest.mark.slow
def test_online_metrics_are_the_whole_array_oracles(streamed):
    sc, report, memory, _ = streamed
    online = report.results[""].extra["metrics"]
    for phase, m in zip(sc.phases, online, strict=True):
        oracle = phase_metrics(memory.time, memory.data, phase)
        for name in METRIC_NAMES:
            assert _close(getattr(m, name), getattr(oracle, name)), (phase.label, name, getattr(m, name),
                                                                      getattr(oracle, name))


@pytest.mark.slow
@pytest.mark.parametrize("block", [1, 7, 256, 100_000])
def test_metrics_do_not_depend_on_how_the_rows_come(streamed, block):
    sc, report, memory, _ = streamed
    names = list(memory.data)
    rows = np.column_stack([memory.data[n] for n in names])
    rec = StreamRecorder(phases=sc.phases, plot=())
    rec.start(names)
    for i in range(0, len(memory.time), block):
        rec.add(memory.time[i:i + block], rows[i:i + block])
    got = rec.finish(None, {}).extra["metrics"]
    for a, b in zip(got, report.results[""].extra["metrics"], strict=True):
        assert all(_close(getattr(a, n), getattr(b, n)) for n in METRIC_NAMES), (a, b)


def test_an_output_interval_thins_the_file_not_the_metrics(fmus, tmp_path):
    """FMPy's meaning: rows at 0, Δ, 2Δ, ... and the last; the metrics still from every step."""
    settings = RunSettings(stop_time=4.0, output_interval=0.01)
    thin = run_scenario(SCENARIOS["tracking"], tmp_path / "thin", settings, plot=False, progress=False)
    full = run_scenario(SCENARIOS["tracking"], tmp_path / "full", RunSettings(stop_time=4.0), plot=False,
                        progress=False)
    t_thin, d_thin = read_csv(tmp_path / "thin" / "tracking.csv")
    t_full, d_full = read_csv(tmp_path / "full" / "tracking.csv")
    assert len(t_thin) == 401 and np.array_equal(t_thin, t_full[::10])
    assert all(np.array_equal(d_thin[n], d_full[n][::10]) for n in d_full)
    assert thin.metrics == full.metrics


def test_strided_passes_every_nth_row_and_the_last():
    rec = Strided(InMemory(), 3)
    rec.start(["x"])
    t = np.arange(11.0)
    for i in range(0, 11, 4):  # blocks that do not align with the stride
        rec.add(t[i:i + 4], t[i:i + 4, None])
    res = rec.finish(None, {})
    assert res.time.tolist() == [0, 3, 6, 9, 10]


def test_record_chooses_the_columns_written(fmus, tmp_path):
    settings = RunSettings(stop_time=2.0, record=("plant.omega2", "switch.u"))
    report = run_scenario(SCENARIOS["paper"], tmp_path, settings, plot=True, progress=False)
    header = (tmp_path / "paper.csv").read_text().splitlines()[0]
    assert header == '"time","plant.omega2","switch.u"'
    assert not math.isnan(report.metrics[1][1].theta2_hat)  # the metrics read what they need anyway
    assert report.figure.exists()


def test_the_envelope_keeps_every_excursion_in_bounded_memory():
    rng = np.random.default_rng(7)
    n, capacity = 10_007, 64
    t, x = np.arange(n) * 1e-3, rng.normal(size=(n, 2))
    x[5000, 0] = 40.0  # one spike
    env = Envelope(2, capacity)
    i = 0
    while i < n:
        step = int(rng.integers(1, 500))
        env.add(t[i:i + step], x[i:i + step])
        i += step
    times, rows = env.series()
    w = env.width
    assert env.n <= capacity and len(times) == 2 * math.ceil(n / w)
    assert rows[:, 0].max() == 40.0 and np.array_equal(rows.min(axis=0), x.min(axis=0))
    buckets = [x[k * w:(k + 1) * w] for k in range(math.ceil(n / w))]
    assert np.array_equal(rows[0::2], np.array([b.min(axis=0) for b in buckets]))
    assert np.array_equal(rows[1::2], np.array([b.max(axis=0) for b in buckets]))
    small = Envelope(2, capacity)
    small.add(t[:50], x[:50])
    assert np.array_equal(small.series()[1], x[:50])  # under capacity: the rows themselves


def test_replay_gives_a_whole_result_the_streams_metrics(fmus):
    sc = SCENARIOS["paper"].shortened(2.0)
    with Master(sc.components, list(sc.connections), sc.variant_parameters()) as m:
        res = m.run(sc.stop_time, sc.step, record=list(sc.record))
    via = replay(res, StreamRecorder(phases=sc.phases))
    for a, b in zip(via.extra["metrics"], metrics_of(res.time, res.data, sc.phases), strict=True):
        assert all(_close(getattr(a, n), getattr(b, n)) for n in METRIC_NAMES), (a, b)  # blocks: the sums' order


def _peak_rss_mb(stop_time: float, tmp_path: Path) -> float:
    code = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL); "
            "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
    out = subprocess.run([sys.executable, "-c", code, sys.executable, "-m", "scenarios", "run", "paper",
                          "--stop-time", str(stop_time), "--no-plot", "--out", str(tmp_path / f"T{stop_time:g}")],
                         capture_output=True, text=True, check=True, cwd=ROOT)
    return int(out.stdout.strip()) / 1024


@pytest.mark.slow
def test_a_long_runs_memory_is_a_short_ones(fmus, tmp_path):
    """200 s against 20 s, every signal recorded: before the streaming, 1.2 MB per simulated second (216 MB more)."""
    assert resource.RUSAGE_CHILDREN  # Linux and macOS
    short, long = _peak_rss_mb(20.0, tmp_path), _peak_rss_mb(200.0, tmp_path)
    assert long - short < 25.0, (short, long)
