"""Start-up to the first macro step, and the time to draw a run's plots, as whole processes.

    .venv/bin/python benchmarks/startup.py [--config configs/everyday_stairs.toml] [--repeats 7]
        [--plot-dir DIR | --plot-stop-time 30] [--plot-processes auto 1 2] [--skip-plots]
        [--run-plots] [--json FILE]    # about 3 min with the defaults (the run to plot included)

start-up: `biped-cosim run CONFIG --out TMP --no-plots --quiet --stop-time H` (H: the config's
macro step, so the run is one macro step; with --run-plots without --no-plots: the process
then draws the plots of its one step too), started as a new process `--repeats` times. Each
process is the command line's own `main` behind a few lines (PROBE) that note time.monotonic()
(one clock for every process of the machine) when the components have been initialised and when
the first macro step has ended; from the moment this script starts the process, the figures are
`components_started_s`, `first_step_s` (the start-up to the first step) and `process_s` (the
whole process, to its exit); the CPU time (user + system) the process had used at its first
step's end, `cpu_to_first_step_s`, and in all, `cpu_s` (on a loaded machine the wall times grow
with the other jobs' share of the CPUs, the CPU times much less); and that CPU time by part of
the start-up (PARTS: the interpreter and imports, the config, each component's initialisation,
inside the NMPC's its OCPs, solvers and compiled functions, the first step, the exit). The
first repeat is a warm-up (not counted): it fills the NMPC's compiled-function cache and the OS's
file cache when they are cold, so the figures are of warm caches.

plots: `biped-cosim plot DIR` as a whole process, wall and CPU (user + system of the
process and of the second process it may start for walk.gif), for each `--plot-processes`
variant (BIPED_COSIM_PLOT_PROCESSES: "auto" is plot_run's own choice, 1 one process, 2 walk.gif
in a second one), the variants interleaved repeat by repeat so that a change in the machine's
load touches them alike. DIR: --plot-dir, else a run of CONFIG to --plot-stop-time (30 s: the
README demo) made first, without plots. The figures are drawn into a temporary copy of DIR's
results.csv and run.json (DIR's own plots are left alone).

Prints each figure's median with its min..max; the machine's load average before and after
(other jobs on the machine slow every figure: compare figures of one run). --json writes the
samples too. Nothing here is a test: no figure is checked against a threshold.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMO_CONFIG = ROOT / "configs" / "everyday_stairs.toml"

#: the console script (the command line's main() of sys.argv), noting when the components are
#: initialised and when the first step ends, and the CPU time of the parts of the start-up (PARTS;
#: written at exit, by an atexit function). The components' modules are imported here, before
#: main(), so that their methods can be timed: their import counts in "before_main".
PROBE = """
import atexit, importlib, json, os, sys, time
_marks, _cpu = {}, {}
def _noting(name, method):
    def noted(self, *args, **kwargs):
        result = method(self, *args, **kwargs)
        _marks.setdefault(name, time.monotonic())
        _marks.setdefault(name + "_cpu", time.process_time())
        return result
    return noted
def _timing(module, path, label):
    try:
        owner = importlib.import_module(module)
        *outer, name = path.split(".")
        for part in outer:
            owner = getattr(owner, part)
        function = getattr(owner, name)
    except (ImportError, AttributeError):  # not in this version of the code: not timed
        return
    calls = []
    def timed(*args, **kwargs):
        calls.append(None)
        key = label(len(calls)) if callable(label) else label
        start = time.process_time()
        try:
            return function(*args, **kwargs)
        finally:
            _cpu[key] = _cpu.get(key, 0.0) + time.process_time() - start
    setattr(owner, name, timed)
def _write_marks():
    with open(os.environ["BIPED_STARTUP_MARKS"], "w") as stream:
        json.dump({"marks": _marks, "cpu": _cpu}, stream)
atexit.register(_write_marks)
from biped_cosim.cosim import master as _master
_master.Master.initialize = _noting("components_started", _master.Master.initialize)
_master.Master.step = _noting("first_step", _master.Master.step)
for _module, _path, _label in [
        ("biped_cosim.cosim.checking", "load_system", "load_system"),
        ("biped_cosim.components.plant", "Plant._initialize", "plant_initialize"),
        ("biped_cosim.components.identifier", "Identifier._initialize", "identifier_initialize"),
        ("biped_cosim.components.controller.nmpc", "Controller._initialize",
         "controller_initialize"),
        ("biped_cosim.components.controller.ocp", "PhaseOcp.__init__", "controller_ocps"),
        ("biped_cosim.components.controller.solver", "SqpMethod.__init__",
         lambda n: "controller_solvers" if n <= 2 else "controller_cold_start_solvers"),
        ("biped_cosim.components.controller.solver", "compiled", "controller_jit_functions")]:
    _timing(_module, _path, _label)
