"""The biped-cosim command line: exit status, one readable message, every config issue printed."""

from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
import time
import types
from pathlib import Path


from biped_cosim.app.cli import main
from biped_cosim.cosim.progress import ProgressBar

EXAMPLES = Path(__file__).resolve().parents[1] / "configs" / "examples"
OSCILLATOR = str(EXAMPLES / "oscillator_pd.toml")


def run_cli(capsys, *argv):
    status = main(list(argv))
    out, err = capsys.readouterr()
    return status, out, err


def test_run_writes_results_summary_and_plots(tmp_path, capsys):
    status, out, err = run_cli(capsys, "run", OSCILLATOR, "--out", str(tmp_path), "--stop-time",
                               "0.6")
    assert status == 0, err
    assert "completed: 0.600 s simulated" in out and "plots: 2 files" in out
    assert (tmp_path / "results.csv").is_file()
    assert (tmp_path / "plots" / "timeseries_plant.png").is_file()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["steps_taken"] == 20


def test_set_overrides_parameters_and_vector_elements(tmp_path, capsys):
    status, _, err = run_cli(capsys, "run", OSCILLATOR, "--out", str(tmp_path), "--no-plots",
                             "--set", "plant.initial_state[2]=0.25", "--set", "controller.kp=12")
    assert status == 0, err
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["instances"]["plant"]["parameters_set"] == {"mass": 1.0, "stiffness": 40.0,
                                                           "damping": 0.5, "initial_state[1]": 0.0,
                                                           "initial_state[2]": 0.25}
    assert run["instances"]["controller"]["parameters"]["kp"] == 12.0
    assert run["overrides"] == ["plant.initial_state[2]=0.25", "controller.kp=12"]


def test_unknown_instance_or_parameter_in_set_is_named(tmp_path, capsys):
    status, out, err = run_cli(capsys, "run", OSCILLATOR, "--out", str(tmp_path),
                               "--set", "plnt.mass=2", "--set", "controller.kpp=3")
    assert status == 2 and out == ""
    assert 'unknown instance "plnt" (did you mean "plant"?)' in err
    assert 'instance "controller" has no parameter "kpp" (did you mean "kp"?)' in err
    assert "Traceback" not in err
    assert not (tmp_path / "results.csv").exists()  # nothing ran


def test_a_bad_config_prints_every_issue_and_no_traceback(tmp_path, capsys):
    config = tmp_path / "bad.toml"
    config.write_text('stop_time = 0.31\nstep = 0.03\n[instances.a]\ncomponent = '
                      '"biped_cosim.components.examples:Countr"\n')
    status, _, err = run_cli(capsys, "run", str(config), "--out", str(tmp_path / "out"))
    assert status == 2
    assert f"{config}: 2 errors in the system config" in err
    assert 'unknown key "step"' in err and '"Counter"' in err
    assert "warning: stop_time 0.31 s is not a whole number of 0.03 s macro steps" in err
    assert "Traceback" not in err


def test_check_validates_without_running(capsys):
    status, out, _ = run_cli(capsys, "check", str(EXAMPLES / "delay_chain.toml"))
    assert status == 0 and "valid (3 instances, 2 scalar connections, 10 steps of 0.03 s" in out


def test_a_failing_component_exits_1_with_its_instance_named(tmp_path, capsys):
    config = tmp_path / "faulty.toml"
    config.write_text('stop_time = 0.3\n[instances.faulty]\ncomponent = '
                      '"biped_cosim.components.examples:Faulty"\nparameters = { fail_at = 0.06 }\n')
    status, out, err = run_cli(capsys, "run", str(config), "--out", str(tmp_path / "again"),
                               "--no-plots", "--quiet")
    assert status == 1
    assert 'error at t = 0.060 s: instance "faulty" failed in do_step' in err and out == ""
    summary = json.loads((tmp_path / "again" / "summary.json").read_text())
    assert summary["error"]["instance"] == "faulty"


