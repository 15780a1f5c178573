"""Validation of a system config against the components' port tables, before instantiation.

`check_system` turns a parsed `SystemConfig` into a `System` (resolved sources, flat parameter
values, expanded links, recorded columns, the integer time grid) or raises one `ConfigError`
that lists every problem: unknown components, instances, ports or parameters (with a close-match
suggestion), wrong causality, type or unit mismatches, inputs with two drivers or none, bad values,
a step that does not divide the run, unknown keys. Outputs that are neither connected nor recorded
are warnings (kept in `System.warnings`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from biped_cosim.interface.component import ComponentError, Port, check_value, suggest
from biped_cosim.cosim.clock import TimeError, format_seconds, to_ticks
from biped_cosim.cosim.config import (ALGORITHMS, ConnectionConfig, Override, SystemConfig,
                                     load_config, parse_override)
from biped_cosim.cosim.issues import ConfigError, Issue
from biped_cosim.cosim.sources import ComponentSource, SourceError, resolve


@dataclass(frozen=True)
class InstancePlan:
    """An instance ready to be made: its source, port table and the values to give it."""

    name: str
    component: str
    source: ComponentSource
    ports: Mapping[str, Port]
    parameters: Mapping[str, Any]       # flat port name -> value: those set by config/overrides
    all_parameters: Mapping[str, Any]   # every parameter port: default, or the value set
    input_values: Mapping[str, Any]     # constant values of unconnected inputs

    def outputs(self) -> list[Port]:
        return [p for p in self.ports.values() if p.causality == "output"]

    def inputs(self) -> list[Port]:
        return [p for p in self.ports.values() if p.causality == "input"]


@dataclass(frozen=True)
class Link:
    """One scalar connection: the output `source.output` drives the input `target.input`."""

    source: str
    output: str
    target: str
    input: str
    text: str


@dataclass(frozen=True)
class Column:
    """A recorded port: results.csv column `instance.port`."""

    instance: str
    port: Port

    @property
    def name(self) -> str:
        return f"{self.instance}.{self.port.name}"


@dataclass(frozen=True)
class StopCondition:
    """Stop when the output `instance.port` is true (Boolean) or crosses `above` / `below`."""

    instance: str
    port: str
    type: str
    above: float | None
    below: float | None
    reason: str

    def met(self, value: Any) -> bool:
        if self.type == "Boolean":
            return bool(value)
        return ((self.above is not None and value > self.above)
                or (self.below is not None and value < self.below))


@dataclass(frozen=True)
class System:
    """A validated system: everything the master needs, nothing instantiated yet."""

    config: SystemConfig
    instances: Mapping[str, InstancePlan]   # in stepping order
    order: tuple[str, ...]
    links: tuple[Link, ...]
    columns: tuple[Column, ...]
    stop_conditions: tuple[StopCondition, ...]
    algorithm: str
    start_ticks: int
    stop_ticks: int
    step_ticks: int
    warnings: tuple[Issue, ...] = field(default=())
    #: the stop time asked for, when it is not on the time grid (the run ends at stop_ticks, the
    #: first communication point after it); None when it is
    requested_stop_ticks: int | None = None

    @property
    def n_steps(self) -> int:
        return (self.stop_ticks - self.start_ticks) // self.step_ticks

    def describe(self) -> dict:
        """The resolved system as plain data (written to run.json)."""
        return {
            "config_file": self.config.file,
            "name": self.config.name,
            "description": self.config.description,
            "algorithm": self.algorithm,
            "order": list(self.order),
            "start_time_s": format_seconds(self.start_ticks),
            "stop_time_s": format_seconds(self.stop_ticks),
            **({"requested_stop_time_s": format_seconds(self.requested_stop_ticks)}
               if self.requested_stop_ticks is not None else {}),
            "macro_step_s": format_seconds(self.step_ticks),
            "steps": self.n_steps,
            "instances": {
                name: {"component": plan.component, "kind": plan.source.kind,
                       "class": getattr(plan.source, "spec", None) if plan.source.kind == "python"
                       else None,
                       # what an FMU instance runs, as its FMU says (cosim.sources.FmuSource)
                       **({"fmu_component": getattr(plan.source, "component_spec", None)}
                          if plan.source.kind == "fmu" else {}),
                       "parameters": dict(plan.all_parameters),
                       "parameters_set": dict(plan.parameters),
                       "inputs": dict(plan.input_values)}
                for name, plan in self.instances.items()},
            "connections": [f"{link.source}.{link.output} -> {link.target}.{link.input}"
                            for link in self.links],
            "columns": [{"name": c.name, "unit": c.port.unit, "type": c.port.type,
                         "causality": c.port.causality, "description": c.port.description}
                        for c in self.columns],
            "stop_when": [{"port": f"{s.instance}.{s.port}", "above": s.above, "below": s.below,
                           "reason": s.reason} for s in self.stop_conditions],
            "overrides": [o.text for o in self.config.overrides],
            "warnings": [str(w) for w in self.warnings],
        }


def load_system(source: "str | Path | Mapping[str, Any] | SystemConfig",
                overrides: "tuple[Override, ...] | list | Mapping[str, Any]" = (),
                stop_time: Any = None) -> System:
    """Read, override and validate a system config; ConfigError lists every problem."""
    config, issues = load_config(source)
    config = config.with_overrides(_as_overrides(overrides), stop_time)
    return check_system(config, issues)


def _as_overrides(overrides) -> tuple[Override, ...]:
    if isinstance(overrides, Mapping):
        result = []
        for key, value in overrides.items():
            instance, _, parameter = str(key).partition(".")
            result.append(Override(instance, parameter, value, f"{key}={value!r}"))
        return tuple(result)
    return tuple(o if isinstance(o, Override) else parse_override(o) for o in overrides)


def vector_names(ports: Mapping[str, Port], name: str) -> list[str]:
    """[name] if it is a port, else name[1]..name[n] if those are ports, else []."""
    if name in ports:
        return [name]
    names = []
    while f"{name}[{len(names) + 1}]" in ports:
        names.append(f"{name}[{len(names) + 1}]")
    return names


def _base_names(ports) -> list[str]:
    """Port names plus the vector names they flatten (u for u[1]..u[5])."""
    names = list(ports)
    for port in list(ports):
        if port.endswith("[1]"):
            names.append(port[:-3])
    return names


class _Checker:
    def __init__(self, config: SystemConfig, issues: list[Issue]):
        self.config = config
        self.issues = list(issues)
        #: (instance, port) -> where its value was set (a config table or "--set ...")
        self.origins: dict[tuple[str, str], str] = {}
        self.requested_stop: int | None = None

    def error(self, message, *, instance=None, port=None, where=None, severity="error"):
        self.issues.append(Issue(severity, message, file=self.config.file, instance=instance,
                                 port=port, where=where))

    # -- instances, parameters, inputs --------------------------------------------------
    def sources(self) -> dict[str, ComponentSource | None]:
        sources: dict[str, ComponentSource | None] = {}
        for name, instance in self.config.instances.items():
            sources[name] = None
            if not instance.component:
                continue
            try:
                sources[name] = resolve(instance.component, self.config.base_dir)
            except SourceError as error:
                self.error(f'instance "{name}": {error}', instance=name,
                           where=f"instances.{name}.component")
        return sources

    def values(self, name: str, ports: Mapping[str, Port], table: Mapping[str, Any],
               causality: str, where: str) -> dict[str, Any]:
        """Flat, checked values for parameter or input ports given by name or vector name."""
        flat: dict[str, Any] = {}
        for key, value in table.items():
            self.value(name, ports, key, value, causality, where, flat)
        return flat

    def value(self, name, ports, key, value, causality, where, flat) -> None:
        key = str(key)
        names = vector_names(ports, key)
        kind = "parameter" if causality == "parameter" else "input"
        if not names:
            candidates = _base_names({p: q for p, q in ports.items() if q.causality == causality})
            self.error(f'instance "{name}" has no {kind} "{key}"{suggest(key, candidates)}',
                       instance=name, port=key, where=where)
            return
        wrong = [n for n in names if ports[n].causality != causality]
        if wrong:
            actual = ports[wrong[0]].causality
            hint = ("connect it or give it a value under inputs" if actual == "input"
                    else "outputs are computed by the component" if actual == "output"
                    else "set it under parameters")
            article = "an" if actual in ("input", "output") else "a"
            self.error(f'instance "{name}": "{key}" is {article} '
                       f"{actual}, not {'a' if kind == 'parameter' else 'an'} {kind} ({hint})",
                       instance=name, port=key, where=where)
            return
        if len(names) > 1 or names[0] != key:
            if not isinstance(value, (list, tuple)) or len(value) != len(names):
                self.error(f'instance "{name}": "{key}" is a vector of {len(names)} {kind}s '
                           f'({names[0]}..{names[-1]}); give a list of {len(names)} values or set '
                           f'"{names[0]}" etc., got {value!r}', instance=name, port=key,
                           where=where)
                return
            items = list(zip(names, value, strict=False))
        else:
            items = [(key, value)]
        for port_name, item in items:
            self.origins[(name, port_name)] = where
            try:
                flat[port_name] = check_value(name, ports[port_name], item)
            except ComponentError as error:
                reason = str(error).removeprefix(f"{name}: ")
                self.error(f'instance "{name}": {kind} {reason}', instance=name, port=port_name,
                           where=where)

    # -- connections --------------------------------------------------------------------
    def endpoint(self, connection: ConnectionConfig, instance: str, port: str, role: str,
                 plans: Mapping[str, Mapping[str, Port] | None]) -> list[str] | None:
        where = f"connections[{connection.index}]"
        text = f'connection "{connection.text}"'
        if instance not in plans:
            self.error(f'{text}: unknown instance "{instance}"{suggest(instance, plans)}',
                       instance=instance, port=port, where=where)
            return None
        ports = plans[instance]
        if ports is None:  # its component could not be resolved; reported already
            return None
        wanted = "output" if role == "source" else "input"
        names = vector_names(ports, port)
        if not names:
            candidates = _base_names({p: q for p, q in ports.items() if q.causality == wanted})
            self.error(f'{text}: instance "{instance}" has no {wanted} "{port}"'
                       f"{suggest(port, candidates)}", instance=instance, port=port, where=where)
            return None
        actual = ports[names[0]].causality
        if actual != wanted:
            if role == "source":
                why = (f'reads from "{instance}.{port}", which is {_article(actual)} {actual}; '
                       "a connection reads from an output")
            else:
                why = (f'drives "{instance}.{port}", which is {_article(actual)} {actual}; '
                       "a connection drives an input")
                if actual == "parameter":
                    why += f" (set parameters under [instances.{instance}.parameters])"
            self.error(f"{text} {why}", instance=instance, port=port, where=where)
            return None
        return names

    def links(self, plans) -> list[Link]:
        links: list[Link] = []
        for connection in self.config.connections:
            sources = self.endpoint(connection, connection.source_instance, connection.source_port,
                                    "source", plans)
            targets = self.endpoint(connection, connection.target_instance, connection.target_port,
                                    "target", plans)
            if sources is None or targets is None:
                continue
            where = f"connections[{connection.index}]"
            text = f'connection "{connection.text}"'
            if len(sources) != len(targets):
                self.error(f"{text}: {len(sources)} source port(s) but {len(targets)} target "
                           "port(s)",
                           instance=connection.target_instance, port=connection.target_port,
                           where=where)
                continue
            for output, input_ in zip(sources, targets, strict=False):
                out_port = plans[connection.source_instance][output]
                in_port = plans[connection.target_instance][input_]
                src = f"{connection.source_instance}.{output}"
                dst = f"{connection.target_instance}.{input_}"
                if out_port.type != in_port.type:
                    self.error(f"{text}: type mismatch, {src} is {out_port.type} but {dst} is "
                               f"{in_port.type}", instance=connection.target_instance, port=input_,
                               where=where)
                    continue
                if out_port.unit and in_port.unit and out_port.unit != in_port.unit:
                    self.error(f'{text}: unit mismatch, {src} is in "{out_port.unit}" but {dst} '
                               f'is in "{in_port.unit}"', instance=connection.target_instance,
                               port=input_,
                               where=where)
                    continue
                links.append(Link(connection.source_instance, output, connection.target_instance,
                                  input_, connection.text))
        return links

    # -- the rest ------------------------------------------------------------------------
    def order(self, names: list[str]) -> tuple[str, ...]:
        order = self.config.order
        if order is None:
            return tuple(names)
        seen: list[str] = []
        for name in order:
            if name not in names:
                self.error(f'order: unknown instance "{name}"{suggest(name, names)}', instance=name,
                           where="order")
            elif name in seen:
                self.error(f'order: instance "{name}" is listed twice', instance=name,
                           where="order")
            else:
                seen.append(name)
        for name in names:
            if name not in order:
                self.error(f'order: instance "{name}" is missing (the order must list every '
                           f"instance once)", instance=name, where="order")
        return tuple(seen)

    def times(self) -> tuple[int, int, int]:
        """(start, stop, step) in ticks. A stop time off the time grid ends the run at the first
        communication point after it (a warning says where); `requested_stop` keeps it."""
        ticks = self._time_ticks()
        if ticks is None:
            return 0, 0, 1
        start, stop, step = ticks
        config = self.config
        if step <= 0:
            self.error(f"macro_step must be > 0 s, got {config.macro_step!r}", where="macro_step")
            return 0, 0, 1
        if stop <= start:
            self.error(f"stop_time ({config.stop_time!r} s) must be after start_time "
                       f"({config.start_time!r} s)", where="stop_time")
            return 0, 0, 1
        if (stop - start) % step:
            upper = start + -(-(stop - start) // step) * step
            self.requested_stop = stop
            self.error(f"stop_time {format_seconds(stop)} s is not a whole number of "
                       f"{format_seconds(step)} s macro steps after {format_seconds(start)} s: the "
                       f"run ends at the first communication point after it, "
                       f"{format_seconds(upper)} s", where="stop_time", severity="warning")
            stop = upper
        return start, stop, step

    def _time_ticks(self) -> tuple[int, int, int] | None:
        config = self.config
        ticks = {}
        for key, value in (("start_time", config.start_time), ("stop_time", config.stop_time),
                           ("macro_step", config.macro_step)):
            if value is None:
                self.error("no stop_time: set stop_time (s) in the config or pass --stop-time",
                           where=key)
                continue
            try:
                ticks[key] = to_ticks(value)
            except TimeError as error:
                self.error(f"{key}: {error}", where=key)
                continue
            if abs(ticks[key]) > MAX_TICKS:
                self.error(f"{key} = {value:g} s is beyond the longest time a run can count "
                           f"({MAX_TICKS / 1e9:.3g} s, 64-bit nanoseconds as in libcosim)",
                           where=key)
                del ticks[key]
        if len(ticks) < 3:
            return None
        return ticks["start_time"], ticks["stop_time"], ticks["macro_step"]

    def requirements(self, sources, plans, drivers) -> None:
        """What each component requires of the master (interface.component): its macro step, its
        required inputs; recommended inputs left unconnected are warnings."""
        step = to_ticks(self.config.macro_step) if _is_time(self.config.macro_step) else None
        for name, plan in plans.items():
            # a Python class's or an FMU's (its biped_fmu.json): cosim.sources
            parameter = getattr(sources.get(name), "macro_step_parameter", None)
            if parameter and step is not None and parameter in plan.all_parameters:
                wanted = plan.all_parameters[parameter]
                if _is_time(wanted) and to_ticks(wanted) != step:
                    self.error(f'macro_step = {format_seconds(step)} s, but instance "{name}" '
                               f"({plan.component}) steps only by its {parameter} = {wanted!r} s: "
                               f"set macro_step = {wanted!r} or --set {name}.{parameter}="
                               f"{format_seconds(step)}", instance=name, port=parameter,
                               where="macro_step")
            cls = getattr(sources.get(name), "cls", None)
            if cls is None:
                continue
            constants = plan.input_values
            for base in getattr(cls, "required_inputs", ()):
                for port in vector_names(plan.ports, base):
                    if (name, port) not in drivers and port not in constants:
                        self.error(f'input "{name}.{port}" must be connected: {plan.component} '
                                   "cannot work from its start value (add a connection "
                                   f'"instance.output -> {name}.{base}")', instance=name,
                                   port=port, where="connections")
                        break
            for base, why in dict(getattr(cls, "recommended_inputs", {})).items():
                ports = vector_names(plan.ports, base)
                if ports and not any((name, p) in drivers or p in constants for p in ports):
                    self.error(f'input "{name}.{base}" is not connected: {why}', instance=name,
                               port=base, where="connections", severity="warning")

    def refused(self, name: str, component: str, values: Mapping[str, Any], reason: str) -> None:
        """A component refused its parameter values: say where each involved value came from."""
        involved = [p for p in values if f'"{p}"' in reason or f"{p} " in reason
                    or reason.startswith(p)]
        origins = {p: self.origins.get((name, p), f"instances.{name}.parameters") for p in values}
        if involved:
            where = origins[involved[0]]
            came = "; ".join(f"{p} from {origins[p]}" for p in involved)
        else:
            where = f"instances.{name}.parameters"
            came = "; ".join(f"{p} from {o}" for p, o in origins.items()) or "all defaults"
        self.error(f'instance "{name}": parameters refused by {component}: {reason} (values: '
                   f"{came})", instance=name, where=where)

    def columns(self, plans: Mapping[str, InstancePlan]) -> list[Column]:
        record = self.config.record
        if record is None:
            return [Column(name, p) for name, plan in self.config_ordered(plans)
                    for p in plan.outputs()]
        columns: list[Column] = []
        for index, entry in enumerate(record):
            where = f"record[{index}]"
            instance, dot, port = entry.partition(".")
            if not dot or not port:
                self.error(f'record entry "{entry}" must read "instance.port" or "instance.*"',
                           where=where)
                continue
            if instance not in plans:
                if instance not in self.config.instances:
                    self.error(f'record entry "{entry}": unknown instance "{instance}"'
                               f"{suggest(instance, self.config.instances)}", instance=instance,
                               where=where)
                continue
            plan = plans[instance]
            if port == "*":
                columns += [Column(instance, p) for p in plan.outputs()]
                continue
            names = vector_names(plan.ports, port)
            recordable = {n: p for n, p in plan.ports.items() if p.causality != "parameter"}
            if not names:
                self.error(f'record entry "{entry}": instance "{instance}" has no output or input '
                           f'"{port}"{suggest(port, _base_names(recordable))}', instance=instance,
                           port=port, where=where)
                continue
            if plan.ports[names[0]].causality == "parameter":
                self.error(f'record entry "{entry}": "{port}" is a parameter (constant; its value '
                           'is '
                           "in run.json), record outputs or inputs", instance=instance, port=port,
                           where=where)
                continue
            columns += [Column(instance, plan.ports[n]) for n in names]
        unique: dict[str, Column] = {}
        for column in columns:
            unique.setdefault(column.name, column)
        return list(unique.values())

    def output_size(self, start: int, stop: int, step: int, columns) -> None:
        """A warning when results.csv would be very large (an estimate: ~20 bytes a value), an
        error when it would be larger than OUTPUT_ERROR_BYTES."""
        rows = (stop - start) // step + 1
        size = rows * (len(columns) + 1) * 20
        if size > OUTPUT_WARNING_BYTES:
            too_large = size > OUTPUT_ERROR_BYTES
            limit = (f", more than the {_bytes(OUTPUT_ERROR_BYTES)} a run may write"
                     if too_large else "")
            self.error(f"stop_time = {self.config.stop_time:g} s: {rows:.3g} rows of "
                       f"{len(columns) + 1} columns, results.csv would be about "
                       f"{_bytes(size)}{limit}; lower stop_time or record fewer ports",
                       where="stop_time", severity="error" if too_large else "warning")

    def config_ordered(self, plans):
        return [(name, plans[name]) for name in self.config.instances if name in plans]

    def stop_conditions(self, plans: Mapping[str, InstancePlan]) -> list[StopCondition]:
        conditions = []
        for condition in self.config.stop_when:
            where = f"stop_when[{condition.index}]"
            instance, dot, port = condition.port.partition(".")
            if not dot or not port:
                self.error(f'stop_when port "{condition.port}" must read "instance.port"',
                           where=where)
                continue
            if instance not in plans:
                if instance not in self.config.instances:
                    self.error(f'stop_when: unknown instance "{instance}"'
                               f"{suggest(instance, self.config.instances)}", instance=instance,
                               where=where)
                continue
            ports = plans[instance].ports
            outputs = [n for n, p in ports.items() if p.causality == "output"]
            if port not in ports or ports[port].causality != "output":
                self.error(f'stop_when: instance "{instance}" has no output "{port}"'
                           f"{suggest(port, outputs)}", instance=instance, port=port, where=where)
                continue
            out = ports[port]
            if out.type == "String":
                self.error(f'stop_when: "{condition.port}" is a String output; a stop condition '
                           "needs a Boolean, Integer or Real output", instance=instance, port=port,
                           where=where)
                continue
            bounded = condition.above is not None or condition.below is not None
            if out.type == "Boolean" and bounded:
                self.error(f'stop_when: "{condition.port}" is Boolean; it stops the run when it '
                           "becomes true and takes no above/below", instance=instance, port=port,
                           where=where)
                continue
            if out.type != "Boolean" and condition.above is None and condition.below is None:
                self.error(f'stop_when: "{condition.port}" is {out.type}; give above = x and/or '
                           "below = y", instance=instance, port=port, where=where)
                continue
            if condition.reason:
                reason = condition.reason
            elif out.type == "Boolean":
                reason = f"{condition.port} became true"
            else:
                parts = [f"above {condition.above:g}" if condition.above is not None else "",
                         f"below {condition.below:g}" if condition.below is not None else ""]
                reason = f"{condition.port} went {' or '.join(p for p in parts if p)}"
            conditions.append(StopCondition(instance, port, out.type, condition.above,
                                            condition.below, reason))
        return conditions


MAX_TICKS = 2**63 - 1
#: results.csv larger than this (estimated) gets a warning before the run
OUTPUT_WARNING_BYTES = 2 * 1024**3
#: results.csv larger than this (estimated) is a config error: no run is meant to write that
OUTPUT_ERROR_BYTES = 10**12


def _bytes(size: float) -> str:
    for unit in ("bytes", "kB", "MB", "GB", "TB", "PB"):
        if size < 1000 or unit == "PB":
            return f"{size:.3g} {unit}"
        size /= 1000
    return f"{size:.3g} PB"


def _is_time(value: Any) -> bool:
    try:
        to_ticks(value)
    except TimeError:
        return False
    return True


def _article(word: str) -> str:
    return "an" if word[:1] in "aeiou" else "a"


def check_system(config: SystemConfig, issues: list[Issue] | None = None) -> System:
    """Validate `config` (with its overrides); return the System or raise ConfigError."""
    checker = _Checker(config, issues or [])
    if config.algorithm not in ALGORITHMS:
        checker.error(f'unknown algorithm "{config.algorithm}"'
                      f"{suggest(config.algorithm, ALGORITHMS)}; choose {' or '.join(ALGORITHMS)}",
                      where="algorithm")
    start, stop, step = checker.times()
    sources = checker.sources()
    port_tables: dict[str, Mapping[str, Port] | None] = {
        name: ({p.name: p for p in source.ports()} if source is not None else None)
        for name, source in sources.items()}
    parameters, input_values = _values(checker, port_tables)
    for name, values in parameters.items():
        check = getattr(sources[name], "check_parameters", None)
        reason = check(name, values) if check is not None else None
        if reason:
            checker.refused(name, config.instances[name].component, values, reason)
    links = checker.links(port_tables)
    drivers = _drivers(checker, links, port_tables, input_values)
    order = checker.order(list(config.instances))
    plans = {}
    for name in order:
        ports = port_tables.get(name)
        if ports is None:
            continue
        defaults = {p.name: p.start for p in ports.values() if p.causality == "parameter"}
        plans[name] = InstancePlan(name, config.instances[name].component, sources[name], ports,
                                   parameters[name], {**defaults, **parameters[name]},
                                   input_values[name])
    checker.requirements(sources, plans, drivers)
    columns = checker.columns(plans)
    conditions = checker.stop_conditions(plans)
    checker.output_size(start, stop, step, columns)
    if config.record is not None:
        _unused_outputs(checker, plans, links, columns, conditions)
    if any(issue.severity == "error" for issue in checker.issues):
        raise ConfigError(checker.issues)
    return System(config=config, instances=plans, order=order, links=tuple(links),
                  columns=tuple(columns), stop_conditions=tuple(conditions),
                  algorithm=config.algorithm, start_ticks=start, stop_ticks=stop, step_ticks=step,
                  warnings=tuple(i for i in checker.issues if i.severity == "warning"),
                  requested_stop_ticks=checker.requested_stop)


def _values(checker: _Checker, port_tables) -> tuple[dict, dict]:
    """Checked parameter values (config tables, then --set overrides) and constant inputs."""
    config = checker.config
    parameters: dict[str, dict[str, Any]] = {}
    input_values: dict[str, dict[str, Any]] = {}
    for name, instance in config.instances.items():
        ports = port_tables[name]
        if ports is None:
            continue
        parameters[name] = checker.values(name, ports, instance.parameters, "parameter",
                                          f"instances.{name}.parameters")
        input_values[name] = checker.values(name, ports, instance.inputs, "input",
                                            f"instances.{name}.inputs")
    for override in config.overrides:
        where = f"--set {override.text}"
        if override.instance not in config.instances:
            checker.error(f'--set {override.text}: unknown instance "{override.instance}"'
                          f"{suggest(override.instance, config.instances)}",
                          instance=override.instance, port=override.parameter, where=where)
            continue
        ports = port_tables[override.instance]
        if ports is None:
            continue
        value = override.value
        port = ports.get(override.parameter)
        if (port is not None and port.type == "String" and not isinstance(value, str)
                and override.raw is not None):
            value = override.raw  # --set plant.stairs=0 means the string "0"
        checker.value(override.instance, ports, override.parameter, value, "parameter",
                      where, parameters[override.instance])
    return parameters, input_values


def _drivers(checker: _Checker, links, port_tables, input_values) -> dict:
    """{(instance, input): the outputs driving it}; two drivers, a driver and a constant, or no
    value at all are errors."""
    drivers: dict[tuple[str, str], list[str]] = {}
    for link in links:
        drivers.setdefault((link.target, link.input), []).append(
            f"{link.source}.{link.output} (\"{link.text}\")")
    for (target, input_), texts in drivers.items():
        if len(texts) > 1:
            checker.error(f'input "{target}.{input_}" has {len(texts)} drivers: '
                          f'{", ".join(texts)}; an input takes exactly one', instance=target,
                          port=input_,
                          where="connections")
        if input_ in input_values.get(target, {}):
            checker.error(f'input "{target}.{input_}" is both connected ({texts[0]}) and given a '
                          f"constant under [instances.{target}.inputs]; choose one",
                          instance=target, port=input_, where=f"instances.{target}.inputs")
    for name, ports in port_tables.items():
        if ports is None:
            continue
        for port in ports.values():
            if (port.causality == "input" and port.start is None
                    and (name, port.name) not in drivers and port.name not in input_values[name]):
                checker.error(f'input "{name}.{port.name}" has no driver and no start value: '
                              f'connect it or give it a value under [instances.{name}.inputs]',
                              instance=name, port=port.name, where="connections")
    return drivers


def _unused_outputs(checker: _Checker, plans, links, columns, conditions) -> None:
    used = {(link.source, link.output) for link in links}
    used |= {(c.instance, c.port.name) for c in columns}
    used |= {(s.instance, s.port) for s in conditions}
    for name, plan in checker.config_ordered(plans):
        unused = [p.name for p in plan.outputs() if (name, p.name) not in used]
        if unused:
            checker.error(f'instance "{name}": output{"s" if len(unused) > 1 else ""} '
                          f'{", ".join(unused)} {"are" if len(unused) > 1 else "is"} neither '
                          "connected nor recorded (unused)", instance=name,
                          port=unused[0] if len(unused) == 1 else None, where="record",
                          severity="warning")