_marks["before_main_cpu"] = time.process_time()
from biped_cosim.app.cli import main
sys.argv[0] = "biped-cosim"
sys.exit(main())  # as the console script: main() of sys.argv
"""
#: the CPU parts of the start-up (s), in PROBE's names, with what each is
PARTS = (
    ("before_main", "interpreter, imports (command line, components, CasADi)"),
    ("load_system", "config: read, --set, check"),
    ("plant_initialize", "plant initialise (imports scipy.integrate)"),
    ("identifier_initialize", "identifier initialise"),
    ("controller_initialize", "controller initialise (the NMPC), of which:"),
    ("controller_ocps", "  the two phases' OCPs (symbolic)"),
    ("controller_solvers", "  their two sqpmethod solvers"),
    ("controller_cold_start_solvers", "  two more for cold starts (same functions)"),
    ("controller_jit_functions", "  in those: compiled functions (C, hash, load)"),
    ("first_step", "the first macro step"),
    ("after_first_step", "after it, to the process's exit"),
)


def cli_command() -> list[str]:
    """The console script beside this Python (the README's .venv/bin/biped-cosim), else -m."""
    script = Path(sys.executable).with_name("biped-cosim")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "biped_cosim"]


def macro_step_s(config: Path) -> float:
    from biped_cosim.cosim import load_system
    return load_system(config).step_ticks / 1e9


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed(command: list[str], env: dict | None = None) -> tuple[float, float, float]:
    """(monotonic start, wall s, cpu s) of `command` as a whole process (its output discarded);
    a non-zero exit is an error naming the command."""
    cpu = children_cpu_s()
    start = time.monotonic()
    done = subprocess.run(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, env=env, check=False)
    wall = time.monotonic() - start
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} exited {done.returncode}: "
                           f"{done.stderr.decode(errors='replace')[-2000:]}")
    return start, wall, children_cpu_s() - cpu


def one_step_run(config: Path, out: Path, step_s: float, plots: bool = False) -> dict:
    """One whole-process one-step run through PROBE: its times from the process's start (s)."""
    marks_file = out.with_suffix(".marks.json")
    env = {**os.environ, "BIPED_STARTUP_MARKS": str(marks_file)}
    command = [sys.executable, "-c", PROBE, "run", str(config), "--out", str(out),
               *([] if plots else ["--no-plots"]), "--quiet", "--stop-time", repr(step_s)]
    start, wall, cpu = timed(command, env)
    record = json.loads(marks_file.read_text())
    marks = record["marks"]
    parts = {f"{key}_cpu_s": value for key, value in record["cpu"].items()}
    parts["before_main_cpu_s"] = marks["before_main_cpu"]
    step_cpu = marks["first_step_cpu"]
    parts["first_step_cpu_s"] = step_cpu - marks["components_started_cpu"]
    parts["after_first_step_cpu_s"] = cpu - step_cpu
    return {"components_started_s": marks["components_started"] - start,
            "first_step_s": marks["first_step"] - start, "process_s": wall,
            "cpu_to_first_step_s": step_cpu, "cpu_s": cpu, **parts}


def plot_once(run_dir: Path, work: Path, variant: str) -> dict:
    """`biped-cosim plot` of a fresh copy of run_dir's results as a whole process."""
    target = work / f"plot_{variant}"
    shutil.rmtree(target, ignore_errors=True)
    target.mkdir(parents=True)
    for name in ("results.csv", "run.json"):
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, target / name)
    env = dict(os.environ)
    env.pop("BIPED_COSIM_PLOT_PROCESSES", None)
    if variant != "auto":
        env["BIPED_COSIM_PLOT_PROCESSES"] = variant
    _, wall, cpu = timed([*cli_command(), "plot", str(target)], env)  # its output discarded
    files = sorted(p.name for p in (target / "plots").iterdir())
    return {"wall_s": wall, "cpu_s": cpu, "files": len(files)}


def figures(samples: list[dict], keys) -> dict:
    return {key: {"median": statistics.median(s[key] for s in samples),
                  "min": min(s[key] for s in samples), "max": max(s[key] for s in samples)}
            for key in keys}


