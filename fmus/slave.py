"""The one generic slave: any project component behind FMI 2.0 co-simulation variables.

An FMU built by `biped_cosim.fmus.build` carries the project code it needs under
`resources/<package>/` (a copy of the biped_cosim sub-packages the component imports, under a
name unique to the FMU, because every Python FMU in one process shares one interpreter), its
Python requirements (`resources/requirements.txt`), `resources/biped_fmu.json` (the component
class, the GUID, a digest of the port table, the versions it was built with) and its own binary
(fmus/native/fmi2_python.c). The binary calls `biped_cosim.fmus.fmi2.FmiInstance`, which
checks every call against FMI 2.0's state machine and turns every refusal and failure into a
status and a log message; this module is what it drives: the component through its port table.

=================  ==========================================================================
port causality     FMI 2.0 variable
=================  ==========================================================================
parameter          causality="parameter" variability="fixed" initial="exact", start = default
                   (a component's parameters are fixed at initialisation: none is tunable)
input              causality="input" (Real: continuous, others: discrete), start = port start
output             causality="output" (Real: continuous, others: discrete), initial="calculated"
                   (computed at initialisation, no start value)
(none)             local String ``component_summary_json``: the component's summary() as JSON
(none)             local String ``component_initial_values_json``: inputs and outputs right
                   after initialisation (a host that can only sample after a step reads t0 here)
=================  ==========================================================================

Value references follow the port table's order (0, 1, ...), then the two local variables.
Units (with their SI `BaseUnit`), minimum and maximum, the `ModelStructure` (outputs, initial
unknowns and their dependencies) and the default experiment are written to modelDescription.xml.

Lifecycle: fmi2SetupExperiment keeps the start time; parameters and inputs set before running
are checked one by one (type, range, and the parameters dataclass with the values set so far)
and staged; the component is initialised (`set_parameters`, then `initialize(start_time)` with
the inputs set so far) at fmi2ExitInitializationMode, or earlier when a host reads an output in
initialization mode, and again (a fresh instance) when a host reads an output after changing an
input or parameter there (libcosim iterates initial values so); fmi2DoStep is `do_step(t, h)`
with the inputs set since; fmi2Terminate is `terminate()`. Times are snapped to whole
nanoseconds (the project's clock, cosim/clock.py) when they are within 1e-3 ns of one, so a host
that forms t_n or h in floating point hands the component the same floats as the native master.

A `terminal` output (see biped_cosim.interface.component.Port) that becomes true or non-zero ends
the component's run: `termination_reason()` says so, with the component's String outputs.

FMU state (fmi2GetFMUstate / fmi2SerializeFMUstate): the component's own snapshot
(`get_state_data()`: integrator state, RBF weights, solver warm starts...) with the slave's, as
data only (fmus/state_data.py: a header with the format, GUID and port-table digest, checked
before anything else is read, then JSON; never a pickle), so a state handed to the FMU cannot run
code: fmi2DeSerializeFMUstate and fmi2SetFMUstate refuse anything else with fmi2Error.

Errors are exceptions here; `FmiInstance` turns them into statuses. Failures of the component
(initialisation, a step...) are also kept in `last_errors()` for a host in the same process,
shared by every copy of this module (each FMU carries its own copy).
"""

from __future__ import annotations

import hashlib
import importlib
import json
import math
import sys
import threading
import traceback
import types
from pathlib import Path
from typing import Any, Callable
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, DefaultExperiment, Fmi2Slave, Integer, Real, String
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability

from biped_cosim.fmus.state_data import StateDataError, decode_state, encode_state
from biped_cosim.interface.component import Component, ComponentError, Port, check_value

SPEC_FILE = "biped_fmu.json"
SPEC_FORMAT = 2
SUMMARY_VARIABLE = "component_summary_json"
INITIAL_VALUES_VARIABLE = "component_initial_values_json"
SUMMARY_ERROR_KEY = "__summary_error__"
DEFAULT_STEP_SIZE = 0.03
DEFAULT_STOP_TIME = 10.0

_VARIABLE_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
_TYPE_DEFAULTS = {"Real": 0.0, "Integer": 0, "Boolean": False, "String": ""}

