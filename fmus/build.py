"""Building FMI 2.0 co-simulation FMUs of project components.

    from biped_cosim.fmus.build import build_fmu, build_fmus
    path = build_fmu("biped_cosim.components.plant:Plant", "build/fmus")   # -> build/fmus/Plant.fmu
    built, failed = build_fmus("build/fmus")                              # every registered one

An FMU holds (docs/fmus.md): modelDescription.xml (written by `ComponentSlave.to_xml` from the
port table); binaries/linux64/<Class>.so, fmus/native/fmi2_python.c compiled for this FMU's
package; resources/<package>/, a copy of the biped_cosim sub-packages the component imports (found
in a fresh interpreter) under a package name unique to the FMU (`biped_fmu_plant_3f2a9c01d4`: all
Python FMUs in one process share one interpreter); resources/requirements.txt, the distributions
of every third-party module that copy imports (a static scan of its import statements, so an
import inside a function counts too), with the project's lower bounds; resources/biped_fmu.json
(the component, GUID, port-table digest, versions built with, the default experiment).

The default experiment steps by the component's own macro step (its `macro_step_parameter`'s
default, else 0.03 s) and stops after a whole number of those steps; a component with a
`macro_step_parameter` declares canHandleVariableCommunicationStepSize="false".

`cached_fmu(spec, cache_dir)` builds an FMU once per content hash and reuses it.
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import importlib.metadata
import json
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.dom import minidom
from xml.etree import ElementTree

import biped_cosim

from biped_cosim.interface.registry import registered_components
from biped_cosim.fmus.slave import (DEFAULT_STEP_SIZE, DEFAULT_STOP_TIME, SPEC_FILE, SPEC_FORMAT,
                                    FmuSpecError, import_component, port_table_digest)

def project_components() -> dict[str, str]:
    """The components `biped-cosim fmus build` builds by default: every registered component
    (biped_cosim.interface.registry), by class name -> "module:Class"."""
    return {spec.rpartition(":")[2]: spec for spec in registered_components().values()}


#: Bumped whenever the generated code, the binary or the slave's variable layout changes.
WRAPPER_VERSION = "6"
NATIVE_SOURCE = Path(__file__).resolve().parent / "native" / "fmi2_python.c"
#: the fmus/ modules an FMU runs (the others are the host's: builder, FMPy adapter, SSP)
FMU_MODULES = ("__init__.py", "slave.py", "fmi2.py", "state_data.py")
PLATFORM = "linux64"


class FmuBuildError(Exception):
    """An FMU could not be built (the component cannot be imported, no C compiler...)."""


def project_version() -> str:
    try:
        return importlib.metadata.version("biped-cosim")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def pythonfmu_version() -> str:
    import pythonfmu
    return pythonfmu.__version__


def resolve_spec(name_or_spec: str) -> str:
    """A class name of project_components() ("Plant"), a registered name ("plant") or a
    "module:Class" spec, as a spec."""
    by_class, registered = project_components(), registered_components()
    if name_or_spec in by_class:
        return by_class[name_or_spec]
    if name_or_spec in registered:
        return registered[name_or_spec]
    if ":" in name_or_spec:
        return name_or_spec
    names = ", ".join(by_class)
    raise FmuBuildError(f'unknown component "{name_or_spec}": give one of {names} or '
                        '"module:Class"')


def fmu_inputs(spec: str) -> dict:
    """Everything an FMU of `spec` is made from: the content its cache key is computed from."""
    try:
        cls = import_component(spec, in_fmu=False)
    except FmuSpecError as error:
        raise FmuBuildError(str(error)) from error
    ports = tuple(cls.ports())
    doc = (cls.__doc__ or "").strip().splitlines()
    return {
        "format": SPEC_FORMAT,
        "component": spec,
        "model_identifier": cls.__name__,
        "port_table_digest": port_table_digest(ports),
        "ports": len(ports),
        "description": doc[0].strip() if doc else "",
        "project_version": project_version(),
        "wrapper_version": WRAPPER_VERSION,
        "pythonfmu_version": pythonfmu_version(),
        "python": f"{sys.version_info.major}.{sys.version_info.minor}",
        "code_digest": _code_digest(),
    }


def content_hash(inputs: dict) -> str:
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode("utf-8")).hexdigest()


def _code_digest() -> str:
    """A digest of the project's Python sources and the native source (an FMU carries them)."""
    root = Path(biped_cosim.__file__).resolve().parent
    digest = hashlib.sha256(NATIVE_SOURCE.read_bytes())
    for directory in sorted(_subpackage_dirs().items()):
        for path in sorted(Path(directory[1]).rglob("*.py")):
            digest.update(str(path.relative_to(directory[1])).encode())
            digest.update(path.read_bytes())
    digest.update((root / "__init__.py").read_bytes())
    return digest.hexdigest()


