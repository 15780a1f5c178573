"""`--engine libcosim`: the same system run as FMUs under libcosim (Open Simulation Platform).

    biped-cosim run configs/examples/oscillator_pd.toml --out DIR --engine libcosim
    run_system(config, out_dir, engine="libcosim")

What a run does:

1. FMUs. A Python instance ("module:Class") becomes its FMU, built once per content hash into the
   FMU cache (`biped_cosim.fmus.build.cached_fmu`: $BIPED_COSIM_FMU_CACHE, else
   ~/.cache/biped-cosim/fmus); an `.fmu` instance is used as it is.
2. DIR/libcosim/OspSystemStructure.xml: every instance as a Simulator (its FMU, and the parameters
   and constant inputs the config sets as InitialValues), every scalar connection as a
   VariableConnection, the macro step as BaseStepSize, algorithm fixedStep. The FMUs are copied
   next to it and named by relative paths (`Plant.fmu`), so DIR/libcosim/ is a libcosim
   configuration that runs anywhere (no path into the FMU cache). An unchanged `.ssp` (no --set)
   is run from the archive itself instead.
3. libcosim loads it (a failure is a `LibcosimError` naming the file and libcosim's message, not
   libcosimpy's bare assert) and steps it one macro step at a time; after each step the recorded
   ports are read through a last-value observer into the engine's `view`, from which the run
   loop (`biped_cosim.cosim.run`, the same loop as the native engine's) writes results.csv and
   checks the stop conditions. libcosim's time is integer nanoseconds: after every step its time
   must be t0 + n h exactly.
4. DIR/summary.json as the native engine writes it (status, stop_reason, sim_time_s, wall_time_s,
   ..., error), with the components' summary() keys, read from each project FMU's local String
   variable `component_summary_json` (so the plant's INTERFACE.md keys: fell, steps, distance_m...),
   and a `libcosim` entry (versions, the system structure file, the FMUs used).

libcosim's fixed-step algorithm steps all simulators in parallel: every input holds, during
[t_n, t_{n+1}], its source's output at t_n. This is the native master's `algorithm = "jacobi"`:
one step of delay on every link, so a plant-controller loop applies a torque computed from the
state one macro step older than under Gauss-Seidel. A config asking for Gauss-Seidel is run as
Jacobi under this engine, with a warning in summary.json.

The t0 row: libcosim initialises inside its first step and offers no call in between, so the
row at t0 is written after the first step, from each project FMU's local String variable
`component_initial_values_json` (its inputs and outputs right after initialisation, exact); an
FMU without it (not built by this project) gets its start values in that row, with a warning. A
stop condition met at t0 therefore stops the run after one computed (unrecorded) step.

Not available under libcosim (libcosimpy 0.0.6): saving and restoring the system state.
"""

from __future__ import annotations

import json
import os
import shutil
import traceback
from pathlib import Path
from types import SimpleNamespace
from typing import Any
from xml.etree import ElementTree
from xml.dom import minidom

from biped_cosim.cosim.checking import System
from biped_cosim.cosim.clock import format_seconds, to_seconds
from biped_cosim.fmus.ssp import value_text

SYSTEM_STRUCTURE = "OspSystemStructure.xml"
OSP_NAMESPACE = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"
SUMMARY_VARIABLE = "component_summary_json"
INITIAL_VALUES_VARIABLE = "component_initial_values_json"
SUMMARY_ERROR_KEY = "__summary_error__"

_CAUSALITY_OUTPUT = 2
_TYPE_NAMES = {0: "Real", 1: "Integer", 2: "String", 3: "Boolean"}


class LibcosimError(Exception):
    """libcosim could not load or run the system; the message says which file or instance."""


