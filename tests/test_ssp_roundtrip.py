"""The .ssp of a biped system runs under every master as its TOML config does (issue 31, items 3
and 5): the README demo's config (configs/everyday_stairs.toml) exported with `fmus build --ssp`,
run for 33 macro steps (0.99 s, past the Jacobi fall at 0.21 s, step 7, of an archive without the
controller's delay compensation) under the project's master (Gauss-Seidel and Jacobi), under
libcosim from the archive itself, under plain libcosimpy in a Python without the project, and
under FMPy's simulate_ssp as far as FMPy can (docs/fmus.md says where it stops, and why).

Equal means results.csv value for value, except `controller.solve_time_ms` (wall-clock) and, for
libcosim, the t0 row of the plant's torque inputs (libcosim initialises the plant holding the
controller's first torques, tests/test_libcosim.py).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from datetime import datetime, timedelta, timezone
from pathlib import Path
from xml.etree import ElementTree

import pytest

from biped_cosim.app.cli import main
from biped_cosim.app.plots import plot_run
from biped_cosim.cosim import load_system, run_system
from biped_cosim.cosim.results import find_instances, read_results
from biped_cosim.fmus.ssp import NS, SSD_FILE, bindings_of, export_ssp, read_ssp
from fmu_builds import EXAMPLES, fmu_cache

pytestmark = [pytest.mark.integration, pytest.mark.filterwarnings("ignore::DeprecationWarning")]

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "everyday_stairs.toml"   # the README demo's config
STOP = 0.99              # s: 33 macro steps of 30 ms
STEPS = 33
SOLVE_TIME = "controller.solve_time_ms"


@pytest.fixture(scope="module", autouse=True)
def shared_fmu_cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("BIPED_COSIM_FMU_CACHE", str(fmu_cache(tmp_path_factory)))
        yield


@pytest.fixture(scope="module")
def archive(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("archive") / "stairs.ssp"
    assert main(["fmus", "build", "--ssp", str(path), str(CONFIG)]) == 0
    return path


def jacobi(config: Path, directory: Path) -> Path:
    """A config that extends `config` (a TOML file or an .ssp) with algorithm = "jacobi"."""
    path = directory / f"{config.stem}_jacobi.toml"
    path.write_text(f'extends = "{config}"\nalgorithm = "jacobi"\n')
    return path


@pytest.fixture(scope="module")
def toml_runs(tmp_path_factory) -> dict[str, Path]:
    """The TOML config under the native master: {algorithm: run directory}."""
    directory = tmp_path_factory.mktemp("toml")
    run_system(CONFIG, directory / "gauss-seidel", stop_time=STOP).raise_for_status()
    run_system(jacobi(CONFIG, directory), directory / "jacobi", stop_time=STOP).raise_for_status()
    return {"gauss-seidel": directory / "gauss-seidel", "jacobi": directory / "jacobi"}


@pytest.fixture(scope="module")
def ssp_gauss_seidel(tmp_path_factory, archive) -> Path:
    """The archive under the native master as exported (Gauss-Seidel), with its plots."""
    directory = tmp_path_factory.mktemp("ssp") / "gauss-seidel"
    run_system(archive, directory, stop_time=STOP, plots=plot_run).raise_for_status()
    return directory


def ssd_root(archive: Path) -> ElementTree.Element:
    with zipfile.ZipFile(archive) as zipped:
        return ElementTree.fromstring(zipped.read(SSD_FILE))


def annotation(root: ElementTree.Element) -> dict:
    return json.loads(root.find(".//bc:Config", NS).text)


def assert_same_results(expected_dir: Path, actual_dir: Path, except_t0: tuple[str, ...] = ()):
    expected = read_results(expected_dir / "results.csv")
    actual = read_results(actual_dir / "results.csv")
    assert list(actual) == list(expected)
    assert len(actual["time"]) == len(expected["time"]) == STEPS + 1
    for column in expected:
        if column == SOLVE_TIME:
            continue
        first = 1 if column in except_t0 else 0
        assert actual[column][first:] == expected[column][first:], column


def test_the_archive_binds_the_delay_compensation_that_a_jacobi_master_needs(archive, tmp_path):
    root = ssd_root(archive)
    assert bindings_of(archive)["controller"]["input_delay_steps"] == 1  # before: not bound
    assert annotation(root)["delay_compensation"] == {"controller": "input_delay_steps"}
    # the project's master decides it as for the TOML config: left out of the config read back
    assert "input_delay_steps" not in read_ssp(archive)["instances"]["controller"].get(
        "parameters", {})
    # a value the config sets is bound as it is, and read back
    explicit = export_ssp(load_system(CONFIG, ["controller.input_delay_steps=0"]),
                          tmp_path / "explicit.ssp")
    assert bindings_of(explicit)["controller"]["input_delay_steps"] == 0
    assert annotation(ssd_root(explicit))["delay_compensation"] == {}
    assert read_ssp(explicit)["instances"]["controller"]["parameters"]["input_delay_steps"] == 0


def test_the_archive_runs_under_the_native_master_as_its_toml_config(
        archive, toml_runs, ssp_gauss_seidel, tmp_path):
    # Gauss-Seidel: before, the controller FMU computed no torques at initialisation (u = 0 at t0)
    assert_same_results(toml_runs["gauss-seidel"], ssp_gauss_seidel)
    # Jacobi (`extends` an .ssp; before: "not valid TOML"), compensated as the TOML config is
    run_system(jacobi(archive, tmp_path), tmp_path / "jacobi", stop_time=STOP).raise_for_status()
    assert_same_results(toml_runs["jacobi"], tmp_path / "jacobi")
    for directory, delay in ((ssp_gauss_seidel, 0), (tmp_path / "jacobi", 1)):
        run = json.loads((directory / "run.json").read_text())
        assert run["instances"]["controller"]["parameters"]["input_delay_steps"] == delay


def test_the_archive_walks_under_libcosim_from_the_file_itself(archive, toml_runs, tmp_path):
    result = run_system(archive, tmp_path, stop_time=STOP, engine="libcosim")
    assert result.summary["libcosim"]["system_structure"] == str(archive)
    assert result.status == "completed" and not result.summary["fell"]  # before: fell at 0.21 s
    assert_same_results(toml_runs["jacobi"], tmp_path,
                        except_t0=tuple(f"plant.u[{i}]" for i in range(1, 6)))


PLAIN_LIBCOSIMPY = """
import json, sys, importlib.util
sys.path.extend(sys.argv[3:])
assert importlib.util.find_spec("biped_cosim") is None, "the project is importable"
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
log_output_level(CosimLogLevel.WARNING)
execution = CosimExecution.from_ssp_file(sys.argv[1])   # the step from the SSD's OSP annotation
observer = CosimObserver.create_last_value()
execution.add_observer(observer)
plant = {s.name.decode(): s.index for s in execution.slave_infos()}["plant"]
refs = {v.name.decode(): v.reference for v in execution.slave_variables(plant)}
for n in range(1, int(sys.argv[2]) + 1):
    if not execution.step():
        print(json.dumps({"failed_at_step": n}))
        sys.exit(1)
