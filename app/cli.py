"""The `biped-cosim` command line (see docs/cosim.md and /work/shared/INTERFACE.md).

    biped-cosim run CONFIG --out DIR [--stop-time S] [--set INSTANCE.PARAM=VALUE]...
                    [--engine native|libcosim] [--quiet] [--no-plots] [--fail-on-fall]
    biped-cosim check CONFIG [--set ...] [--stop-time S]   validate a config, run nothing
    biped-cosim plot DIR [--quiet]                         redraw DIR/plots from DIR/results.csv
    biped-cosim validate --json FILE                       cross-validation (validation/report.py)
    biped-cosim fmus build --out DIR [--component NAME]... build FMI 2.0 FMUs (docs/fmus.md)
    biped-cosim fmus build --ssp FILE CONFIG [--set ...]  the system as an SSP 1.0 archive
    biped-cosim analyze poincare --config C --walks N --json FILE [--set I.P=V] [--jobs J]
    biped-cosim analyze lyapunov --run DIR [--json FILE]
    biped-cosim replay DIR [--html FILE]
    biped-cosim bench --json FILE [--quick] [--only NAME...] benchmark suite (docs/benchmarks.md)
    biped-cosim campaign --out DIR [--family F]... [--count N] [--quick] [--jobs N]
    biped-cosim --version                                  the installed version
    python -m biped_cosim ...                              the same command line

CONFIG is a TOML config or an SSP 1.0 archive (.ssp, e.g. written by `fmus build --ssp`).
Exit status: 0 completed or stopped by a stop condition (also after a fall, and when a plot
failed), 1 the run failed (an error inside a component, or results.csv could not be written:
results.csv and summary.json are still written), 2 a usage or config error (every config problem
is printed; also an output directory without room for the run's record), 3 the robot fell
(summary.json's "fell" is true) and `run --fail-on-fall` was given, 130 interrupted by Ctrl-C
(results so far are written). SIGTERM and SIGHUP end a run as Ctrl-C does (status
"interrupted", every completed row and summary.json written, exit 130); one inherited as
ignored (nohup) stays ignored; a signal before a run starts is one line and exit 130, one after
its record is written changes nothing (`main`). A second run into a directory a run is using is
refused (exit 2).
plot, replay and analyze lyapunov say when a run directory holds a partial run.
Errors print one readable message; set BIPED_COSIM_DEBUG=1 to see the traceback as well.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys
import traceback
from pathlib import Path

from biped_cosim.cosim.interrupts import InterruptGuard, signal_label

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_FELL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class CliError(Exception):
    """A problem to report in one line, with the exit status to use."""

    def __init__(self, message: str, status: int = EXIT_USAGE):
        super().__init__(message)
        self.status = status


def build_parser() -> argparse.ArgumentParser:
    from biped_cosim import __version__
    parser = argparse.ArgumentParser(
        prog="biped-cosim",
        description="Co-simulation of a 5-link biped under NMPC (Heydari & Farrokhi reproduction).")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}",
                        help="print the installed version (the package metadata's) and exit")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def add_system_options(sub):
        sub.add_argument("config", metavar="CONFIG",
                         help="the system: a TOML config, or an SSP 1.0 archive (.ssp, e.g. "
                              "written by `fmus build --ssp`)")
        sub.add_argument("--stop-time", type=float, metavar="S",
                         help="simulated stop time in s (replaces the config's stop_time)")
        sub.add_argument("--set", dest="overrides", action="append", default=[],
                         metavar="INSTANCE.PARAM=VALUE",
                         help="override a parameter (VALUE read as a TOML literal when it is one, "
                              "else as a string; vector elements as name[i]); repeatable")

    run = commands.add_parser(
        "run", help="run a co-simulation system",
        description="Run a co-simulation system (CONFIG: a TOML config or an .ssp archive); "
                    "writes DIR/results.csv, DIR/run.json, DIR/summary.json and DIR/plots/. "
                    "Exit status: 0 completed or stopped (also after a fall, unless "
                    "--fail-on-fall), 1 the run failed, 2 a usage or config error, 3 the robot "
                    "fell and --fail-on-fall was given, 130 interrupted.")
    add_system_options(run)
    run.add_argument("--out", required=True, metavar="DIR", help="output directory")
    run.add_argument("--engine", choices=("native", "libcosim"), default="native",
                     help="native: the project's own master (default); libcosim: the same "
                          "system as FMUs under libcosim (Jacobi stepping, docs/fmus.md)")
    run.add_argument("--quiet", action="store_true", help="no progress bar and no warnings")
    run.add_argument("--no-plots", action="store_true", help="do not draw DIR/plots/")
    run.add_argument("--fail-on-fall", action="store_true",
                     help=f"exit with status {EXIT_FELL} when the robot fell (summary.json's "
                          f'"fell" is true); without it a run that ends in a fall exits 0')

    check = commands.add_parser("check", help="validate a system config without running it")
    add_system_options(check)

    plot = commands.add_parser("plot", help="redraw DIR/plots/ from DIR/results.csv")
    plot.add_argument("dir", metavar="DIR")
    plot.add_argument("--quiet", action="store_true",
                      help="no progress (by default a line per file on stderr)")

    validate = commands.add_parser("validate", help="cross-validate the model against Drake")
    validate.add_argument("--json", required=True, metavar="FILE", help="report file to write")

    fmus = commands.add_parser("fmus", help="FMU tools")
    fmu_commands = fmus.add_subparsers(dest="fmus_command", metavar="ACTION", required=True)
    build = fmu_commands.add_parser(
        "build", help="build the components' FMI 2.0 FMUs",
        description="Build FMI 2.0 co-simulation FMUs of project components (linux64, CPython "
                    "3.12: the project's own FMI binary, fmus/native/fmi2_python.c) and check "
                    "each with fmpy validate. Each FMU carries a copy of the project code it "
                    "needs under resources/ and runs it in the Python that loads it, which needs "
                    "only the packages of the FMU's resources/requirements.txt, not this project "
                    "(docs/fmus.md).")
    build.add_argument("--out", metavar="DIR", help="where to build the FMUs")
    build.add_argument("--ssp", metavar="FILE", help="instead: write CONFIG as an SSP 1.0 archive "
                       "(SystemStructure.ssd and its FMUs, parameter bindings for every --set)")
    build.add_argument("config", nargs="?", metavar="CONFIG", help="the system config (with --ssp)")
    build.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="INSTANCE.PARAM=VALUE", help="with --ssp: a parameter to bind")
    build.add_argument("--component", dest="components", action="append", default=[],
                       metavar="NAME",
                       help="a component to build: Plant, Controller, Identifier, "
                            "ReferenceWalker, Oscillator, PDController, Counter, Relay, or any "
                            "\"module:Class\"; repeatable "
                            "(default: all of those names)")

    replay = commands.add_parser(
        "replay", help="a Meshcat (3-D, in a browser) replay of a biped run: DIR/replay.html")
    replay.add_argument("run", metavar="DIR", help="a run directory of `biped-cosim run`")
    replay.add_argument("--html", metavar="FILE",
                        help="where to write it (default DIR/replay.html)")

    _add_analysis_commands(commands)
    return parser


def _add_analysis_commands(commands) -> None:
    """`analyze poincare`, `analyze lyapunov` and `bench`."""
    analyze = commands.add_parser("analyze", help="analyses of walks")
    analyses = analyze.add_subparsers(dest="analysis", metavar="ANALYSIS", required=True)
    poincare = analyses.add_parser("poincare", help="Poincare-map analysis")
    poincare.add_argument("--config", required=True, metavar="CONFIG")
    poincare.add_argument("--walks", type=int, required=True, metavar="N")
    poincare.add_argument("--json", required=True, metavar="FILE")
    poincare.add_argument("--set", dest="overrides", action="append", default=[],
                          metavar="INSTANCE.PARAM=VALUE", help="override a parameter (repeatable)")
    poincare.add_argument("--jobs", type=int, default=1, help="walks run in this many processes")
    poincare.add_argument("--scheduler", metavar="ADDRESS",
                          help='run the walks on a Dask cluster: its scheduler address '
                               '("tcp://host:8786"), or "local" for a local cluster of --jobs '
                               'workers')
    poincare.add_argument("--delta", type=float, default=0.05,
                          help="central-difference step of the Jacobian (rad, rad/s; paper 0.05)")
    poincare.add_argument("--walk-time", type=float, default=8.0, metavar="S",
                          help="simulated time of each walk (s)")
    poincare.add_argument("--seed", type=int, default=0)
    poincare.add_argument("--section", choices=("pre_impact", "after_lift_off"),
                          default="pre_impact",
                          help="the state just before each touchdown (the paper's, default), or "
                               "the communication point 0.15 s after each lift-off")
    poincare.add_argument("--deltas", default="0.05,0.02,0.01,0.005,0.002", metavar="D1,D2,...",
                          help="pre_impact: the central-difference steps of the sweep at the "
                               "fixed point found by Newton (rad, rad/s)")
    poincare.add_argument("--maps", default="1,2", metavar="STEPS",
                          help="pre_impact: the maps analysed: 1 (a step), 2 (a stride), or both")
    poincare.add_argument("--skip-steps", type=int, default=3, metavar="N",
                          help="the section points of the first N touchdowns are transients")
    poincare.add_argument("--plot", metavar="PNG",
                          help="also draw the eigenvalues and the unit circle (and the paper's)")
    lyapunov = analyses.add_parser("lyapunov", help="the Delta V <= 0 claim (Theorem 1) on a run")
    lyapunov.add_argument("--run", required=True, metavar="DIR",
                          help="a run directory written by `biped-cosim run` (its results.csv)")
    lyapunov.add_argument("--json", metavar="FILE", help="also write the figures here")

    bench = commands.add_parser(
        "bench", help="the benchmark suite",
        description="Run the speed benchmarks (model, plant, master, fmu, nmpc; "
                    "docs/benchmarks.md) and write FILE after each: medians, p95, min/max and "
                    "ratios of variants measured side by side. Progress on stderr.")
    bench.add_argument("--json", required=True, metavar="FILE", help="report file to write")
    bench.add_argument("--quick", action="store_true",
                       help="fewer repeats and shorter runs (well under a minute in all; a "
                            "full run takes a minute or two)")
    bench.add_argument("--only", nargs="+", action="extend", metavar="NAME",
                       help="run only these benchmarks (model, plant, master, fmu, nmpc); "
                            "repeatable")
    from biped_cosim.app import campaign
    campaign.add_arguments(commands.add_parser(
        "campaign", help="seeded scenario families in parallel: strict success rates, fall "
                         "reasons (app/campaign.py)"))


def _load(args):
    from biped_cosim.cosim.checking import load_system
    from biped_cosim.cosim.config import parse_override
    try:
        overrides = [parse_override(text) for text in args.overrides]
    except ValueError as error:
        raise CliError(str(error)) from None
    return load_system(Path(args.config), overrides, args.stop_time)


def _print_warnings(system) -> None:
    for warning in system.warnings:
        print(f"biped-cosim: {warning}", file=sys.stderr)


def _plot_run_after_the_run(directory, *, drawn=None, progress=None):
    """biped_cosim.app.plots.plot_run, imported when called: the plots' imports (matplotlib,
    about 0.4 s of CPU) are not before the run's first step."""
    from biped_cosim.app.plots import plot_run
    return plot_run(directory, drawn=drawn, progress=progress)


