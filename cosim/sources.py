"""Where a component instance comes from: a Python class ("module:Class") or an FMU file.

A source answers `ports()` without instantiating anything (the port table is class-level for
Python components and read from modelDescription.xml for FMUs), so that a whole system can be
validated before any component exists. `instantiate(name)` makes the component; an FMU instance
is an `biped_cosim.fmus.fmpy_component.FmuComponent` (the FMU run through FMPy, behind the same
interface). Both say what the instance is, `component_spec` ("module:Class": the class, or the
component an FMU built by biped-cosim runs), `input_delay_parameter` (what a Jacobi master
sets) and `macro_step_parameter` (the parameter the macro step must equal; interface.component),
so that a tool finds the plant in a run from an .ssp as in a run
from its TOML config.
"""

from __future__ import annotations

import importlib
import inspect
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any
from xml.etree import ElementTree

from biped_cosim.interface.component import Component, ComponentError, Port, suggest
from biped_cosim.interface.registry import registered_components


class SourceError(Exception):
    """A component spec cannot be resolved (unknown module or class, missing or bad FMU)."""


class EngineNotAvailable(Exception):
    """The requested way of running a component is not implemented yet."""


@dataclass(frozen=True)
class PythonSource:
    """A component class given as "package.module:ClassName"."""

    spec: str
    cls: type

    kind = "python"

    @property
    def component_spec(self) -> str:
        """What the instance is: its class as "module:Class"."""
        return self.spec

    @property
    def input_delay_parameter(self) -> str | None:
        """The parameter a Jacobi master sets to 1 (the class's `input_delay_parameter`)."""
        return getattr(self.cls, "input_delay_parameter", None)

    @property
    def macro_step_parameter(self) -> str | None:
        """The parameter (s) the macro step must equal (the class's `macro_step_parameter`)."""
        return getattr(self.cls, "macro_step_parameter", None)

    def ports(self) -> tuple[Port, ...]:
        return tuple(self.cls.ports())

    def instantiate(self, name: str) -> Component:
        return self.cls(name)

    def check_parameters(self, name: str, values: dict[str, Any]) -> str | None:
        """Why the parameters dataclass refuses `values` (its own __post_init__ checks), or None.

        Builds only the frozen dataclass, with the base class's own assembly of flat port values
        (`Component._build_parameters`), never the component.
        """
        stand_in = SimpleNamespace(Parameters=self.cls.Parameters, name=name)
        try:
            Component._build_parameters(stand_in, values)
        except ComponentError as error:
            return str(error).removeprefix(f"{name}: ")
        except Exception as error:  # noqa: BLE001 - reported as a config issue
            return f"{type(error).__name__}: {error}"
        return None


#: what an FMU built by biped-cosim declares about itself (fmus/build.py writes it)
FMU_METADATA = "resources/biped_fmu.json"


@dataclass(frozen=True)
class FmuSource:
    """An FMI 2.0 co-simulation FMU file; its ports come from its modelDescription.xml, and what
    it is from its FMU_METADATA when it has one (an FMU built by biped-cosim): `metadata` is that
    JSON object, {} for any other FMU."""

    spec: str
    path: Path
    port_table: tuple[Port, ...]
    metadata: dict = field(default_factory=dict, compare=False)

    kind = "fmu"

    @property
    def component_spec(self) -> str | None:
        """What the instance is: the component the FMU runs ("module:Class", its metadata's
        `component`), or None for an FMU that does not say."""
        spec = self.metadata.get("component")
        return spec if isinstance(spec, str) else None

    @property
    def input_delay_parameter(self) -> str | None:
        """The parameter a Jacobi master sets to 1, as the FMU declares it (its metadata's
        `input_delay_parameter`), else None."""
        name = self.metadata.get("input_delay_parameter")
        return name if isinstance(name, str) and name else None

    @property
    def macro_step_parameter(self) -> str | None:
        """The parameter (s) the macro step must equal, as the FMU declares it (its metadata's
        `macro_step_parameter`), else None."""
        name = self.metadata.get("macro_step_parameter")
        return name if isinstance(name, str) and name else None

    def ports(self) -> tuple[Port, ...]:
        return self.port_table

    def instantiate(self, name: str) -> Component:
        """The FMU run through FMPy behind the Component interface (fmus/fmpy_component.py)."""
        from biped_cosim.fmus.fmpy_component import FmuComponent
        return FmuComponent(name, self.path, self.port_table)


ComponentSource = PythonSource | FmuSource


def resolve(spec: Any, base_dir: Path | None = None) -> ComponentSource:
    """The source of a component spec; raises SourceError with a readable reason."""
    if not isinstance(spec, str) or not spec.strip():
        raise SourceError(f'component must be a registered name, "module:Class" or a path to a '
                          f".fmu file, got {spec!r}")
    spec = spec.strip()
    if spec.lower().endswith(".fmu"):
        return _resolve_fmu(spec, base_dir)
    if ":" not in spec:
        return _resolve_registered(spec)
    return _resolve_python(spec)


