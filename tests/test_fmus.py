"""The components as FMUs (fmus/): valid FMI 2.0, the same numbers as the native components, the
component's own state saved and restored, mixed configs, and clear errors.

FMUs are built once per session (tests/fmu_builds.py); every comparison with the native component
is exact (==): the FMU hands the component the same floats and returns its outputs unchanged.
"""

from __future__ import annotations

import ast
import json
import math
import shutil
import sys
import tomllib
import zipfile
from pathlib import Path

import fmpy
import pytest
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from biped_cosim.components.examples import Oscillator
from biped_cosim.components.plant import Plant
from biped_cosim.components.reference_gait import ReferenceWalker
from biped_cosim.cosim import ConfigError, Master, load_system, run_system
from biped_cosim.fmus.build import FmuBuildError, build_fmu, project_components
from biped_cosim.fmus.fmpy_component import FmuComponent
from biped_cosim.fmus.slave import on_nanosecond_grid
from fmu_builds import EXAMPLES, fmu

pytestmark = pytest.mark.integration


class Slave:
    """A raw FMPy FMU2Slave of an FMU file, addressed by variable name."""

    def __init__(self, path: Path, name: str = "instance"):
        self.description = fmpy.read_model_description(str(path))
        self.variables = {v.name: v for v in self.description.modelVariables}
        self.directory = fmpy.extract(str(path))
        self.fmu = FMU2Slave(guid=self.description.guid, unzipDirectory=self.directory,
                             modelIdentifier=self.description.coSimulation.modelIdentifier,
                             instanceName=name)
        self.messages: list[str] = []
        self.fmu.instantiate(callbacks=self._callbacks())

    def _callbacks(self):
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

        def logger(environment, instance, status, category, message):
            self.messages.append(message.decode("utf-8", "replace"))
        self._keep = callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        return callbacks

    def start(self, parameters: dict | None = None, start_time: float = 0.0) -> None:
        self.fmu.setupExperiment(startTime=start_time)
        for name, value in (parameters or {}).items():
            self.set(name, value)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def set(self, name: str, value) -> None:
        variable = self.variables[name]
        setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                  "Boolean": self.fmu.setBoolean, "String": self.fmu.setString}[variable.type]
        setter([variable.valueReference], [value])

    def get(self, name: str):
        variable = self.variables[name]
        getter = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
                  "Boolean": self.fmu.getBoolean, "String": self.fmu.getString}[variable.type]
        value = getter([variable.valueReference])[0]
        if variable.type == "Boolean":
            return bool(value)
        if variable.type == "String":
            return value.decode("utf-8")
        return value

    def outputs(self) -> dict:
        return {name: self.get(name) for name, v in self.variables.items()
                if v.causality == "output"}

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self.directory, ignore_errors=True)


# -- building and validity --------------------------------------------------------------------
@pytest.mark.parametrize("name", list(project_components()))
def test_every_project_fmu_passes_fmpy_validate(tmp_path_factory, name):
    path = fmu(tmp_path_factory, name)
    assert validate_fmu(str(path)) == []


@pytest.mark.parametrize("name", sorted(project_components()))
def test_no_port_mentions_the_import_root(name):
    """An FMU carries a copy of the code with the import root biped_cosim renamed (fmus/build.py,
    _vendor): a port whose text names it would differ in the copy, the copy's port-table digest
    would not match the one built in, and fmi2Instantiate would refuse the FMU (the Identifier's
    offline_data description did, in the clean environment)."""
    from biped_cosim.fmus.slave import import_component
    component = import_component(project_components()[name])
    for port in component.ports():
        text = f"{port.name} {port.unit} {port.start!r} {port.description}"
        assert "biped_cosim" not in text, (port.name, text)


