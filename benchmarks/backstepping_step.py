"""The BacksteppingController's doStep and its corrected law, µs per call: this tree against a git revision.

Run: ``python benchmarks/backstepping_step.py [--rev HEAD] [--stop-time 20] [--rounds 7] [--master]``.
Prints figures, asserts nothing; needs no FMU (``--master`` does: build them first).

1. **Inputs**: the controller's inputs at every step of the ``paper`` scenario shortened to
   ``--stop-time`` (the switch in the middle: disabled, tracking the PID's voltage, then
   enabled), from its closed loop stepped in-process (:class:`fmu_common.cosim.composite.CompositeSlave`,
   the master's Gauss-Seidel order).
2. **µs per doStep**: a fresh slave of this tree and one of ``--rev`` (its
   ``controller_fmu/backstepping`` from git, loaded as a package of its own) replay those
   inputs, round by round interleaved, each ``do_step`` timed alone. Two ways: in the master's
   order of ``paper``, which reads z1, z2, z3 and V after setting the inputs (the doStep reuses
   that evaluation of the law), and reading no output (the doStep evaluates the law at the
   inputs itself). Min and median over the rounds, the ratio of the medians, and the phases.
3. **Bytecodes per doStep** of both (``sys.settrace`` with opcode events, every 50th step):
   a count the machine's load does not change.
4. **µs per call of the corrected law** at the replayed points: the revision's
   ``corrected_law`` (hand-written in revisions before the generated law; since then a wrapper
   that computes the constants at each call) against this tree's ``generated_law.law`` with the
   constants of the parameter set, as the block calls it (interleaved), and bytecodes per call.
5. ``--master``: ``paper`` through the project's master (``time_steps=True``), µs per doStep of
   each FMU of ``fmus/``.

The machine may be shared and noisy: compare the ratios of one run, and the bytecode counts.
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from closed_loop_fmu.fmu import MODELS  # noqa: E402
from controller_fmu.backstepping import fmu as this_fmu  # noqa: E402
from controller_fmu.backstepping import generated_law  # noqa: E402
from fmu_common.cosim.composite import CompositeSlave  # noqa: E402
from scenarios.build.closed_loop import closed_loop_spec  # noqa: E402
from scenarios.catalog import SCENARIOS  # noqa: E402

H = 1e-3
REALS = ("omega2", "x2", "x3", "y_d", "dy_d", "d2y_d", "d3y_d", "u_applied")
MONITOR = ("z1", "z2", "z3", "V")
Row = tuple[float, ...]  # REALS, then enable (1.0 or 0.0)


def revision(rev: str) -> tuple[ModuleType, ModuleType]:
    """``controller_fmu/backstepping`` at ``rev`` as a package of its own: (its fmu, its law)."""
    pkg = Path(tempfile.mkdtemp(prefix="backstepping_rev_")) / "backstepping_at_rev"
    pkg.mkdir()
    listed = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", rev, "controller_fmu/backstepping/"],
                            check=True, capture_output=True, text=True).stdout.split()
    for path in listed:
        if path.endswith(".py"):
            text = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{path}"], check=True,
                                  capture_output=True, text=True).stdout
            (pkg / Path(path).name).write_text(text)
    sys.path.insert(0, str(pkg.parent))
    return importlib.import_module("backstepping_at_rev.fmu"), importlib.import_module("backstepping_at_rev.law")


def paper_inputs(stop: float) -> tuple[list[Row], dict[str, Any]]:
    """The controller's inputs at each doStep of ``paper`` (``stop`` s), and its start values."""
    scenario = SCENARIOS["paper"].shortened(stop)
    spec = closed_loop_spec("ClosedLoop")
    rows: list[Row] = []

    class Recorded(MODELS["BacksteppingController"]):  # type: ignore[misc, valid-type]
        def advance(self, current_time: float, step_size: float) -> bool:  # what the composite calls
            rows.append((*(getattr(self, n) for n in REALS), float(self.enable)))
            return super().advance(current_time, step_size)

    class Paper(CompositeSlave):
        members = {n: Recorded if m == "BacksteppingController" else MODELS[m] for n, m in spec["members"].items()}
        connections = [tuple(c) for c in spec["connections"]]
        inputs = spec["inputs"]
        start_values = {**spec["parameters"], **scenario.parameters}
        step_size = H

    loop = Paper(instance_name="paper")
    loop.setup_experiment(0.0)
    loop.enter_initialization_mode()
    loop.exit_initialization_mode()
    if not loop.do_step(0.0, scenario.stop_time):
        raise RuntimeError("the paper loop failed")
    abc = next(n for n, m in spec["members"].items() if m == "BacksteppingController")
    start = {k.split(".", 1)[1]: v for k, v in Paper.start_values.items() if k.startswith(f"{abc}.")}
    return rows, start


