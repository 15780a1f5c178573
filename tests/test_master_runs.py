"""What a run leaves on disk, however it ends: results.csv streamed, summary.json always."""

from __future__ import annotations

import json
from pathlib import Path
import zipfile

import pytest

from biped_cosim.interface.component import Component
from biped_cosim.cosim import RunInterrupted, run_system
from biped_cosim.cosim.results import read_results
from biped_cosim.cosim.run import EngineNotAvailableError, SimulationError

EXAMPLES = Path(__file__).resolve().parents[1] / "configs" / "examples"
OSCILLATOR = str(EXAMPLES / "oscillator_pd.toml")


def faulty_system(failure: str, fail_at: float = 0.09) -> dict:
    return {
        "stop_time": 0.3, "macro_step": 0.03,
        "connections": ["counter.value -> faulty.u", "faulty.y -> relay.u"],
        "instances": {
            "counter": {"component": "biped_cosim.components.examples:Counter"},
            "faulty": {"component": "biped_cosim.components.examples:Faulty",
                       "parameters": {"failure": failure, "fail_at": fail_at}},
            "relay": {"component": "biped_cosim.components.examples:Relay"},
        },
    }


@pytest.fixture
def terminated(monkeypatch):
    """Names of the components whose terminate() was called."""
    names = []
    original = Component.terminate

    def terminate(self):
        names.append(self.name)
        original(self)

    monkeypatch.setattr(Component, "terminate", terminate)
    return names


def read_summary(out):
    return json.loads((out / "summary.json").read_text())


def test_a_completed_run(tmp_path, terminated):
    result = run_system(OSCILLATOR, tmp_path / "run")
    assert result.status == "completed" and result.stop_reason is None
    summary = read_summary(tmp_path / "run")
    assert summary["status"] == "completed" and summary["steps_taken"] == 100
    assert summary["sim_time_s"] == 3.0 and summary["wall_time_s"] > 0
    assert summary["error"] is None
    # component summaries: merged at the top level and kept per instance
    assert summary["max_abs_force_n"] == summary["components"]["controller"]["max_abs_force_n"]
    assert set(summary["components"]) == {"plant", "controller"}
    assert sorted(terminated) == ["controller", "plant"]
    header = result.results_csv.read_text().splitlines()[0]
    assert header == ("time,plant.position,plant.velocity,plant.energy,plant.limit_exceeded,"
                      "controller.force")
    run = json.loads(result.run_json.read_text())
    assert run["instances"]["controller"]["parameters"]["kp"] == 60.0
    assert run["instances"]["plant"]["parameters"]["position_limit"] == 10.0  # a default
    assert run["columns"][0] == {"name": "plant.position", "unit": "m", "type": "Real",
                                 "causality": "output", "description": "position of the mass"}


def test_a_component_error_is_recorded_with_its_instance(tmp_path, terminated):
    result = run_system(faulty_system("error"), tmp_path)
    assert result.status == "error"
    summary = read_summary(tmp_path)
    assert summary["status"] == "error"
    assert summary["error"]["instance"] == "faulty" and summary["error"]["phase"] == "do_step"
    assert summary["error"]["type"] == "RuntimeError"
    assert "deliberate failure at t = 0.09 s" in summary["error"]["message"]
    assert summary["sim_time_s"] == 0.09 and summary["steps_taken"] == 3
    table = read_results(tmp_path / "results.csv")
    assert table["time"] == [0.0, 0.03, 0.06, 0.09]  # every step computed before the failure
    assert sorted(terminated) == ["counter", "faulty", "relay"]
    with pytest.raises(SimulationError, match="faulty"):
        result.raise_for_status()


def test_a_step_error_and_a_refused_nan_output_name_the_producer(tmp_path):
    result = run_system(faulty_system("step_error"), tmp_path / "a")
    assert result.error["type"] == "ComponentStepError" and result.error["instance"] == "faulty"
    result = run_system(faulty_system("nan"), tmp_path / "b")
    assert result.status == "error"
    assert result.error["instance"] == "faulty" and result.error["phase"] == "output"
    assert "its output y = nan (driving relay.u) was refused" in result.error["message"]


def test_ctrl_c_inside_a_component_leaves_everything_on_disk(tmp_path, terminated):
    with pytest.raises(RunInterrupted) as caught:
        run_system(faulty_system("interrupt", fail_at=0.12), tmp_path)
    assert isinstance(caught.value, KeyboardInterrupt)
    result = caught.value.result
    assert result.status == "interrupted" and result.steps_taken == 4
    summary = read_summary(tmp_path)
    assert summary["status"] == "interrupted"
    assert summary["interrupted_in"] == "faulty.do_step"
    assert summary["sim_time_s"] == 0.12
    assert read_results(tmp_path / "results.csv")["time"] == [0.0, 0.03, 0.06, 0.09, 0.12]
    assert sorted(terminated) == ["counter", "faulty", "relay"]