# -- 1. FMUs ---------------------------------------------------------------------------------
def system_fmus(system: System, cache_dir: str | Path | None = None) -> dict[str, Path]:
    """{instance: FMU path}: Python components built (or taken from the cache), FMU files as is
    (biped_cosim.fmus.build.system_fmus); LibcosimError names the instance."""
    from biped_cosim.fmus.build import FmuBuildError
    from biped_cosim.fmus.build import system_fmus as build_system_fmus
    try:
        return build_system_fmus(system, cache_dir)
    except FmuBuildError as error:
        raise LibcosimError(str(error)) from error


# -- 2. the system structure ---------------------------------------------------------------
def write_system_structure(system: System, fmus: dict[str, Path], path: Path) -> Path:
    """Write the OspSystemStructure.xml of `system` (parameters and constant inputs as
    InitialValues, connections as VariableConnections); returns its path. Each distinct FMU is
    copied into the file's directory and named relative to it (module docstring)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    copies: dict[Path, str] = {}
    for fmu in fmus.values():
        resolved = Path(fmu).resolve()
        if resolved not in copies:
            stem, number = resolved.stem, 1
            while f"{stem}.fmu" in copies.values():
                number += 1
                stem = f"{resolved.stem}_{number}"
            copies[resolved] = f"{stem}.fmu"
            shutil.copyfile(resolved, path.parent / copies[resolved])
    ElementTree.register_namespace("", OSP_NAMESPACE)
    root = ElementTree.Element(f"{{{OSP_NAMESPACE}}}OspSystemStructure", {"version": "0.1"})
    ElementTree.SubElement(root, "StartTime").text = format_seconds(system.start_ticks)
    ElementTree.SubElement(root, "BaseStepSize").text = format_seconds(system.step_ticks)
    ElementTree.SubElement(root, "Algorithm").text = "fixedStep"
    simulators = ElementTree.SubElement(root, "Simulators")
    for name, plan in system.instances.items():
        simulator = ElementTree.SubElement(simulators, "Simulator", {
            "name": name, "source": copies[Path(fmus[name]).resolve()]})
        values = {**plan.parameters, **plan.input_values}
        if values:
            initial = ElementTree.SubElement(simulator, "InitialValues")
            for variable, value in values.items():
                port_type = plan.ports[variable].type
                element = ElementTree.SubElement(initial, "InitialValue", {"variable": variable})
                ElementTree.SubElement(element, port_type, {"value": value_text(port_type, value)})
    connections = ElementTree.SubElement(root, "Connections")
    for link in system.links:
        connection = ElementTree.SubElement(connections, "VariableConnection")
        ElementTree.SubElement(connection, "Variable",
                               {"simulator": link.source, "name": link.output})
        ElementTree.SubElement(connection, "Variable",
                               {"simulator": link.target, "name": link.input})
    text = minidom.parseString(ElementTree.tostring(root, encoding="unicode")
                               ).toprettyxml(indent="  ")
    path.write_text(text, encoding="utf-8")
    return path


# -- 3. loading and running -----------------------------------------------------------------
def system_structure_file(system: System, fmus: dict[str, Path], osp_path: Path) -> Path:
    """The .ssp archive the system was read from, when the run is what it says (the same FMUs,
    and the parameters and inputs its SSD binds, the delay compensation included: no --set);
    else `osp_path`, an OspSystemStructure.xml written here."""
    source = Path(system.config.file or "")
    if source.suffix.lower() == ".ssp" and source.is_file():
        from biped_cosim.fmus.ssp import bindings_of, read_ssp
        instances = read_ssp(source)["instances"]
        bound = bindings_of(source)
        if set(instances) == set(system.instances) and all(
                Path(instances[name]["component"]) == Path(fmus[name]).resolve()
                and bound.get(name, {}) == {**plan.parameters, **plan.input_values}
                for name, plan in system.instances.items()):
            return source
    return write_system_structure(system, fmus, osp_path)


def load_execution(path: Path, step_ticks: int | None = None):
    """A libcosim execution of the system structure file (an .ssp archive runs with step_ticks
    as its base step); LibcosimError names the file."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy._internal import get_last_error_message
    _set_log_level()
    # libcosim runs fmi2ExitInitializationMode in a worker thread that aborts the process on
    # fmi2Error, and stops at an fmi2Discard: the project's FMUs instantiated now defer both by
    # one step (biped_cosim.fmus.fmi2.DEFER_ENVIRONMENT)
    os.environ["BIPED_COSIM_FMU_DEFER"] = "1"
    try:
        if Path(path).suffix.lower() == ".ssp":
            execution = CosimExecution.from_ssp_file(str(path), step_ticks)
        else:
            execution = CosimExecution.from_osp_config_file(str(path))
    except AssertionError as error:  # libcosimpy reports a failed load with a bare assert
        detail = str(error) or get_last_error_message()
        raise LibcosimError(f"libcosim could not load {path}: {detail}") from None
    finally:
        os.environ.pop("BIPED_COSIM_FMU_DEFER", None)
    return execution