def command_run(args) -> int:
    from biped_cosim.cosim.rundir import RunDirectoryError, check_output_path
    from biped_cosim.cosim.run import RunInterrupted, describe_end, run_system
    # matplotlib is imported only for a run that plots, and only once its simulation has ended
    plot_run = None if args.no_plots else _plot_run_after_the_run
    try:
        check_output_path(args.out)
    except RunDirectoryError as error:
        raise CliError(f"run: {error}") from None
    system = _load(args)
    if not args.quiet:
        _print_warnings(system)
    interrupts = getattr(args, "interrupts", None)
    if interrupts is not None:
        interrupts.raise_if_signalled()  # one that a library swallowed while loading
    try:
        result = run_system(system, args.out, engine=args.engine,
                            progress=False if args.quiet else None,
                            plots=plot_run, interrupts=interrupts)
    except RunDirectoryError as error:
        raise CliError(f"run: {error}") from None
    except RunInterrupted as interrupted:
        print(describe_end(interrupted.result), file=sys.stderr)
        return EXIT_INTERRUPTED
    # from here on the run's record is final (the guard settled): a signal changes nothing
    if not args.quiet:  # warnings of the engine itself (libcosim: Gauss-Seidel run as Jacobi...)
        known = {str(w) for w in system.warnings}
        for warning in result.summary.get("warnings", []):
            if warning not in known:
                print(f"biped-cosim: warning: {warning}", file=sys.stderr)
    print(describe_end(result), file=sys.stderr if result.status == "error" else sys.stdout)
    if result.summary.get("record_note"):
        print(f"biped-cosim: warning: {result.summary['record_note']}", file=sys.stderr)
    plots = result.summary.get("plots")
    if plots and "error" in plots:
        print(f"biped-cosim: plots failed: {plots['error']}", file=sys.stderr)
    elif plots:
        print(f"plots: {len(plots['files'])} files in {Path(args.out) / 'plots'}")
    if result.status == "error":
        return EXIT_FAILED
    if args.fail_on_fall and result.summary.get("fell") is True:
        return EXIT_FELL
    return EXIT_OK