#: SI base-unit exponents of the unit strings the project's ports use (FMI 2.0 BaseUnit).
BASE_UNITS: dict[str, dict[str, str]] = {
    "1": {}, "m": {"m": "1"}, "s": {"s": "1"}, "kg": {"kg": "1"},
    "m/s": {"m": "1", "s": "-1"}, "m/s2": {"m": "1", "s": "-2"},
    "rad": {"rad": "1"}, "deg": {"rad": "1", "factor": repr(math.pi / 180)},
    "rad/s": {"rad": "1", "s": "-1"}, "rad/s2": {"rad": "1", "s": "-2"},
    "N": {"kg": "1", "m": "1", "s": "-2"}, "N.m": {"kg": "1", "m": "2", "s": "-2"},
    "N/m": {"kg": "1", "s": "-2"}, "N.m/rad": {"kg": "1", "m": "2", "s": "-2", "rad": "-1"},
    "N.m.s/rad": {"kg": "1", "m": "2", "s": "-1", "rad": "-1"},
    "N.s/m": {"kg": "1", "s": "-1"}, "kg.m2": {"kg": "1", "m": "2"},
    "J": {"kg": "1", "m": "2", "s": "-2"},
    "W": {"kg": "1", "m": "2", "s": "-3"}, "ms": {"s": "1", "factor": "0.001"},
    "Hz": {"s": "-1"}, "1/s": {"s": "-1"},
    "1/m^2": {"m": "-2"}, "s^2/m^2": {"m": "-2", "s": "2"},
    "1/(N.m)^2": {"kg": "-2", "m": "-4", "s": "4"},
}


# -- errors kept for hosts in this process, shared by every copy of this module -----------------
def _registry() -> types.ModuleType:
    shared = sys.modules.get("_biped_cosim_fmu_errors")
    if shared is None:
        shared = types.ModuleType("_biped_cosim_fmu_errors")
        shared.lock = threading.Lock()
        shared.errors = {}
        shared = sys.modules.setdefault("_biped_cosim_fmu_errors", shared)
    return shared


class FmuSpecError(Exception):
    """The FMU's resources do not say which component to wrap, or it cannot be loaded."""


def last_errors() -> dict[str, dict[str, str]]:
    """{instance name: {"phase", "message", "traceback", ...}} of the FMU instances that failed in
    this process (any FMU built by this project)."""
    shared = _registry()
    with shared.lock:
        return {name: dict(error) for name, error in shared.errors.items()}


def clear_error(instance_name: str) -> None:
    shared = _registry()
    with shared.lock:
        shared.errors.pop(instance_name, None)


def port_table_digest(ports: tuple[Port, ...]) -> str:
    """A digest of everything the FMU's variables are made from (names, order, types, ...)."""
    table = [[p.name, p.causality, p.type, p.unit, repr(p.start), p.description, repr(p.minimum),
              repr(p.maximum), bool(getattr(p, "terminal", False))] for p in ports]
    return hashlib.sha256(json.dumps(table).encode("utf-8")).hexdigest()


def import_component(spec: str, *, in_fmu: bool = True) -> type[Component]:
    """The component class of "package.module:Class"; FmuSpecError says why not."""
    module_name, _, class_name = spec.partition(":")
    if not module_name or not class_name:
        raise FmuSpecError(f'component "{spec}" must be "module:Class"')
    try:
        module = importlib.import_module(module_name)
    except Exception as error:  # noqa: BLE001 - any import failure, named
        hint = (". The FMU carries the project code it was built from under resources/; a "
                "module outside it must be importable in the host's Python") if in_fmu else ""
        raise FmuSpecError(
            f'cannot import the component "{spec}" in this Python ({sys.executable}): '
            f"{type(error).__name__}: {error}{hint}") from error
    cls = getattr(module, class_name, None)
    if not (isinstance(cls, type) and issubclass(cls, Component)):
        raise FmuSpecError(f'component "{spec}": {module_name} has no Component class '
                           f'"{class_name}"')
    return cls


def read_spec(resources: str | Path | None) -> dict:
    if resources is None:
        raise FmuSpecError("the FMU was instantiated without a resources directory")
    path = Path(resources) / SPEC_FILE
    try:
        spec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise FmuSpecError(f"cannot read {path}: {error}") from error
    if spec.get("format") != SPEC_FORMAT or "component" not in spec:
        raise FmuSpecError(f"{path}: not a biped-cosim FMU spec of format {SPEC_FORMAT} (rebuild "
                           "the FMU with `biped-cosim fmus build`)")
    return spec


def component_spec(spec: dict) -> str:
    """The component to import: the FMU's own copy when this module is that copy."""
    inside = spec.get("package") and __name__.split(".")[0] == spec["package"]
    return spec.get("component_in_fmu", spec["component"]) if inside else spec["component"]


