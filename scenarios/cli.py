"""Command line of the drive FMUs project (``python -m scenarios``).

    python -m scenarios list
    python -m scenarios run NAME [--out DIR] [--stop-time T] [--step H] [--set COMP.PARAM=VALUE ...]
                                 [--ordering {gauss-seidel,jacobi}] [--delay COMP.INPUT=N ...]
                                 [--variant LABEL ...] [--no-plot]
    python -m scenarios build [MODEL ...]
    python -m scenarios libcosim NAME --out FILE.csv [--stop-time T] [--step H] [--set ...] [--record A,B]
                                      [--variant LABEL]
    python -m scenarios bars [--stop-time T] [--engine {master,libcosim}] [--ordering ...] [--set ...]
    python -m scenarios crosscheck --out DIR [--no-check]
    python -m scenarios sweep STUDY [--stop-time T] [--step H] [--set ...] [--ordering ...] [--workers N]
                                    [--scheduler tcp://HOST:PORT] [--out DIR] [--grid COMP.PARAM=START:STOP:COUNT ...]
                                    [--sample COMP.PARAM=normal:MU:SIGMA|uniform:LOW:HIGH ...] [--samples N]
                                    [--seed S] [--no-plot] [--no-progress]

Each subcommand's work is done by the module of its job (:mod:`scenarios.run`,
:mod:`scenarios.build`, :mod:`scenarios.interop`, :mod:`scenarios.sweep`); this module only parses and
prints.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .catalog import SCENARIOS
from .master import MasterError
from .paths import FMU_DIR

if TYPE_CHECKING:
    from .sweep.studies import Distribution


def parse_value(text: str) -> Any:
    """A parameter value typed on the command line: true/false, an integer or a float."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"'{text}' is not a number or true/false") from None


def _assigned(text: str, parse: Callable[[str], Any], form: str = "value") -> tuple[str, Any]:
    """``comp.param=<form>`` as (name, ``parse(<form>)``), for argparse."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise argparse.ArgumentTypeError(f"'{text}' is not of the form component.param={form}")
    key, value = text.split("=", 1)
    try:
        return key.strip(), parse(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def assignment(text: str) -> tuple[str, Any]:
    """``comp.param=value`` as a (name, value) pair, for argparse."""
    return _assigned(text, parse_value)


def _steps(text: str) -> int:
    value = int(text)  # ValueError for a non-integer
    if value < 0:
        raise ValueError(f"{text} steps: a delay is a whole number >= 0")
    return value


def delay(text: str) -> tuple[str, int]:
    """``comp.input=N`` (N whole steps >= 0) as a (name, steps) pair, for argparse."""
    return _assigned(text, _steps, "N")


def grid_axis(text: str) -> tuple[str, tuple[float, ...]]:
    """``comp.param=start:stop:count`` as (name, values), for argparse."""
    from .sweep.studies import parse_axis

    return _assigned(text, parse_axis, "start:stop:count")


def sample(text: str) -> tuple[str, Distribution]:
    """``comp.param=normal:mu:sigma`` or ``=uniform:low:high`` as (name, Distribution), for argparse."""
    from .sweep.studies import Distribution

    return _assigned(text, Distribution.parse, "normal:mu:sigma or uniform:low:high")


def count(text: str) -> int:
    """A whole number >= 1, for argparse."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text} must be >= 1")
    return value