def command_check(args) -> int:
    system = _load(args)
    _print_warnings(system)
    print(f"{args.config}: valid ({len(system.instances)} instances, {len(system.links)} scalar "
          f"connections, {system.n_steps} steps of {system.step_ticks / 1e9:g} s, "
          f"{system.algorithm})")
    return EXIT_OK


def _tell_run_state(directory: Path) -> None:
    """Say on stderr when a run directory holds a partial run (killed, still going, ended early)."""
    from biped_cosim.cosim.rundir import run_state
    state = run_state(directory)
    if state.message:
        print(f"biped-cosim: note: {state.message}", file=sys.stderr)


def _tell_notes(notes: list) -> None:
    for note in notes:
        print(f"biped-cosim: note: {note}", file=sys.stderr)


def command_plot(args) -> int:
    from biped_cosim.cosim.progress import ProgressBar
    from biped_cosim.cosim.results import ResultsError
    directory = Path(args.dir)
    if not (directory / "results.csv").is_file():
        raise CliError(f"{directory}: no results.csv to plot (run `biped-cosim run CONFIG --out "
                       f"{directory}` first)")
    _tell_run_state(directory)
    from biped_cosim.app.plots import plot_run
    notes: list[str] = []
    # the progress: a line redrawn on a terminal, else a line per file; none with --quiet
    bar = ProgressBar(0.0, 0.0, 0, enabled=False if args.quiet else None, lines=not args.quiet)
    try:
        files = plot_run(directory, notes=notes, progress=bar.activity)
    except ResultsError as error:
        raise CliError(f"plot: {error}") from None
    finally:
        bar.close()
    _tell_notes(notes)
    print(f"plots: {len(files)} files in {directory / 'plots'}")
    return EXIT_OK