names = ["theta[1]", "theta[2]", "theta[3]", "theta[4]", "theta[5]", "hip_x"]
print(json.dumps({"time_ns": execution.status().current_time,
                  "fallen": observer.last_boolean_values(plant, [refs["fallen"]])[0],
                  **dict(zip(names, observer.last_real_values(plant, [refs[n] for n in names])))}))
"""


def test_the_archive_walks_under_plain_libcosimpy_without_the_project(archive, toml_runs,
                                                                      tmp_path):
    """A Python without biped_cosim (-S: no .pth, so no editable install; the venv's packages
    added by path) steps the archive as libcosim reads it, and ends where native Jacobi does."""
    packages = sorted({sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]})
    done = subprocess.run([sys.executable, "-S", "-c", PLAIN_LIBCOSIMPY, str(archive), str(STEPS),
                           *packages], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr[-3000:]  # before: failed at step 7
    reached = json.loads(done.stdout.strip().splitlines()[-1])
    assert reached["time_ns"] == STEPS * 30_000_000 and not reached["fallen"]
    native = read_results(toml_runs["jacobi"] / "results.csv")
    for name in ("theta[1]", "theta[2]", "theta[3]", "theta[4]", "theta[5]", "hip_x"):
        assert reached[name] == native[f"plant.{name}"][-1], name


def test_the_ssd_declares_its_units_and_a_true_generation_date(archive):
    from fmpy.ssp.ssd import read_ssd
    read_ssd(str(archive), validate=True)  # the SSP 1.0 schema (FMPy's copy)
    root = ssd_root(archive)
    defined = {unit.get("name"): unit.find("ssc:BaseUnit", NS)
               for unit in root.iterfind("ssd:Units/ssc:Unit", NS)}
    named = {element.get("unit") for element in root.iter(f"{{{NS['ssc']}}}Real")
             if element.get("unit")}
    assert named and named <= set(defined)  # before: no ssd:Units
    assert all(base is not None for base in defined.values())
    assert defined["N.m"].attrib == {"kg": "1", "m": "2", "s": "-2"}
    now = datetime.now(timezone.utc)
    exported = datetime.fromisoformat(root.get("generationDateAndTime"))  # the export's time
    assert now - timedelta(hours=6) < exported <= now
    with zipfile.ZipFile(archive) as zipped:
        for name in zipped.namelist():
            if name.endswith(".fmu"):
                with zipfile.ZipFile(zipped.open(name)) as fmu:
                    description = ElementTree.fromstring(fmu.read("modelDescription.xml"))
                built = datetime.fromisoformat(description.get("generationDateAndTime"))
                assert datetime(2024, 1, 1, tzinfo=timezone.utc) < built <= now, name  # not 1970


def test_the_libcosim_system_structure_names_its_fmus_relative_to_itself(tmp_path):
    run_system(EXAMPLES / "oscillator_pd.toml", tmp_path / "run", stop_time=0.3,
               engine="libcosim").raise_for_status()
    structure = tmp_path / "run" / "libcosim" / "OspSystemStructure.xml"
    ns = {"osp": "http://opensimulationplatform.com/MSMI/OSPSystemStructure"}
    sources = [s.get("source") for s in
               ElementTree.parse(structure).getroot().iterfind("osp:Simulators/osp:Simulator", ns)]
    assert sources == ["Oscillator.fmu", "PDController.fmu"]  # before: file:///... into a cache
    moved = shutil.copytree(structure.parent, tmp_path / "elsewhere")
    from biped_cosim.cosim.libcosim_engine import load_execution
    execution = load_execution(moved / "OspSystemStructure.xml")
    assert execution.step() and execution.status().current_time == 30_000_000


def test_a_run_from_the_archive_gets_the_biped_plots_and_the_replay(ssp_gauss_seidel, capsys):
    from biped_cosim.components.controller.nmpc import Controller
    from biped_cosim.components.plant import Plant
    run = json.loads((ssp_gauss_seidel / "run.json").read_text())
    assert run["instances"]["plant"]["kind"] == "fmu"
    assert find_instances(run, Plant) == ["plant"] and find_instances(run, Controller) == [
        "controller"]
    plots = {path.name for path in (ssp_gauss_seidel / "plots").iterdir()}
    assert {"stick_diagram.png", "cop.png", "walk.gif"} <= plots  # before: time series only
    assert "timeseries_plant.png" not in plots
    assert main(["replay", str(ssp_gauss_seidel)]) == 0  # before: exit 2, no instance of Plant
    assert (ssp_gauss_seidel / "replay.html").stat().st_size > 10_000


FMPY_SIMULATE_SSP = """
import json, sys
from fmpy.ssp.simulation import simulate_ssp
from biped_cosim.fmus.slave import last_errors
try:
    simulate_ssp(sys.argv[1], stop_time=0.09, step_size=0.03)
    print(json.dumps({"ran": True}))