def test_a_stop_condition_ends_the_run_and_keeps_the_last_row(tmp_path):
    config = OSCILLATOR
    result = run_system(config, tmp_path, overrides=["plant.position_limit=0.2"])
    assert result.status == "stopped" and result.stop_reason == "the mass left its track"
    table = read_results(result.results_csv)
    assert table["plant.limit_exceeded"][-1] == 1.0
    assert set(table["plant.limit_exceeded"][:-1]) == {0.0}
    assert abs(table["plant.position"][-1]) > 0.2 >= abs(table["plant.position"][-2])
    summary = read_summary(tmp_path)
    assert summary["status"] == "stopped" and summary["stop_reason"] == "the mass left its track"
    assert summary["steps_taken"] == len(table["time"]) - 1


def test_a_stop_condition_true_at_the_start_takes_no_step(tmp_path):
    config = {"stop_time": 0.3,
              "instances": {"counter": {"component": "biped_cosim.components.examples:Counter",
                                                          "parameters": {"start": 7}}},
              "stop_when": [{"port": "counter.count", "above": 5}]}
    result = run_system(config, tmp_path)
    assert (result.status, result.steps_taken) == ("stopped", 0)
    assert result.stop_reason == "counter.count went above 5"
    assert read_results(result.results_csv)["time"] == [0.0]


def test_results_are_flushed_at_every_step(tmp_path):
    lines_seen = []

    class Watcher:
        def observe(self, master):
            lines_seen.append(len((tmp_path / "results.csv").read_text().splitlines()))

    run_system(faulty_system("none"), tmp_path, observers=[Watcher()])
    assert lines_seen == list(range(2, 13))  # header + one row per communication point


def test_an_fmu_that_cannot_be_loaded_is_a_clear_error_at_instantiation(tmp_path):
    description = """<fmiModelDescription fmiVersion="2.0"><ModelVariables>
      <ScalarVariable name="y" causality="output"><Real start="0"/></ScalarVariable>
    </ModelVariables></fmiModelDescription>"""
    with zipfile.ZipFile(tmp_path / "model.fmu", "w") as archive:
        archive.writestr("modelDescription.xml", description)
    config = {"stop_time": 0.3, "instances": {"model": {"component": str(tmp_path / "model.fmu")}}}
    result = run_system(config, tmp_path / "out")
    assert result.status == "error" and result.error["instance"] == "model"
    assert result.error["phase"] == "instantiate"
    assert "cannot read" in result.error["message"] and "model.fmu" in result.error["message"]
    assert read_summary(tmp_path / "out")["status"] == "error"


def test_an_unknown_engine_is_refused(tmp_path):
    with pytest.raises(EngineNotAvailableError, match='unknown engine "fast"'):
        run_system(OSCILLATOR, tmp_path, engine="fast")


def test_plots_that_is_neither_callable_nor_none_is_refused_before_anything_runs(tmp_path):
    # before: the run went ahead and summary.json carried "plots": {"error": "TypeError: ..."}
    with pytest.raises(TypeError, match="plots must be a callable.*got False"):
        run_system(OSCILLATOR, tmp_path / "out", plots=False)
    assert not (tmp_path / "out" / "summary.json").exists()


def test_failing_summary_and_terminate_are_recorded_and_the_others_still_terminated(
        tmp_path, monkeypatch, terminated):
    from biped_cosim.components import examples

    def broken_summary(self):
        raise ValueError("no summary today")

    def broken_terminate(self):
        raise OSError("cannot release")

    monkeypatch.setattr(examples.Counter, "summary", broken_summary)
    monkeypatch.setattr(examples.Faulty, "_terminate", broken_terminate)
    result = run_system(faulty_system("none"), tmp_path)
    assert result.status == "completed"
    summary = read_summary(tmp_path)
    assert summary["summary_errors"] == {"counter": "ValueError: no summary today"}
    assert summary["terminate_errors"] == {"faulty": "OSError: cannot release"}
    assert sorted(terminated) == ["counter", "faulty", "relay"]


def test_component_summaries_never_override_the_master_keys(tmp_path, monkeypatch):
    from biped_cosim.components import examples
    monkeypatch.setattr(examples.Counter, "summary",
                        lambda self: {"status": "great", "fell": False, "steps": 3})
    monkeypatch.setattr(examples.Relay, "summary", lambda self: {"steps": 99}, raising=False)
    summary = run_system(faulty_system("none"), tmp_path).summary
    assert summary["status"] == "completed"
    assert summary["fell"] is False and summary["steps"] == 3  # counter comes first in the order
    assert summary["components"]["counter"]["status"] == "great"
    assert len(summary["summary_conflicts"]) == 2


def test_stop_time_and_overrides_from_code(tmp_path):
    result = run_system(OSCILLATOR, tmp_path,
                        overrides={"controller.kp": 10.0}, stop_time=0.6)
    assert result.steps_taken == 20
    run = json.loads(result.run_json.read_text())
    assert run["instances"]["controller"]["parameters_set"]["kp"] == 10.0
    assert run["stop_time_s"] == "0.6"
