"""Running a system from code: `run_system(config, out_dir, ...) -> RunResult`.

A run validates the config (ConfigError lists every problem; nothing is instantiated then),
claims its output directory (a lock: a second run into it is refused, `biped_cosim.cosim.rundir`),
reserves the disk space of its final record (`results.RecordReserve`: a disk that fills up during
the run cannot take it), writes DIR/run.json (the resolved system, `"status": "running"`), streams
DIR/results.csv, and always writes DIR/summary.json at the end: after completing, after a stop
condition, after an exception inside a component or a failed write of results.csv (status
"error", with the instance or the file) and after SIGINT, SIGTERM or SIGHUP (status
"interrupted"; `RunInterrupted`, a KeyboardInterrupt carrying the result, is raised again so a
script still stops); run.json then gets the final status. Components are terminated in every
case.

One run loop (`_loop`) drives either engine: `NativeEngine` (the project's Master) or
`biped_cosim.cosim.libcosim_engine.LibcosimEngine`; both offer start(), step(), `view` (tick,
steps_taken, outputs, components' inputs: what the recorder reads), summaries(), close(),
failure(exception) and location(). summary.json's sim_time_s is the time of the last row written.
"""

from __future__ import annotations

import inspect
import os
import platform
import time
import traceback
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from biped_cosim.interface.component import activity_listener
from biped_cosim.cosim.checking import System, load_system
from biped_cosim.cosim.interrupts import InterruptGuard, SignalInterrupt, signal_label
from biped_cosim.cosim.clock import format_seconds, to_seconds
from biped_cosim.cosim.config import Override, SystemConfig
from biped_cosim.cosim.master import ComponentFailure, Master
from biped_cosim.cosim.progress import ProgressBar
from biped_cosim.cosim.results import (RESULTS_FILE, RUN_FILE, SUMMARY_FILE, CsvRecorder,
                                      RecordReserve, ResultsWriteError, json_text, run_keys,
                                      write_json, write_record, write_summary,
                                      write_summary_record)
from biped_cosim.cosim.rundir import RunDirectoryError, claim

ENGINES = ("native", "libcosim")


class EngineNotAvailableError(Exception):
    """The requested engine cannot run yet."""


class SimulationError(Exception):
    """A run ended with status "error" (raised by RunResult.raise_for_status)."""


