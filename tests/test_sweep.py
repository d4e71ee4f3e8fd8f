"""Sweeps: grid and sample parsing, run ids, plans, the store, the summary; a tiny sweep on a
LocalCluster, a sweep killed with SIGKILL and resumed, and one stopped with Ctrl-C."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from fmu_common import rig
from scenarios.catalog import SCENARIOS
from scenarios.cli import grid_axis, main, sample
from scenarios.paths import ROOT
from scenarios.run import RunSettings, run_scenario
from scenarios.sweep import summary, worker
from scenarios.sweep.plan import plan, run_id
from scenarios.sweep.run import run_sweep
from scenarios.sweep.store import ResultStore, StoreLockedError
from scenarios.sweep.studies import STUDIES, Distribution, Study, parse_axis

# ---------------------------------------------------------------------------- grid and samples


def test_axis_includes_both_ends_and_rounds_the_linspace_noise():
    values = parse_axis("0:0.04:9")
    assert len(values) == 9 and values[0] == 0.0 and values[-1] == 0.04
    assert values[3] == 0.015  # np.linspace gives 0.015000000000000001
    assert parse_axis("0.5:0.5:1") == (0.5,)


@pytest.mark.parametrize("text", ["0:1", "0:1:2:3", "a:1:3", "0:1:0", "0:1:1", "0:inf:3", "0:1:2.5"])
def test_axis_refuses(text):
    with pytest.raises(ValueError):
        parse_axis(text)


def test_distributions_parse_and_draw_reproducibly():
    d = Distribution.parse("normal:2e-3:0.2e-3")
    assert (d.kind, d.a, d.b) == ("normal", 2e-3, 2e-4)
    u = Distribution.parse("Uniform:1:3")
    draws = [u.draw(np.random.default_rng([7, i])) for i in range(200)]
    assert all(1 <= x <= 3 for x in draws) and np.std(draws) > 0.4
    assert draws[:5] == [u.draw(np.random.default_rng([7, i])) for i in range(5)]


@pytest.mark.parametrize("text", ["gauss:0:1", "normal:0:-1", "uniform:2:1", "normal:0", "normal:x:1",
                                  "uniform:0:nan"])
def test_distributions_refuse(text):
    with pytest.raises(ValueError):
        Distribution.parse(text)


def test_cli_types_reuse_the_assignment_form():
    assert grid_axis("plant.delta=0:0.04:3") == ("plant.delta", (0.0, 0.02, 0.04))
    name, dist = sample("plant.J2=normal:2e-3:0.2e-3")
    assert name == "plant.J2" and dist == Distribution("normal", 2e-3, 2e-4)
    for parse, bad in ((grid_axis, "delta=0:1:3"), (grid_axis, "plant.delta=0:1"), (sample, "plant.J2=beta:1:2"),
                       (sample, "plant.J2")):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(bad)


def test_cli_refuses_an_unknown_study_without_running(capsys):
    assert main(["sweep", "no-such-study", "--out", "/nonexistent"]) == 2
    assert "unknown study" in capsys.readouterr().err


# ---------------------------------------------------------------------------- run ids and plans

_ID_ARGS = ("paper", "", 20.0, 1e-3, "gauss-seidel", {"plant.delta": 0.01, "ref.y0": 10.0}, None)


def test_run_id_is_stable():
    # pinned: a change of the hashing would orphan the rows of every stored sweep
    assert run_id(*_ID_ARGS) == "32122c89f5396778"
    assert run_id("paper", "", 20, 0.001, "gauss-seidel", {"ref.y0": 10, "plant.delta": 0.01}, None) == \
        run_id(*_ID_ARGS)  # order of the parameters, 10 and 10.0: the same run


@pytest.mark.parametrize("change", [0, 1, 2, 3, 4, 5, 6])
def test_run_id_changes_with_what_decides_the_result(change):
    args = list(_ID_ARGS)
    args[change] = {0: "tracking", 1: "delta=0", 2: 40.0, 3: 5e-4, 4: "jacobi",
                    5: {"plant.delta": 0.02, "ref.y0": 10.0}, 6: 1}[change]
    assert run_id(*args) != run_id(*_ID_ARGS)


def test_backlash_friction_plan():
    study = STUDIES["backlash-friction"]
    runs = plan(study, stop_time=40.0)
    assert len(runs) == 9 * 6 * 2 and len({r.run_id for r in runs}) == len(runs)
    assert [r.run_id for r in plan(study, stop_time=40.0)] == [r.run_id for r in runs]
    assert {r.values["plant.delta"] for r in runs} == set(parse_axis("0:0.04:9"))
    assert {r.values["plant.alpha"] for r in runs} == set(parse_axis("0:0.15:6"))
    for paper, printed in zip(runs[::2], runs[1::2], strict=True):  # the two scenarios side by side
        assert (paper.scenario.name, printed.scenario.name) == ("paper", "paper-as-printed")
        assert paper.values == printed.values
        assert printed.parameters["abc.variant"] == 1
        assert paper.parameters["abc.theta1_true"] == paper.values["plant.delta"]  # the truth follows
        assert paper.scenario.stop_time == 40.0 and paper.parameters["switch.t_switch"] == 20.0
    assert len({r.run_id for r in plan(study, stop_time=20.0)} & {r.run_id for r in runs}) == 0


def test_mismatch_varies_the_plant_only_and_pairs_the_scenarios():
    study = STUDIES["mismatch"]
    runs = plan(study)
    assert len(runs) == 2 * study.n_samples
    nominal = {"plant.J1": rig.J1, "plant.J2": rig.J2, "plant.C": rig.C, "plant.km": rig.KM}
    for r in runs:
        assert set(r.values) == set(nominal)
        assert all(0.8 * v <= r.values[k] <= 1.2 * v for k, v in nominal.items())
        own = r.scenario.variant_parameters("")
        controller = {k: v for k, v in r.parameters.items() if not k.startswith("plant.")}
        # the controllers keep their values; only the monitoring truth follows the plant's J2
        assert {k: v for k, v in controller.items() if k != "abc.theta2_true"} == \
            {k: v for k, v in own.items() if not k.startswith("plant.") and k != "abc.theta2_true"}
        assert controller["abc.theta2_true"] == pytest.approx(rig.ALPHA / r.values["plant.J2"])
    for a, b in zip(runs[::2], runs[1::2], strict=True):
        assert (a.scenario.name, b.scenario.name, a.values) == ("paper", "tracking", b.values)
    spread = np.array([[r.values[k] / v for k, v in nominal.items()] for r in runs[::2]])
    assert spread.min() < 0.85 and spread.max() > 1.15  # the draws cover the ±20 %
    fewer = plan(study.with_options(n_samples=5))
    assert [r.run_id for r in fewer] == [r.run_id for r in runs[:10]]  # more draws keep the first ones
    assert {r.run_id for r in plan(study.with_options(seed=2))}.isdisjoint(r.run_id for r in runs)


def test_options_replace_move_and_check():
    study = STUDIES["mismatch"].with_options(grid={"plant.J2": (1e-3, 2e-3)}, n_samples=3)
    assert study.grid == {"plant.J2": (1e-3, 2e-3)} and "plant.J2" not in study.samples
    assert len(plan(study)) == 2 * 3 * 2
    only_grid = STUDIES["backlash-friction"].with_options(grid={"plant.delta": (0.0,)})
    assert len(plan(only_grid)) == 1 * 6 * 2
    with pytest.raises(ValueError, match="--samples"):
        Study("x", "", ("paper",), samples={"plant.J2": Distribution("normal", 2e-3, 1e-4)})
    with pytest.raises(ValueError, match="the study varies it"):
        plan(STUDIES["backlash-friction"], overrides={"plant.delta": 0.01})
    with pytest.raises(ValueError, match="unknown scenario"):
        Study("x", "", ("nope",))


# ---------------------------------------------------------------------------- store


def _rows(ids, status="ok", **extra):
    return [{"run_id": i, "scenario": "paper", "status": status, "reason": None, "seed": None, **extra}
            for i in ids]


def test_store_appends_reads_in_plan_order_and_merges(tmp_path):
    with ResultStore(tmp_path) as store:
        store.append(_rows(["a", "b"], **{"ABC.rms_error": 0.1}))
        store.append(_rows(["c"], status="failed", **{"ABC.rms_error": math.nan, "PID.rms_error": 1.0}))
        store.append(_rows(["d"], seed=3))  # a column that was all null before
        assert store.done() == {"a", "b", "c", "d"}
        assert [r["run_id"] for r in store.rows(["d", "x", "b", "a"])] == ["d", "b", "a"]
        (store.parts / ".part-123-dead.parquet.tmp").write_bytes(b"half a file")  # a killed writer's
        assert len(store.files()) == 3
        before = store.rows()
        merged = store.compact()
        assert store.files() == [merged]
        after = store.rows()
    assert [r["run_id"] for r in after] == ["a", "b", "c", "d"]
    assert after[2]["PID.rms_error"] == 1.0 and after[0]["PID.rms_error"] is None and after[3]["seed"] == 3
    assert math.isnan(after[2]["ABC.rms_error"]) and str(after) == str(before)


def test_store_drops_duplicates_of_an_interrupted_merge_and_a_second_writer(tmp_path):
    with ResultStore(tmp_path) as store:
        part = store.append(_rows(["a", "b"]))
        # a merge killed after its rename, before removing its inputs: every row twice on disk
        (store.parts / part.name.replace("part-", "merged-")).write_bytes(part.read_bytes())
        assert store.raw().num_rows == 4 and [r["run_id"] for r in store.rows()] == ["a", "b"]
        with pytest.raises(StoreLockedError):
            ResultStore(tmp_path).lock()
        assert not list(store.parts.glob(".*.tmp"))
    ResultStore(tmp_path).lock().unlock()  # free again


# ---------------------------------------------------------------------------- summary

def _grid_rows():
    rows = []
    for d in (0.0, 0.02):
        for a in (0.0, 0.1):
            for sc, status in (("paper", "ok"), ("paper-as-printed", "diverged")):
                ok = status == "ok"
                rows.append({"run_id": f"{sc}{d}{a}", "scenario": sc, "status": status, "stop_time": 40.0,
                             "step": 1e-3, "ordering": "gauss-seidel", "plant.delta": d, "plant.alpha": a,
                             "reason": None if ok else "diverged at t = 20.2 s: abc.V non-finite",
                             "PID.rms_error": 1e-3, "PID.settling_time": 1.2,
                             "ABC.rms_error": (1e-4 if d == 0 else 0.3) if ok else math.nan,
                             "ABC.settling_time": (0.0 if d == 0 else math.inf) if ok else math.nan})
    return rows


def test_summary_counts_the_band_per_controller_and_plots(tmp_path):
    study = STUDIES["backlash-friction"].with_options(grid={"plant.delta": (0.0, 0.02), "plant.alpha": (0.0, 0.1)})
    rows = _grid_rows()
    text = summary.text(study, rows)
    lines = {tuple(line.split()[:2]): line.split() for line in text.splitlines()[3:]}
    assert lines[("paper", "PID")][6:8] == ["4", "(100%)"]
    assert lines[("paper", "ABC")][6:8] == ["2", "(50%)"]
    assert lines[("paper-as-printed", "ABC")][3:8] == ["0", "4", "0", "0", "(0%)"]
    assert "paper-as-printed: 4 diverged" in text
    assert summary.figure(study, rows, tmp_path / "f.png").stat().st_size > 10_000
    mc = STUDIES["mismatch"].with_options(n_samples=2)
    mc_rows = [dict(r, **{"plant.J1": 1e-3, "plant.J2": 2e-3, "plant.C": 2.0, "plant.km": 0.1}) for r in rows]
    assert summary.figure(mc, mc_rows, tmp_path / "g.png").stat().st_size > 10_000


# ---------------------------------------------------------------------------- with the FMUs

# The CI sweep: paper and the printed law over 2 x 2 plants of 2 s, one friction value refused by
# the plant: 2 runs ok, 2 diverged (the printed law, after the switch), 4 failed (at once).
CI_STUDY = STUDIES["backlash-friction"].with_options(grid={"plant.delta": (0.01, 0.03), "plant.alpha": (-0.05, 0.05)})
CI_ARGS = ["sweep", "backlash-friction", "--grid", "plant.delta=0.01:0.03:2", "--grid", "plant.alpha=-0.05:0.05:2",
           "--stop-time", "2", "--workers", "2", "--no-progress"]
VOLATILE = {"wall_time", "cpu_time", "worker", "finished"}


def _table(rows):
    # NaN-safe comparison of rows, without the columns that differ between two runs of the same sweep
    return [{k: ("nan" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items() if k not in VOLATILE}
            for r in rows]


@pytest.fixture(scope="module")
def reference(fmus, tmp_path_factory):
    """The CI sweep, uninterrupted, on a LocalCluster of 2 workers."""
    return run_sweep(CI_STUDY, tmp_path_factory.mktemp("reference"), stop_time=2.0, workers=2, progress=False)


@pytest.mark.slow
def test_worker_records_ok_diverged_failed_and_reuses_its_master(fmus, tmp_path):
    runs = {(r.scenario.name, r.values["plant.alpha"]): r for r in plan(CI_STUDY, stop_time=2.0)
            if r.values["plant.delta"] == 0.01}
    bundle = worker.FmuBundle.from_dir(set(SCENARIOS["paper"].components.values()), fmus["DrivePlant"].parent)
    try:
        ok = worker.run(runs[("paper", 0.05)], bundle)
        diverged = worker.run(runs[("paper-as-printed", 0.05)], bundle)
        failed = worker.run(runs[("paper", -0.05)], bundle)
        again = worker.run(runs[("paper", 0.05)], bundle)
        assert len(worker.PROCESS.masters) == 1  # one wiring: one master loaded for every run of the process
    finally:
        worker.PROCESS.release()
    assert ok["status"] == "ok" and ok["reason"] is None and ok["t_end"] == 2.0
    assert diverged["status"] == "diverged" and diverged["reason"].startswith("diverged at t = ")
    assert 1.0 < diverged["t_end"] < 2.0 and math.isnan(diverged["ABC.rms_error"])
    assert not math.isnan(diverged["PID.rms_error"])  # the PID phase ended before the divergence
    assert failed["status"] == "failed" and "alpha" in failed["reason"] and math.isnan(failed["PID.iae"])
    assert _table([again]) == _table([ok])  # a loaded master runs again as new, also after a refusal
    # the same figures as `python -m scenarios run` with the same parameters
    report = run_scenario(SCENARIOS["paper"], tmp_path,
                          RunSettings(stop_time=2.0, overrides=runs[("paper", 0.05)].values), plot=False)
    for _, m in report.metrics:
        assert ok[f"{m.phase}.rms_error"] == m.rms_error and ok[f"{m.phase}.iae"] == m.iae


@pytest.mark.slow
def test_tiny_sweep_on_a_local_cluster(reference, tmp_path):
    rows = reference.rows
    assert len(rows) == 8 == len(reference.specs) and reference.resumed == 0
    assert [r["run_id"] for r in rows] == [s.run_id for s in reference.specs]
    assert sorted(r["status"] for r in rows) == ["diverged"] * 2 + ["failed"] * 4 + ["ok"] * 2
    assert {(r["scenario"], r["status"]) for r in rows if r["plant.alpha"] > 0} == \
        {("paper", "ok"), ("paper-as-printed", "diverged")}
    assert all(r["status"] == "failed" and "alpha" in r["reason"] for r in rows if r["plant.alpha"] < 0)
    assert (reference.counts.ok, reference.counts.diverged, reference.counts.failed) == (2, 2, 4)
    assert reference.figure.exists() and reference.table.exists()
    assert "paper-as-printed: 2 diverged" in reference.summary and "paper: 2 failed" in reference.summary


def _wait(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _group_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


@contextlib.contextmanager
def _sweep_process(out: Path) -> Iterator[subprocess.Popen]:
    """The CI sweep as a command, in its own session (the group of driver, scheduler and workers
    is ours to signal, and SIGINT acts as in a terminal), handed over once its first row is stored."""
    # `python -m scenarios ARGS`, with Python's Ctrl-C handler also where CI ignores SIGINT (a background job)
    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from scenarios.cli import main; sys.exit(main(sys.argv[1:]))")
    proc = subprocess.Popen([sys.executable, "-c", code, *CI_ARGS, "--out", str(out)], cwd=ROOT,
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    store = ResultStore(out)
    try:
        _wait(lambda: store.files() or proc.poll() is not None, 120, "the first stored row")
        yield proc
    finally:
        if proc.poll() is None or not _group_gone(proc.pid):  # the workers notice a dead driver: give them time
            with contextlib.suppress(AssertionError):
                _wait(lambda: _group_gone(proc.pid), 5, "the sweep's processes to end")
            if not _group_gone(proc.pid):
                os.killpg(proc.pid, signal.SIGKILL)


@pytest.mark.slow
def test_sigkill_in_the_middle_then_resume_gives_the_same_table(reference, tmp_path):
    with _sweep_process(tmp_path) as proc:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    store = ResultStore(tmp_path)
    done = store.done()
    assert 0 < len(done) < 8, "the kill did not land in the middle of the sweep"
    resumed = run_sweep(CI_STUDY, tmp_path, stop_time=2.0, workers=2, progress=False)
    assert resumed.resumed == len(done) and resumed.counts.total == 8 - len(done)
    raw = store.raw().column("run_id").to_pylist()
    assert sorted(raw) == sorted(s.run_id for s in reference.specs)  # none lost, none twice, on disk
    assert _table(resumed.rows) == _table(reference.rows)


@pytest.mark.slow
def test_ctrl_c_keeps_the_finished_rows_and_stops_the_cluster(fmus, tmp_path):
    with _sweep_process(tmp_path) as proc:
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole foreground group
        out, _ = proc.communicate(timeout=30)
        _wait(lambda: _group_gone(proc.pid), 10, "the cluster's processes to end")
    assert proc.returncode == 130, out
    assert "interrupted:" in out and "Traceback" not in out
    stored = ResultStore(tmp_path).done()
    assert 0 < len(stored) < 8 and f"interrupted: {len(stored)} of 8 runs stored" in out


@pytest.mark.slow
def test_sweep_on_an_existing_cluster_leaves_it_running(reference, tmp_path):
    from distributed import Client, LocalCluster

    two = STUDIES["backlash-friction"].with_options(grid={"plant.delta": (0.03,), "plant.alpha": (0.05,)})
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        report = run_sweep(two, tmp_path, stop_time=2.0, scheduler=cluster.scheduler_address, progress=False)
        with Client(cluster) as client:
            assert len(client.scheduler_info()["workers"]) == 1  # the sweep did not shut it down
    expected = [r for r in reference.rows if r["plant.delta"] == 0.03 and r["plant.alpha"] == 0.05]
    assert _table(report.rows) == _table(expected)  # and its rows are those of the local cluster's


def test_a_first_ctrl_c_requests_the_stop_a_second_forces_it():
    """The handler only sets a flag (no exception inside Dask's calls); a second Ctrl-C raises."""
    from scenarios.sweep.execute import stop_requests

    before = signal.getsignal(signal.SIGINT)
    with stop_requests() as stop:
        assert not stop.requested
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)  # the handler runs in the main thread, between bytecodes
        assert stop.requested
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
    with stop_requests() as stop:  # SIGTERM (a batch system's stop) takes the same path
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)
        assert stop.requested
    assert signal.getsignal(signal.SIGINT) is before  # restored