def _check_writable_file(path: str, option: str) -> None:
    """A usage error naming `path` when a file cannot be written there (checked before the work)."""
    target = Path(path)
    if not path or target.is_dir():
        raise CliError(f"{option} {path!r}: needs a file name, not a directory")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise CliError(f"{option} {path}: the directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK) or (target.exists()
                                                    and not os.access(target, os.W_OK)):
        raise CliError(f"{option} {path}: not writable")


def command_validate(args) -> int:
    _check_writable_file(args.json, "--json")
    try:
        report = importlib.import_module("biped_cosim.validation.report")
    except ModuleNotFoundError as error:
        if error.name in ("validation", "biped_cosim.validation.report"):
            raise CliError("validate: the cross-validation (module biped_cosim.validation.report) "
                           "is not "
                           "available in this checkout yet") from None
        raise
    main = getattr(report, "main", None)
    if main is None:
        raise CliError("validate: biped_cosim.validation.report has no main(argv)")
    try:
        status = main(["--json", args.json])
    except SystemExit as exit_:
        status = exit_.code
    if status is None:
        return EXIT_OK
    return status if isinstance(status, int) else EXIT_FAILED


def command_replay(args) -> int:
    from biped_cosim.app.replay import ReplayError, write_replay
    _tell_run_state(Path(args.run))
    notes: list[str] = []
    try:
        path = write_replay(args.run, args.html, notes=notes)
    except ReplayError as error:
        raise CliError(f"replay: {error}") from None
    _tell_notes(notes)
    print(f"replay written to {path} (open it in a browser)")
    return EXIT_OK


