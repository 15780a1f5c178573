"""A system as a standard SSP 1.0 archive (`.ssp`), and an `.ssp` back as a system config.

    biped-cosim fmus build --ssp system.ssp CONFIG [--set plant.stairs=...]
    export_ssp(system, "system.ssp")          # a validated biped_cosim.cosim System
    config = read_ssp("system.ssp")           # a config dict (cosim/config.py's schema)
    biped-cosim run system.ssp --out DIR [--engine libcosim]

The archive holds `SystemStructure.ssd` at its root and every FMU under `resources/` (one file per
distinct FMU, referred to by a relative `source`). The SSD has, per component, a Connector for each
of its parameters and of its Real, Integer and Boolean inputs and outputs (a String input or
output only when a connection or a binding uses it: FMPy's `simulate_ssp` cannot take one); a
ParameterBinding with inline ParameterValues for every parameter and constant input the config
(and each `--set`) gives, and for the delay compensation a Jacobi master needs (below); a
Connection per link; the units its connectors name, in `ssd:Units` (each with its SI BaseUnit, as
the FMU declares it; a unit the FMU gives no BaseUnit is not named, so the FMU's own applies); a
DefaultExperiment with start and stop time and OSP's FixedStepAlgorithm annotation (the macro
step, read by libcosim); generationTool and the export's generationDateAndTime (UTC).

Delay compensation. libcosim, and most SSP hosts, step Jacobi: every link is one macro step late.
A component that declares an `input_delay_parameter` (the NMPC controller's `input_delay_steps`),
whose config does not set it, is bound to 1 there, the value `biped-cosim run` gives it for a
Jacobi run (cosim.run.with_delay_compensation), so that the archive walks under any Jacobi master
as its config does. The annotation records these bindings (`delay_compensation`); `read_ssp`
leaves them out of the config, so that the project's master decides them as for the TOML config
(0 under Gauss-Seidel, 1 under Jacobi); a value the config sets is bound as it is, and kept.

What SSP 1.0 has no element for (algorithm, stepping order, recorded ports, stop conditions,
the delay compensation) is kept in one annotation of type `org.biped-cosim.config` (a bc:Config
element holding JSON), which other tools ignore. Reading an `.ssp` back extracts its FMUs into a
cache directory keyed by the archive's content and returns a config whose instances are those FMU
files.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import zipfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Any
from xml.dom import minidom
from xml.etree import ElementTree

SSD_FILE = "SystemStructure.ssd"
NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
      "bc": "urn:biped-cosim:ssp-config"}
CONFIG_ANNOTATION = "org.biped-cosim.config"
OSP_ANNOTATION = "com.opensimulationplatform"
_KINDS = {"input": "input", "output": "output", "parameter": "parameter"}


class SspError(Exception):
    """An .ssp archive cannot be written or read; the message names the file and the element."""


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def value_text(port_type: str, value: Any) -> str:
    """A port value as FMI/SSP XML text (Real exactly, with repr)."""
    if port_type == "Real":
        return repr(float(value))
    if port_type == "Boolean":
        return "true" if value else "false"
    if port_type == "Integer":
        return str(int(value))
    return str(value)


def _seconds(ticks: int) -> str:
    return repr(ticks / 1e9)


# -- export ------------------------------------------------------------------------------------
def export_ssp(system, path: str | Path, cache_dir: str | Path | None = None) -> Path:
    """Write `system` (a biped_cosim.cosim.checking.System) as an SSP 1.0 archive; its Python
    instances become their FMUs (built or taken from the FMU cache)."""
    from biped_cosim.fmus.build import FmuBuildError, system_fmus
    path = Path(path)
    try:
        fmus = system_fmus(system, cache_dir)
    except FmuBuildError as error:
        raise SspError(f"{path}: {error}") from error
    sources: dict[Path, str] = {}
    for fmu in fmus.values():
        resolved = fmu.resolve()
        if resolved not in sources:
            stem, number = fmu.stem, 1
            used = set(sources.values())
            while f"resources/{stem}.fmu" in used:
                number += 1
                stem = f"{fmu.stem}_{number}"
            sources[resolved] = f"resources/{stem}.fmu"
    units: dict[str, dict[str, str]] = {}
    for fmu in sources:
        units.update(fmu_units(fmu))
    ssd = system_structure(system, {name: sources[fmu.resolve()] for name, fmu in fmus.items()},
                           units)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{os.getpid()}.partial")
    with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr(SSD_FILE, ssd)
        for fmu, arcname in sources.items():
            archive.write(fmu, arcname)
    os.replace(partial, path)
    return path


def fmu_units(fmu: str | Path) -> dict[str, dict[str, str]]:
    """{unit name: its BaseUnit attributes (SI exponents, factor, offset)} of the units an FMU's
    modelDescription.xml defines with a BaseUnit; SspError names the FMU if it cannot be read."""
    try:
        with zipfile.ZipFile(fmu) as archive:
            root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ElementTree.ParseError) as error:
        raise SspError(f"{fmu}: cannot read its modelDescription.xml: {error}") from error
    units = {}
    for unit in root.iterfind("UnitDefinitions/Unit"):
        base = unit.find("BaseUnit")
        if unit.get("name") and base is not None:
            units[unit.get("name")] = dict(base.attrib)
    return units


def delay_compensation(system) -> dict[str, str]:
    """{instance: parameter} of the delay compensation a Jacobi master needs and the config does
    not set: each instance whose component declares an `input_delay_parameter` (its source says,
    cosim.sources) it has and its config leaves unset. The export binds each to 1."""
    compensation = {}
    for name, plan in system.instances.items():
        parameter = getattr(plan.source, "input_delay_parameter", None)
        if parameter and parameter in plan.ports and parameter not in plan.parameters:
            compensation[name] = parameter
    return compensation


def _declared_connectors(system, name: str, plan) -> list:
    """The ports of instance `name` that get a Connector: every parameter, every Real, Integer
    and Boolean input and output, a String input or output only when a link or a constant uses it
    (FMPy's simulate_ssp reads and writes every input and output connector at every step and has
    no String support; the FMU keeps the port, and the results record it)."""
    used = ({link.output for link in system.links if link.source == name}
            | {link.input for link in system.links if link.target == name}
            | set(plan.input_values))
    return [port for port in plan.ports.values()
            if port.causality == "parameter" or port.type != "String" or port.name in used]


def system_structure(system, sources: dict[str, str],
                     units: dict[str, dict[str, str]] | None = None) -> str:
    """The SystemStructure.ssd text of `system` with FMU `sources` (relative paths) and `units`
    ({name: BaseUnit attributes}, the FMUs' own: a connector names a unit only when it is there)."""
    for prefix, uri in NS.items():
        ElementTree.register_namespace(prefix, uri)
    units = units or {}
    config = system.config
    from biped_cosim.fmus.build import project_version
    generated = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    root = ElementTree.Element(_q("ssd", "SystemStructureDescription"), {
        "name": config.name or "system", "version": "1.0",
        "generationTool": f"biped-cosim {project_version()} (fmus/ssp.py)",
        "generationDateAndTime": generated})
    system_element = ElementTree.SubElement(root, _q("ssd", "System"),
                                            {"name": config.name or "system"})
    if config.description:
        system_element.set("description", config.description)
    compensation = delay_compensation(system)
    named_units: set[str] = set()
    elements = ElementTree.SubElement(system_element, _q("ssd", "Elements"))
    for name, plan in system.instances.items():
        component = ElementTree.SubElement(elements, _q("ssd", "Component"), {
            "name": name, "type": "application/x-fmu-sharedlibrary", "source": sources[name]})
        connectors = ElementTree.SubElement(component, _q("ssd", "Connectors"))
        for port in _declared_connectors(system, name, plan):
            connector = ElementTree.SubElement(connectors, _q("ssd", "Connector"),
                                               {"name": port.name, "kind": _KINDS[port.causality]})
            unit = port.unit if port.type == "Real" and port.unit in units else None
            ElementTree.SubElement(connector, _q("ssc", port.type), {"unit": unit} if unit else {})
            if unit:
                named_units.add(unit)
        values = {**plan.parameters, **plan.input_values}
        if name in compensation:
            values[compensation[name]] = 1
        if values:
            bindings = ElementTree.SubElement(component, _q("ssd", "ParameterBindings"))
            binding = ElementTree.SubElement(bindings, _q("ssd", "ParameterBinding"))
            inline = ElementTree.SubElement(binding, _q("ssd", "ParameterValues"))
            parameter_set = ElementTree.SubElement(inline, _q("ssv", "ParameterSet"),
                                                   {"version": "1.0", "name": f"{name}_values"})
            parameters = ElementTree.SubElement(parameter_set, _q("ssv", "Parameters"))
            for variable, value in values.items():
                port_type = plan.ports[variable].type
                parameter = ElementTree.SubElement(parameters, _q("ssv", "Parameter"),
                                                   {"name": variable})
                ElementTree.SubElement(parameter, _q("ssv", port_type),
                                       {"value": value_text(port_type, value)})
    if system.links:
        connections = ElementTree.SubElement(system_element, _q("ssd", "Connections"))
        for link in system.links:
            ElementTree.SubElement(connections, _q("ssd", "Connection"), {
                "startElement": link.source, "startConnector": link.output,
                "endElement": link.target, "endConnector": link.input})
    if named_units:
        unit_elements = ElementTree.SubElement(root, _q("ssd", "Units"))
        for unit in sorted(named_units):
            element = ElementTree.SubElement(unit_elements, _q("ssc", "Unit"), {"name": unit})
            ElementTree.SubElement(element, _q("ssc", "BaseUnit"), units[unit])
    experiment = ElementTree.SubElement(root, _q("ssd", "DefaultExperiment"), {
        "startTime": _seconds(system.start_ticks), "stopTime": _seconds(system.stop_ticks)})
    annotations = ElementTree.SubElement(experiment, _q("ssd", "Annotations"))
    osp = ElementTree.SubElement(annotations, _q("ssc", "Annotation"), {"type": OSP_ANNOTATION})
    algorithm = ElementTree.SubElement(osp, _q("osp", "Algorithm"))
    ElementTree.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"),
                           {"baseStepSize": _seconds(system.step_ticks)})
    extras = ElementTree.SubElement(annotations, _q("ssc", "Annotation"),
                                    {"type": CONFIG_ANNOTATION})
    ElementTree.SubElement(extras, _q("bc", "Config")).text = json.dumps(
        _extras(system, compensation), sort_keys=True)
    text = ElementTree.tostring(root, encoding="unicode")
    return minidom.parseString(text).toprettyxml(indent="  ", encoding="UTF-8").decode("utf-8")