def on_nanosecond_grid(seconds: float) -> float:
    """`seconds` snapped to a whole nanosecond when within 1e-3 ns of one (else unchanged; NaN,
    infinities, values beyond 2**53 ns and positive values below 0.5 ns are returned unchanged)."""
    if not math.isfinite(seconds) or abs(seconds) >= 2**53 / 1e9:
        return seconds
    ticks = seconds * 1e9
    nearest = round(ticks)
    if abs(ticks - nearest) <= 1e-3 and (nearest != 0 or seconds == 0.0):
        return int(nearest) / 1_000_000_000
    return seconds


class ComponentSlave(Fmi2Slave):
    """A project component behind pythonfmu's variable registration (see the module docstring).

    pythonfmu's Fmi2Slave is used for declaring variables and writing modelDescription.xml only;
    the FMU's binary is the project's own (fmus/native), driven by biped_cosim.fmus.fmi2.
    """

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.spec = read_spec(self.resources)
        self.component_class = import_component(component_spec(self.spec))
        ports = tuple(self.component_class.ports())
        digest = port_table_digest(ports)
        if digest != self.spec.get("port_table_digest"):
            raise FmuSpecError(
                f'the port table of {self.spec["component"]} has changed since this FMU was built '
                f"(its value references would no longer match): rebuild it with "
                f"`biped-cosim fmus build`")
        self.component: Component = self.component_class(self.instance_name)
        self.ports = ports
        self.port_by_name = {p.name: p for p in ports}
        self.terminal_ports = tuple(p for p in ports if getattr(p, "terminal", False)
                                    and p.causality == "output")
        self.description = self.spec.get("description") or None
        self.version = self.spec.get("project_version")
        if self.spec.get("guid"):
            self.guid = self.spec["guid"]
        self.default_experiment = DefaultExperiment(
            start_time=0.0, stop_time=self.spec.get("stop_time", DEFAULT_STOP_TIME),
            step_size=self.spec.get("step_size", DEFAULT_STEP_SIZE))
        self.initializing = False
        self.running = False
        self.start_time = 0.0
        self.staged_parameters: dict[str, Any] = {}
        self.inputs_set: dict[str, Any] = {}  # inputs set through FMI before running
        self.stale = True                     # the component does not reflect them yet
        self.initializations = 0
        self.initial_values_json = "{}"
        self.provisional_error: str | None = None
        clear_error(self.instance_name)
        for port in ports:
            self._register(port)
        self.register_variable(String(
            SUMMARY_VARIABLE, causality=Fmi2Causality.local, variability=Fmi2Variability.discrete,
            initial=Fmi2Initial.calculated,
            description="the component's summary() as JSON ({} if it has none)",
            getter=self._summary_json, setter=self._refuse(SUMMARY_VARIABLE, "a computed local")))
        self.register_variable(String(
            INITIAL_VALUES_VARIABLE, causality=Fmi2Causality.local,
            variability=Fmi2Variability.discrete, initial=Fmi2Initial.calculated,
            description="inputs and outputs right after initialisation, as JSON (the t0 row)",
            getter=lambda: self.initial_values_json,
            setter=self._refuse(INITIAL_VALUES_VARIABLE, "a computed local")))

    def _register(self, port: Port) -> None:
        kind = _VARIABLE_TYPES[port.type]
        continuous = port.type == "Real"
        name = port.name
        if port.causality == "parameter":
            variable = kind(name, causality=Fmi2Causality.parameter,
                            variability=Fmi2Variability.fixed, initial=Fmi2Initial.exact,
                            description=port.description or None,
                            getter=lambda: self.staged_parameters.get(name, port.start),
                            setter=lambda value: self._set_parameter(port, value))
        elif port.causality == "input":
            variable = kind(name, causality=Fmi2Causality.input,
                            variability=(Fmi2Variability.continuous if continuous
                                         else Fmi2Variability.discrete),
                            start=_TYPE_DEFAULTS[port.type] if port.start is None else port.start,
                            description=port.description or None,
                            getter=lambda: self.component.inputs[name],
                            setter=lambda value: self._set_input(port, value))
        else:
            variable = kind(name, causality=Fmi2Causality.output,
                            variability=(Fmi2Variability.continuous if continuous
                                         else Fmi2Variability.discrete),
                            initial=Fmi2Initial.calculated, description=port.description or None,
                            getter=lambda: self._output_value(port),
                            setter=self._refuse(name, "an output"))
        self.register_variable(variable, nested=False)

    def _refuse(self, name: str, what: str) -> Callable[[Any], None]:
        def setter(value):
            raise ComponentError(f'{self.instance_name}: "{name}" is {what} and cannot be set')
        return setter

    # -- values (exceptions are refusals: FmiInstance returns fmi2Error) -------------------------
    def _variable(self, vr: int, kind: str):
        variable = self.vars.get(vr)
        if variable is None:
            raise ComponentError(f"{self.instance_name}: no variable has value reference {vr} "
                                 f"(0..{len(self.vars) - 1})")
        if not isinstance(variable, _VARIABLE_TYPES[kind]):
            raise ComponentError(f'{self.instance_name}: value reference {vr} ("{variable.name}") '
                                 f"is not a {kind} variable")
        return variable

    def get_values(self, kind: str, vrs: list[int]) -> list[Any]:
        convert = {"Real": float, "Integer": int, "Boolean": bool, "String": str}[kind]
        variables = [self._variable(vr, kind) for vr in vrs]
        return [convert(v.getter()) for v in variables]

    def set_values(self, kind: str, vrs: list[int], values: list[Any], fmi_state: str) -> None:
        """Check every value first, then apply them all (a refused call changes nothing)."""
        variables = [self._variable(vr, kind) for vr in vrs]
        plan = []
        for variable, value in zip(variables, values):
            if kind == "Boolean":
                value = bool(value)
            if kind == "String" and value is None:
                raise ComponentError(f'{self.instance_name}: "{variable.name}": a NULL string')
            port = self.port_by_name.get(variable.name)
            if port is None or port.causality == "output":
                variable.setter(value)  # raises: a local or an output
            fixed_now = fmi_state not in ("instantiated", "initialization")
            if port.causality == "parameter" and fixed_now:
                raise ComponentError(
                    f'{self.instance_name}: parameter "{port.name}" is fixed: it can only be set '
                    "before fmi2ExitInitializationMode")
            plan.append((port, check_value(self.instance_name, port, value)))
        parameters = {port.name: value for port, value in plan if port.causality == "parameter"}
        if parameters:
            staged = {**self.staged_parameters, **parameters}
            self.component._build_parameters(staged)  # the dataclass's own checks, or raises
        for port, value in plan:
            if port.causality == "parameter":
                self._set_parameter(port, value)
            else:
                self._set_input(port, value)

    def _set_parameter(self, port: Port, value: Any) -> None:
        if self.staged_parameters.get(port.name, port.start) != value:
            self.stale = True
        self.staged_parameters[port.name] = value

    def _set_input(self, port: Port, value: Any) -> None:
        if self.running:
            self.component.set_inputs({port.name: value})
            return
        value = check_value(self.instance_name, port, value)
        if self.component.inputs.get(port.name) != value:
            self.stale = True
        self.inputs_set[port.name] = value
        self.component.inputs[port.name] = value

    def _output_value(self, port: Port) -> Any:
        if self.initializing and self.stale:
            self._provisional_initialize()
        value = self.component.outputs[port.name]
        return _TYPE_DEFAULTS[port.type] if value is None else value

    def summary(self) -> dict:
        summary = getattr(self.component, "summary", None)
        if summary is None or not self.component.initialized:
            return {}
        return _plain(summary())

    def _summary_json(self) -> str:
        """summary() as JSON; a summary that raises gives {SUMMARY_ERROR_KEY: why} (the run
        goes on)."""
        try:
            return json.dumps(self.summary(), allow_nan=False)
        except Exception as error:  # noqa: BLE001 - reported by the host, never fails the FMU
            return json.dumps({SUMMARY_ERROR_KEY: f"{type(error).__name__}: {error}"})

    # -- lifecycle ------------------------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None):
        start = on_nanosecond_grid(float(start_time))
        if start != self.start_time:
            self.stale = True
        self.start_time = start

    def enter_initialization_mode(self):
        self.initializing = True

    def _initialize_component(self) -> None:
        """(Re-)initialise the component from the parameters and inputs set so far.

        In initialization mode a host may read outputs, set inputs from other FMUs' outputs and
        read again (libcosim iterates so); each read after a change initialises a fresh component
        instance, so the outputs at t0 are those of a component initialised with the inputs it
        finally holds, as under the native master. Most hosts (FMPy, the native master's FMU
        instances) read nothing before fmi2ExitInitializationMode: one initialisation.
        The inputs set through FMI are given with `set_inputs`, as the native master gives a
        Python component the outputs of the instances initialised before it: a component that
        computes its first outputs from given inputs (the NMPC's first torques) does so here too.
        """
        component = self.component
        if component.initialized:
            fresh = self.component_class(self.instance_name)
            component.terminate()
            component = self.component = fresh
        if self.staged_parameters:
            component.set_parameters(dict(self.staged_parameters))
        if self.inputs_set:
            component.set_inputs(dict(self.inputs_set))
        component.initialize(self.start_time)
        self.initializations += 1
        self.stale = False

    def _provisional_initialize(self) -> None:
        """An output read in initialization mode: initialise with the inputs set so far. These
        may still be other FMUs' start values (libcosim's first iterations), with which a
        component may well fail (a singular posture...): then its outputs stay as they are, and
        it is initialised again with the next inputs, at the latest in
        fmi2ExitInitializationMode, where a failure counts."""
        try:
            self._initialize_component()
        except Exception as error:  # noqa: BLE001 - provisional: retried with later inputs
            self.provisional_error = f"{type(error).__name__}: {error}"
            self.stale = True
            if not self.component.initialized:
                self.component = self.component_class(self.instance_name)
                self.component.inputs.update(self.inputs_set)

    def exit_initialization_mode(self):
        if self.stale or not self.component.initialized:
            self._initialize_component()
        self.initializing = False
        self.running = True
        self.initial_values_json = json.dumps(
            {"inputs": _plain(self.component.inputs), "outputs": _plain(self.component.outputs),
             "initializations": self.initializations})

    def do_step(self, current_time: float, step_size: float) -> bool:
        self.component.do_step(on_nanosecond_grid(float(current_time)),
                               on_nanosecond_grid(float(step_size)))
        return True

    def termination_reason(self) -> str | None:
        """Why the component's run has ended (a terminal output is set), or None."""
        outputs = self.component.outputs
        ended = [p for p in self.terminal_ports if outputs.get(p.name)]
        if not ended:
            return None
        texts = [f"{p.name} = {outputs[p.name]!r}" for p in ended]
        texts += [f"{p.name} = {outputs[p.name]!r}" for p in self.ports
                  if p.causality == "output" and p.type == "String" and outputs.get(p.name)]
        return f"{self.instance_name} ended its run: " + ", ".join(texts)

    def terminate(self):
        self.running = False
        self.initializing = False
        try:
            self.component.terminate()
        except BaseException as error:  # recorded; terminate must not fail the host
            self.report("terminate", error)

    # -- FMU state: plain data (fmus/state_data.py), never a pickle ---------------------------
    def _component_state(self) -> Any:
        """The component's snapshot as data: `get_state_data()`, or the bytes of a component
        that keeps its own get_state (it decodes them itself)."""
        if type(self.component).get_state is Component.get_state:
            return {"data": self.component.get_state_data()}
        return {"bytes": bytes(self.component.get_state())}

    def _restore_component_state(self, state: dict) -> None:
        if "data" in state:
            self.component.set_state_data(state["data"])
        else:
            self.component.set_state(state["bytes"])

    def get_fmu_state(self, payload: dict) -> bytes:
        snapshot = {
            "component": self.spec["component"], "running": self.running,
            "initializing": self.initializing, "start_time": self.start_time,
            "parameters": dict(self.staged_parameters), "inputs_set": dict(self.inputs_set),
            "initial_values_json": self.initial_values_json, "payload": payload,
            "component_state": self._component_state() if self.running else None}
        try:
            return encode_state(snapshot, self.spec.get("guid") or "",
                                self.spec["port_table_digest"])
        except StateDataError as error:
            raise ComponentError(f"{self.instance_name}: the state of {self.spec['component']} "
                                 f"cannot be saved as data: {error}") from error

    def check_fmu_state(self, data: bytes) -> dict:
        """The snapshot in serialized state bytes: the header (format, GUID, port table) is
        checked before the body is read, and the body is data only (JSON, no pickle)."""
        try:
            snapshot = decode_state(data, self.spec.get("guid") or "",
                                    self.spec["port_table_digest"])
        except (StateDataError, RecursionError) as error:
            raise ComponentError(f"{self.instance_name}: not an FMU state of this FMU: "
                                 f"{error}") from None
        expected = {"component", "running", "initializing", "start_time", "parameters",
                    "inputs_set", "initial_values_json", "payload", "component_state"}
        if not isinstance(snapshot, dict) or set(snapshot) != expected:
            raise ComponentError(f"{self.instance_name}: the FMU state does not hold the fields "
                                 f"of a state of {self.spec['component']}")
        return snapshot

    def set_fmu_state(self, data: bytes) -> dict:
        snapshot = self.check_fmu_state(data)
        if snapshot["running"]:
            if not self.component.initialized:
                self.component = self.component_class(self.instance_name)
                if snapshot["parameters"]:
                    self.component.set_parameters(dict(snapshot["parameters"]))
                self.component.initialize(snapshot["start_time"])
            self._restore_component_state(snapshot["component_state"])
        else:
            if self.component.initialized:
                self.component.terminate()
            self.component = self.component_class(self.instance_name)
            self.component.inputs.update(snapshot["inputs_set"])
            self.stale = True
        self.start_time = snapshot["start_time"]
        self.staged_parameters = dict(snapshot["parameters"])
        self.inputs_set = dict(snapshot["inputs_set"])
        self.initial_values_json = snapshot["initial_values_json"]
        self.running = snapshot["running"]
        self.initializing = snapshot["initializing"]
        return snapshot["payload"]

    # -- model description ---------------------------------------------------------------------
    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        root = super().to_xml(model_options or {})
        ports = {p.name: p for p in self.ports}
        units = sorted({p.unit for p in self.ports if p.unit and p.type == "Real"})
        if units:
            definitions = Element("UnitDefinitions")
            for unit in units:
                element = SubElement(definitions, "Unit", {"name": unit})
                if unit in BASE_UNITS:
                    SubElement(element, "BaseUnit", BASE_UNITS[unit])
            position = list(root).index(root.find("CoSimulation")) + 1
            root.insert(position, definitions)
        index = {}
        for i, variable in enumerate(root.iter("ScalarVariable"), start=1):
            index[variable.get("name")] = i
            port = ports.get(variable.get("name"))
            if port is None:
                continue
            element = variable.find(port.type)
            if port.causality == "output":
                element.attrib.pop("start", None)
                variable.set("initial", "calculated")
            elif port.type == "Real" and port.start is not None:
                element.set("start", repr(float(port.start)))  # pythonfmu writes 16 digits only
            if port.type == "Real" and port.unit:
                element.set("unit", port.unit)
            if port.type in ("Real", "Integer"):
                for attribute, bound in (("min", port.minimum), ("max", port.maximum)):
                    if bound is not None:
                        element.set(attribute, _number_text(port.type, bound))
        root.remove(root.find("ModelStructure"))
        structure = SubElement(root, "ModelStructure")
        outputs = [p for p in self.ports if p.causality == "output"]
        knowns = " ".join(str(index[p.name]) for p in self.ports
                          if p.causality in ("input", "parameter"))
        if outputs:
            # after a step, outputs depend on no input directly (no direct feedthrough: they
            # change only in fmi2DoStep); at initialisation, on every input and parameter
            listed = SubElement(structure, "Outputs")
            for port in outputs:
                SubElement(listed, "Unknown", {"index": str(index[port.name]), "dependencies": ""})
            initial = SubElement(structure, "InitialUnknowns")
            for port in outputs:
                SubElement(initial, "Unknown", {"index": str(index[port.name]),
                                                "dependencies": knowns})
        return root

    # -- errors -----------------------------------------------------------------------------
    def report(self, phase: str, error: BaseException, time: float | None = None,
               loud: bool = True) -> None:
        """Keep a failure for hosts in this process; `loud`: also its traceback to stderr."""
        if not loud and isinstance(error, ComponentError):
            return
        at = f" at t = {time:.9g} s" if time is not None else ""
        spec = self.spec.get("component", "?")
        message = f"{type(error).__name__}: {error}"
        text = "".join(traceback.format_exception(error))
        shared = _registry()
        with shared.lock:
            shared.errors[self.instance_name] = {"phase": phase, "message": message,
                                                 "traceback": text, "component": spec,
                                                 "type": type(error).__name__}
        sys.stderr.write(f"[biped-cosim FMU {self.instance_name} ({spec})] {phase}{at} failed: "
                         f"{message}\n{text}")
        sys.stderr.flush()

    def log_message(self, message: str, status: Fmi2Status = Fmi2Status.ok) -> None:
        self.log(message, status)


def _number_text(port_type: str, value: float) -> str:
    if port_type == "Integer":
        return str(int(value))
    return repr(float(value))


def _plain(value: Any) -> Any:
    """JSON-ready data (numpy to Python, non-finite floats to None)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "tolist") and callable(value.tolist):
        return _plain(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return repr(value)