def positive(text: str) -> float:
    """A finite number > 0, for argparse."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number > 0")
    return value


def _scenario(name: str):
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario '{name}' (have {', '.join(SCENARIOS)})")
    return SCENARIOS[name]


def _list(_args: argparse.Namespace) -> int:
    from .sweep.studies import STUDIES

    width = max(map(len, [*SCENARIOS, *STUDIES]))
    for name, s in SCENARIOS.items():
        print(f"{name.ljust(width)}  {s.stop_time:g} s  {s.description}")
    print("\nstudies (python -m scenarios sweep NAME):")
    for name, st in STUDIES.items():
        print(f"{name.ljust(width)}  {st.description}")
    return 0


def _build(args: argparse.Namespace) -> int:
    from . import build
    from .paths import ROOT

    known = build.model_identifiers()
    unknown = set(args.names) - set(known)
    if unknown:
        raise ValueError(f"unknown FMU {', '.join(sorted(unknown))} (have {', '.join(known)})")
    for path in build.build_all(args.out, names=args.names or None):
        print(f"built {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}")
    return 0


def _run(args: argparse.Namespace) -> int:
    from .run import run_scenario

    scenario = _scenario(args.name)
    out = Path(args.out or Path("out") / args.name)
    started = time.perf_counter()
    unknown = set(args.variant or ()) - {label for label, _ in scenario.variants}
    if unknown:
        raise ValueError(f"{scenario.name} has no variant {', '.join(sorted(unknown))} "
                         f"(have {', '.join(label for label, _ in scenario.variants)})")
    report = run_scenario(scenario, out, stop_time=args.stop_time, step=args.step, overrides=dict(args.set),
                          plot=not args.no_plot, ordering=args.ordering, variants=args.variant or None,
                          delays=dict(args.delay))
    print(f"{scenario.name}: {scenario.description}")
    if args.delay:
        print("delays (the master's; the SSP files carry none): "
              + ", ".join(f"{ref} {n} step{'s' if n != 1 else ''}" for ref, n in args.delay))
    print(report.table)
    if report.bars:
        from .report.rig import bar_lines

        print("bars:")
        for line in bar_lines(report.bars, report.floor):
            print(f"  {line}")
    for label, res in report.results.items():
        if res.stopped:
            print(f"note: {scenario.name}{' ' + label if label else ''} stopped early, {res.stopped}")
    for path in report.csv_files:
        print(f"csv:    {path}")
    for path in report.ssp_files:
        print(f"ssp:    {path}")
    if report.figure:
        print(f"figure: {report.figure}")
    print(f"({time.perf_counter() - started:.1f} s)")
    return 0


def _libcosim(args: argparse.Namespace) -> int:
    from .interop.libcosim import DEFAULT_RECORD, run_libcosim
    from .results import write_csv

    scenario = _scenario(args.name)
    if args.stop_time is not None:
        scenario = scenario.shortened(args.stop_time)
    labels = [label for label, _ in scenario.variants]
    label = args.variant if args.variant is not None else labels[0]
    if label not in labels:
        raise ValueError(f"{scenario.name} has no variant '{label}' (have {', '.join(labels)})")
    scenario = scenario.variant(label)
    record = tuple(args.record.split(",")) if args.record else DEFAULT_RECORD
    result = run_libcosim(scenario, step=args.step, record=record,
                          parameters=scenario.variant_parameters(label, dict(args.set)))
    write_csv(args.out, result)
    print(f"{args.out}: {len(result.time)} samples of {len(record)} signals, 0 to {result.time[-1]:g} s")
    return 0


def _bars(args: argparse.Namespace) -> int:
    from .report.rig import bar_lines, run_bars

    started = time.perf_counter()
    found, _metrics, floor = run_bars(args.stop_time, args.engine, args.ordering, args.step, dict(args.set))
    engine = "libcosim (Jacobi)" if args.engine == "libcosim" else f"the master, {args.ordering}"
    print(f"rig bars, {args.stop_time or SCENARIOS['rig'].stop_time:g} s, in {engine}:")
    for line in bar_lines(found, floor):
        print(f"  {line}")
    print(f"({time.perf_counter() - started:.1f} s)")
    return 0 if all(b.holds for b in found) else 1


def _crosscheck(args: argparse.Namespace) -> int:
    from .interop.crosscheck import check_crosscheck, export_crosscheck

    for folder in export_crosscheck(args.out):
        print(folder)
    if args.no_check:
        return 0
    problems = check_crosscheck(args.out)
    for p in problems:
        print(f"problem: {p}", file=sys.stderr)
    print(f"cross-check: {'passed' if not problems else f'{len(problems)} problems'} "
          f"(report {Path(args.out) / 'report.html'})")
    return 1 if problems else 0


def _docs(args: argparse.Namespace) -> int:
    from .build.docs import update_readmes

    stale = update_readmes(check=args.check)
    for readme in stale:
        print(f"{'out of date' if args.check else 'updated'}: {readme}")
    if not stale:
        print("the readmes' variable tables are up to date")
    return 1 if stale and args.check else 0


def _sweep(args: argparse.Namespace) -> int:
    from .sweep.run import run_sweep
    from .sweep.studies import study

    st = study(args.name).with_options(grid=dict(args.grid), samples=dict(args.sample), n_samples=args.samples,
                                       seed=args.seed)
    out = Path(args.out or Path("out") / "sweep" / st.name)
    started = time.perf_counter()
    report = run_sweep(st, out, stop_time=args.stop_time, step=args.step, overrides=dict(args.set),
                       ordering=args.ordering, workers=args.workers, scheduler=args.scheduler,
                       progress=False if args.no_progress else None, plot=not args.no_plot)
    print(f"{st.name}: {len(report.specs)} runs, {report.resumed} found in {out}, {report.counts.total} run now "
          f"({report.counts})")
    print(report.summary)
    if report.table:
        print(f"table:  {report.table}")
    if report.figure:
        print(f"figure: {report.figure}")
    print(f"({time.perf_counter() - started:.1f} s)")
    if report.counts.interrupted:
        print(f"interrupted: {len(report.rows)} of {len(report.specs)} runs stored; the same command resumes",
              file=sys.stderr)
        return 130
    return 0


def _run_options(p: argparse.ArgumentParser, what: str = "scenario name, see `list`") -> None:
    p.add_argument("name", help=what)
    p.add_argument("--stop-time", type=positive,
                   help="shorter or longer run [s]; the switch instant and phases scale with it")
    p.add_argument("--step", type=positive, help="communication step [s] (default 1e-3)")
    p.add_argument("--set", action="append", default=[], type=assignment, metavar="COMP.PARAM=VALUE",
                   help="override a parameter, e.g. --set plant.delta=0.03 (repeatable)")


def _ordering_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ordering", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                   help="the master's evaluation order (default gauss-seidel)")


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    parser = argparse.ArgumentParser(prog="python -m scenarios", description="Drive FMUs: scenarios and build.")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="list the scenarios").set_defaults(func=_list)

    p_run = sub.add_parser("run", help="run a scenario (builds missing FMUs first)")
    _run_options(p_run)
    p_run.add_argument("--out", help="output folder (default out/NAME)")
    _ordering_option(p_run)
    p_run.add_argument("--delay", action="append", default=[], type=delay, metavar="COMP.INPUT=N",
                       help="N extra steps of transport delay on the connection into this input, e.g. "
                            "plant.u_a=2 (repeatable; a rig's computation delay)")
    p_run.add_argument("--variant", action="append", metavar="LABEL",
                       help="run only this variant (repeatable; default: all)")
    p_run.add_argument("--no-plot", action="store_true", help="skip the figure")
    p_run.set_defaults(func=_run)

    p_build = sub.add_parser("build", help="build every FMU into fmus/")
    p_build.add_argument("names", nargs="*", help="model identifiers to build (default: all)")
    p_build.add_argument("--out", type=Path, default=FMU_DIR, help="where the FMUs go (default: fmus/)")
    p_build.set_defaults(func=_build)

    p_docs = sub.add_parser("docs", help="rewrite the variable tables of the FMUs' readmes from the FMU classes")
    p_docs.add_argument("--check", action="store_true", help="only report the readmes that are out of date (exit 1)")
    p_docs.set_defaults(func=_docs)

    p_lc = sub.add_parser("libcosim", help="run a scenario's SSP in libcosim and write the signals as CSV")
    _run_options(p_lc)
    p_lc.add_argument("--record", help="comma-separated signals (default: the Real and Integer ones)")
    p_lc.add_argument("--out", type=Path, required=True, help="CSV file to write")
    p_lc.add_argument("--variant", metavar="LABEL", help="the variant to run (default: the first)")
    p_lc.set_defaults(func=_libcosim, step=1e-3)

    p_bars = sub.add_parser("bars", help="run the rig's bars (issue 13) and print them; exit 1 if one fails")
    p_bars.add_argument("--stop-time", type=positive, help="shortened runs [s] (the switch scales with it)")
    p_bars.add_argument("--step", type=positive, default=1e-3, help="communication step [s] (default 1e-3)")
    p_bars.add_argument("--engine", choices=("master", "libcosim"), default="master",
                        help="the project's master (default) or libcosim (its Jacobi fixed-step algorithm)")
    _ordering_option(p_bars)
    p_bars.add_argument("--set", action="append", default=[], type=assignment, metavar="COMP.PARAM=VALUE",
                        help="override a parameter of the variants that have the component (repeatable)")
    p_bars.set_defaults(func=_bars)

    p_xc = sub.add_parser("crosscheck", help="export the FMUs in the FMI cross-check layout and check them")
    p_xc.add_argument("--out", type=Path, required=True, help="folder of the cross-check tree")
    p_xc.add_argument("--no-check", action="store_true", help="only export, do not run FMPy's cross-check")
    p_xc.set_defaults(func=_crosscheck)

    p_sw = sub.add_parser("sweep", help="run a robustness study (parameter grid, Monte Carlo) on Dask; "
                          "rerun to resume")
    _run_options(p_sw, "study name (see `list`), or a scenario's name to sweep it with --grid/--sample")
    _ordering_option(p_sw)
    p_sw.add_argument("--out", help="output folder, also what a rerun resumes (default out/sweep/STUDY)")
    p_sw.add_argument("--workers", type=count, help="worker processes of the local cluster (default: one per core)")
    p_sw.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask cluster instead")
    p_sw.add_argument("--grid", action="append", default=[], type=grid_axis, metavar="COMP.PARAM=START:STOP:COUNT",
                      help="grid axis, both ends included; replaces the study's axis of that parameter (repeatable)")
    p_sw.add_argument("--sample", action="append", default=[], type=sample,
                      metavar="COMP.PARAM=normal:MU:SIGMA|uniform:LOW:HIGH",
                      help="Monte Carlo distribution; replaces the study's for that parameter (repeatable)")
    p_sw.add_argument("--samples", type=count, help="Monte Carlo draws (default: the study's)")
    p_sw.add_argument("--seed", type=int, help="seed of the draws (default: the study's)")
    p_sw.add_argument("--no-plot", action="store_true", help="skip the figure")
    p_sw.add_argument("--no-progress", action="store_true", help="no progress bar (default: on a terminal)")
    p_sw.set_defaults(func=_sweep)

    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, MasterError, RuntimeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: the master stops between two steps and frees the FMUs
        print("interrupted", file=sys.stderr)
        return 130