@dataclass
class RunResult:
    """What a run did. `summary` is the content of summary.json."""

    status: str                      # "completed", "stopped", "error", "interrupted"
    stop_reason: str | None
    out_dir: Path
    sim_time_s: float
    wall_time_s: float
    steps_taken: int
    summary: dict = field(default_factory=dict)
    error: dict | None = None

    @property
    def results_csv(self) -> Path:
        return self.out_dir / RESULTS_FILE

    @property
    def summary_json(self) -> Path:
        return self.out_dir / SUMMARY_FILE

    @property
    def run_json(self) -> Path:
        return self.out_dir / RUN_FILE

    def raise_for_status(self) -> "RunResult":
        """Raise SimulationError when the run ended in an error; return self otherwise."""
        if self.status == "error":
            error = self.error or {}
            raise SimulationError(error.get("message", "the run failed"))
        return self


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C during a run; everything computed is on disk and `result` says what."""

    def __init__(self, result: RunResult):
        super().__init__(f"run interrupted at t = {result.sim_time_s:g} s")
        self.result = result


def run_system(config: "str | Path | Mapping[str, Any] | SystemConfig | System",
               out_dir: str | Path,
               overrides: "Iterable[str | Override] | Mapping[str, Any]" = (),
               stop_time: float | None = None, *,
               engine: str = "native",
               progress: bool | None = False,
               plots: "Callable[[Path], list[Path]] | None" = None,
               observers: Iterable = (),
               interrupts: InterruptGuard | None = None) -> RunResult:
    """Validate and run a co-simulation system; return what happened.

    config: a TOML path, a dict of the same structure, a parsed SystemConfig or a validated System.
    overrides: "instance.parameter=value" strings (values as TOML literals), Override objects or a
        {"instance.parameter": value} mapping.
    stop_time: replaces the config's stop_time (s).
    progress: draw the progress line on stderr (None: only if stderr is a terminal; to a stderr
        that is not, the plots' progress then goes a line per file; False: nothing).
    plots: a function drawing DIR's figures after the run, plots(DIR) -> the files written
        (e.g. biped_cosim.app.plots.plot_run; if it takes the keywords `drawn` (a list to append
        each file to as it is written) and `progress` (a function of a text), it gets them); a
        plotting failure is reported, never raised; an interrupt while plotting is "interrupted".
    observers: objects with `observe(master)`, called at every communication point after the row
        is written (e.g. to collect values in memory).
    interrupts: an InterruptGuard the caller has installed (the command line's, for its whole
        process) to use instead of one of the run's own; it is settled when the run's final
        record is written (later signals are only remembered) and left installed.
    From the moment the output directory is claimed a signal ends the run as "interrupted", with
    its record (run.json, summary.json, every row written); a signal before that raises
    SignalInterrupt (a KeyboardInterrupt) with nothing written.
    Raises ConfigError (invalid config: nothing ran), RunDirectoryError (the output directory is
    unusable, has no room for the run's record, or another run holds it: nothing ran), TypeError
    (`plots` neither callable nor None: nothing ran), RunInterrupted (a signal; results written).
    """
    if engine not in ENGINES:
        raise EngineNotAvailableError(f'unknown engine "{engine}"; choose native or libcosim')
    if plots is not None and not callable(plots):
        raise TypeError(f"run_system: plots must be a callable plots(DIR) or None, got {plots!r}")
    if isinstance(config, System):
        system = config
        if overrides or stop_time is not None:
            system = load_system(system.config, overrides, stop_time)
    else:
        system = load_system(config, overrides, stop_time)
    system = with_delay_compensation(system, engine)
    guard = interrupts if interrupts is not None else InterruptGuard().install()
    try:
        with guard.holding(deliver=False):  # a signal from the claim on: an interrupted record
            directory = claim(out_dir)
        try:
            result = _run(system, directory.path, engine, progress, plots, list(observers),
                          guard)
        finally:
            directory.release()
    finally:
        if interrupts is None:
            guard.uninstall()
    if result.status == "interrupted":
        raise RunInterrupted(result)
    return result


def with_delay_compensation(system: System, engine: str) -> System:
    """Under Jacobi stepping (algorithm = "jacobi", or the libcosim engine, which is Jacobi) every
    link is one macro step late; a component that declares an `input_delay_parameter` (a Python
    class, or an FMU built by biped-cosim: cosim.sources) and whose config does not set it gets 1
    (a predictive controller then predicts over that step). An explicit setting in the config or
    --set wins. An .ssp reads as its config did (fmus/ssp.py), so it gets the same."""
    if engine != "libcosim" and system.algorithm != "jacobi":
        return system
    extra = {}
    for name, plan in system.instances.items():
        parameter = getattr(plan.source, "input_delay_parameter", None)
        if parameter and parameter in plan.ports and parameter not in plan.parameters:
            extra[f"{name}.{parameter}"] = 1
    return load_system(system.config, extra) if extra else system


class NativeEngine:
    """The project's own master (`biped_cosim.cosim.master.Master`) behind the run loop's engine
    interface: start, step, view, summaries, close, failure (LibcosimEngine has the same)."""

    name = "native"

    def __init__(self, system: System):
        self.system = system
        self.master = Master(system)
        self.view = self.master
        self.algorithm = system.algorithm
        self.warnings = [str(w) for w in system.warnings]

    def start(self) -> None:
        self.master.instantiate()
        self.master.initialize()

    def step(self) -> None:
        self.master.step()

    def summaries(self):
        return self.master.summaries()

    def close(self) -> dict[str, str]:
        return self.master.terminate()

    def location(self) -> str | None:
        return ".".join(self.master.current) if self.master.current else None

    def extra_keys(self) -> dict:
        return {}

    def failure(self, failure: Exception) -> dict:
        """The error dict of summary.json for an exception that ended the run."""
        time_s = to_seconds(self.master.tick)
        if isinstance(failure, ComponentFailure):
            return {"type": type(failure.error).__name__, "message": str(failure),
                    "instance": failure.instance, "phase": failure.phase, "time_s": time_s,
                    "traceback": "".join(traceback.format_exception(failure.error))}
        current = self.master.current
        return {"type": type(failure).__name__, "message": f"{type(failure).__name__}: {failure}",
                "instance": current[0] if current else None,
                "phase": current[1] if current else None, "time_s": time_s,
                "traceback": traceback.format_exc()}


def make_engine(system: System, out: Path, engine: str):
    """The engine object of `engine` ("native" or "libcosim") for `system`."""
    if engine == "libcosim":  # the same system as FMUs under libcosim (cosim/libcosim_engine.py)
        from biped_cosim.cosim.libcosim_engine import LibcosimEngine
        return LibcosimEngine(system, out)
    return NativeEngine(system)


@dataclass
class _Outcome:
    """How the loop ended (the summary's status, stop_reason, error)."""

    status: str = "error"
    stop_reason: str | None = None
    error: dict | None = None
    interrupted_in: str | None = None

    def interrupted(self, guard: InterruptGuard, where: str | None = None) -> None:
        self.status, self.error = "interrupted", None
        self.stop_reason = f"interrupted ({signal_label(guard.signal_name)})"
        self.interrupted_in = self.interrupted_in or where


def _run(system: System, out: Path, engine_name: str, progress, plots, observers: list,
         guard: InterruptGuard) -> RunResult:
    """Write run.json ("running"), run the loop, write summary.json, plots, the final run.json;
    settle the guard once that final record is written."""
    with guard.holding(deliver=False):  # a signal now is raised inside the loop's try
        wall_start = time.perf_counter()
        bar = ProgressBar(to_seconds(system.start_ticks), to_seconds(system.stop_ticks),
                          system.n_steps, enabled=None if progress is None else bool(progress))
        started = datetime.now(timezone.utc)
        description = {**system.describe(), "engine": engine_name,
                       "started_at": started.isoformat(timespec="seconds"),
                       "python": platform.python_version(), "pid": os.getpid(),
                       "status": "running"}
        reserve = _start_record(out, description)
    try:
        with guard.holding(deliver=False):
            try:
                engine = make_engine(system, out, engine_name)
            except Exception as failure:  # noqa: BLE001 - it fails the run, which is recorded
                engine = _UnstartedEngine(engine_name, system, failure)
            recorder = CsvRecorder(out / RESULTS_FILE, system.columns)
        try:
            with activity_listener(bar.activity):
                outcome = _loop(system, engine, recorder, bar, observers, guard)
        except BaseException:  # SystemExit and the like: still free the components
            engine.close()
            recorder.close()
            raise
        summary = _finish(system, engine, recorder, bar, outcome, out, wall_start, guard,
                          reserve)
        if plots is not None and outcome.status != "interrupted":
            summary = _plots(out, plots, summary, bar.reopened(lines=progress is None),
                             outcome, guard, reserve)
        guard.settle()  # the record is final from here on: a signal now changes nothing
        write_record(out / RUN_FILE, {**description, "status": summary["status"]}, reserve)
    finally:
        reserve.release()
    return RunResult(status=summary["status"], stop_reason=summary["stop_reason"], out_dir=out,
                     sim_time_s=summary["sim_time_s"], wall_time_s=summary["wall_time_s"],
                     steps_taken=summary["steps_taken"], summary=summary, error=outcome.error)


def _start_record(out: Path, description: dict) -> RecordReserve:
    """Reserve the space of the run's final record, then write run.json ("running") and remove
    a former run's summary.json. A disk without that room: RunDirectoryError naming the file,
    before anything of a former run in DIR is touched."""
    reserve = RecordReserve(out, len(json_text(description).encode("utf-8")) + 64)
    try:
        reserve.make()
        write_json(out / RUN_FILE, description)
    except ResultsWriteError as error:
        reserve.release()
        raise RunDirectoryError(f"--out {out}: {error.strerror}") from None
    (out / SUMMARY_FILE).unlink(missing_ok=True)  # a former run's: never read as this one's
    return reserve


class _UnstartedEngine:
    """An engine that could not be made (make_engine raised): its start raises that error, so
    that the run ends "error" with its record like any other failure."""

    view = None

    def __init__(self, name: str, system: System, failure: Exception):
        self.name, self.algorithm, self.failure_raised = name, system.algorithm, failure
        self.warnings: list[str] = []

    def start(self) -> None:
        raise self.failure_raised

    def step(self) -> None:  # never called: start raised
        raise self.failure_raised

    def summaries(self):
        return {}, {}

    def close(self) -> dict[str, str]:
        return {}

    def location(self) -> str | None:
        return None

    def extra_keys(self) -> dict:
        return {}

    def failure(self, failure: Exception) -> dict:
        return {"type": type(failure).__name__,
                "message": f"the {self.name} engine could not be made: "
                           f"{type(failure).__name__}: {failure}",
                "instance": None, "phase": "instantiate", "time_s": None,
                "traceback": "".join(traceback.format_exception(failure))}


def _stop_reason(system: System, view) -> str | None:
    for condition in system.stop_conditions:
        if condition.met(view.outputs[condition.instance][condition.port]):
            return condition.reason
    return None


def _loop(system: System, engine, recorder: CsvRecorder, bar: ProgressBar, observers: list,
          guard: InterruptGuard) -> _Outcome:
    """THE run loop, for either engine: start, then a row per communication point and a step
    between, until the stop time or a stop condition. A signal ends it as "interrupted" whatever
    exception (or none, if a library swallowed it) it caused; a row is never torn by one."""
    view = engine.view
    outcome = _Outcome()

    def communication_point() -> str | None:
        with guard.holding():
            recorder.record(view)
            for observer in observers:
                observer.observe(view)
            bar.update(to_seconds(view.tick), view.steps_taken)
        return _stop_reason(system, view)

    try:
        recorder.open()
        guard.raise_if_signalled()
        bar.activity("starting the components")
        engine.start()
        reason = communication_point()
        while reason is None and view.tick < system.stop_ticks:
            engine.step()
            guard.raise_if_signalled()  # a signal some library caught: the step is not recorded
            reason = communication_point()
        outcome.status = "stopped" if reason is not None else "completed"
        outcome.stop_reason = reason
    except KeyboardInterrupt as interrupt:
        guard.note(interrupt)
        outcome.interrupted(guard, engine.location())
    except Exception as failure:  # noqa: BLE001 - a component, master or observer error: still write it all
        if guard.signalled:  # e.g. CasADi's SystemError for an interrupt inside a solve
            guard.note()
            outcome.interrupted(guard, engine.location())
        else:
            outcome.error = engine.failure(failure)
    return outcome


def _finish(system: System, engine, recorder: CsvRecorder, bar: ProgressBar, outcome: _Outcome,
            out: Path, wall_start: float, guard: InterruptGuard, reserve: RecordReserve) -> dict:
    """Summaries, terminate, close, summary.json: with signals held (they cannot lose it), in
    the reserved space if the disk is full."""
    with guard.holding(deliver=False):
        try:
            summaries, summary_errors = engine.summaries()
        except Exception as failure:  # noqa: BLE001 - the summary below still gets written
            summaries, summary_errors = {}, {"master": f"{type(failure).__name__}: {failure}"}
        terminate_errors = engine.close()
        recorder.close()
        bar.close()
        if guard.signalled and outcome.status != "interrupted":
            outcome.interrupted(guard)
        # the last row written is where the run got to: never a step computed but not recorded
        end = recorder.last_tick if recorder.last_tick is not None else system.start_ticks
        keys = run_keys(system, status=outcome.status, stop_reason=outcome.stop_reason, tick=end,
                        steps_taken=(end - system.start_ticks) // system.step_ticks,
                        wall_time_s=time.perf_counter() - wall_start,
                        algorithm=engine.algorithm, engine=engine.name, error=outcome.error)
        if outcome.interrupted_in:
            keys["interrupted_in"] = outcome.interrupted_in
        if engine.warnings:
            keys["warnings"] = list(engine.warnings)
        keys.update(engine.extra_keys())
        return write_summary(out, keys, summaries, system.order, summary_errors, terminate_errors,
                             reserve)


def _plots(out: Path, plots, summary: dict, bar: ProgressBar, outcome: _Outcome,
           guard: InterruptGuard, reserve: RecordReserve) -> dict:
    """Draw DIR's figures and add them to summary.json; a signal while drawing makes the run
    "interrupted" (its results complete, the plots listed as far as they got). Not drawn when
    the disk filled up during the run (the record's reserve was needed): they would take the
    room the final record still needs."""
    drawn: list[Path] = []
    try:
        guard.raise_if_signalled()
        if reserve.used:
            summary["plots"] = {"error": "not drawn: the disk filled up during the run (the space "
                                         "reserved for the run's record was needed)"}
        else:
            summary["plots"] = _draw_plots(out, plots, drawn, bar)
            if guard.signalled and "error" in summary["plots"]:
                raise SignalInterrupt(guard.signal_name)  # what the signal became (an ImportError)
    except KeyboardInterrupt as interrupt:
        guard.note(interrupt)
        summary["plots"] = {"files": [str(Path(f).relative_to(out)) for f in drawn],
                            "interrupted": True}
        outcome.interrupted(guard)
        summary.update(status="interrupted",
                       stop_reason=f"{outcome.stop_reason} while drawing the plots (the "
                                   "simulation had ended)")
    with guard.holding(deliver=False):
        if guard.signalled and summary["status"] != "interrupted":
            outcome.interrupted(guard)
            summary.update(status="interrupted", stop_reason=outcome.stop_reason)
        return write_summary_record(out, summary, reserve)


def _draw_plots(out: Path, plots: "Callable[..., list[Path]]", drawn: list,
                bar: ProgressBar) -> dict:
    """Draw DIR's figures; returns {"files": [...]} or {"error": "..."} (never raises but for an
    interrupt)."""
    try:
        accepted = inspect.signature(plots).parameters
        extra = {k: v for k, v in (("drawn", drawn), ("progress", bar.activity)) if k in accepted}
        files = plots(out, **extra)
        return {"files": [str(Path(f).relative_to(out)) for f in files]}
    except Exception as error:  # noqa: BLE001 - plots must never lose a run
        return {"error": f"{type(error).__name__}: {error}"}
    finally:
        bar.close()


def describe_end(result: RunResult) -> str:
    """One line saying how a run ended, for the command line."""
    sim = (f"{result.sim_time_s:.3f} s simulated in {result.wall_time_s:.2f} s wall "
           f"({result.steps_taken} steps)")
    if result.status == "completed":
        return f"completed: {sim}; results in {result.out_dir}"
    if result.status == "stopped":
        return (f"stopped ({result.stop_reason}) at t = {result.sim_time_s:.3f} s: {sim}; "
                f"results in {result.out_dir}")
    if result.status == "interrupted":
        return (f"interrupted at t = {result.sim_time_s:.3f} s: {sim}; results so far in "
                f"{result.out_dir}")
    message = (result.error or {}).get("message", "unknown error")
    return f"error at t = {result.sim_time_s:.3f} s: {message}; results so far in {result.out_dir}"


__all__ = ["run_system", "RunResult", "RunInterrupted", "SimulationError",
           "EngineNotAvailableError", "RunDirectoryError", "SignalInterrupt", "NativeEngine",
           "make_engine", "describe_end", "format_seconds"]