def _set_log_level() -> None:
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    level = os.environ.get("BIPED_COSIM_LIBCOSIM_LOG", "warning").upper()
    log_output_level(getattr(CosimLogLevel, level, CosimLogLevel.WARNING))


class _Probe:
    """Reads one simulator's variables (by name) from libcosim's last-value observer."""

    def __init__(self, execution, observer, name: str, index: int):
        self.name = name
        self.index = index
        self.observer = observer
        self.variables = {v.name.decode(): (v.reference, _TYPE_NAMES[v.type], v.causality)
                          for v in execution.slave_variables(index)}

    def read(self, names: list[str]) -> dict[str, Any]:
        grouped: dict[str, list[str]] = {}
        for name in names:
            grouped.setdefault(self.variables[name][1], []).append(name)
        values: dict[str, Any] = {}
        for port_type, group in grouped.items():
            refs = [self.variables[n][0] for n in group]
            if port_type == "Real":
                got = self.observer.last_real_values(self.index, refs)
            elif port_type == "Integer":
                got = self.observer.last_integer_values(self.index, refs)
            elif port_type == "Boolean":
                got = [bool(v) for v in self.observer.last_boolean_values(self.index, refs)]
            else:
                got = [v.decode("utf-8") if isinstance(v, bytes) else str(v)
                       for v in self.observer.last_string_values(self.index, refs)]
            values.update(zip(group, got, strict=False))
        return values

    def read_json(self, variable: str) -> dict | None:
        if variable not in self.variables:
            return None
        text = self.read([variable])[variable]
        return json.loads(text) if text else {}


class _View:
    """What CsvRecorder and the observers read: tick, steps_taken, outputs, components' inputs."""

    def __init__(self, system: System, start_tick: int):
        self.system = system
        self.tick = start_tick
        self.steps_taken = 0
        self.outputs: dict[str, dict[str, Any]] = {name: {} for name in system.order}
        self.components = {name: SimpleNamespace(inputs={}) for name in system.order}
        self.current = None

    def update(self, instance: str, values: dict[str, Any]) -> None:
        plan = self.system.instances[instance]
        for name, value in values.items():
            if plan.ports[name].causality == "input":
                self.components[instance].inputs[name] = value
            else:
                self.outputs[instance][name] = value

    def value(self, instance: str, port: str, causality: str = "output") -> Any:
        if causality == "input":
            return self.components[instance].inputs[port]
        return self.outputs[instance][port]


