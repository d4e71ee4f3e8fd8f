"""Command line of the drive FMUs project (``python -m scenarios``).

    python -m scenarios list
    python -m scenarios run NAME|--file F [RUN OPTIONS] [--out DIR] [--no-plot]
    python -m scenarios check [NAME ...] [--file F ...] [RUN OPTIONS] [--expect CRITERION ...]
                              [--junit FILE] [--json FILE] [--out DIR] [--no-plot]
    python -m scenarios bars [RUN OPTIONS]                 (check rig, on the variants its bars read)
    python -m scenarios build [MODEL ...] [--out DIR]
    python -m scenarios libcosim NAME|--file F --out FILE.csv [--stop-time T] [--step H] [--set ...]
                                 [--record A,B] [--variant LABEL]
    python -m scenarios crosscheck --out DIR [--no-check]
    python -m scenarios sweep STUDY|--file F [--stop-time T] [--step H] [--set ...] [--ordering ...]
                              [--workers N] [--scheduler tcp://HOST:PORT] [--out DIR]
                              [--grid COMP.PARAM=START:STOP:COUNT ...] [--sample COMP.PARAM=DIST ...]
                              [--samples N] [--seed S] [--no-plot] [--no-progress]

RUN OPTIONS: ``--stop-time T --step H --set COMP.PARAM=VALUE --ordering gauss-seidel|jacobi
--engine master|libcosim --delay COMP.INPUT=N --variant LABEL --record A,B --output-interval DT
--format csv|parquet|both --no-progress``.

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

from .catalog import SCENARIOS, Scenario
from .master import MasterError
from .paths import FMU_DIR

if TYPE_CHECKING:
    from .run import RunSettings
    from .sweep.studies import Distribution


def parse_value(text: str) -> Any:
    """A start value typed on the command line: true/false, an integer, a float, else the text itself.

    Whether it fits the variable (a number for a Real, ...) is checked against the FMU
    (:mod:`scenarios.validate`), which says what the variable takes.
    """
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    for number in (int, float):
        try:
            return number(text)
        except ValueError:
            pass
    return text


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


def _scenario(name: str) -> Scenario:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario '{name}' (scenarios: {', '.join(SCENARIOS)}; or --file my.toml)")
    return SCENARIOS[name]


def _chosen(names: list[str], files: list[Path]) -> list[tuple[Scenario, str | None]]:
    """The scenarios named (catalog) and those of the files, each with its source for the messages."""
    from .scenario_file import load_scenario

    chosen: list[tuple[Scenario, str | None]] = [(_scenario(n), None) for n in names]
    chosen += [(load_scenario(f), str(f)) for f in files]
    return chosen


def _one(args: argparse.Namespace) -> tuple[Scenario, str | None]:
    """The one scenario of ``run``/``libcosim``: a name or ``--file``."""
    names = [args.name] if args.name else []
    files = [args.file] if args.file else []
    if len(names) + len(files) != 1:
        raise ValueError("give a scenario's name (see `list`) or --file my.toml, one of the two")
    return _chosen(names, files)[0]


def _settings(args: argparse.Namespace) -> RunSettings:
    from .run import RunSettings

    formats = {"csv": ("csv",), "parquet": ("parquet",), "both": ("csv", "parquet")}[args.format]
    if args.engine == "libcosim" and args.ordering is not None:
        raise ValueError("--ordering: libcosim has its own (Jacobi, its fixed-step algorithm); "
                         "--ordering is the master's")
    return RunSettings(stop_time=args.stop_time, step=args.step, overrides=dict(args.set),
                       ordering=args.ordering or "gauss-seidel", engine=args.engine, delays=dict(args.delay),
                       variants=tuple(args.variant) if args.variant else None,
                       record=tuple(args.record) if args.record else None, output_interval=args.output_interval,
                       formats=formats, expect=tuple(getattr(args, "expect", ())))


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
    for path in build.build_all(args.out, names=args.names or None, self_contained=args.self_contained):
        print(f"built {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}")
    return 0


def _run(args: argparse.Namespace) -> int:
    from .run import run_scenario

    scenario, source = _one(args)
    settings = _settings(args)
    started = time.perf_counter()
    report = run_scenario(scenario, args.out, settings, plot=not args.no_plot,
                          progress=False if args.no_progress else None, source=source)
    _print_report(report, settings, args.out is None)
    print(f"({time.perf_counter() - started:.1f} s)")
    return 0


def _print_report(report: Any, settings: RunSettings, default_out: bool) -> None:
    """What ``run`` and ``check`` print of one scenario: description, table, verdicts, files."""
    scenario = report.scenario
    print(f"{scenario.name}: {scenario.description}")
    if settings.delays:
        print("delays (the master's; the SSP files carry none): "
              + ", ".join(f"{ref} {n} step{'s' if n != 1 else ''}" for ref, n in settings.delays.items()))
    print(report.table)
    for label, res in report.results.items():
        if res.stopped:
            print(f"note: {scenario.name}{' ' + label if label else ''} stopped early, {res.stopped}")
    for line in report.lines():
        print(line)
    for note in report.notes:
        print(f"  {note}")
    if default_out and report.out_dir.name != scenario.name:
        print(f"out:    {report.out_dir} (these settings differ from the scenario's: kept apart from "
              f"{report.out_dir.parent / scenario.name})")
    for kind in ("csv", "parquet", "ssp"):
        for path in report.files[kind]:
            print(f"{kind + ':':7} {path}")
    if report.figure:
        print(f"figure: {report.figure}")


def _check(args: argparse.Namespace) -> int:
    from .acceptance import check

    chosen = _chosen(args.names, args.file) if (args.names or args.file) else \
        [(s, None) for s in SCENARIOS.values()]
    settings = _settings(args)
    started = time.perf_counter()
    result = check(chosen, settings, out_root=args.out, plot=not args.no_plot,
                   progress=False if args.no_progress else None, junit=args.junit, summary=args.json)
    for report in result.reports:
        _print_report(report, settings, args.out is None)
        print()
    counts = result.counts()
    print(f"check: {counts['PASS']} passed, {counts['FAIL']} failed, {counts['SKIP']} skipped "
          f"({len(result.reports)} scenario{'s' if len(result.reports) != 1 else ''}, "
          f"{time.perf_counter() - started:.1f} s)")
    for path in (args.junit, args.json):
        if path:
            print(f"wrote {path}")
    return 0 if result.passed else 1


def _libcosim(args: argparse.Namespace) -> int:
    from .interop.libcosim import recordable, run_libcosim
    from .results import write_csv
    from .run import RunSettings, prepare

    scenario, source = _one(args)
    label = args.variant if args.variant is not None else scenario.labels[0]
    settings = RunSettings(stop_time=args.stop_time, step=args.step, overrides=dict(args.set), engine="libcosim",
                           variants=(label,), record=tuple(args.record) if args.record else None)
    scenario, _ = prepare(scenario, settings, source)
    one = scenario.variant(label)
    record = settings.record or recordable(one)
    result = run_libcosim(one, step=scenario.step, record=record,
                          parameters=one.variant_parameters(label, one.applicable(settings.overrides)))
    write_csv(args.out, result)
    print(f"{args.out}: {len(result.time)} samples of {len(record)} signals, 0 to {result.time[-1]:g} s")
    return 0


def _bars(args: argparse.Namespace) -> int:
    from .catalog import BAR_VARIANTS

    args.names, args.file, args.variant = ["rig"], [], list(BAR_VARIANTS)
    args.expect, args.junit, args.json = [], None, None
    return _check(args)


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

    catalog = None
    if args.file:
        from .scenario_file import load_scenario
        from .sweep.studies import Study

        if args.name:
            raise ValueError("give a study's name or --file my.toml, one of the two")
        user = load_scenario(args.file)
        catalog = {user.name: user}
        base = Study(user.name, f"Sweep of the scenario of {args.file}.", (user.name,), catalog=catalog)
    elif args.name:
        base = study(args.name)
    else:
        raise ValueError("give a study's name (see `list`) or --file my.toml")
    st = base.with_options(grid=dict(args.grid), samples=dict(args.sample), n_samples=args.samples,
                                       seed=args.seed)
    out = Path(args.out or Path("out") / "sweep" / st.name)
    started = time.perf_counter()
    report = run_sweep(st, out, stop_time=args.stop_time, step=args.step, overrides=dict(args.set),
                       ordering=args.ordering or "gauss-seidel", workers=args.workers, scheduler=args.scheduler,
                       progress=False if args.no_progress else None, plot=not args.no_plot,
                       record=tuple(args.record) if args.record else None, output_interval=args.output_interval)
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


def signals(text: str) -> list[str]:
    """``a.x,b.y`` as a list of signal names, for argparse."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if "." not in n]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"'{text}' is not a comma-separated list of component.variable names")
    return names