def _subpackage_dirs() -> dict[str, Path]:
    """{sub-package of biped_cosim: its source folder} (setuptools package-dir maps them)."""
    dirs = {}
    for name in ("core", "interface", "components", "fmus"):
        module = importlib.import_module(f"biped_cosim.{name}")
        dirs[name] = Path(module.__file__).resolve().parent
    return dirs


def _closure(spec: str) -> list[str]:
    """The biped_cosim sub-packages that importing the component and the FMU side of fmus/
    loads, found in a fresh interpreter (the FMU carries each of them whole)."""
    module = spec.partition(":")[0]
    probe = (
        "import importlib, json, sys\n"
        f"importlib.import_module({module!r})\n"
        "import biped_cosim.fmus.fmi2, biped_cosim.fmus.slave\n"
        "print(json.dumps(sorted({n.split('.')[1] for n in sys.modules\n"
        "                         if n.startswith('biped_cosim.')})))\n")
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            timeout=300, env=environment)
    if result.returncode != 0:
        raise FmuBuildError(f'importing the component "{spec}" in a fresh interpreter failed: '
                            f"{result.stderr.strip().splitlines()[-1:]}")
    own = json.loads(result.stdout.strip().splitlines()[-1])
    return sorted(set(own) | {"fmus", "interface"})


def imported_modules(directory: Path, package: str) -> list[str]:
    """The third-party top-level modules that the .py files under `directory` import anywhere
    (also inside functions and under `if`): a static scan of their import statements, without
    the standard library and the FMU's own `package`."""
    found = set()
    for path in sorted(directory.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                found |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split(".")[0])
    return sorted(m for m in found if m not in sys.stdlib_module_names and m != package)


def requirements_of(modules: list[str]) -> tuple[list[str], dict[str, str]]:
    """(requirement lines, {distribution: version built with}) of third-party top-level modules:
    the project's own lower bound where it declares one, else the version built with. A module
    no installed distribution provides is an FmuBuildError."""
    by_module = importlib.metadata.packages_distributions()
    declared = {}
    for line in importlib.metadata.requires("biped-cosim") or []:
        if ";" in line:
            continue
        name, _, bound = line.partition(">=")
        declared[name.strip().lower()] = bound.strip()
    lines, built = [], {}
    for module in modules:
        if not by_module.get(module):
            raise FmuBuildError(f'the FMU\'s code imports "{module}", which no installed '
                                "distribution provides: install it, so that the FMU's "
                                "requirements.txt can name it")
        for distribution in by_module[module]:
            version = importlib.metadata.version(distribution)
            built[distribution] = version
            bound = declared.get(distribution.lower()) or version
            lines.append(f"{distribution}>={bound}")
    return sorted(set(lines)), built


def _vendor(package: str, subpackages: list[str], target: Path) -> None:
    """Copy the sub-packages into target/<package>/, renaming the import root biped_cosim."""
    dirs = _subpackage_dirs()
    root = target / package
    root.mkdir(parents=True)
    pattern = re.compile(r"\bbiped_cosim\b")
    (root / "__init__.py").write_text(
        f'"""biped-cosim {project_version()}, the code of one FMU (renamed import root)."""\n',
        encoding="utf-8")
    for name in subpackages:
        source = (dirs.get(name)
                  or Path(importlib.import_module(f"biped_cosim.{name}").__file__).parent)
        for path in sorted(source.rglob("*")):
            relative = path.relative_to(source)
            if "__pycache__" in relative.parts or path.is_dir() or path.suffix in (".pyc", ".c"):
                continue
            if name == "fmus" and (len(relative.parts) > 1 or relative.name not in FMU_MODULES):
                continue
            destination = root / name / relative
            destination.parent.mkdir(parents=True, exist_ok=True)
            if path.suffix == ".py":
                destination.write_text(pattern.sub(package, path.read_text(encoding="utf-8")),
                                       encoding="utf-8")
            else:
                shutil.copyfile(path, destination)


def _compile(package: str, target: Path) -> None:
    """The FMU's binary: fmus/native/fmi2_python.c for this package (a C compiler is needed)."""
    compiler = shlex.split(sysconfig.get_config_var("CC") or "cc")[:1] or ["cc"]
    if shutil.which(compiler[0]) is None:
        compiler = ["cc"]
    include = sysconfig.get_paths()["include"]
    command = [*compiler, "-shared", "-fPIC", "-O2", "-fvisibility=hidden",
               f'-DBIPED_FMU_PACKAGE="{package}"', f"-I{include}", str(NATIVE_SOURCE),
               "-o", str(target), "-ldl"]
    try:
        result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as error:
        raise FmuBuildError(f"compiling the FMU's binary needs a C compiler ({compiler[0]}): "
                            f"{error}") from error
    if result.returncode != 0:
        raise FmuBuildError(f"compiling {NATIVE_SOURCE.name} failed: {result.stderr.strip()}")


