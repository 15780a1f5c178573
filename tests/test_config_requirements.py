"""The checking refuses, before anything runs, what would fail at t = 0, and says where every
value came from (issue 11, items 8-11)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from biped_cosim.app.cli import main
from biped_cosim.cosim import ConfigError, load_system

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "configs" / "biped_base.toml"
STAIRS = ROOT / "configs" / "paper_stairs.toml"
OSCILLATOR = ROOT / "configs" / "examples" / "oscillator_pd.toml"


def errors_of(source, overrides=(), stop_time=None) -> list:
    with pytest.raises(ConfigError) as caught:
        load_system(source, overrides, stop_time)
    return caught.value.errors


def child(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "child.toml"
    path.write_text(f'extends = "{BASE}"\n{text}')
    return path


# -- item 8: what components require of the master ------------------------------------------
def test_a_macro_step_the_identifier_cannot_take_is_refused_before_the_run(tmp_path):
    issue, controller = errors_of(child(tmp_path, "macro_step = 0.025\nstop_time = 0.3\n"))
    assert issue.where == "macro_step" and issue.instance == "identifier"
    assert "steps only by its step_s = 0.03 s" in issue.message
    assert "--set identifier.step_s=0.025" in issue.message
    # the controller's sampling time is its macro step too (tests/test_controller_parameter_checks)
    assert controller.where == "macro_step" and controller.port == "dt"
    load_system(child(tmp_path, "macro_step = 0.025\nstop_time = 0.3\n"),
                ["identifier.step_s=0.025", "controller.dt=0.025"])


def test_no_connections_is_refused_naming_the_inputs_the_controller_needs(tmp_path):
    issues = errors_of(child(tmp_path, "connections = []\n"))
    messages = [i.message for i in issues]
    assert any('input "controller.theta[1]" must be connected' in m for m in messages)
    assert any('input "controller.theta_dot[1]" must be connected' in m for m in messages)


def test_an_unconnected_lift_off_request_is_a_warning(tmp_path):
    link = '    "controller.lift_off_request -> plant.lift_off_request",\n'
    text = BASE.read_text().replace(link, "")
    path = tmp_path / "no_lift_off.toml"
    path.write_text(text)
    system = load_system(path)
    (warning,) = [w for w in system.warnings if w.port == "lift_off_request"]
    assert warning.instance == "plant" and "not connected" in warning.message
    assert not [w for w in load_system(BASE).warnings if w.port == "lift_off_request"]


# -- item 9: suggestions for --set and where a refused value came from -------------------------
def test_a_misspelt_set_parameter_gets_a_suggestion(tmp_path):
    (issue,) = errors_of(STAIRS, ["plant.frictoin=0.5"])
    assert 'has no parameter "frictoin" (did you mean "friction_coefficient"?)' in issue.message


def test_a_value_refused_by_the_component_is_attributed_to_where_it_came_from(tmp_path):
    (issue,) = errors_of(STAIRS, ["plant.stairs=0.15:abc"])
    assert issue.where == "--set plant.stairs=0.15:abc"  # before: [instances.plant.parameters]
    assert "stairs from --set plant.stairs=0.15:abc" in issue.message
    config = tmp_path / "bad_stairs.toml"
    config.write_text(f'extends = "{BASE}"\n[instances.plant.parameters]\nstairs = "0.1:x"\n')
    (issue,) = errors_of(config)
    assert issue.where == "instances.plant.parameters"


# -- item 10: any stop time ----------------------------------------------------------------
def test_any_stop_time_runs_to_the_next_communication_point(tmp_path, capsys):
    assert main(["run", str(OSCILLATOR), "--out", str(tmp_path), "--stop-time", "0.1",
                 "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert "stop_time 0.1 s is not a whole number of 0.03 s macro steps" in err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["sim_time_s"] == 0.12 and summary["requested_stop_time_s"] == 0.1
    assert "first communication point after it, 0.12 s" in summary["stop_time_note"]
    assert (tmp_path / "results.csv").read_text().splitlines()[-1].startswith("0.12,")


# -- item 11: bad values of the command line and the config ----------------------------------
def test_an_empty_out_is_a_usage_error(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(OSCILLATOR), "--out", "", "--no-plots"]) == 2
    assert '--out needs a directory, got ""' in capsys.readouterr().err
    assert not (tmp_path / "results.csv").exists()


@pytest.mark.parametrize("case", ["a file", "under a file"])
def test_an_unusable_out_path_is_a_usage_error_naming_it(tmp_path, capsys, case):
    blocker = tmp_path / "file"
    blocker.write_text("")
    out = blocker if case == "a file" else blocker / "sub"
    assert main(["run", str(OSCILLATOR), "--out", str(out), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert str(out) in err and "Errno" not in err and "Traceback" not in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_a_read_only_out_is_a_usage_error(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    assert main(["run", str(OSCILLATOR), "--out", str(locked / "run"), "--no-plots"]) == 2
    assert "is not writable" in capsys.readouterr().err


def test_jobs_and_walks_below_one_are_usage_errors(tmp_path, capsys):
    for option in (["--jobs", "0"], ["--walks", "0"]):
        argv = ["analyze", "poincare", "--config", str(STAIRS), "--walks", "2", "--json",
                str(tmp_path / "p.json"), *option]
        assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--jobs needs at least 1" in err and "--walks needs at least 1" in err


def test_validate_to_an_unwritable_path_fails_before_validating(tmp_path, capsys, monkeypatch):
    import biped_cosim.validation.report as report
    monkeypatch.setattr(report, "main", lambda argv: pytest.fail("validation ran"))
    assert main(["validate", "--json", str(tmp_path / "missing" / "report.json")]) == 2
    assert f"{tmp_path / 'missing'} does not exist" in capsys.readouterr().err


def test_a_stop_time_that_would_fill_the_disk_is_warned_about_or_refused(tmp_path):
    system = load_system(OSCILLATOR, stop_time=3e7)
    (warning,) = [w for w in system.warnings if "results.csv would be about" in w.message]
    assert "stop_time = 3e+07 s: 1e+09 rows of 6 columns" in warning.message
    assert "120 GB" in warning.message
    (issue,) = errors_of(OSCILLATOR, stop_time=3e8)  # before: a warning only
    assert issue.where == "stop_time"
    assert ("stop_time = 3e+08 s: 1e+10 rows of 6 columns, results.csv would be about 1.2 TB, "
            "more than the 1 TB a run may write") in issue.message
    (issue,) = errors_of(BASE, stop_time=1e9)
    assert "more than the 1 TB a run may write" in issue.message
    (issue,) = errors_of(OSCILLATOR, stop_time=3e10)  # past 64-bit nanoseconds: refused
    assert "stop_time = 3e+10 s is beyond the longest time" in issue.message
    assert not [w for w in load_system(OSCILLATOR).warnings if "would be about" in w.message]


def test_an_absurd_stop_time_is_refused_in_a_short_message():
    (issue,) = errors_of(OSCILLATOR, stop_time=1e300)
    assert "stop_time = 1e+300 s is beyond the longest time" in issue.message
    assert len(issue.message) < 200  # before: a 300-digit number


def test_a_long_extends_chain_is_followed_without_recursion(tmp_path):
    (tmp_path / "c0.toml").write_text(OSCILLATOR.read_text())
    for n in range(1, 60):
        (tmp_path / f"c{n}.toml").write_text(f'extends = "c{n - 1}.toml"\nname = "c{n}"\n')
    assert load_system(tmp_path / "c59.toml").config.name == "c59"
    for n in range(60, 1200):
        (tmp_path / f"c{n}.toml").write_text(f'extends = "c{n - 1}.toml"\n')
    (issue,) = errors_of(tmp_path / "c1199.toml")  # before: RecursionError
    assert "the extends chain is deeper than 64 files" in issue.message


def test_extends_to_a_missing_file_names_the_file_that_extends_it(tmp_path):
    config = tmp_path / "child.toml"
    config.write_text('extends = "nowhere.toml"\n')
    (issue,) = errors_of(config)
    assert issue.file == str(config.resolve()) and "nowhere.toml" in issue.message


def test_a_random_stairs_count_that_would_fill_the_memory_is_refused_at_check():
    """Before: accepted, then plant.initialize grew towards an out-of-memory kill."""
    (issue,) = errors_of(BASE, ["plant.random_stairs_seed=1",
                                "plant.random_stairs_up=1000000000"], stop_time=0.3)
    assert issue.instance == "plant" and "random_stairs_up" in issue.message
    assert "1000" in issue.message
    load_system(BASE, ["plant.random_stairs_seed=1", "plant.random_stairs_up=1000"],
                stop_time=0.3)