def test_fmu_variables_follow_the_port_table(tmp_path_factory):
    description = fmpy.read_model_description(str(fmu(tmp_path_factory, "Plant")))
    variables = description.modelVariables
    ports = Plant.ports()
    assert [v.name for v in variables[:len(ports)]] == [p.name for p in ports]
    assert [v.valueReference for v in variables] == list(range(len(variables)))
    for variable, port in zip(variables, ports):
        assert variable.causality == port.causality and variable.type == port.type
        assert (variable.unit or "") == (port.unit if port.type == "Real" else "")
        if port.causality == "parameter":
            assert (variable.variability, variable.initial) == ("fixed", "exact")
        if port.causality == "output":
            assert variable.initial == "calculated" and variable.start is None
        if port.causality != "output" and port.type == "Real":
            assert float(variable.start) == port.start  # exact: written with repr, not 16 digits
    assert [(v.name, v.causality) for v in variables[len(ports):]] == [
        ("component_summary_json", "local"), ("component_initial_values_json", "local")]
    with zipfile.ZipFile(fmu(tmp_path_factory, "Plant")) as archive:
        names = archive.namelist()
        spec = json.loads(archive.read("resources/biped_fmu.json"))
    assert spec["component"] == "biped_cosim.components.plant:Plant"
    package = spec["package"]
    assert package.startswith("biped_fmu_plant_")
    assert spec["component_in_fmu"] == f"{package}.components.plant:Plant"
    assert f"resources/{package}/components/plant.py" in names  # the model code travels along
    assert f"resources/{package}/fmus/fmi2.py" in names
    assert not any("fmpy_component" in name or "/build.py" in name for name in names)
    assert [n for n in names if n.startswith("binaries/")] == ["binaries/linux64/Plant.so"]


def test_the_wrapper_modules_of_different_fmus_have_different_names(tmp_path_factory):
    modules = set()
    for name in ("Plant", "Oscillator", "Relay"):
        with zipfile.ZipFile(fmu(tmp_path_factory, name)) as archive:
            modules.add(json.loads(archive.read("resources/biped_fmu.json"))["package"])
    assert len(modules) == 3


def test_fmus_build_command_builds_and_validates(tmp_path, capsys):
    from biped_cosim.app.cli import main
    assert main(["fmus", "build", "--out", str(tmp_path), "--component", "Relay",
                 "--component", "biped_cosim.components.examples:Faulty"]) == 0
    out = capsys.readouterr().out
    assert "Relay" in out and "Faulty" in out and out.count("(valid)") == 2
    assert (tmp_path / "Relay.fmu").is_file() and (tmp_path / "Faulty.fmu").is_file()


# -- the same numbers as the native component --------------------------------------------------
def test_oscillator_fmu_under_fmpy_simulate_equals_the_native_component(tmp_path_factory):
    parameters = {"mass": 2.0, "damping": 0.3, "initial_state[1]": 0.2, "initial_state[2]": -0.1}
    result = fmpy.simulate_fmu(str(fmu(tmp_path_factory, "Oscillator")), stop_time=3.0,
                               output_interval=0.03, start_values=parameters,
                               output=["position", "velocity", "energy", "limit_exceeded"])
    native = Oscillator("native")
    native.set_parameters(parameters)
    native.initialize(0.0)
    rows = [native.get_outputs()]
    for n in range(100):
        native.do_step(n * 0.03, 0.03)
        rows.append(native.get_outputs())
    assert len(result) == len(rows) == 101
    for row, expected in zip(result, rows):
        for name in ("position", "velocity", "energy", "limit_exceeded"):
            assert row[name] == expected[name], (row["time"], name)


def standing_torques() -> list[float]:
    """The reference walker's first torques for the default standing start."""
    plant = Plant("plant")
    plant.initialize(0.0)
    walker = ReferenceWalker("walker")
    walker.set_inputs({name: plant.outputs[name] for name, port in walker.port_map().items()
                       if port.causality == "input"})
    walker.initialize(0.0)
    return [walker.outputs[f"u[{i}]"] for i in range(1, 6)]