class Replay:
    """One slave replaying the rows: ``run`` returns the seconds of each doStep."""

    def __init__(self, cls: type, rows: list[Row], start: dict[str, Any], read: bool) -> None:
        self.slave = s = cls(instance_name="abc")
        s.setup_experiment(0.0)
        s.enter_initialization_mode()
        vr = {v.name: ref for ref, v in s.vars.items()}
        s.set_real([vr[k] for k in start], list(start.values()))
        self.reals, self.enable = [vr[n] for n in REALS], [vr["enable"]]
        self.held = [vr[n] for n in ("u_a", "theta1_hat", "theta2_hat")]
        self.monitor = [vr[n] for n in MONITOR] if read else None
        s.set_real(self.reals, list(rows[0][:-1]))
        s.set_boolean(self.enable, [rows[0][-1] == 1.0])
        s.exit_initialization_mode()
        self.rows = rows

    def run(self, trace: Callable[[int], bool] | None = None, before: Callable[[Any], Any] | None = None,
            ) -> list[float]:
        """Replay; ``trace(k)``: count the bytecodes of doStep k instead of timing it (``self.counts``);
        ``before(slave)`` before each doStep."""
        s, reals, enable, held, monitor = self.slave, self.reals, self.enable, self.held, self.monitor
        clock = time.perf_counter
        times, self.counts = [], {}
        for k, row in enumerate(self.rows):
            s.get_real(held)  # the master's order of paper: u_a and the estimates first,
            s.set_real(reals, list(row[:-1]))  # then the inputs,
            s.set_boolean(enable, [row[-1] == 1.0])
            if monitor is not None:
                s.get_real(monitor)  # the recorded monitoring outputs, then the doStep
            if before is not None:
                before(s)
            if trace is not None and trace(k):
                self.counts[k] = bytecodes(lambda k=k: s.do_step(k * H, H))
                continue
            t0 = clock()
            ok = s.do_step(k * H, H)
            times.append(clock() - t0)
            if not ok:
                raise RuntimeError(f"doStep {k} failed")
        return times


def bytecodes(call: Callable[[], Any]) -> int:
    """Bytecodes Python executes in ``call()`` (C functions count as the one call)."""
    count = 0

    def tracer(frame: Any, event: str, arg: Any) -> Any:
        nonlocal count
        frame.f_trace_opcodes = True
        if event == "opcode":
            count += 1
        return tracer

    sys.settrace(tracer)
    try:
        call()
    finally:
        sys.settrace(None)
    return count


def per_step(rounds: list[list[float]], mask: list[bool]) -> tuple[float, float]:
    """(min, median) over the rounds of the mean µs per doStep of the steps in ``mask``."""
    means = [sum(t for t, m in zip(r, mask, strict=True) if m) / max(1, sum(mask)) * 1e6 for r in rounds]
    return min(means), statistics.median(means)


def step_figures(rev: str, old_fmu: ModuleType, rows: list[Row], start: dict[str, Any], n_rounds: int) -> None:
    enabled = [row[-1] == 1.0 for row in rows]
    phases = {"all": [True] * len(rows), "disabled (PID drives)": [not e for e in enabled], "enabled": enabled}
    for read, how in ((True, "master's order of paper (z1..V read before the doStep)"), (False, "no output read")):
        classes = {"this tree": this_fmu.BacksteppingController, rev: old_fmu.BacksteppingController}
        times: dict[str, list[list[float]]] = {k: [] for k in classes}
        for _ in range(n_rounds):
            for label, cls in classes.items():
                times[label].append(Replay(cls, rows, start, read).run())
        print(f"\n  µs per doStep, in-process, {how}, {len(rows)} steps x {n_rounds} rounds (min / median):")
        for phase, mask in phases.items():
            new, old = per_step(times["this tree"], mask), per_step(times[rev], mask)
            print(f"    {phase:22s} this tree {new[0]:6.2f} / {new[1]:6.2f}   {rev} {old[0]:6.2f} / {old[1]:6.2f}"
                  f"   ratio of medians {new[1] / old[1]:.2f}")
        counts = {}
        for label, cls in classes.items():
            replay = Replay(cls, rows, start, read)
            replay.run(trace=lambda k: k % 50 == 0)
            counts[label] = replay.counts
        line = []
        for phase in ("disabled (PID drives)", "enabled"):
            for label in classes:
                c = [n for k, n in counts[label].items() if phases[phase][k]]
                line.append(f"{label} {sum(c) / max(1, len(c)):.0f}")
            line[-2] = f"{phase}: " + line[-2]
        print("    bytecodes per doStep (every 50th step): " + ", ".join(line))