def _extras(system, compensation: dict[str, str]) -> dict:
    """What SSP 1.0 has no element for: read back by read_ssp, ignored by other tools.
    `delay_compensation`: {instance: parameter} bound for Jacobi masters, not by the config."""
    config = system.config
    extras: dict[str, Any] = {
        "algorithm": system.algorithm, "order": list(system.order),
        "macro_step_ticks": system.step_ticks, "start_ticks": system.start_ticks,
        "stop_ticks": system.stop_ticks,
        "record": [f"{c.instance}.{c.port.name}" for c in system.columns],
        "inputs": {name: sorted(plan.input_values) for name, plan in system.instances.items()
                   if plan.input_values},
        "stop_when": [_stop(condition) for condition in system.stop_conditions],
        "delay_compensation": compensation,
    }
    if config.description:
        extras["description"] = config.description
    return extras


def _stop(condition) -> dict:
    table = {"port": f"{condition.instance}.{condition.port}"}
    for key in ("above", "below", "reason"):
        value = getattr(condition, key, None)
        if value is not None:
            table[key] = value
    return table


# -- import ------------------------------------------------------------------------------------
def default_extract_dir() -> Path:
    from biped_cosim.fmus.build import default_cache_dir
    return default_cache_dir() / "ssp"


def read_ssp(path: str | Path, extract_dir: str | Path | None = None) -> dict:
    """The config dict of an .ssp archive (its FMUs extracted under `extract_dir`, by content)."""
    path = Path(path)
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            if SSD_FILE not in names:
                raise SspError(f"{path}: no {SSD_FILE} at the root of the archive")
            root = ElementTree.fromstring(archive.read(SSD_FILE))
            target = Path(extract_dir or default_extract_dir()) / digest
            if not target.is_dir():
                target.parent.mkdir(parents=True, exist_ok=True)
                work = Path(tempfile.mkdtemp(prefix=f".{digest}-", dir=target.parent))
                archive.extractall(work)
                try:
                    os.replace(work, target)
                except OSError:  # extracted meanwhile by another process
                    shutil.rmtree(work, ignore_errors=True)
    except (OSError, zipfile.BadZipFile, ElementTree.ParseError) as error:
        raise SspError(f"{path}: not a readable SSP archive: {error}") from error
    return ssd_to_config(root, target, str(path))