class LibcosimEngine:
    """The system as FMUs under libcosim, behind the run loop's engine interface
    (`biped_cosim.cosim.run`): start() builds, loads and initialises (libcosim's first step, whose
    values are kept for the first step() call), step() takes one macro step, `view` is what the
    recorder reads, summaries() and close() end it. Errors are named by `failure()`."""

    name = "libcosim"
    algorithm = "jacobi"

    def __init__(self, system: System, out: Path, cache_dir: str | Path | None = None):
        from biped_cosim.fmus.slave import clear_error
        self.system = system
        self.cache_dir = cache_dir
        self.view = _View(system, system.start_ticks)
        self.structure = Path(out) / "libcosim" / SYSTEM_STRUCTURE
        self.fmus: dict[str, Path] = {}
        self.phase = "build"
        self.execution = self.observer = None
        self.probes: dict[str, _Probe] = {}
        self._first: dict[str, dict] | None = None   # the values after libcosim's first step
        self.watched = _watched_ports(system)
        self.warnings = [str(w) for w in system.warnings]
        if system.algorithm != "jacobi":
            self.warnings.append(f'the config asks for algorithm "{system.algorithm}"; libcosim\'s '
                                 "fixed-step algorithm is Jacobi (every link has one macro step of "
                                 "delay)")
        for name in system.order:
            clear_error(name)

    def start(self) -> None:
        """FMUs, the system structure, the execution, and the values at t0 (module docstring)."""
        from libcosimpy.CosimObserver import CosimObserver
        self.fmus = system_fmus(self.system, self.cache_dir)
        self.phase = "load"
        self.structure = system_structure_file(self.system, self.fmus, self.structure)
        self.execution = load_execution(self.structure, self.system.step_ticks)
        self.observer = CosimObserver.create_last_value()
        self.execution.add_observer(self.observer)
        indices = {info.name.decode(): info.index for info in self.execution.slave_infos()}
        self.probes = {name: _Probe(self.execution, self.observer, name, indices[name])
                       for name in self.system.order}
        self.phase = "initialize"
        self._step(1)
        self._first = {name: probe.read(self.watched[name]) for name, probe in self.probes.items()}
        for name, probe in self.probes.items():
            initial = probe.read_json(INITIAL_VALUES_VARIABLE)
            plan = self.system.instances[name]
            if initial is None:
                self.warnings.append(f'instance "{name}": not a biped-cosim FMU, so its row at t0 '
                                     "holds its start values")
                self.view.update(name, {p: plan.ports[p].start for p in self.watched[name]})
            else:
                values = {**initial.get("inputs", {}), **initial.get("outputs", {})}
                self.view.update(name, {p: values[p] for p in self.watched[name]})
        self.phase = "do_step"

    def step(self) -> None:
        """One macro step; the view's tick and values change together, after the step."""
        steps = self.view.steps_taken + 1
        if self._first is not None:  # libcosim took this step while initialising
            values, self._first = self._first, None
        else:
            self._step(steps)
            values = {name: probe.read(self.watched[name]) for name, probe in self.probes.items()}
        for name, got in values.items():
            self.view.update(name, got)
        self.view.steps_taken = steps
        self.view.tick = self.system.start_ticks + steps * self.system.step_ticks

    def _step(self, n: int) -> None:
        from biped_cosim.fmus.slave import last_errors
        try:
            _step(self.execution, self.system, n)
        except _StepFailed:
            errors = last_errors()
            if any(errors[name].get("type") == "KeyboardInterrupt"
                   for name in self.system.order if name in errors):
                raise KeyboardInterrupt("interrupted inside an FMU") from None
            raise

    def summaries(self) -> tuple[dict[str, dict], dict[str, str]]:
        """The project FMUs' summary() keys, read from their `component_summary_json`."""
        summaries: dict[str, dict] = {}
        errors: dict[str, str] = {}
        for name, probe in self.probes.items():
            try:
                summary = probe.read_json(SUMMARY_VARIABLE)
            except Exception as failure:  # noqa: BLE001 - recorded, never lost
                errors[name] = f"{type(failure).__name__}: {failure}"
                continue
            if summary and SUMMARY_ERROR_KEY in summary:
                errors[name] = summary[SUMMARY_ERROR_KEY]
            elif summary:
                summaries[name] = summary
        return summaries, errors

    def close(self) -> dict[str, str]:
        """Destroy the execution (libcosim terminates and frees the FMUs); terminate errors."""
        from biped_cosim.fmus.slave import last_errors
        self.probes.clear()
        self.execution = self.observer = None
        _forget_deleted_resources()
        return {name: e["message"] for name, e in last_errors().items()
                if name in self.system.instances and e["phase"] == "terminate"}

    def location(self) -> str | None:
        return None

    def extra_keys(self) -> dict[str, Any]:
        return {"libcosim": {**_versions(), "system_structure": str(self.structure),
                             "fmus": {name: str(path) for name, path in self.fmus.items()}}}

    def failure(self, failure: Exception) -> dict:
        """The error dict of summary.json for an exception that ended the run."""
        from biped_cosim.fmus.slave import last_errors
        if isinstance(failure, _StepFailed):
            return _failure(failure, self.system, last_errors(), self.view, self.phase)
        kind = type(failure).__name__
        message = str(failure) if isinstance(failure, LibcosimError) else f"{kind}: {failure}"
        return {"type": kind, "message": message, "instance": None, "phase": self.phase,
                "time_s": to_seconds(self.view.tick), "traceback": traceback.format_exc()}