def law_figures(rev: str, old_law: ModuleType, rows: list[Row], start: dict[str, Any], n_rounds: int) -> None:
    replay = Replay(this_fmu.BacksteppingController, rows, start, True)
    points: list[Row] = []
    replay.run(before=lambda s: points.append((s.omega2, s.x2, s.x3, *s.state.theta, s.y_d, s.dy_d, s.d2y_d,
                                                s.d3y_d)))
    points = points[::max(1, len(points) // 1000)]
    block = replay.slave.law()
    coeffs, gains = block.coeffs, block.gains
    new_law, hand = generated_law.law, old_law.corrected_law  # the general law: what a varying reference, κ != 1 get
    k = generated_law.constants(coeffs.a1, coeffs.a2, coeffs.a3, coeffs.a4, gains.c1, gains.c2, gains.c3, gains.gamma,
                                gains.beta, gains.a, gains.b, gains.kappa, gains.theta1_max)

    def time_new() -> float:
        t0 = time.perf_counter()
        for p in points:
            new_law(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], k)
        return (time.perf_counter() - t0) / len(points) * 1e6

    def time_block() -> float:  # what the block calls here: κ = 1 folded in, and the constant reference
        t0 = time.perf_counter()
        for p in points:
            block.evaluate((p[0], p[1], p[2]), (p[3], p[4]), (p[5], p[6], p[7], p[8]))
        return (time.perf_counter() - t0) / len(points) * 1e6

    def time_old() -> float:
        t0 = time.perf_counter()
        for p in points:
            hand(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], coeffs, gains)
        return (time.perf_counter() - t0) / len(points) * 1e6

    new, used, old = [], [], []
    for _ in range(10 * n_rounds):
        new.append(time_new())
        used.append(time_block())
        old.append(time_old())
    p = points[-1]
    counts = (bytecodes(lambda: new_law(*p, k)), bytecodes(lambda: block.evaluate(p[:3], p[3:5], p[5:])),
              bytecodes(lambda: hand(*p, coeffs, gains)))
    print(f"\n  µs per call of the corrected law at {len(points)} points of the run, {len(new)} rounds (min / median):")
    for label, times, count in (("generated_law.law (this tree)", new, counts[0]),
                                ("the block's evaluate (this tree)", used, counts[1]),
                                (f"corrected_law ({rev})", old, counts[2])):
        print(f"    {label:34s} {min(times):5.2f} / {statistics.median(times):5.2f}   {count} bytecodes")
    print(f"    ratio of medians to {rev}: generated_law.law {statistics.median(new) / statistics.median(old):.2f}, "
          f"the block's {statistics.median(used) / statistics.median(old):.2f}")


def master_figures(stop: float) -> None:
    from scenarios.master import Master

    scenario = SCENARIOS["paper"].shortened(stop)
    m = Master(scenario.components, list(scenario.connections), scenario.variant_parameters())
    r = m.run(scenario.stop_time, H, record=list(scenario.record), time_steps=True)
    m.close()
    steps = len(r.time) - 1
    print(f"\n  µs per doStep through the master, paper {stop:g} s ({m.loop_used} loop): "
          + ", ".join(f"{k} {v / steps * 1e6:.1f}" for k, v in r.extra["doStep_s"].items()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rev", default="HEAD", help="the git revision to compare with")
    parser.add_argument("--stop-time", type=float, default=20.0, help="length of the paper run [s]")
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds")
    parser.add_argument("--master", action="store_true", help="also paper through the master (needs fmus/)")
    args = parser.parse_args()
    old_fmu, old_law = revision(args.rev)
    rows, start = paper_inputs(args.stop_time)
    print(f"BacksteppingController, paper {args.stop_time:g} s, h = {H * 1e3:g} ms: this tree against {args.rev}")
    step_figures(args.rev, old_fmu, rows, start, args.rounds)
    law_figures(args.rev, old_law, rows, start, args.rounds)
    if args.master:
        master_figures(args.stop_time)


if __name__ == "__main__":
    main()
