"""What a co-simulation component is in this project.

A component declares one table of ports (`Port`): inputs, outputs and parameters, each an
FMI-style scalar (vectors are flattened to `name[1]`..`name[n]`). Its parameters live in a frozen
dataclass (`Component.Parameters`); each dataclass field is a parameter port (a tuple field of
length n gives the ports `field[1]`..`field[n]`). The same table drives the co-simulation master
(`cosim/`) and the FMU wrappers (`fmus/`), which know a component only through it.

Lifecycle (close to FMI 2.0 co-simulation)::

    c = Plant("plant")                       # instantiate (cheap, no heavy work)
    c.set_parameters({"stairs": "0.15:0.35"})   # any number of times, before initialize
    c.initialize(start_time=0.0)             # builds models, computes initial outputs
    loop:
        c.set_inputs({...}); c.do_step(t, h); c.get_outputs()
    state = c.get_state(); ...; c.set_state(state)   # optional save / restore
    c.terminate()

Errors raise `ComponentError` (or a subclass) whose message names the component instance and the
port, parameter or value that is wrong.

What a component requires of the master is declared on its class and checked before anything
runs (`biped_cosim.cosim.checking`): `macro_step_parameter` (the parameter, in s, the macro step
must equal), `required_inputs` (inputs a connection must drive: their start value is only a
placeholder), `recommended_inputs` (inputs left unconnected only with a warning, and why) and
`input_delay_parameter`. `report_activity(text)` lets a component say what a long call is doing
(a first compile); the master shows it on its progress line.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import contextlib
import pickle
import threading
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Literal, Mapping

Causality = Literal["input", "output", "parameter"]
PortType = Literal["Real", "Integer", "Boolean", "String"]

_PYTHON_TYPES: dict[str, tuple[type, ...]] = {
    "Real": (float, int),
    "Integer": (int,),
    "Boolean": (bool,),
    "String": (str,),
}


_ACTIVITY = threading.local()


def report_activity(text: str) -> None:
    """Say what a long component call is doing ("compiling the NMPC ..."); shown by the master
    running this thread's component (nothing happens when no one listens)."""
    listener = getattr(_ACTIVITY, "listener", None)
    if listener is not None:
        try:
            listener(text)
        except Exception:  # noqa: BLE001 - a progress display never breaks a component
            pass


@contextlib.contextmanager
def activity_listener(listener: Callable[[str], None]):
    """Within the block, `report_activity` calls of this thread go to `listener`."""
    previous = getattr(_ACTIVITY, "listener", None)
    _ACTIVITY.listener = listener
    try:
        yield
    finally:
        _ACTIVITY.listener = previous


class ComponentError(Exception):
    """A component was used wrongly (unknown port, bad value, wrong lifecycle step)."""


class ComponentStepError(ComponentError):
    """A component could not complete a step (NaN state, failed integration...)."""


@dataclass(frozen=True)
class Port:
    """One FMI-style scalar variable of a component.

    `unit` is an SI unit string ("rad", "rad/s", "N.m", "m", "1" for dimensionless, "" for
    non-physical values such as flags and strings). `start` is the value an input takes when no
    connection drives it (None: the input must be connected) and the initial value of outputs.
    `terminal` (outputs only): once true or non-zero, the component's run has ended (a plant that
    fell); the FMU wrapper then ends its run the FMI way (fmi2Discard, fmi2Terminated).
    """

    name: str
    causality: Causality
    type: PortType = "Real"
    unit: str = ""
    start: Any = None
    description: str = ""
    minimum: float | None = None
    maximum: float | None = None
    terminal: bool = False


def vector_ports(name: str, size: int, causality: Causality, unit: str, description: str,
                 start: float | None = 0.0, type: PortType = "Real") -> tuple[Port, ...]:
    """Ports `name[1]`..`name[size]` (1-based, as FMI tools and the paper count)."""
    return tuple(
        Port(f"{name}[{i + 1}]", causality, type, unit, start, f"{description} ({i + 1} of {size})")
        for i in range(size)
    )