def _watched_ports(system: System) -> dict[str, list[str]]:
    """{instance: the ports the recorder and the stop conditions read}."""
    watched: dict[str, list[str]] = {name: [] for name in system.order}
    for column in system.columns:
        watched[column.instance].append(column.port.name)
    for condition in system.stop_conditions:
        watched[condition.instance].append(condition.port)
    return {name: list(dict.fromkeys(ports)) for name, ports in watched.items()}


class _StepFailed(Exception):
    def __init__(self, message: str, step: int):
        super().__init__(message)
        self.step = step


def _step(execution, system: System, n: int) -> None:
    """Step n (1-based): from t0 + (n - 1) h to t0 + n h, checked against libcosim's clock."""
    from libcosimpy._internal import get_last_error_message
    if not execution.step():
        raise _StepFailed(get_last_error_message(), n)
    reached = execution.status().current_time
    expected = system.start_ticks + n * system.step_ticks
    if reached != expected:
        raise LibcosimError(f"libcosim's clock is at {reached} ns after step {n}, expected "
                            f"{expected} ns (t0 + n h): the macro step was not taken exactly")


def _failure(failure: _StepFailed, system: System, errors: dict, view: _View, phase: str) -> dict:
    """The error dict of a failed libcosim step, naming the instance whose Python code raised."""
    inside = {name: errors[name] for name in system.order if name in errors}
    time_s = to_seconds(system.start_ticks + (failure.step - 1) * system.step_ticks)
    libcosim_message = " ".join(str(failure).split())
    if inside:  # several FMUs may fail in one parallel step: the first in the stepping order
        name, e = next(iter(inside.items()))
        others = "".join(f'; instance "{n}" failed too, in {o["phase"]}: {o["message"]}'
                         for n, o in list(inside.items())[1:])
        message = (f'instance "{name}" failed in {e["phase"]} (inside its FMU): {e["message"]}'
                   f"{others} [libcosim: {libcosim_message}]")
        return {"type": e.get("type", "Exception"), "message": message, "instance": name,
                "phase": e["phase"], "time_s": time_s, "traceback": e["traceback"]}
    return {"type": "LibcosimError",
            "message": f"libcosim step {failure.step} failed: {libcosim_message}",
            "instance": None, "phase": phase, "time_s": time_s, "traceback": None}


def _forget_deleted_resources() -> None:
    """PythonFMU puts each FMU's resources directory first on sys.path and never removes it;
    libcosim deletes its extracted FMUs with the execution: drop the entries that are gone."""
    import sys
    sys.path[:] = [entry for entry in sys.path
                   if not (entry.endswith("resources") and "libcosim_" in entry
                           and not Path(entry).exists())]


def _versions() -> dict:
    try:
        import importlib.metadata
        libcosimpy = importlib.metadata.version("libcosimpy")
    except Exception:  # noqa: BLE001 - informative only
        libcosimpy = "unknown"
    return {"libcosimpy": libcosimpy}