def test_plant_fmu_steps_like_the_native_plant_and_ends_its_run_the_fmi_way_at_a_fall(
        tmp_path_factory):
    """The default standing start under constant torques (the reference walker's first ones):
    the same outputs as the native plant at every step; the native plant falls (its rear foot
    slips) in step 15, where the FMU returns fmi2Discard with fmi2Terminated true and logs why."""
    from fmpy.fmi1 import FMICallException
    native = Plant("plant")
    native.initialize(0.0)
    torques = standing_torques()
    slave = Slave(fmu(tmp_path_factory, "Plant"), "plant")
    try:
        slave.start()
        assert slave.outputs() == native.get_outputs()
        assert slave.get("fall_code") == 0 and not slave.fmu.getBooleanStatus(3)
        for i, value in enumerate(torques, start=1):
            slave.set(f"u[{i}]", value)
        native.set_inputs({f"u[{i}]": value for i, value in enumerate(torques, start=1)})
        for n in range(34):
            time = n * 30_000_000 / 1e9  # t_n as the master computes it (cosim/clock.py)
            native.do_step(time, 0.03)
            if native.outputs["fallen"]:
                with pytest.raises(FMICallException) as discard:
                    slave.fmu.doStep(time, 0.03)
                assert discard.value.status == 2  # fmi2Discard
                assert slave.fmu.getBooleanStatus(3)  # fmi2Terminated
                assert slave.fmu.getRealStatus(2) == time  # fmi2LastSuccessfulTime
                assert slave.outputs() == native.get_outputs()
                break
            slave.fmu.doStep(time, 0.03)
            assert slave.outputs() == native.get_outputs(), \
                f"step {n + 1} (t = {time + 0.03:.2f} s)"
        assert n == 14 and slave.get("fallen") and slave.get("fall_code") == 3  # would slip
        assert "would slip" in slave.get("fall_reason")
        assert any("ended its run" in m and "fall_code = 3" in m and "would slip" in m
                   for m in slave.messages)
        summary = json.loads(slave.get("component_summary_json"))
        assert summary == json.loads(json.dumps(native.summary()))
    finally:
        slave.close()


def test_fmu_state_round_trip_keeps_the_component_internal_state(tmp_path_factory):
    """Rewind the Plant FMU through fmi2Get/SetFMUstate: its hybrid state and its summary
    counters (not FMI variables) come back, and a restored fresh instance continues the same."""
    path = fmu(tmp_path_factory, "Plant")
    slave = Slave(path, "plant")
    other = Slave(path, "copy")
    try:
        slave.start()
        for i, value in enumerate(standing_torques(), start=1):
            slave.set(f"u[{i}]", value)
        for n in range(5):
            slave.fmu.doStep(n * 0.03, 0.03)
        state = slave.fmu.getFMUstate()
        serialized = slave.fmu.serializeFMUstate(state)
        slave.fmu.freeFMUstate(state)
        first = []
        for n in range(5, 12):
            slave.fmu.doStep(n * 0.03, 0.03)
            first.append(slave.outputs())
        summary_after = slave.get("component_summary_json")
        restored = slave.fmu.deSerializeFMUstate(serialized)
        slave.fmu.setFMUstate(restored)
        slave.fmu.freeFMUstate(restored)
        assert json.loads(slave.get("component_summary_json")) != json.loads(summary_after)
        replay = []
        for n in range(5, 12):
            slave.fmu.doStep(n * 0.03, 0.03)
            replay.append(slave.outputs())
        assert replay == first
        assert slave.get("component_summary_json") == summary_after
        other.start()
        assert other.get("theta_dot[1]") == 0.0
        restored = other.fmu.deSerializeFMUstate(serialized)
        other.fmu.setFMUstate(restored)
        other.fmu.freeFMUstate(restored)
        elsewhere = []
        for n in range(5, 12):
            other.fmu.doStep(n * 0.03, 0.03)
            elsewhere.append(other.outputs())
        assert elsewhere == first
    finally:
        slave.close()
        other.close()