def ssd_to_config(root: ElementTree.Element, directory: Path, where: str) -> dict:
    if root.tag != _q("ssd", "SystemStructureDescription"):
        raise SspError(f"{where}: {SSD_FILE} is not an SSP 1.0 SystemStructureDescription")
    system = root.find("ssd:System", NS)
    if system is None:
        raise SspError(f"{where}: {SSD_FILE} has no ssd:System")
    extras: dict[str, Any] = {}
    experiment = root.find("ssd:DefaultExperiment", NS)
    step = None
    if experiment is not None:
        for annotation in experiment.iterfind("ssd:Annotations/ssc:Annotation", NS):
            content = annotation.find("bc:Config", NS)
            if annotation.get("type") == CONFIG_ANNOTATION and content is not None and content.text:
                extras = json.loads(content.text)
            fixed = annotation.find("osp:Algorithm/osp:FixedStepAlgorithm", NS)
            if fixed is not None:
                step = float(fixed.get("baseStepSize"))
    config: dict[str, Any] = {"name": root.get("name") or system.get("name") or "system"}
    if "start_ticks" in extras:
        config["start_time"] = extras["start_ticks"] / 1e9
        config["stop_time"] = extras["stop_ticks"] / 1e9
        config["macro_step"] = extras["macro_step_ticks"] / 1e9
    elif experiment is not None:
        config["start_time"] = float(experiment.get("startTime", 0.0))
        if experiment.get("stopTime") is not None:
            config["stop_time"] = float(experiment.get("stopTime"))
        if step is not None:
            config["macro_step"] = step
    for key in ("algorithm", "order", "record", "stop_when", "description"):
        if extras.get(key):
            config[key] = extras[key]
    inputs_of = extras.get("inputs", {})
    compensation = extras.get("delay_compensation", {})
    instances: dict[str, dict] = {}
    for component, name, source in _components(system, where):
        instance: dict[str, Any] = {"component": str((directory / source).resolve())}
        kinds = {c.get("name"): c.get("kind")
                 for c in component.iterfind("ssd:Connectors/ssd:Connector", NS)}
        for variable, value in component_bindings(component, where, name).items():
            if compensation.get(name) == variable:
                continue  # the master decides it, as for the config (module docstring)
            is_input = variable in inputs_of.get(name, ()) or kinds.get(variable) == "input"
            instance.setdefault("inputs" if is_input else "parameters", {})[variable] = value
        instances[name] = instance
    config["instances"] = instances
    connections = [f'{c.get("startElement")}.{c.get("startConnector")} -> '
                   f'{c.get("endElement")}.{c.get("endConnector")}'
                   for c in system.iterfind("ssd:Connections/ssd:Connection", NS)]
    if connections:
        config["connections"] = connections
    return config