def load_average() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=DEMO_CONFIG)
    parser.add_argument("--repeats", type=int, default=7, help="counted repeats of each figure")
    parser.add_argument("--plot-dir", type=Path, metavar="DIR",
                        help="the run whose plots are timed (default: a run of CONFIG made first)")
    parser.add_argument("--plot-stop-time", type=float, default=30.0, metavar="S",
                        help="without --plot-dir: the stop time of the run made first (s)")
    parser.add_argument("--plot-processes", nargs="+", default=["auto", "1"],
                        choices=("auto", "1", "2"), metavar="P",
                        help="the plot variants: auto, 1, 2 (BIPED_COSIM_PLOT_PROCESSES)")
    parser.add_argument("--skip-plots", action="store_true", help="time the start-up only")
    parser.add_argument("--run-plots", action="store_true",
                        help="the one-step runs draw their plots (no --no-plots): the first step "
                             "is then timed as in a run that plots")
    parser.add_argument("--json", type=Path, metavar="FILE")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats needs at least 1")
    config = args.config.resolve()
    step_s = macro_step_s(config)
    command = (f"biped-cosim run {os.path.relpath(config, ROOT)} --out DIR"
               f"{'' if args.run_plots else ' --no-plots'} --quiet --stop-time {step_s:g}")
    report: dict = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                                "load_average_before": load_average()},
                    "startup": {"command": command, "repeats": args.repeats}}
    with tempfile.TemporaryDirectory(prefix="biped_startup_") as work_name:
        work = Path(work_name)
        run_dir = args.plot_dir
        if not args.skip_plots and run_dir is None:
            run_dir = work / "demo"
            print(f"making the run to plot: {config.name}, {args.plot_stop_time:g} s ...",
                  file=sys.stderr)
            timed([*cli_command(), "run", str(config), "--out", str(run_dir), "--no-plots",
                   "--quiet", "--stop-time", repr(args.plot_stop_time)])
        samples: list[dict] = []
        plot_samples: dict[str, list[dict]] = {v: [] for v in args.plot_processes}
        for repeat in range(args.repeats + 1):  # the first: warm-up, not counted
            sample = one_step_run(config, work / f"one_{repeat}", step_s, args.run_plots)
            if repeat:
                samples.append(sample)
            print(f"start-up {repeat or 'warm-up'}: first step at {sample['first_step_s']:.2f} s, "
                  f"process {sample['process_s']:.2f} s", file=sys.stderr)
            if args.skip_plots or not repeat:
                continue
            for variant in args.plot_processes:
                plot = plot_once(run_dir, work, variant)
                plot_samples[variant].append(plot)
                print(f"  plots ({variant}): {plot['wall_s']:.2f} s wall, {plot['cpu_s']:.2f} s "
                      "CPU", file=sys.stderr)
        keys = ["components_started_s", "first_step_s", "process_s", "cpu_to_first_step_s",
                "cpu_s"] + [f"{name}_cpu_s" for name, _ in PARTS]
        report["startup"]["figures"] = figures(
            samples, [key for key in keys if all(key in sample for sample in samples)])
        report["startup"]["samples"] = samples
        if not args.skip_plots:
            rows = len((run_dir / "results.csv").read_text().splitlines()) - 1
            report["plots"] = {"command": "biped-cosim plot DIR", "rows": rows,
                               "variants": {v: {"figures": figures(s, ("wall_s", "cpu_s")),
                                                "files": s[0]["files"], "samples": s}
                                            for v, s in plot_samples.items()}}
    report["machine"]["load_average_after"] = load_average()
    print_report(report)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    return 0


def print_report(report: dict) -> None:
    def line(label, figure):
        return f"  {label:56s} {figure['median']:6.2f}  ({figure['min']:.2f}..{figure['max']:.2f})"

    start = report["startup"]
    print(f"start-up, {start['repeats']} whole processes of: {start['command']}")
    print(f"  {'':56s} {'median s':>8s}  (min..max)")
    for key, label in (("components_started_s", "components initialised"),
                       ("first_step_s", "first macro step ended"),
                       ("process_s", "whole process"),
                       ("cpu_to_first_step_s", "CPU to the first step's end"),
                       ("cpu_s", "CPU of the whole process")):
        print(line(label, start["figures"][key]))
    print("  CPU by part:")
    for name, label in PARTS:
        if f"{name}_cpu_s" in start["figures"]:
            print(line(f"  {label}", start["figures"][f"{name}_cpu_s"]))
    if "plots" in report:
        plots = report["plots"]
        print(f"plots of a run of {plots['rows']} rows: {plots['command']}")
        for variant, entry in plots["variants"].items():
            print(line(f"processes={variant} wall ({entry['files']} files)",
                       entry["figures"]["wall_s"]))
            print(line(f"processes={variant} CPU", entry["figures"]["cpu_s"]))
    machine = report["machine"]
    print(f"load average before {machine['load_average_before']}, after "
          f"{machine['load_average_after']}; {machine['cpus']} CPUs, Python {machine['python']}")


if __name__ == "__main__":
    raise SystemExit(main())