class _Exploit:
    """A pickle payload that writes a marker file when unpickled."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "unpickled"))


@pytest.mark.parametrize("form", ["bare pickle", "pickle after a valid header"])
def test_a_crafted_pickle_state_executes_nothing_and_is_refused(tmp_path_factory, tmp_path,
                                                                form):
    """fmi2DeSerializeFMUstate reads data only: a pickle that would run code, given as a state
    (alone, or as the body of a header naming this FMU's GUID and port table), returns
    fmi2Error and runs nothing; the instance goes on."""
    import pickle
    from fmpy.fmi1 import FMICallException
    marker = tmp_path / "marker.txt"
    payload = pickle.dumps({"format": 2, "payload": _Exploit(marker)})
    path = fmu(tmp_path_factory, "Oscillator")
    slave = Slave(path, "oscillator")
    try:
        slave.start()
        slave.fmu.doStep(0.0, 0.03)
        good = slave.fmu.serializeFMUstate(slave.fmu.getFMUstate())
        if form == "pickle after a valid header":
            header = bytes(good).split(b"\n", 5)[:4]
            payload = b"\n".join(header + [str(len(payload)).encode(), payload])
        with pytest.raises(FMICallException) as refused:
            slave.fmu.deSerializeFMUstate(payload)
        assert refused.value.status == 3  # fmi2Error
        assert not marker.exists()
        assert any("not an FMU state of this FMU" in m for m in slave.messages), slave.messages
        slave.fmu.doStep(0.03, 0.03)  # still stepping
    finally:
        slave.close()
    assert not marker.exists()


def test_a_state_of_another_fmu_is_refused_by_its_header(tmp_path_factory):
    from fmpy.fmi1 import FMICallException
    counter, relay = (Slave(fmu(tmp_path_factory, n), n.lower()) for n in ("Counter", "Relay"))
    try:
        counter.start()
        relay.start()
        data = counter.fmu.serializeFMUstate(counter.fmu.getFMUstate())
        assert bytes(data).startswith(b"biped-cosim FMU state\n3\n{")
        with pytest.raises(FMICallException):
            relay.fmu.deSerializeFMUstate(data)
        assert any("GUID" in m for m in relay.messages), relay.messages
    finally:
        counter.close()
        relay.close()


@pytest.mark.parametrize("name", ["ReferenceWalker", "Identifier", "Oscillator"])
def test_a_serialized_state_restores_the_component_to_continue_the_same(tmp_path_factory, name):
    """A state serialized after some steps (dataclasses, numpy arrays and scalars, tuples in it)
    makes a second instance continue with the same outputs."""
    path = fmu(tmp_path_factory, name)
    plant = Plant("plant")
    plant.initialize(0.0)
    slave, other = Slave(path, "a"), Slave(path, "b")
    try:
        inputs = {v: plant.outputs[v] for v, variable in slave.variables.items()
                  if variable.causality == "input" and v in plant.outputs}
        for instance in (slave, other):
            for key, value in inputs.items():
                instance.set(key, value)
            instance.start()
        for n in range(4):
            slave.fmu.doStep(n * 0.03, 0.03)
        data = slave.fmu.serializeFMUstate(slave.fmu.getFMUstate())
        restored = other.fmu.deSerializeFMUstate(data)
        other.fmu.setFMUstate(restored)
        for n in range(4, 7):
            slave.fmu.doStep(n * 0.03, 0.03)
            other.fmu.doStep(n * 0.03, 0.03)
            assert other.outputs() == slave.outputs()
    finally:
        slave.close()
        other.close()


def test_times_are_snapped_to_whole_nanoseconds():
    assert on_nanosecond_grid(11 * 0.03) == 0.33 != 11 * 0.03  # 0.32999999999999996
    assert on_nanosecond_grid(30000000 / 1e9) == 0.03
    assert on_nanosecond_grid(1.2345e-10) == 1.2345e-10  # not near a whole nanosecond: unchanged


# -- start and stop times (fmi2SetupExperiment) --------------------------------------------------
def test_fmpy_simulate_from_a_start_time_other_than_zero_to_a_stop_time_steps_the_fmu_from_there(
        tmp_path_factory):
    """simulate_fmu passes start and stop time through fmi2SetupExperiment: the Counter reports
    the start time at initialisation and each step's current_time after it."""
    result = fmpy.simulate_fmu(str(fmu(tmp_path_factory, "Counter")), start_time=0.5,
                               stop_time=0.62, output_interval=0.03,
                               output=["step_start", "step_size", "count"])
    times = [on_nanosecond_grid(float(t)) for t in result["time"]]
    assert times == [0.5, 0.53, 0.56, 0.59, 0.62]
    assert result["step_start"][0] == 0.5 and result["step_size"][0] == 0.0
    assert [on_nanosecond_grid(float(t)) for t in result["step_start"][1:]] == times[:-1]
    assert list(result["count"]) == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("start, stop", [(0.25, None), (0.25, 2.0), (0.0, 3.0), (1.5, 1.5)])
def test_setup_experiment_gives_the_fmu_its_start_time_with_or_without_a_stop_time(
        tmp_path_factory, start, stop):
    slave = Slave(fmu(tmp_path_factory, "Counter"), "counter")
    try:
        slave.fmu.setupExperiment(startTime=start, stopTime=stop)
        slave.fmu.enterInitializationMode()
        slave.fmu.exitInitializationMode()
        assert slave.get("step_start") == start
        slave.fmu.doStep(start, 0.03)
        assert slave.get("step_start") == start and slave.get("count") == 1
        assert slave.fmu.getRealStatus(2) == start + 0.03  # fmi2LastSuccessfulTime
    finally:
        slave.close()


@pytest.mark.parametrize("start, stop, named", [
    (math.nan, None, "startTime = nan s"), (math.inf, None, "startTime = inf s"),
    (-math.inf, None, "startTime = -inf s"), (1e9, None, "startTime = 1000000000.0 s"),
    (-1.0, None, "startTime = -1.0 s"), (-0.25, 2.0, "startTime = -0.25 s"),
    (1.0, 0.5, "stopTime = 0.5 s is before startTime = 1.0 s"),
    (0.0, math.nan, "stopTime = nan s"), (0.0, math.inf, "stopTime = inf s")])
def test_setup_experiment_refuses_times_the_fmu_cannot_count_naming_the_value(
        tmp_path_factory, start, stop, named):
    """fmi2Error with a logged message naming the value; the instance can be set up again."""
    from fmpy.fmi1 import FMICallException
    slave = Slave(fmu(tmp_path_factory, "Counter"), "counter")
    try:
        with pytest.raises(FMICallException) as refused:
            slave.fmu.setupExperiment(startTime=start, stopTime=stop)
        assert refused.value.status == 3  # fmi2Error
        assert any(m.startswith("fmi2SetupExperiment: ") and named in m for m in slave.messages), \
            slave.messages
        slave.fmu.setupExperiment(startTime=0.25)
        slave.fmu.enterInitializationMode()
        slave.fmu.exitInitializationMode()
        assert slave.get("step_start") == 0.25
    finally:
        slave.close()


# -- metadata: step sizes, default experiment, requirements ---------------------------------------
def test_a_component_that_steps_only_by_its_own_macro_step_declares_no_variable_step_size(
        tmp_path_factory):
    from biped_cosim.components.identifier import Identifier
    assert Identifier.macro_step_parameter == "step_s"
    identifier = fmpy.read_model_description(str(fmu(tmp_path_factory, "Identifier")))
    counter = fmpy.read_model_description(str(fmu(tmp_path_factory, "Counter")))
    assert identifier.coSimulation.canHandleVariableCommunicationStepSize is False
    assert counter.coSimulation.canHandleVariableCommunicationStepSize is True
    assert float(identifier.defaultExperiment.stepSize) == 0.03  # its step_s default


@pytest.mark.parametrize("name", sorted(project_components()))
def test_the_default_experiment_is_a_whole_number_of_steps(name):
    from biped_cosim.fmus.build import default_experiment
    from biped_cosim.fmus.slave import import_component
    step, stop = default_experiment(import_component(project_components()[name]))
    steps = stop / step
    assert step > 0 and steps >= 1 and abs(steps - round(steps)) < 1e-9, (step, stop)


def test_plain_fmpy_simulate_of_the_identifier_fmu_writes_its_csv(tmp_path_factory, tmp_path):
    """`fmpy simulate Identifier.fmu` with the FMU's default experiment (the Identifier refuses
    any step but its 0.03 s): every step is 0.03 s and the CSV ends at the stop time."""
    import subprocess
    path = fmu(tmp_path_factory, "Identifier")
    experiment = fmpy.read_model_description(str(path)).defaultExperiment
    csv = tmp_path / "identifier.csv"
    script = Path(sys.executable).parent / "fmpy"
    completed = subprocess.run([str(script), "simulate", str(path), "--output-file", str(csv)],
                               capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert completed.returncode == 0, completed.stdout[-2000:] + completed.stderr[-2000:]
    rows = csv.read_text().splitlines()
    steps = round(float(experiment.stopTime) / float(experiment.stepSize))
    assert len(rows) == 1 + 1 + steps  # header, t0, one row a step
    assert float(rows[-1].split(",")[0]) == pytest.approx(float(experiment.stopTime), abs=1e-9)


def imports_of(sources: dict[str, str], package: str) -> set[str]:
    """Third-party top-level modules imported anywhere in the Python sources {name: text}."""
    found = set()
    for name, text in sources.items():
        for node in ast.walk(ast.parse(text, filename=name)):
            if isinstance(node, ast.Import):
                found |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split(".")[0])
    return {m for m in found if m not in sys.stdlib_module_names and m != package}


@pytest.mark.parametrize("name", list(project_components()))
def test_each_fmu_requirements_cover_the_third_party_modules_its_code_imports(
        tmp_path_factory, name):
    """requirements.txt names the distribution of every third-party module that any file the FMU
    carries imports (the Plant's code imports casadi and scipy inside functions)."""
    import importlib.metadata
    import re
    path = fmu(tmp_path_factory, name)
    with zipfile.ZipFile(path) as archive:
        package = json.loads(archive.read("resources/biped_fmu.json"))["package"]
        sources = {n: archive.read(n).decode("utf-8") for n in archive.namelist()
                   if n.startswith(f"resources/{package}/") and n.endswith(".py")}
        lines = archive.read("resources/requirements.txt").decode("utf-8").splitlines()
    declared = {re.split(r"[<>=!~\[; ]", line)[0].lower() for line in lines
                if line.strip() and not line.startswith("#")}
    modules = imports_of(sources, package)
    assert "numpy" in modules and sources
    distributions = importlib.metadata.packages_distributions()
    for module in sorted(modules):
        provided_by = {d.lower() for d in distributions.get(module, [])}
        assert provided_by & declared, (module, provided_by, sorted(declared))


def test_a_module_no_installed_distribution_provides_is_a_build_error():
    from biped_cosim.fmus.build import requirements_of
    with pytest.raises(FmuBuildError, match='imports "no_such_module_xyz"'):
        requirements_of(["numpy", "no_such_module_xyz"])
    lines, built = requirements_of(["numpy", "casadi"])
    assert [line.split(">=")[0] for line in lines] == ["casadi", "numpy"]


@pytest.mark.parametrize("name", list(project_components()))
def test_every_unit_of_every_fmu_has_a_base_unit(tmp_path_factory, name):
    from xml.etree import ElementTree
    path = fmu(tmp_path_factory, name)
    with zipfile.ZipFile(path) as archive:
        root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    units = root.findall("UnitDefinitions/Unit")
    assert units or name in ("Counter", "Relay"), name
    for unit in units:
        assert unit.find("BaseUnit") is not None, unit.get("name")


#: a file cited in a description: "docs/nmpc.md", "core/rbf.py", "lift_off.py"
CITED_FILE = __import__("re").compile(
    r"(?<![\w/.-])((?:[\w-]+/)*[\w-]+\.(?:py|md|npz|toml|json|csv))\b")


@pytest.mark.parametrize("name", project_components())
def test_descriptions_cite_only_files_the_fmu_carries(tmp_path_factory, name):
    """Every file a description in modelDescription.xml names is in the FMU: at that path
    (documentation/nmpc.md), or as the end of a path of the code it carries (core/rbf.py)."""
    from xml.etree import ElementTree
    path = fmu(tmp_path_factory, name)
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
        root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    missing = set()
    for element in root.iter():
        for cited in CITED_FILE.findall(element.get("description") or ""):
            if cited not in names and not any(n.endswith("/" + cited) for n in names):
                missing.add(cited)
    assert not missing, sorted(missing)


def test_a_missing_pythonfmu_is_named_at_instantiate(tmp_path_factory, tmp_path):
    """pythonfmu installed by name but not importable (a broken install): fmi2Instantiate
    returns NULL, and its message names the module and the FMU's requirements."""
    import subprocess
    import textwrap
    path = fmu(tmp_path_factory, "Relay")
    with zipfile.ZipFile(path) as archive:
        archive.extractall(tmp_path / "relay")
        spec = json.loads(archive.read("resources/biped_fmu.json"))
    code = textwrap.dedent(f"""
        import sys
        sys.modules["pythonfmu"] = None  # import fails as if it were not installed
        sys.path.insert(0, {str(tmp_path / "relay" / "resources")!r})
        import importlib
        fmi2 = importlib.import_module({spec["package"] + ".fmus.fmi2"!r})
        status, instance, logs = fmi2.instantiate("relay", 1, {spec["guid"]!r}, "",
                                                  {str(tmp_path / "relay" / "resources")!r}, 0, 0)
        print(status, instance)
        print(logs[-1][2])
    """)
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    status, message = result.stdout.splitlines()[0], result.stdout.splitlines()[-1]
    assert status == "3 None"
    assert 'cannot import the module "pythonfmu"' in message and "pythonfmu>=" in message, message
    assert "requirements.txt" in message


# -- FMU instances in the native master ---------------------------------------------------------
def oscillator_config(plant_component: str) -> dict:
    config = tomllib.loads((EXAMPLES / "oscillator_pd.toml").read_text())
    config["instances"]["plant"]["component"] = plant_component
    return config


def test_a_config_mixing_native_and_fmu_instances_gives_the_same_results(tmp_path,
                                                                          tmp_path_factory):
    native = run_system(oscillator_config("biped_cosim.components.examples:Oscillator"),
                        tmp_path / "native")
    mixed = run_system(oscillator_config(str(fmu(tmp_path_factory, "Oscillator"))),
                       tmp_path / "mixed")
    assert native.status == mixed.status == "completed"
    assert (tmp_path / "native" / "results.csv").read_bytes() == \
        (tmp_path / "mixed" / "results.csv").read_bytes()
    assert mixed.summary["components"] == native.summary["components"]
    run = json.loads((tmp_path / "mixed" / "run.json").read_text())
    assert run["instances"]["plant"]["kind"] == "fmu"


def test_a_mixed_system_rewinds_and_replays_exactly(tmp_path_factory):
    system = load_system(oscillator_config(str(fmu(tmp_path_factory, "Oscillator"))))
    master = Master(system)
    try:
        master.instantiate()
        master.initialize()
        assert isinstance(master.components["plant"], FmuComponent)
        for _ in range(10):
            master.step()
        snapshot = master.get_state()
        first = []
        for _ in range(10):
            master.step()
            first.append({name: dict(values) for name, values in master.outputs.items()})
        master.set_state(snapshot)
        replay = []
        for _ in range(10):
            master.step()
            replay.append({name: dict(values) for name, values in master.outputs.items()})
        assert replay == first
    finally:
        master.terminate()


# -- clear errors ---------------------------------------------------------------------------------
def test_a_missing_fmu_file_is_a_config_error_naming_it(tmp_path):
    with pytest.raises(ConfigError, match=r'FMU file ".*nowhere.fmu" not found'):
        run_system(oscillator_config(str(tmp_path / "nowhere.fmu")), tmp_path / "out")


def test_an_fmu_whose_component_cannot_be_imported_fails_clearly(tmp_path, monkeypatch):
    package = tmp_path / "src"
    package.mkdir()
    (package / "vanishing_component.py").write_text(
        "from biped_cosim.components.examples import Relay\n\n"
        "class Vanishing(Relay):\n    'A relay.'\n")
    monkeypatch.syspath_prepend(str(package))
    path = build_fmu("vanishing_component:Vanishing", tmp_path / "fmus")
    monkeypatch.delitem(sys.modules, "vanishing_component")
    (package / "vanishing_component.py").unlink()
    config = {"stop_time": 0.3, "instances": {"gone": {"component": str(path)}}}
    result = run_system(config, tmp_path / "out")
    assert result.status == "error" and result.error["instance"] == "gone"
    assert result.error["phase"] == "instantiate"
    message = result.error["message"]
    assert 'cannot import the component "vanishing_component:Vanishing"' in message
    assert "No module named 'vanishing_component'" in message
    assert "outside it must be importable in the host's Python" in message


def test_an_fmu_built_from_an_older_port_table_is_refused(tmp_path, tmp_path_factory):
    stale = tmp_path / "Relay.fmu"
    with zipfile.ZipFile(fmu(tmp_path_factory, "Relay")) as source, \
            zipfile.ZipFile(stale, "w") as target:
        for item in source.infolist():
            data = source.read(item)
            if item.filename == "resources/biped_fmu.json":
                spec = json.loads(data)
                spec["port_table_digest"] = "0" * 64
                data = json.dumps(spec).encode()
            target.writestr(item, data)
    result = run_system({"stop_time": 0.3, "instances": {"relay": {"component": str(stale)}}},
                        tmp_path / "out")
    assert result.status == "error" and result.error["phase"] == "instantiate"
    assert "has changed since this FMU was built" in result.error["message"]


def test_a_python_exception_inside_an_fmu_step_is_reported_with_its_message(tmp_path, capfd,
                                                                             tmp_path_factory):
    config = {"stop_time": 0.3, "connections": ["counter.value -> faulty.u"],
              "instances": {"counter": {"component": "biped_cosim.components.examples:Counter"},
                            "faulty": {"component": str(fmu(tmp_path_factory,
                                                            "biped_cosim.components.examples:Faulty")),
                                       "parameters": {"fail_at": 0.09}}}}
    result = run_system(config, tmp_path / "out")
    assert result.status == "error" and result.error["instance"] == "faulty"
    assert result.error["phase"] == "do_step" and result.error["time_s"] == 0.09
    assert "fmi2DoStep at t = 0.09 s returned fmi2Error" in result.error["message"]
    assert "RuntimeError: faulty: deliberate failure at t = 0.09 s" in result.error["message"]
    err = capfd.readouterr().err
    assert "[biped-cosim FMU faulty" in err and "Traceback" in err
    assert len((tmp_path / "out" / "results.csv").read_text().splitlines()) == 1 + 4


def test_the_model_description_declares_structure_base_units_and_a_stop_time(tmp_path_factory):
    from xml.etree import ElementTree
    with zipfile.ZipFile(fmu(tmp_path_factory, "Plant")) as archive:
        root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    variables = root.findall("ModelVariables/ScalarVariable")
    index = {v.get("name"): i for i, v in enumerate(variables, start=1)}
    outputs = [v.get("name") for v in variables if v.get("causality") == "output"]
    knowns = {str(index[v.get("name")]) for v in variables
              if v.get("causality") in ("input", "parameter")}
    listed = root.findall("ModelStructure/Outputs/Unknown")
    assert [int(u.get("index")) for u in listed] == [index[name] for name in outputs]
    assert all(u.get("dependencies") == "" for u in listed)
    initial = root.findall("ModelStructure/InitialUnknowns/Unknown")
    assert [int(u.get("index")) for u in initial] == [index[name] for name in outputs]
    assert all(set(u.get("dependencies").split()) == knowns for u in initial)
    units = {u.get("name"): u.find("BaseUnit").attrib for u in root.findall("UnitDefinitions/Unit")}
    assert units["N.m"] == {"kg": "1", "m": "2", "s": "-2"} and units["rad"] == {"rad": "1"}
    assert float(root.find("DefaultExperiment").get("stopTime")) > 0
    assert [v.get("initial") for v in variables if v.get("causality") == "output"] == \
        ["calculated"] * len(outputs)
    assert root.find("CoSimulation").get("modelIdentifier") == "Plant"


def test_fall_codes_are_stable_numbers_of_the_fall_reasons():
    from biped_cosim.components.plant import fall_code
    reasons = {
        "rear (stance) foot would slip: |F_x| = 87.21 N > mu F_z = 86.21 N": 3,
        "stance foot would tip: its centre of pressure x=0.2 m is past its toe": 1,
        "stance foot would lift off the ground: normal force -1 N <= 0 (flight)": 2,
        "front foot would lift in double support: normal force -5.681 N <= 0": 4,
        "front foot would slip: |F_x| = 3 N > mu F_z = 2 N": 5,
        "hip too low: 0.5 m above the stance tread": 6,
        "swing foot's toe hit the riser at x=0.5 m": 7,
        "static collision: the swing shank (from (0, 0) to (1, 1))": 8,
        "swing foot landed with its heel short of the tread at z=0.15 m": 9,
        "touchdown impulse would have to pull on the ground: P_z = -1 N.s < 0": 10,
        "touchdown impulse outside the friction cone: |P_x| = 2.296 N.s > mu P_z = 0.9848 N.s "
        "(the foot would slip at impact) at x=1.1602 m, t=2.6552 s": 10,
        "numerical failure: the state is not finite at t=1.0 s": 20,
        "something new": 99,
    }
    for reason, code in reasons.items():
        assert fall_code(True, reason) == code, reason
    assert fall_code(False, "") == 0