def command_analyze(args) -> int:
    """`analyze poincare` (analysis/poincare.py) or `analyze lyapunov` (analysis/lyapunov.py)."""
    if args.analysis == "lyapunov":
        from biped_cosim.analysis.lyapunov import LyapunovError, format_report, lyapunov_report
        if args.json:
            _check_writable_file(args.json, "--json")
        _tell_run_state(Path(args.run))
        notes: list[str] = []
        try:
            report = lyapunov_report(args.run, notes)
        except LyapunovError as error:
            raise CliError(f"analyze lyapunov: {error}") from None
        _tell_notes(notes)
        if args.json:
            from biped_cosim.analysis.poincare import write_json
            write_json(report, args.json)
        print(format_report(report))
        return EXIT_OK
    from biped_cosim.analysis.poincare import (AnalysisError, PoincareSettings, parse_numbers,
                                               print_progress, run_poincare, write_json)
    from biped_cosim.cosim.issues import ConfigError

    if args.jobs < 1:
        raise CliError(f"analyze poincare: --jobs needs at least 1 process, got {args.jobs}")
    if args.walks < 1:
        raise CliError(f"analyze poincare: --walks needs at least 1 walk, got {args.walks}")
    _check_writable_file(args.json, "--json")
    try:
        deltas, maps = parse_numbers(args.deltas, "--deltas"), parse_numbers(args.maps, "--maps")
        settings = PoincareSettings(walks=args.walks, delta=args.delta, walk_time_s=args.walk_time,
                                    seed=args.seed, section=args.section, deltas=deltas,
                                    maps=tuple(int(m) if m.is_integer() else m for m in maps),
                                    skip_steps=args.skip_steps)
        result = run_poincare(args.config, args.walks, args.overrides, settings, jobs=args.jobs,
                              progress=print_progress, scheduler=args.scheduler)
    except (AnalysisError, ConfigError) as error:
        raise CliError(f"analyze poincare: {error}") from None
    write_json(result, args.json)
    if args.plot:
        from biped_cosim.analysis.poincare_plot import plot_eigenvalues
        plot_eigenvalues(result, args.plot)
    for warning in result.get("warnings", []):
        print(f"analyze poincare: warning: {warning}", file=sys.stderr)
    if result.get("max_abs_eigenvalue") is None:
        print(f"analyze poincare: {result.get('error')}; details in {args.json}", file=sys.stderr)
        return EXIT_FAILED
    print(f"fixed point from {result['section_points']} section points of {args.walks} walks "
          f"({result['walks_fallen']} fell); max |eigenvalue| = {result['max_abs_eigenvalue']:.4f} "
          f"({'stable' if result['stable'] else 'NOT stable'}); written to {args.json}")
    return EXIT_OK


def command_fmus(args) -> int:
    """`fmus build`: build every requested FMU (one failing does not stop the others), validate."""
    from biped_cosim.fmus.build import FmuBuildError, build_fmus, project_components, resolve_spec
    if args.ssp or args.config:
        return command_fmus_ssp(args)
    if not args.out:
        raise CliError("fmus build: give --out DIR (FMUs) or --ssp FILE CONFIG (an SSP archive)")
    names = args.components or list(project_components())
    try:
        for name in names:
            resolve_spec(name)
    except FmuBuildError as error:
        raise CliError(f"fmus build: {error}") from None
    built, failed = build_fmus(args.out, names)
    from fmpy.validation import validate_fmu
    invalid = 0
    for name, path in built.items():
        problems = validate_fmu(str(path))
        if problems:
            invalid += 1
            print(f"{name}: built {path} but fmpy validate found {len(problems)} problem(s):",
                  file=sys.stderr)
            for problem in problems:
                print(f"  - {problem}", file=sys.stderr)
        else:
            print(f"{name}: {path} (valid)")
    for name, reason in failed.items():
        print(f"biped-cosim: fmus build: {name} failed: {reason}", file=sys.stderr)
    return EXIT_FAILED if failed or invalid else EXIT_OK


def command_fmus_ssp(args) -> int:
    """`fmus build --ssp FILE CONFIG [--set ...]`: the system as an SSP 1.0 archive."""
    from biped_cosim.cosim import load_system
    from biped_cosim.fmus.ssp import SspError, export_ssp
    if not (args.ssp and args.config):
        raise CliError("fmus build: --ssp FILE needs a CONFIG (and CONFIG needs --ssp)")
    try:
        path = export_ssp(load_system(args.config, args.overrides), args.ssp)
    except SspError as error:
        raise CliError(f"fmus build --ssp: {error}") from None
    print(f"{args.config}: {path} (SSP 1.0)")
    return EXIT_OK


def load_benchmark_suite():
    """biped_cosim.benchmarks.suite: the checkout's benchmarks/ (pyproject.toml's package-dir)."""
    directory = Path(__file__).resolve().parents[1] / "benchmarks"
    if not (directory / "suite.py").is_file():
        raise CliError(f"bench: the benchmark suite ({directory / 'suite.py'}) is only in a source "
                       "checkout")
    return importlib.import_module("biped_cosim.benchmarks.suite")