def default_experiment(cls, stop_time: float | None = None) -> tuple[float, float]:
    """(step size, stop time) in s of the FMU's DefaultExperiment: the component's own macro
    step (the default of its `macro_step_parameter`) or DEFAULT_STEP_SIZE, and the whole number
    of those steps nearest to `stop_time` (default DEFAULT_STOP_TIME; at least one step), so
    that a host stepping by the step size ends exactly on the stop time."""
    step = DEFAULT_STEP_SIZE
    parameter = getattr(cls, "macro_step_parameter", None)
    if parameter:
        step = float(next(p.start for p in cls.ports() if p.name == parameter))
    wanted = DEFAULT_STOP_TIME if stop_time is None else float(stop_time)
    steps = max(1, round(wanted / step))
    return step, round(steps * step, 9)


def handles_variable_step_size(cls) -> bool:
    """canHandleVariableCommunicationStepSize: false for a component that steps only by its own
    macro step (it declares a `macro_step_parameter`), true otherwise."""
    return not getattr(cls, "macro_step_parameter", None)


def _model_description(resources: Path, identifier: str, variable_step: bool) -> bytes:
    """modelDescription.xml of the FMU whose resources are in `resources`."""
    from biped_cosim.fmus.slave import ComponentSlave
    slave = ComponentSlave(instance_name="modelDescription", resources=str(resources))
    slave.modelName = identifier
    xml = slave.to_xml({"canGetAndSetFMUstate": True, "canSerializeFMUstate": True,
                        "canHandleVariableCommunicationStepSize": variable_step,
                        "needsExecutionTool": False,
                        "canBeInstantiatedOnlyOncePerProcess": False})
    # generationDateAndTime stays pythonfmu's: the time of this build (UTC), a true date
    xml.set("generationTool", f"biped-cosim {project_version()} (fmus/build.py)")
    _carry_documentation(xml, resources.parent / "documentation")
    return minidom.parseString(ElementTree.tostring(xml, "UTF-8")).toprettyxml(encoding="UTF-8")


#: a project document cited in a description ("docs/nmpc.md")
DOCUMENT_REFERENCE = re.compile(r"\bdocs/([A-Za-z0-9_.-]+\.md)\b")


def _carry_documentation(xml: ElementTree.Element, documentation: Path) -> None:
    """Copy every project document that a description in `xml` cites ("docs/X.md") into the
    FMU's documentation/ folder (FMI 2.0's place for it) and cite it there ("documentation/X.md"),
    so that a description names only files the FMU carries. A document that is not there to copy
    (an installed project without docs/) stays cited as it is."""
    source = Path(biped_cosim.__file__).resolve().parent.parent / "docs"
    for element in xml.iter():
        text = element.get("description")
        if not text or "docs/" not in text:
            continue
        for name in sorted(set(DOCUMENT_REFERENCE.findall(text))):
            if not (source / name).is_file():
                continue
            documentation.mkdir(exist_ok=True)
            shutil.copyfile(source / name, documentation / name)
            text = re.sub(rf"\bdocs/{re.escape(name)}\b", f"documentation/{name}", text)
        element.set("description", text)


def _write_resources(resources: Path, package: str, subpackages: list[str],
                     spec_data: dict) -> None:
    """resources/: the code (renamed import root), then requirements.txt derived from what that
    code imports, and biped_fmu.json (spec_data, with the requirements added)."""
    _vendor(package, subpackages, resources)
    requirements, built_with = requirements_of(imported_modules(resources / package, package))
    spec_data.update(requirements=requirements, built_with=built_with)
    (resources / SPEC_FILE).write_text(json.dumps(spec_data, indent=2) + "\n", encoding="utf-8")
    (resources / "requirements.txt").write_text(
        "# Python requirements of this FMU (checked at fmi2Instantiate): the distributions of "
        "what its code imports\n" + "".join(f"{line}\n" for line in requirements),
        encoding="utf-8")


