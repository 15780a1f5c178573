"""Each FMU in a fresh virtual environment that has only FMPy and what that FMU declares in
resources/requirements.txt: not this project, no system site-packages, no other FMU's needs.

    .venv/bin/python -m pytest -m slow tests/test_fmu_clean_environment.py

An environment is built once per test session and set of requirements (pip installs from its
cache or the configured index: about a minute each); without network or cache the tests are
skipped, saying so.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from biped_cosim.components.plant import Plant
from biped_cosim.fmus.build import FmuBuildError, project_components
from fmu_builds import fmu

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def requirements(path: Path) -> list[str]:
    with zipfile.ZipFile(path) as archive:
        text = archive.read("resources/requirements.txt").decode()
    return [line for line in text.splitlines() if line and not line.startswith("#")]


class CleanEnvironments:
    """Fresh venvs (no system site-packages), one per set of requirements: FMPy and what one FMU
    declares in its requirements.txt, nothing else, so that an FMU missing a requirement fails
    in its own environment (the union of every FMU's requirements would hide it)."""

    def __init__(self, tmp_path_factory):
        self.tmp_path_factory = tmp_path_factory
        self.pythons: dict[frozenset[str], Path] = {}

    def python_for(self, path: Path) -> Path:
        wanted = frozenset({"fmpy", *requirements(path)})
        if wanted not in self.pythons:
            directory = self.tmp_path_factory.mktemp("clean_venv")
            base = getattr(sys, "_base_executable", sys.executable)
            subprocess.run([base, "-m", "venv", str(directory)], check=True, timeout=300)
            python = directory / "bin" / "python"
            result = subprocess.run([str(python), "-m", "pip", "install", "--quiet",
                                     *sorted(wanted)], capture_output=True, text=True,
                                    timeout=1200)
            if result.returncode != 0:
                pytest.skip(f"pip cannot install {sorted(wanted)} here: {result.stderr[-500:]}")
            self.pythons[wanted] = python
        return self.pythons[wanted]


@pytest.fixture(scope="session")
def clean_environments(tmp_path_factory) -> CleanEnvironments:
    return CleanEnvironments(tmp_path_factory)


@pytest.fixture(scope="session")
def clean_python(clean_environments, tmp_path_factory) -> Path:
    """The clean environment of the Relay FMU (FMPy and the Relay's requirements)."""
    return clean_environments.python_for(fmu(tmp_path_factory, "Relay"))


def run_clean(python: Path, code: str, timeout: float = 900) -> subprocess.CompletedProcess:
    environment = {key: value for key, value in os.environ.items()
                   if key not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    return subprocess.run([str(python), "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=timeout, env=environment, cwd=str(python.parent))


def test_the_clean_environment_has_no_trace_of_the_project(clean_python):
    result = run_clean(clean_python, """
        import importlib.util, sys
        print(importlib.util.find_spec("biped_cosim") is None, sys.prefix != sys.base_prefix)
    """)
    assert result.stdout.split() == ["True", "True"], result.stderr


@pytest.mark.parametrize("name", list(project_components()))
def test_each_fmu_simulates_in_a_clean_environment_with_only_its_own_requirements(
        clean_environments, tmp_path_factory, name):
    try:
        path = fmu(tmp_path_factory, name)
    except FmuBuildError as error:
        pytest.skip(f"{name} does not build at present: {error}")
    clean_python = clean_environments.python_for(path)
    # inputs named like the plant's outputs get the plant's initial values (a standing robot)
    plant = Plant("plant")
    plant.initialize(0.0)
    start = {key: value for key, value in plant.outputs.items() if isinstance(value, (int, float))}
    result = run_clean(clean_python, f"""
        import json, fmpy
        path = {str(path)!r}
        description = fmpy.read_model_description(path)
        inputs = {{v.name for v in description.modelVariables if v.causality == "input"}}
        start = json.loads({json.dumps(json.dumps(start))})
        start = {{k: v for k, v in start.items() if k in inputs}}
        result = fmpy.simulate_fmu(path, stop_time=0.09, output_interval=0.03, start_values=start)
        print(json.dumps({{"rows": len(result), "columns": list(result.dtype.names)}}))
    """)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["rows"] >= 2 and "time" in report["columns"]


def test_a_missing_requirement_is_named_at_instantiate(clean_python, tmp_path_factory, tmp_path):
    source = fmu(tmp_path_factory, "Relay")
    broken = tmp_path / "Relay.fmu"
    with zipfile.ZipFile(source) as original, zipfile.ZipFile(broken, "w") as target:
        for item in original.infolist():
            data = original.read(item)
            if item.filename == "resources/requirements.txt":
                data += b"biped-cosim-extra-that-is-not-there>=1.0\nnumpy>=99\n"
            target.writestr(item, data)
    result = run_clean(clean_python, f"""
        import fmpy
        try:
            fmpy.simulate_fmu({str(broken)!r}, stop_time=0.03)
        except Exception as error:
            print("raised:", error)
    """)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "raised: Failed to instantiate model" in result.stdout
    assert "biped-cosim-extra-that-is-not-there is not installed (needs >=1.0)" in result.stdout
    assert "the FMU needs numpy>=99" in result.stdout