def command_bench(args) -> int:
    """`bench`: every benchmark's result is in the JSON, also when another fails (exit 1 then)."""
    suite = load_benchmark_suite()
    try:
        suite.select(args.only)
    except ValueError as error:
        raise CliError(f"bench: {error}") from None
    document = suite.run_suite(args.json, quick=args.quick, only=args.only)
    failed = [name for name, entry in document["benchmarks"].items() if entry["status"] == "error"]
    print(f"bench: wrote {args.json} ({len(document['benchmarks'])} benchmarks"
          + (f"; failed: {', '.join(failed)})" if failed else ")"))
    return EXIT_FAILED if failed else EXIT_OK


def command_campaign(args) -> int:
    from biped_cosim.app.campaign import main
    return main(args)


COMMANDS = {
    "run": command_run,
    "check": command_check,
    "plot": command_plot,
    "validate": command_validate,
    "fmus": command_fmus,
    "analyze": command_analyze,
    "replay": command_replay,
    "bench": command_bench,
    "campaign": command_campaign,
}


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit status (see the module docstring).

    One InterruptGuard (biped_cosim.cosim.interrupts) handles SIGINT, SIGTERM and SIGHUP from
    the first line on, but a signal the process inherited as ignored (`nohup`, a script's
    background job): the first signal interrupts the command, whatever exception it became on
    its way (an import cut short inside a library surfaces as an ImportError), exit 130 with one
    line, or with the run's interrupted record where a run had claimed its directory; later
    signals, and any once a run's record is final, are only remembered. As the program (argv
    None: the console script, `python -m biped_cosim`) the signals are ignored from its return
    to the process's exit, so that a signal while the interpreter shuts down changes nothing;
    called with argv (tests, scripts), the previous handlers are back when it returns. (A
    signal before this function runs, in the interpreter's start and the imports of this
    module, about 0.15 s, acts as Python's default: a traceback or the signal's death.)
    As the program, `run` and `plot` then end the process at once (_exit_without_teardown).
    """
    guard = InterruptGuard().install()
    command: list[str] = []
    try:
        status = _main(argv, guard, command)
    finally:
        guard.settle()
        if argv is None:
            guard.ignore_until_exit()
        else:
            guard.uninstall()
    if argv is None and command and command[0] in ("run", "plot"):
        _exit_without_teardown(status)
    return status


def _exit_without_teardown(status: int) -> None:
    """End the program with `status` as Python's exit would, without its teardown of every
    module and object (for a biped run the NMPC's CasADi graphs: 0.1-0.3 s after the record is
    final): the atexit handlers run and the standard streams are flushed first. Returns (the
    ordinary exit follows) when another Python thread still runs or a tracer or profiler
    (coverage, cProfile) is on: those finish in Python's own exit."""
    import atexit
    import threading
    monitored = any(sys.monitoring.get_tool(tool) for tool in range(6))
    if threading.active_count() > 1 or sys.gettrace() or sys.getprofile() or monitored:
        return
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: what it would have got is lost anyway
            pass
    os._exit(status)


def _main(argv: list[str] | None, guard: InterruptGuard, command: list[str]) -> int:
    """Parse, run the command, turn what went wrong into one line and an exit status; the
    command's name is appended to `command`."""
    try:
        args = build_parser().parse_args(argv)
        command.append(args.command)
        args.interrupts = guard  # command_run gives it to run_system
        return COMMANDS[args.command](args)
    except KeyboardInterrupt as interrupt:
        guard.note(interrupt)
        return _interrupted(guard)
    except Exception as error:  # noqa: BLE001 - one readable line, no traceback
        if guard.signalled:  # whatever a signal turned into on its way (an ImportError...)
            guard.note()
            return _interrupted(guard)
        return _report(error)


def _interrupted(guard: InterruptGuard) -> int:
    print(f"biped-cosim: interrupted ({signal_label(guard.signal_name)})", file=sys.stderr)
    return EXIT_INTERRUPTED


def _report(error: Exception) -> int:
    """Print a failure in one line (the traceback too with BIPED_COSIM_DEBUG); its status."""
    from biped_cosim.cosim.issues import ConfigError
    from biped_cosim.cosim.run import EngineNotAvailableError
    if isinstance(error, ConfigError):
        print(error, file=sys.stderr)
        return EXIT_USAGE
    if isinstance(error, (CliError, EngineNotAvailableError)):
        print(f"biped-cosim: error: {error}", file=sys.stderr)
        return getattr(error, "status", EXIT_USAGE)
    if os.environ.get("BIPED_COSIM_DEBUG"):
        traceback.print_exception(error)
    print(f"biped-cosim: error: {type(error).__name__}: {error}", file=sys.stderr)
    return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