def suggest(name: str, candidates) -> str:
    """' (did you mean "x"?)' for the closest candidate, or ''. A misspelt first word of a long
    name counts too ("frictoin" finds "friction_coefficient")."""
    candidates = [str(c) for c in candidates]
    close = difflib.get_close_matches(name, candidates, n=1, cutoff=0.6)
    if not close:
        heads: dict[str, str] = {}
        for candidate in candidates:
            words = candidate.split("_")
            for n in range(1, len(words)):
                heads.setdefault("_".join(words[:n]), candidate)
        match = difflib.get_close_matches(name, list(heads), n=1, cutoff=0.75)
        close = [heads[match[0]]] if match else []
    return f' (did you mean "{close[0]}"?)' if close else ""


def check_value(owner: str, port: Port, value: Any) -> Any:
    """Return `value` converted to the port's type, or raise ComponentError naming it."""
    where = f'{owner}: "{port.name}"'
    if port.type == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ComponentError(f"{where} needs a real number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ComponentError(f"{where} must be finite, got {value!r}")
    elif port.type == "Integer":
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ComponentError(f"{where} needs an integer, got {value!r}")
    elif port.type == "Boolean":
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value in (0, 1):
            value = bool(value)
        if not isinstance(value, bool):
            raise ComponentError(f"{where} needs true or false, got {value!r}")
    elif port.type == "String":
        if not isinstance(value, str):
            raise ComponentError(f"{where} needs a string, got {value!r}")
    if port.minimum is not None and value < port.minimum:
        raise ComponentError(f"{where} = {value!r} is below its minimum {port.minimum}")
    if port.maximum is not None and value > port.maximum:
        raise ComponentError(f"{where} = {value!r} is above its maximum {port.maximum}")
    return value


def parameter_field(default: Any, unit: str = "", description: str = "",
                    minimum: float | None = None, maximum: float | None = None):
    """A dataclass field that is also a parameter port (unit, description and range in metadata)."""
    meta = {"unit": unit, "description": description, "minimum": minimum, "maximum": maximum}
    if isinstance(default, (list, dict)):
        raise TypeError("use a tuple for vector parameters")
    return dataclasses.field(default=default, metadata=meta)


def _port_type_of(value: Any) -> PortType:
    if isinstance(value, bool):
        return "Boolean"
    if isinstance(value, int):
        return "Integer"
    if isinstance(value, float):
        return "Real"
    if isinstance(value, str):
        return "String"
    raise TypeError(f"unsupported parameter type {type(value).__name__}")


def parameter_ports(parameters_class: type) -> tuple[Port, ...]:
    """The parameter ports of a frozen parameters dataclass (tuple fields are flattened)."""
    ports = []
    defaults = parameters_class()
    for field in dataclasses.fields(parameters_class):
        meta = field.metadata
        value = getattr(defaults, field.name)
        common = dict(unit=meta.get("unit", ""), minimum=meta.get("minimum"),
                      maximum=meta.get("maximum"))
        if isinstance(value, tuple):
            for i, item in enumerate(value):
                ports.append(Port(f"{field.name}[{i + 1}]", "parameter", _port_type_of(item),
                                  start=item,
                                  description=f"{meta.get('description', '')} "
                                              f"({i + 1} of {len(value)})",
                                  **common))
        else:
            ports.append(Port(field.name, "parameter", _port_type_of(value), start=value,
                              description=meta.get("description", ""), **common))
    return tuple(ports)


@dataclass(frozen=True)
class NoParameters:
    """Parameters of a component that has none."""


class Component:
    """Base class of every co-simulation component.

    Subclasses set `Parameters` (a frozen dataclass built with `parameter_field`) and
    `signal_ports` (inputs and outputs), and implement `_initialize`, `_do_step` and, when they have
    internal state beyond their attributes, `_get_state`/`_set_state`. They read inputs from
    `self.inputs` (a dict of port name to value) and write outputs to `self.outputs`.
    """

    Parameters: ClassVar[type] = NoParameters
    signal_ports: ClassVar[tuple[Port, ...]] = ()
    #: the Integer parameter (macro steps) through which the component predicts over a delay of its
    #: inputs, or None: a master whose stepping delays every link by one step (Jacobi) sets it to
    #: 1 unless the config sets it
    input_delay_parameter: ClassVar[str | None] = None
    #: the Real parameter (s) the master's macro step must equal, or None (any macro step); a
    #: class that does not set it takes its Parameters class's `macro_step_parameter`, if any
    #: (the parameters dataclass then says which of its fields is the sampling time)
    macro_step_parameter: ClassVar[str | None] = None
    #: inputs (or vector names: "theta" for theta[1]..theta[n]) that a connection must drive;
    #: their start values are placeholders the component cannot work from
    required_inputs: ClassVar[tuple[str, ...]] = ()
    #: inputs that should be connected, with the reason: left unconnected, a warning says it
    recommended_inputs: ClassVar[Mapping[str, str]] = {}

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "macro_step_parameter" not in cls.__dict__:
            declared = getattr(cls.Parameters, "macro_step_parameter", None)
            if declared is not None:
                cls.macro_step_parameter = declared

    def __init__(self, name: str = "component"):
        self.name = name
        self._parameter_values: dict[str, Any] = {}
        self.parameters = self.Parameters()
        self.initialized = False
        self.terminated = False
        self.inputs_given = False  # set_inputs() was called (before initialize: FMI's set-up)
        self.inputs: dict[str, Any] = {p.name: p.start for p in self.input_ports()}
        self.outputs: dict[str, Any] = {p.name: p.start for p in self.output_ports()}

    # -- the port table -------------------------------------------------------------------
    @classmethod
    def ports(cls) -> tuple[Port, ...]:
        """The whole port table: parameters first, then inputs and outputs."""
        return parameter_ports(cls.Parameters) + tuple(cls.signal_ports)

    @classmethod
    def port_map(cls) -> dict[str, Port]:
        return dict(cls._port_table())

    @classmethod
    def _port_table(cls) -> dict[str, Port]:
        """`port_map()` built once per class (the port table is static) and shared: read only."""
        table = cls.__dict__.get("_port_table_cache")
        if table is None:
            table = {p.name: p for p in cls.ports()}
            cls._port_table_cache = table
        return table

    @classmethod
    def input_ports(cls) -> tuple[Port, ...]:
        return tuple(p for p in cls.signal_ports if p.causality == "input")

    @classmethod
    def output_ports(cls) -> tuple[Port, ...]:
        return tuple(p for p in cls.signal_ports if p.causality == "output")

    def _port(self, name: str, causality: Causality) -> Port:
        port = self._port_table().get(name)
        if port is None or port.causality != causality:
            names = [p.name for p in self.ports() if p.causality == causality]
            kind = "an input" if causality == "input" else f"a {causality}"
            if port is not None:
                raise ComponentError(f'{self.name}: "{name}" is {port.causality} port, not {kind}')
            raise ComponentError(f'{self.name}: no {causality} named "{name}"'
                                 f"{suggest(name, names)}")
        return port

    # -- parameters ----------------------------------------------------------------------
    def set_parameters(self, values: Mapping[str, Any]) -> None:
        """Set parameters by port name (`"stairs"`, `"initial_theta[2]"`) or whole tuple field.

        Raises ComponentError naming the first bad name or value; nothing is changed then.
        """
        if self.initialized:
            raise ComponentError(f"{self.name}: parameters can only be set before initialize()")
        staged = dict(self._parameter_values)
        fields = {f.name: f for f in dataclasses.fields(self.Parameters)}
        for key, value in values.items():
            if key in fields and isinstance(getattr(self.Parameters(), key), tuple):
                default = getattr(self.Parameters(), key)
                if not isinstance(value, (list, tuple)) or len(value) != len(default):
                    raise ComponentError(
                        f'{self.name}: "{key}" needs a list of {len(default)} values, got '
                        f"{value!r}")
                for i, item in enumerate(value):
                    port = self._port(f"{key}[{i + 1}]", "parameter")
                    staged[port.name] = check_value(self.name, port, item)
            else:
                port = self._port(key, "parameter")
                staged[key] = check_value(self.name, port, value)
        self.parameters = self._build_parameters(staged)
        self._parameter_values = staged

    def _build_parameters(self, values: Mapping[str, Any]):
        kwargs: dict[str, Any] = {}
        defaults = self.Parameters()
        for field in dataclasses.fields(self.Parameters):
            default = getattr(defaults, field.name)
            if isinstance(default, tuple):
                kwargs[field.name] = tuple(values.get(f"{field.name}[{i + 1}]", d)
                                           for i, d in enumerate(default))
            else:
                kwargs[field.name] = values.get(field.name, default)
        try:
            return self.Parameters(**kwargs)
        except (ValueError, TypeError) as error:
            raise ComponentError(f"{self.name}: {error}") from error

    # -- lifecycle -----------------------------------------------------------------------
    def initialize(self, start_time: float = 0.0) -> None:
        if self.initialized:
            raise ComponentError(f"{self.name}: initialize() called twice")
        self.time = float(start_time)
        self._initialize(start_time)
        self.initialized = True

    def set_inputs(self, values: Mapping[str, Any]) -> None:
        for key, value in values.items():
            port = self._port(key, "input")
            self.inputs[key] = check_value(self.name, port, value)
        self.inputs_given = True

    def set_input(self, name: str, value: Any) -> None:
        self.set_inputs({name: value})

    def do_step(self, current_time: float, step_size: float) -> None:
        """Advance from `current_time` to `current_time + step_size` (s) with the present inputs."""
        if not self.initialized or self.terminated:
            raise ComponentError(f"{self.name}: do_step() needs initialize() first and no "
                                 "terminate()")
        if not (step_size > 0.0):
            raise ComponentError(f"{self.name}: step size must be > 0, got {step_size!r}")
        self._do_step(float(current_time), float(step_size))
        self.time = float(current_time) + float(step_size)

    def get_outputs(self) -> dict[str, Any]:
        return dict(self.outputs)

    def get_output(self, name: str) -> Any:
        return self.outputs[self._port(name, "output").name]

    def terminate(self) -> None:
        if not self.terminated:
            self.terminated = True
            self._terminate()

    # -- state save / restore -------------------------------------------------------------
    def get_state(self) -> bytes:
        """An opaque snapshot (bytes) of everything the component needs to continue, for this
        process (a pickle of `get_state_data()`: restore only snapshots you made)."""
        return pickle.dumps(self.get_state_data())

    def set_state(self, state: bytes) -> None:
        self.set_state_data(pickle.loads(state))

    def get_state_data(self) -> dict:
        """The snapshot as plain data: {"time" (s), "inputs", "outputs", "internal" (from
        `_get_state`)}; what an FMU serialises without pickle (fmus/state_data.py)."""
        return {"time": self.time, "inputs": dict(self.inputs), "outputs": dict(self.outputs),
                "internal": self._get_state()}

    def set_state_data(self, snapshot: dict) -> None:
        """Restore a `get_state_data()` snapshot."""
        self.time = snapshot["time"]
        self.inputs = dict(snapshot["inputs"])
        self.outputs = dict(snapshot["outputs"])
        self._set_state(snapshot["internal"])

    # -- to implement ---------------------------------------------------------------------
    def _initialize(self, start_time: float) -> None:
        """Build models from `self.parameters` and set the initial outputs."""

    def _do_step(self, current_time: float, step_size: float) -> None:
        raise NotImplementedError

    def _terminate(self) -> None:
        """Release resources."""

    def _get_state(self) -> Any:
        """Internal state as picklable plain data (default: a deep copy of `self._state`)."""
        return copy.deepcopy(getattr(self, "_state", None))

    def _set_state(self, internal: Any) -> None:
        self._state = copy.deepcopy(internal)
