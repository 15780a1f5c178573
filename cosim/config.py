"""The system config: a TOML file naming component instances, their parameters and connections.

This module reads a config (a TOML file, or the same structure as a dict) into typed, frozen
objects and checks its *shape*: known keys, right value kinds. What the names mean (components,
ports, units, drivers, the time grid) is checked by `biped_cosim.cosim.checking`, which needs the
port tables. Every problem is collected as an `Issue`; nothing is instantiated here. The schema,
annotated:

    name = "oscillator_pd"            # optional label, copied to run.json
    description = "..."               # optional
    start_time = 0.0                  # s (default 0)
    stop_time = 3.0                   # s, required (or given with --stop-time / stop_time=)
    macro_step = 0.030                # s, the communication step (default 0.030)
    algorithm = "gauss-seidel"        # or "jacobi" (default "gauss-seidel")
    order = ["plant", "controller"]   # stepping order (default: instances in file order)
    connections = ["plant.position -> controller.position",   # "instance.port -> instance.port";
                   "controller.u -> plant.u"]                 # vector names expand u[1]..u[n]
    record = ["plant.*", "controller.force"]   # default: every output of every instance

    [instances.plant]
    component = "oscillator"          # a registered name, "module:Class" or "path/to/model.fmu"
    parameters = { mass = 1.0, "initial_state[2]" = 0.0 }  # by port name, or a list for a vector
    inputs = { force = 0.0 }          # constant values of unconnected inputs (optional)

    [[stop_when]]
    port = "plant.limit_exceeded"     # a Boolean output: stop when it becomes true;
    reason = "left the track"         # Real/Integer outputs take above = x and/or below = y
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

from biped_cosim.interface.component import suggest
from biped_cosim.cosim.issues import ConfigError, Issue

DEFAULT_MACRO_STEP_S = 0.030
ALGORITHMS = ("gauss-seidel", "jacobi")

TOP_LEVEL_KEYS = ("extends", "name", "description", "start_time", "stop_time", "macro_step",
                  "algorithm", "order", "connections", "record", "instances", "stop_when")
INSTANCE_KEYS = ("component", "parameters", "inputs")
STOP_KEYS = ("port", "above", "below", "reason")

INSTANCE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_CONNECTION = re.compile(r"\s*([^\s.]+)\.(\S+)\s*->\s*([^\s.]+)\.(\S+)\s*\Z")


@dataclass(frozen=True)
class InstanceConfig:
    """One component instance: where its component comes from and the values given to it."""

    name: str
    component: str
    parameters: Mapping[str, Any] = field(default_factory=dict)
    inputs: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ConnectionConfig:
    """`source_instance.source_port -> target_instance.target_port` as written (and its index)."""

    text: str
    index: int
    source_instance: str
    source_port: str
    target_instance: str
    target_port: str


@dataclass(frozen=True)
class StopConditionConfig:
    """Stop the run when `port` (an "instance.port" output) becomes true / goes above or below."""

    port: str
    index: int
    above: float | None = None
    below: float | None = None
    reason: str | None = None


@dataclass(frozen=True)
class Override:
    """A parameter value set from outside the file (`--set plant.mass=2.0`)."""

    instance: str
    parameter: str
    value: Any
    text: str
    raw: str | None = None   # the VALUE text as typed (a String parameter takes it as it is)


@dataclass(frozen=True)
class SystemConfig:
    """A parsed (not yet validated) system config. Times are in seconds as written."""

    file: str
    base_dir: Path
    instances: Mapping[str, InstanceConfig]
    connections: tuple[ConnectionConfig, ...] = ()
    name: str = ""
    description: str = ""
    start_time: Any = 0.0
    stop_time: Any = None
    macro_step: Any = DEFAULT_MACRO_STEP_S
    algorithm: str = "gauss-seidel"
    order: tuple[str, ...] | None = None
    record: tuple[str, ...] | None = None
    stop_when: tuple[StopConditionConfig, ...] = ()
    overrides: tuple[Override, ...] = ()
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def with_overrides(self, overrides: tuple[Override, ...] = (),
                       stop_time: Any = None) -> "SystemConfig":
        """A copy with more parameter overrides and, if given, another stop time."""
        changes: dict[str, Any] = {"overrides": self.overrides + tuple(overrides)}
        if stop_time is not None:
            changes["stop_time"] = stop_time
        return replace(self, **changes)


def merge_config(base: Mapping[str, Any], child: Mapping[str, Any]) -> dict:
    """`child` over `base`: tables merge key by key (recursively), any other value replaces."""
    merged = dict(base)
    for key, value in child.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = merge_config(merged[key], value)
        else:
            merged[key] = value
    return merged


#: the longest `extends` chain followed (a longer one is an error naming the file)
MAX_EXTENDS_DEPTH = 64


def read_config_file(path: str | Path, _chain: tuple[Path, ...] = ()) -> dict:
    """A config file's dict with its `extends = "base.toml"` chain resolved (relative paths are
    relative to the extending file). Scenario configs use it to change only what differs.
    The chain is followed in a loop (no recursion); a loop, a missing base (named with the file
    that extends it) or a chain deeper than MAX_EXTENDS_DEPTH is a ConfigError. An `.ssp` file
    (SSP 1.0) reads as the config it describes (cosim.sources.ssp_config)."""
    path = Path(path)
    if path.suffix.lower() == ".ssp":  # an SSP 1.0 archive: its FMUs as instances
        return _read_ssp(path)
    layers = [read_toml(path)]
    chain = [path.resolve()]
    while "extends" in layers[-1]:
        current = chain[-1]
        base_name = layers[-1].pop("extends")
        if not isinstance(base_name, str):
            _extends_error(current, f"extends needs a file name, got {base_name!r}")
        base_path = (current.parent / base_name).resolve()
        if base_path in chain:
            _extends_error(current, f"extends loops back to {base_path}")
        if len(chain) > MAX_EXTENDS_DEPTH:
            _extends_error(path, f"the extends chain is deeper than {MAX_EXTENDS_DEPTH} files "
                                 f"(at {current})")
        if not base_path.is_file():
            _extends_error(current, f'extends = "{base_name}": no such file {base_path}')
        layers.append(_read_ssp(base_path) if base_path.suffix.lower() == ".ssp"
                      else read_toml(base_path))
        chain.append(base_path)
    merged: dict = {}
    for layer in reversed(layers):
        merged = merge_config(merged, layer)
    return merged


def _read_ssp(path: Path) -> dict:
    """The config an .ssp archive describes (it extends nothing); a ConfigError names it."""
    from biped_cosim.cosim.sources import SourceError, ssp_config
    try:
        return ssp_config(path)
    except SourceError as error:
        raise ConfigError([Issue("error", str(error), file=str(path))],
                          headline=f"{path}: cannot read the system") from None


def _extends_error(file: Path, message: str):
    raise ConfigError([Issue("error", message, file=str(file), where="extends")],
                      headline=f"{file}: cannot read the system config")


def read_toml(path: str | Path) -> dict:
    """The raw dict of a TOML config file; ConfigError naming the file on a syntax error."""
    path = Path(path)
    try:
        with path.open("rb") as stream:
            return tomllib.load(stream)
    except FileNotFoundError:
        raise ConfigError([Issue("error", f"config file not found: {path}", file=str(path))],
                          headline=f"{path}: cannot read the system config") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, IsADirectoryError) as error:
        raise ConfigError([Issue("error", f"not valid TOML: {error}", file=str(path))],
                          headline=f"{path}: cannot read the system config") from None


def parse_config(data: Mapping[str, Any], file: str = "<config>",
                 base_dir: Path | None = None) -> tuple[SystemConfig, list[Issue]]:
    """Typed config objects from the raw dict, and every shape problem found on the way."""
    issues: list[Issue] = []

    def problem(message, where=None, instance=None, port=None, severity="error"):
        issues.append(Issue(severity, message, file=file, instance=instance, port=port,
                            where=where))

    if not isinstance(data, Mapping):
        problem(f"a system config is a table of keys, got {type(data).__name__}")
        data = {}
    for key in data:
        if key not in TOP_LEVEL_KEYS:
            problem(f'unknown key "{key}"{suggest(key, TOP_LEVEL_KEYS)}; known keys: '
                    f"{', '.join(TOP_LEVEL_KEYS)}", where=key)

    def text(key, default=""):
        value = data.get(key, default)
        if not isinstance(value, str):
            problem(f'"{key}" must be a string, got {value!r}', where=key)
            return default
        return value

    def string_list(key) -> tuple[str, ...] | None:
        if key not in data:
            return None
        value = data[key]
        if not isinstance(value, list) or not all(isinstance(item, str) for item in value):
            problem(f'"{key}" must be a list of strings, got {value!r}', where=key)
            return None
        return tuple(value)

    instances = _parse_instances(data.get("instances"), problem)
    connections = _parse_connections(data.get("connections", []), problem)
    stop_when = _parse_stop_when(data.get("stop_when", []), problem)

    algorithm = text("algorithm", "gauss-seidel")
    config = SystemConfig(
        file=file, base_dir=base_dir or Path.cwd(), instances=instances, connections=connections,
        name=text("name"), description=text("description"),
        start_time=data.get("start_time", 0.0), stop_time=data.get("stop_time"),
        macro_step=data.get("macro_step", DEFAULT_MACRO_STEP_S), algorithm=algorithm,
        order=string_list("order"), record=string_list("record"), stop_when=stop_when,
        raw=dict(data))
    return config, issues


def _parse_instances(value, problem) -> dict[str, InstanceConfig]:
    instances: dict[str, InstanceConfig] = {}
    if value is None:
        problem('no [instances] table: a system needs at least one component instance',
                where="instances")
        return instances
    if not isinstance(value, Mapping):
        problem(f'"instances" must be a table of instance tables, got {value!r}', where="instances")
        return instances
    if not value:
        problem("[instances] is empty: a system needs at least one component instance",
                where="instances")
    for name, table in value.items():
        where = f"instances.{name}"
        if not INSTANCE_NAME.match(name):
            problem(f'instance name "{name}" must be an identifier (letters, digits, _; no dots)',
                    where=where, instance=name)
        if not isinstance(table, Mapping):
            problem(f'[{where}] must be a table with "component", got {table!r}', where=where,
                    instance=name)
            continue
        for key in table:
            if key not in INSTANCE_KEYS:
                problem(f'instance "{name}": unknown key "{key}"{suggest(key, INSTANCE_KEYS)}; '
                        f"known keys: {', '.join(INSTANCE_KEYS)}", where=f"{where}.{key}",
                        instance=name)
        component = table.get("component")
        if component is None:
            problem(f'instance "{name}" has no "component" ("module:Class" or a .fmu path)',
                    where=where, instance=name)
            component = ""
        elif not isinstance(component, str):
            problem(f'instance "{name}": "component" must be a string, got {component!r}',
                    where=f"{where}.component", instance=name)
            component = ""
        tables = {}
        for key in ("parameters", "inputs"):
            sub = table.get(key, {})
            if not isinstance(sub, Mapping):
                problem(f'instance "{name}": "{key}" must be a table of port = value, got {sub!r}',
                        where=f"{where}.{key}", instance=name)
                sub = {}
            tables[key] = dict(sub)
        instances[name] = InstanceConfig(name, component, tables["parameters"], tables["inputs"])
    return instances


def parse_connection(text: str, index: int = 0) -> ConnectionConfig | None:
    """A connection from "a.port -> b.port", or None when the text does not have that form."""
    match = _CONNECTION.match(text) if isinstance(text, str) else None
    if match is None:
        return None
    return ConnectionConfig(text.strip(), index, *match.groups())


def _parse_connections(value, problem) -> tuple[ConnectionConfig, ...]:
    if not isinstance(value, list):
        problem(f'"connections" must be a list of "instance.port -> instance.port" strings, '
                f"got {value!r}", where="connections")
        return ()
    connections = []
    for index, item in enumerate(value):
        connection = parse_connection(item, index)
        if connection is None:
            problem(f'connection {item!r} must read "instance.port -> instance.port"',
                    where=f"connections[{index}]")
            continue
        connections.append(connection)
    return tuple(connections)


def _parse_stop_when(value, problem) -> tuple[StopConditionConfig, ...]:
    if isinstance(value, Mapping):
        value = [value]
    if not isinstance(value, list):
        problem(f'"stop_when" must be an array of tables ([[stop_when]]), got {value!r}',
                where="stop_when")
        return ()
    conditions = []
    for index, table in enumerate(value):
        where = f"stop_when[{index}]"
        if not isinstance(table, Mapping):
            problem(f"each [[stop_when]] must be a table, got {table!r}", where=where)
            continue
        for key in table:
            if key not in STOP_KEYS:
                problem(f'unknown key "{key}" in [[stop_when]]{suggest(key, STOP_KEYS)}; known '
                        f"keys: {', '.join(STOP_KEYS)}", where=f"{where}.{key}")
        port = table.get("port")
        if not isinstance(port, str):
            problem(f'[[stop_when]] needs port = "instance.port", got {port!r}', where=where)
            continue
        bounds = {}
        for key in ("above", "below"):
            bound = table.get(key)
            if bound is not None and (isinstance(bound, bool) or not isinstance(bound, (int, float))
                                      or not math.isfinite(bound)):
                problem(f'[[stop_when]] "{key}" must be a finite number, got {bound!r}',
                        where=f"{where}.{key}")
                bound = None
            bounds[key] = None if bound is None else float(bound)
        reason = table.get("reason")
        if reason is not None and not isinstance(reason, str):
            problem(f'[[stop_when]] "reason" must be a string, got {reason!r}',
                    where=f"{where}.reason")
            reason = None
        conditions.append(StopConditionConfig(port, index, bounds["above"], bounds["below"],
                                              reason))
    return tuple(conditions)


def parse_value(text: str) -> Any:
    """A --set value: a TOML literal when it is one (1, 0.5, true, [1, 2], "s"), else the string."""
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text


def parse_override(text: str) -> Override:
    """`INSTANCE.PARAM=VALUE` (PARAM may be `name[i]`); ValueError with the expected form."""
    name, sep, value = text.partition("=")
    instance, dot, parameter = name.strip().partition(".")
    if not sep or not dot or not instance or not parameter:
        raise ValueError(f'--set "{text}" must read INSTANCE.PARAMETER=VALUE '
                         f'(e.g. plant.initial_theta[2]=0.1)')
    return Override(instance, parameter.strip(), parse_value(value.strip()), text, value.strip())


def load_config(source: "str | Path | Mapping[str, Any] | SystemConfig",
                base_dir: Path | None = None) -> tuple[SystemConfig, list[Issue]]:
    """Parse a config from a TOML path, a dict of the same structure, or pass a SystemConfig on."""
    if isinstance(source, SystemConfig):
        return source, []
    if isinstance(source, (str, Path)):
        path = Path(source)
        return parse_config(read_config_file(path), file=str(path), base_dir=path.resolve().parent)
    return parse_config(source, file="<config>", base_dir=base_dir)