def ssp_config(path: str | Path) -> dict:
    """The config dict of an SSP 1.0 archive: its components (FMUs, extracted into the FMU cache)
    as instances, its parameter bindings, connections and default experiment (fmus/ssp.py)."""
    from biped_cosim.fmus.ssp import SspError, read_ssp
    try:
        return read_ssp(path)
    except SspError as error:
        raise SourceError(str(error)) from error


def _resolve_registered(name: str) -> PythonSource:
    registered = registered_components()
    if name not in registered:
        raise SourceError(f'component "{name}" is not a registered component name '
                          f"({', '.join(sorted(registered)) or 'none registered'})"
                          f"{suggest(name, list(registered))}; give \"module:Class\" for your own "
                          f"component or a path ending in .fmu")
    return _resolve_python(registered[name])


def _resolve_python(spec: str) -> PythonSource:
    module_name, _, class_name = spec.partition(":")
    if not module_name or not class_name:
        raise SourceError(f'component "{spec}" must be "module:Class"')
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        missing = error.name or ""
        if missing == module_name or module_name.startswith(missing + "."):
            raise SourceError(f'component "{spec}": no Python module named "{missing}"') from error
        raise SourceError(f'component "{spec}": importing {module_name} failed: {error}') from error
    except Exception as error:  # noqa: BLE001 - any import-time failure is reported, not raised
        raise SourceError(f'component "{spec}": importing {module_name} failed: '
                          f"{type(error).__name__}: {error}") from error
    cls = getattr(module, class_name, None)
    if cls is None:
        candidates = [n for n, v in vars(module).items()
                      if inspect.isclass(v) and issubclass(v, Component) and v is not Component]
        raise SourceError(f'component "{spec}": module {module_name} has no class '
                          f'"{class_name}"{suggest(class_name, candidates)}')
    if not (inspect.isclass(cls) and issubclass(cls, Component)):
        raise SourceError(f'component "{spec}": {class_name} is not a subclass of '
                          f"biped_cosim.interface.component.Component")
    return PythonSource(spec, cls)


_FMI_TYPES = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean", "String": "String",
              "Enumeration": "Integer"}


def _resolve_fmu(spec: str, base_dir: Path | None) -> FmuSource:
    path = Path(spec).expanduser()
    if not path.is_absolute():
        path = (base_dir or Path.cwd()) / path
    if not path.is_file():
        raise SourceError(f'FMU file "{spec}" not found (looked for {path})')
    try:
        with zipfile.ZipFile(path) as archive:
            text = archive.read("modelDescription.xml")
            metadata = (archive.read(FMU_METADATA) if FMU_METADATA in archive.namelist()
                        else b"{}")
    except (zipfile.BadZipFile, KeyError, OSError) as error:
        raise SourceError(f'FMU file "{spec}" is not an FMU (a zip with modelDescription.xml): '
                          f"{error}") from error
    try:
        declared = json.loads(metadata)
    except ValueError as error:
        raise SourceError(f'FMU file "{spec}": {FMU_METADATA} is not valid JSON: {error}') from None
    if not isinstance(declared, dict):
        raise SourceError(f'FMU file "{spec}": {FMU_METADATA} is not a JSON object')
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as error:
        raise SourceError(f'FMU file "{spec}": modelDescription.xml is not valid XML: '
                          f"{error}") from error
    return FmuSource(spec, path, _ports_of_model_description(root), declared)


def _ports_of_model_description(root: ElementTree.Element) -> tuple[Port, ...]:
    ports = []
    for variable in root.iter("ScalarVariable"):
        causality = variable.get("causality", "local")
        if causality not in ("input", "output", "parameter"):
            continue
        element = next((child for child in variable if child.tag in _FMI_TYPES), None)
        if element is None:
            continue
        port_type = _FMI_TYPES[element.tag]
        ports.append(Port(
            name=variable.get("name", ""), causality=causality, type=port_type,
            unit=element.get("unit", ""), start=_start_value(port_type, element.get("start")),
            description=variable.get("description", ""),
            minimum=_float_or_none(element.get("min")), maximum=_float_or_none(element.get("max"))))
    return tuple(ports)


def _start_value(port_type: str, text: str | None) -> Any:
    if text is None:
        return None
    try:
        if port_type == "Real":
            return float(text)
        if port_type == "Integer":
            return int(text)
        if port_type == "Boolean":
            return text.strip().lower() in ("true", "1")
    except ValueError:
        return None
    return text


def _float_or_none(text: str | None) -> float | None:
    try:
        return None if text is None else float(text)
    except ValueError:
        return None