def build_fmu(spec: str, out_dir: str | Path, *, filename: str | None = None,
              stop_time: float | None = None) -> Path:
    """Build the FMU of component `spec` ("module:Class" or a project_components() name) into
    out_dir (default file name: the class name + ".fmu"); returns its path. `stop_time` (s):
    the default experiment's, rounded to a whole number of the component's macro steps."""
    if platform.system() != "Linux" or sys.maxsize <= 2**32:
        raise FmuBuildError("FMUs are built for linux64 only (the platform they are tested on)")
    spec = resolve_spec(spec)
    inputs = fmu_inputs(spec)
    cls = import_component(spec, in_fmu=False)
    identifier = inputs["model_identifier"]
    digest = content_hash(inputs)
    package = f"biped_fmu_{identifier.lower()}_{digest[:10]}"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    target = out / (filename or f"{identifier}.fmu")
    subpackages = _closure(spec)
    module = spec.partition(":")[0]
    inside = (f"{package}{module[len('biped_cosim'):]}:{spec.partition(':')[2]}"
              if module.startswith("biped_cosim.") else spec)
    step, stop = default_experiment(cls, stop_time)
    spec_data = {**inputs, "package": package, "component_in_fmu": inside,
                 "guid": "{" + str(uuid.UUID(digest[:32])) + "}",
                 "platforms": [PLATFORM], "subpackages": subpackages,
                 "step_size": step, "stop_time": stop,
                 # what the component requires of the master (interface.component), read by
                 # the SSP export and by a master running the FMU (cosim.sources.FmuSource)
                 "input_delay_parameter": getattr(cls, "input_delay_parameter", None),
                 "macro_step_parameter": getattr(cls, "macro_step_parameter", None)}
    with tempfile.TemporaryDirectory(prefix="biped_fmu_") as work:
        work_dir = Path(work)
        resources = work_dir / "resources"
        resources.mkdir()
        _write_resources(resources, package, subpackages, spec_data)
        binary = work_dir / f"{identifier}.so"
        _compile(package, binary)
        try:
            text = _model_description(resources, identifier, handles_variable_step_size(cls))
        except Exception as error:  # noqa: BLE001 - named with the component
            raise FmuBuildError(f'writing the model description of "{spec}" failed: '
                                f"{type(error).__name__}: {error}") from error
        temporary = target.with_name(f".{target.name}.{os.getpid()}.partial")  # then one rename
        with zipfile.ZipFile(temporary, "w", zipfile.ZIP_DEFLATED) as archive:
            archive.writestr("modelDescription.xml", text)
            archive.write(binary, f"binaries/{PLATFORM}/{identifier}.so")
            for folder in (resources, work_dir / "documentation"):
                for path in sorted(folder.rglob("*")):
                    if path.is_file():
                        archive.write(path, f"{folder.name}/{path.relative_to(folder).as_posix()}")
        os.replace(temporary, target)
    return target


def build_fmus(out_dir: str | Path, components=None) -> tuple[dict[str, Path], dict[str, str]]:
    """Build several FMUs (default: every project_components() entry); returns (built, failed) with
    failed = {name: reason}: one component failing does not stop the others."""
    built: dict[str, Path] = {}
    failed: dict[str, str] = {}
    for name in components or list(project_components()):
        try:
            built[name] = build_fmu(name, out_dir)
        except FmuBuildError as error:
            failed[name] = str(error)
    return built, failed


def default_cache_dir() -> Path:
    """$BIPED_COSIM_FMU_CACHE, else $XDG_CACHE_HOME/biped-cosim/fmus, else
    ~/.cache/biped-cosim/fmus."""
    explicit = os.environ.get("BIPED_COSIM_FMU_CACHE")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "biped-cosim" / "fmus"


def cached_fmu(spec: str, cache_dir: str | Path | None = None) -> tuple[Path, bool]:
    """The FMU of `spec` from the cache (built first if missing); returns (path, was_built).

    The cache key is the content hash of `fmu_inputs(spec)`: a change of the component's port
    table, of the project's code (the FMU carries a copy), of this wrapper, of Python's or
    pythonfmu's version makes a new FMU."""
    spec = resolve_spec(spec)
    inputs = fmu_inputs(spec)
    directory = Path(cache_dir or default_cache_dir()) / content_hash(inputs)[:16]
    path = directory / f"{inputs['model_identifier']}.fmu"
    if path.is_file():
        return path, False
    return build_fmu(spec, directory), True


def system_fmus(system, cache_dir: str | Path | None = None) -> dict[str, Path]:
    """{instance: FMU path} of a validated system (biped_cosim.cosim.checking.System): Python
    components built (or taken from the cache), FMU files as they are. FmuBuildError names the
    instance."""
    paths: dict[str, Path] = {}
    for name, plan in system.instances.items():
        if plan.source.kind == "fmu":
            paths[name] = Path(plan.source.path)
            continue
        try:
            paths[name], _ = cached_fmu(plan.component, cache_dir)
        except FmuBuildError as error:
            raise FmuBuildError(f'instance "{name}": {error}') from error
    return paths