def _run_options(p: argparse.ArgumentParser, what: str | None = "scenario name, see `list`") -> None:
    if what is not None:
        p.add_argument("name", nargs="?", help=what)
        p.add_argument("--file", type=Path, help="a scenario of your own: a .toml file or a .py script")
    p.add_argument("--stop-time", type=positive,
                   help="shorter or longer run [s]; the switch instant and phases scale with it")
    p.add_argument("--step", type=positive, help="communication step [s] (default: the scenario's, 1e-3)")
    p.add_argument("--set", action="append", default=[], type=assignment, metavar="COMP.PARAM=VALUE",
                   help="override a parameter, e.g. --set plant.delta=0.03 (repeatable)")


def _ordering_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ordering", choices=("gauss-seidel", "jacobi"),
                   help="the master's evaluation order (default gauss-seidel)")


def _settings_options(p: argparse.ArgumentParser) -> None:
    """The options ``run``, ``check`` and ``bars`` share (:class:`~scenarios.run.RunSettings`)."""
    _ordering_option(p)
    p.add_argument("--engine", choices=("master", "libcosim"), default="master",
                   help="the project's master (default) or libcosim (its Jacobi fixed-step algorithm; needs "
                        "the [interop] extra)")
    p.add_argument("--delay", action="append", default=[], type=delay, metavar="COMP.INPUT=N",
                   help="N extra steps of transport delay on the connection into this input, e.g. "
                        "plant.u_a=2 (repeatable; a rig's computation delay; the master's)")
    p.add_argument("--variant", action="append", metavar="LABEL",
                   help="run only this variant (repeatable; default: all)")
    p.add_argument("--record", type=signals, metavar="A,B,...",
                   help="the signals written to the files (default: the scenario's); the metrics do not change")
    p.add_argument("--output-interval", type=positive, metavar="DT",
                   help="time between written rows [s], a whole multiple of the step (default: every step)")
    p.add_argument("--format", choices=("csv", "parquet", "both"), default="csv",
                   help="file of the rows, streamed as the run goes (default csv)")
    p.add_argument("--no-plot", action="store_true", help="skip the figure")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: on a terminal)")


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    parser = argparse.ArgumentParser(prog="python -m scenarios", description="Drive FMUs: scenarios and build.")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="list the scenarios").set_defaults(func=_list)
    for add in (_add_run, _add_check, _add_build, _add_docs, _add_libcosim, _add_bars, _add_crosscheck, _add_sweep):
        add(sub)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, MasterError, RuntimeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: the master stops between two steps and frees the FMUs
        print("interrupted", file=sys.stderr)
        return 130