def test_ctrl_c_exits_130_and_keeps_the_results(tmp_path, capsys):
    config = tmp_path / "interrupt.toml"
    config.write_text('stop_time = 0.3\n[instances.faulty]\ncomponent = '
                      '"biped_cosim.components.examples:Faulty"\nparameters = { fail_at = 0.06, '
                      'failure = "interrupt" }\n')
    status, _, err = run_cli(capsys, "run", str(config), "--out", str(tmp_path), "--no-plots")
    assert status == 130
    assert "interrupted at t = 0.060 s" in err
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "interrupted"
    assert len((tmp_path / "results.csv").read_text().splitlines()) == 4


def test_libcosim_engine_runs_the_config(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("BIPED_COSIM_FMU_CACHE", str(tmp_path / "fmu_cache"))
    status, out, _ = run_cli(capsys, "run", OSCILLATOR, "--out", str(tmp_path / "run"), "--engine",
                             "libcosim", "--stop-time", "0.3", "--no-plots")
    assert status == 0 and "completed" in out
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["engine"] == "libcosim" and summary["algorithm"] == "jacobi"


def test_fmus_build_names_an_unknown_component(tmp_path, capsys):
    status, _, err = run_cli(capsys, "fmus", "build", "--out", str(tmp_path), "--component",
                             "Plnat")
    assert status == 2 and 'unknown component "Plnat"' in err and "Plant" in err


def test_quiet_prints_no_warnings(tmp_path, capsys):
    config = tmp_path / "warn.toml"
    config.write_text('stop_time = 0.06\nrecord = ["a.count"]\n[instances.a]\n'
                      'component = "biped_cosim.components.examples:Counter"\n')
    status, _, err = run_cli(capsys, "run", str(config), "--out", str(tmp_path / "1"), "--no-plots")
    assert status == 0 and "neither connected nor recorded" in err
    status, _, err = run_cli(capsys, "run", str(config), "--out", str(tmp_path / "2"), "--no-plots",
                             "--quiet")
    assert status == 0 and err == ""


def test_plot_redraws_from_results(tmp_path, capsys):
    assert main(["run", OSCILLATOR, "--out", str(tmp_path), "--no-plots", "--stop-time",
                 "0.3"]) == 0
    capsys.readouterr()
    status, out, _ = run_cli(capsys, "plot", str(tmp_path))
    assert status == 0 and "plots: 2 files" in out
    status, _, err = run_cli(capsys, "plot", str(tmp_path / "nothing"))
    assert status == 2 and "no results.csv to plot" in err


def test_validate_calls_validation_report_main(tmp_path, capsys, monkeypatch):
    calls = []
    fake = types.ModuleType("biped_cosim.validation.report")
    fake.main = lambda argv: calls.append(argv) or 3
    monkeypatch.setitem(sys.modules, "biped_cosim.validation.report", fake)
    status, _, _ = run_cli(capsys, "validate", "--json", str(tmp_path / "v.json"))
    assert status == 3 and calls == [["--json", str(tmp_path / "v.json")]]


def test_validate_without_the_module_exits_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "biped_cosim.validation.report", None)
    status, _, err = run_cli(capsys, "validate", "--json", str(tmp_path / "v.json"))
    assert status == 2 and "biped_cosim.validation.report" in err and "not available" in err


def test_analyze_poincare_with_a_missing_config_names_it(capsys, tmp_path):
    status, _, err = run_cli(capsys, "analyze", "poincare", "--config", str(tmp_path / "c.toml"),
                             "--walks", "3", "--json", str(tmp_path / "f.json"))
    assert status == 2 and "analyze poincare" in err and "c.toml" in err