except Exception as error:
    print(json.dumps({"error": f"{type(error).__name__}: {error}",
                      "inside": {k: v["message"] for k, v in last_errors().items()}}))
"""


def test_fmpy_runs_past_the_string_ports_and_stops_where_the_docs_say(archive, tmp_path):
    """No String input or output connector is left for FMPy's simulate_ssp (before: "Unsupported
    type: String" at step 1, plant.fall_reason); it then stops at its first step for what
    docs/fmus.md says it lacks: it starts every connector at 0.0 and feeds the controller those
    zeros (no propagation of the plant's outputs after initialisation)."""
    root = ssd_root(archive)
    strings = [(component.get("name"), connector.get("name")) for component in
               root.iterfind("ssd:System/ssd:Elements/ssd:Component", NS)
               for connector in component.iterfind("ssd:Connectors/ssd:Connector", NS)
               if connector.get("kind") in ("input", "output")
               and connector.find("ssc:String", NS) is not None]
    assert strings == []
    done = subprocess.run([sys.executable, "-c", FMPY_SIMULATE_SSP, str(archive)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    outcome = json.loads(done.stdout.strip().splitlines()[-1])
    assert "Unsupported type" not in outcome["error"]
    assert "theta = [0.0, 0.0, 0.0, 0.0, 0.0]" in outcome["inside"]["controller"]
    assert "kinematic singularity" in outcome["inside"]["controller"]