def _add_run(sub: argparse._SubParsersAction) -> None:
    """``run``: one scenario."""
    p_run = sub.add_parser("run", help="run a scenario (builds missing FMUs first)")
    _run_options(p_run)
    _settings_options(p_run)
    p_run.add_argument("--out", type=Path, help="output folder (default out/NAME, with a suffix for other settings)")
    p_run.set_defaults(func=_run)


def _add_check(sub: argparse._SubParsersAction) -> None:
    """``check``: scenarios judged against their criteria."""
    p_check = sub.add_parser("check", help="run scenarios and judge them against their criteria; exit 1 if one "
                             "fails")
    p_check.add_argument("names", nargs="*", help="scenario names (default: every scenario of `list`)")
    p_check.add_argument("--file", action="append", default=[], type=Path,
                         help="a scenario of your own, .toml or .py (repeatable)")
    _run_options(p_check, None)
    _settings_options(p_check)
    p_check.add_argument("--expect", action="append", default=[], metavar="CRITERION",
                         help="an extra criterion, e.g. 'ABC.rms_settled<0.05' (repeatable; the metrics are the "
                              "table's columns)")
    p_check.add_argument("--junit", type=Path, metavar="FILE", help="write the verdicts as JUnit XML")
    p_check.add_argument("--json", type=Path, metavar="FILE", help="write the verdicts as a JSON summary")
    p_check.add_argument("--out", type=Path, help="folder of the scenarios' folders (default out/)")
    p_check.set_defaults(func=_check)