def test_an_unexpected_error_is_one_line(tmp_path, capsys, monkeypatch):
    import biped_cosim.cosim.run as run_module

    def broken(*args, **kwargs):
        raise RuntimeError("something unforeseen")
    monkeypatch.setattr(run_module, "run_system", broken)
    status, _, err = run_cli(capsys, "run", OSCILLATOR, "--out", str(tmp_path), "--no-plots")
    assert status == 1 and err.startswith("biped-cosim: error: RuntimeError: something unforeseen")
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_sigterm_ends_a_run_like_ctrl_c(tmp_path):
    config = tmp_path / "long.toml"
    config.write_text(Path(OSCILLATOR).read_text().replace("stop_time = 3.0", "stop_time = 3000.0"))
    script = Path(sys.executable).parent / "biped-cosim"
    process = subprocess.Popen([str(script), "run", str(config), "--out", str(tmp_path / "out"),
                                "--no-plots"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    results = tmp_path / "out" / "results.csv"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and (not results.exists() or results.stat().st_size < 2000):
        time.sleep(0.02)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=30)
    assert process.returncode == 130, err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["stop_reason"] == "interrupted (SIGTERM)"
    rows = results.read_text().splitlines()
    assert summary["steps_taken"] == len(rows) - 2  # header + the t0 row


def test_the_console_script_is_installed():
    script = Path(sys.executable).parent / "biped-cosim"
    completed = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0
    for command in ("run", "plot", "validate", "fmus", "analyze", "bench"):
        assert command in completed.stdout


def test_bench_runs_from_the_console_script(tmp_path):
    script = Path(sys.executable).parent / "biped-cosim"
    report = tmp_path / "bench.json"
    completed = subprocess.run([str(script), "bench", "--quick", "--only", "master", "--json",
                                str(report)], capture_output=True, text=True, timeout=300,
                               cwd=tmp_path)
    assert completed.returncode == 0, completed.stderr
    document = json.loads(report.read_text())
    assert document["benchmarks"]["master"]["status"] == "ok"


def test_progress_bar_draws_only_on_a_terminal():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    stream = Terminal()
    bar = ProgressBar(0.0, 3.0, 100, stream=stream, interval=0.0)
    bar.update(0.0, 0)
    bar.update(1.5, 50)
    bar.close()
    text = stream.getvalue()
    assert "\r[" in text and "t = 1.500/3.000 s" in text and "steps 50/100" in text
    assert "RTF" in text and text.endswith("\n")
    quiet = io.StringIO()
    bar = ProgressBar(0.0, 3.0, 100, stream=quiet, interval=0.0)
    bar.update(1.5, 50)
    bar.close()
    assert quiet.getvalue() == ""


# -- python -m biped_cosim, --version, the exit status of a fall, the help texts ---------------
REFERENCE_WALKER = str(EXAMPLES / "reference_walker.toml")
#: a push that topples the reference walker within its first steps
TOPPLING_PUSH = ("--set", "plant.push_torque=400", "--set", "plant.push_start=0.06",
                 "--set", "plant.push_duration=0.5")


def test_python_dash_m_biped_cosim_is_the_command_line_and_prints_the_version():
    import importlib.metadata
    completed = subprocess.run([sys.executable, "-m", "biped_cosim", "--version"],
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip() == f"biped-cosim {importlib.metadata.version('biped-cosim')}"
    completed = subprocess.run([sys.executable, "-m", "biped_cosim", "check", OSCILLATOR],
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0, completed.stderr


def test_a_fall_exits_3_with_fail_on_fall_and_0_without(tmp_path, capsys):
    status, out, err = run_cli(capsys, "run", REFERENCE_WALKER, "--out", str(tmp_path / "a"),
                               "--stop-time", "1.5", "--no-plots", *TOPPLING_PUSH,
                               "--fail-on-fall")
    assert status == 3, out + err
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["fell"] is True
    status, out, err = run_cli(capsys, "run", REFERENCE_WALKER, "--out", str(tmp_path / "b"),
                               "--stop-time", "1.5", "--no-plots", *TOPPLING_PUSH)
    assert status == 0, out + err
    status, out, err = run_cli(capsys, "run", OSCILLATOR, "--out", str(tmp_path / "c"),
                               "--stop-time", "0.3", "--no-plots", "--fail-on-fall")
    assert status == 0, out + err  # no plant, no fall


def test_the_help_texts_say_what_config_run_takes_and_how_fmus_are_built(capsys):
    import pytest
    for argv in (["run", "--help"], ["fmus", "build", "--help"], ["--help"]):
        with pytest.raises(SystemExit) as done:
            main(argv)
        assert done.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "a TOML config or an .ssp archive" in text
    assert "3 the robot fell and --fail-on-fall was given" in text
    assert "PythonFMU)" not in text and "resources/requirements.txt" in text