def _components(system: ElementTree.Element, where: str):
    """(element, name, source) of every ssd:Component of the ssd:System; SspError otherwise."""
    elements = system.find("ssd:Elements", NS)
    for component in (elements if elements is not None else []):
        if component.tag != _q("ssd", "Component"):
            raise SspError(f"{where}: only ssd:Component elements are supported, found "
                           f"{component.tag.rpartition('}')[2]}")
        name, source = component.get("name"), component.get("source")
        if not name or not source:
            raise SspError(f"{where}: an ssd:Component needs name and source")
        yield component, name, source


def component_bindings(component: ElementTree.Element, where: str, name: str) -> dict:
    """{variable: value} of an ssd:Component's inline parameter bindings, as a host applies them;
    a binding from a file (`source`) is an SspError naming it."""
    for binding in component.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        if binding.get("source"):
            raise SspError(f'{where}: component "{name}": parameter bindings from files '
                           f'({binding.get("source")}) are not supported, only inline values')
    return {parameter.get("name"): _parameter_value(parameter, where, name)
            for parameter in component.iterfind(
                "ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet/"
                "ssv:Parameters/ssv:Parameter", NS)}


def _parameter_value(parameter: ElementTree.Element, where: str, instance: str) -> Any:
    for child in parameter:
        kind, text = child.tag.rpartition("}")[2], child.get("value")
        if text is None:
            break
        if kind == "Real":
            return float(text)
        if kind == "Integer":
            return int(text)
        if kind == "Boolean":
            return text.strip().lower() in ("true", "1")
        if kind == "String":
            return text
    raise SspError(f'{where}: component "{instance}": parameter "{parameter.get("name")}" has no '
                   "ssv:Real, ssv:Integer, ssv:Boolean or ssv:String value")


def bindings_of(ssp_path: str | Path) -> dict:
    """{instance: {variable: value}}: every inline parameter binding of the archive's SSD, as
    another tool applies them (the delay compensation for Jacobi masters included, which
    read_ssp leaves to the project's master)."""
    path = Path(ssp_path)
    try:
        with zipfile.ZipFile(path) as archive:
            root = ElementTree.fromstring(archive.read(SSD_FILE))
    except (OSError, KeyError, zipfile.BadZipFile, ElementTree.ParseError) as error:
        raise SspError(f"{path}: not a readable SSP archive: {error}") from error
    system = root.find("ssd:System", NS)
    if system is None:
        raise SspError(f"{path}: {SSD_FILE} has no ssd:System")
    return {name: component_bindings(component, str(path), name)
            for component, name, _ in _components(system, str(path))}