def _add_build(sub: argparse._SubParsersAction) -> None:
    """``build``: the FMUs."""
    p_build = sub.add_parser("build", help="build every FMU into fmus/")
    p_build.add_argument("names", nargs="*", help="model identifiers to build (default: all)")
    p_build.add_argument("--out", type=Path, default=FMU_DIR, help="where the FMUs go (default: fmus/)")
    p_build.add_argument("--self-contained", action="store_true",
                         help="also write each FMU with its own CPython inside, for hosts with no Python, into "
                              "OUT/self-contained/")
    p_build.set_defaults(func=_build)


def _add_docs(sub: argparse._SubParsersAction) -> None:
    """``docs``: the variable tables of the readmes."""
    p_docs = sub.add_parser("docs", help="rewrite the variable tables of the FMUs' readmes from the FMU classes")
    p_docs.add_argument("--check", action="store_true", help="only report the readmes that are out of date (exit 1)")
    p_docs.set_defaults(func=_docs)


def _add_libcosim(sub: argparse._SubParsersAction) -> None:
    """``libcosim``: a scenario's SSP in libcosim."""
    p_lc = sub.add_parser("libcosim", help="run a scenario's SSP in libcosim and write the signals as CSV "
                          "(needs the [interop] extra)")
    _run_options(p_lc)
    p_lc.add_argument("--record", type=signals, metavar="A,B,...",
                      help="comma-separated signals (default: the Real and Integer ones)")
    p_lc.add_argument("--out", type=Path, required=True, help="CSV file to write")
    p_lc.add_argument("--variant", metavar="LABEL", help="the variant to run (default: the first)")
    p_lc.set_defaults(func=_libcosim)


def _add_bars(sub: argparse._SubParsersAction) -> None:
    """``bars``: the rig's bars."""
    p_bars = sub.add_parser("bars", help="the rig's bars: `check rig` on the variants they read; exit 1 if one fails")
    _run_options(p_bars, None)
    _settings_options(p_bars)
    p_bars.add_argument("--out", type=Path, help="folder of the scenario's folder (default out/)")
    p_bars.set_defaults(func=_bars)


def _add_crosscheck(sub: argparse._SubParsersAction) -> None:
    """``crosscheck``: the FMI cross-check layout."""
    p_xc = sub.add_parser("crosscheck", help="export the FMUs in the FMI cross-check layout and check them")
    p_xc.add_argument("--out", type=Path, required=True, help="folder of the cross-check tree")
    p_xc.add_argument("--no-check", action="store_true", help="only export, do not run FMPy's cross-check")
    p_xc.set_defaults(func=_crosscheck)


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    """``sweep``: a robustness study on Dask."""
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
    p_sw.add_argument("--record", type=signals, metavar="A,B,...",
                      help="write each run's signals (default with --output-interval: the scenario's) to "
                           "signals/RUN_ID.csv in the sweep's folder")
    p_sw.add_argument("--output-interval", type=positive, metavar="DT",
                      help="time between the written rows [s], a whole multiple of the step")
    p_sw.add_argument("--no-plot", action="store_true", help="skip the figure")
    p_sw.add_argument("--no-progress", action="store_true", help="no progress bar (default: on a terminal)")
    p_sw.set_defaults(func=_sweep)
