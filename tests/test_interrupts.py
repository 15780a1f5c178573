"""SIGINT, SIGTERM and SIGHUP at random moments of many short runs, inside and outside NMPC
solves: every run ends "interrupted" with exit 130, no torn row, a summary that counts exactly
the rows written, and run.json saying so (issue 11, "Done when")."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from biped_cosim.cosim.config import read_config_file

ROOT = Path(__file__).resolve().parents[1]
CLI = Path(sys.executable).parent / "biped-cosim"
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
SEED = int(os.environ.get("INTERRUPT_SEED", "11"))


def oscillator_config(directory: Path) -> Path:
    text = (ROOT / "configs" / "examples" / "oscillator_pd.toml").read_text()
    path = directory / "oscillator.toml"
    path.write_text(text.replace("stop_time = 3.0", "stop_time = 3000.0"))
    return path


def nmpc_config(directory: Path) -> Path:
    """The closed loop on flat ground without the identifier (its off-line training only delays
    the start; the controller runs the exact model), for 20 s: signals land inside solves. On
    flat ground the robot walks the whole time (on the paper's stairs it fell at 1.83 s, and a
    signal could arrive as the finished process shut down, with Python's handlers already reset:
    return code -2)."""
    config = read_config_file(ROOT / "configs" / "flat_ground.toml")
    config["instances"].pop("identifier")
    config["order"] = [n for n in config["order"] if n != "identifier"]
    config["connections"] = [c for c in config["connections"] if "identifier." not in c]
    config["record"] = [r for r in config["record"] if not r.startswith("identifier.")]
    config["stop_time"] = 20.01
    path = directory / "nmpc.json"
    path.write_text(json.dumps(config))
    return path


def toml_from_json(path: Path) -> Path:
    """The NMPC config as TOML (a config file is TOML): tables written by hand, flat enough."""
    config = json.loads(path.read_text())
    lines = []
    for key, value in config.items():
        if key not in ("instances", "stop_when"):
            lines.append(f"{key} = {json.dumps(value)}")
    for name, instance in config["instances"].items():
        lines.append(f"[instances.{name}]")
        lines.append(f"component = {json.dumps(instance['component'])}")
        if instance.get("parameters"):
            lines.append(f"[instances.{name}.parameters]")
            lines += [f"{k} = {json.dumps(v)}" for k, v in instance["parameters"].items()]
    for condition in config.get("stop_when", []):
        lines.append("[[stop_when]]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in condition.items()]
    target = path.with_suffix(".toml")
    target.write_text("\n".join(lines) + "\n")
    return target


def start(config: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen([str(CLI), "run", str(config), "--out", str(out), "--no-plots",
                             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_started(out: Path, process: subprocess.Popen, rows: int, timeout: float = 120.0) -> None:
    """Until the run has claimed its directory (run.json written: its handlers are installed)
    and written `rows` rows."""
    deadline = time.monotonic() + timeout
    results = out / "results.csv"
    while time.monotonic() < deadline and process.poll() is None:
        if (out / "run.json").exists() and (
                rows == 0 or (results.exists() and results.read_bytes().count(b"\n") > rows)):
            return
        time.sleep(0.01)
    raise AssertionError(f"{out}: the run did not start ({process.poll()})")


def run_state(out: Path) -> dict:
    """What a run left on disk (for the message of a failed check): its files, run.json's status
    and the number of rows."""
    state = {"files": sorted(p.name for p in out.iterdir()) if out.exists() else []}
    if (out / "run.json").exists():
        state["run.json status"] = json.loads((out / "run.json").read_text()).get("status")
    if (out / "results.csv").exists():
        state["rows"] = (out / "results.csv").read_bytes().count(b"\n")
    return state


def check_interrupted(out: Path, process: subprocess.Popen, what: str) -> dict:
    stdout, err = process.communicate(timeout=120)
    assert process.returncode == 130, (what, process.returncode, err, stdout[-500:],
                                       run_state(out))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted", (what, summary["status"], summary.get("error"))
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted", what
    text = (out / "results.csv").read_text()
    assert text.endswith("\n"), f"{what}: a torn last row"
    rows = text.splitlines()
    assert len({len(r.split(",")) for r in rows}) == 1, f"{what}: rows of different widths"
    if len(rows) > 1:
        assert summary["sim_time_s"] == float(rows[-1].split(",")[0]), what
        assert summary["steps_taken"] == len(rows) - 2, what
    else:
        assert summary["steps_taken"] == 0, what
    return summary


def interrupt_runs(tmp_path: Path, kinds: list[str], rng: random.Random, parallel: int = 3) -> list:
    configs = {"oscillator": oscillator_config(tmp_path),
               "nmpc": toml_from_json(nmpc_config(tmp_path))}
    # oscillator: from the start (components starting, then steps); nmpc: once it steps, so
    # that most signals land inside a solve
    delays = {"oscillator": 0.5, "nmpc": 0.6}
    rows = {"oscillator": 0, "nmpc": 2}
    summaries = []
    for first in range(0, len(kinds), parallel):
        batch = []
        for index, kind in enumerate(kinds[first:first + parallel], start=first):
            out = tmp_path / f"run{index}_{kind}"
            process = start(configs[kind], out)
            batch.append((out, process, kind, rng.choice(SIGNALS), rng.uniform(0, delays[kind])))
        for out, process, kind, number, delay in batch:
            wait_started(out, process, rows[kind])
            time.sleep(delay)
            process.send_signal(number)
            what = f"run {out.name}: {signal.Signals(number).name} {delay:.2f} s after its start"
            summaries.append((kind, check_interrupted(out, process, what)))
    return summaries


def test_signals_at_random_moments_of_thirty_runs_always_end_interrupted(tmp_path):
    rng = random.Random(SEED)
    kinds = ["oscillator"] * 27
    rng.shuffle(kinds)
    summaries = interrupt_runs(tmp_path, ["nmpc"] * 3 + kinds, rng)
    # the NMPC runs were signalled once they stepped (a row after t0 was on disk): in a step
    assert all(s["steps_taken"] >= 1 for kind, s in summaries if kind == "nmpc")


@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_a_signal_inside_a_real_nmpc_solve_ends_the_run_interrupted(tmp_path, monkeypatch,
                                                                     signal_name):
    """Deterministic: the signal is sent 1 ms into the controller's 4th solve (CasADi's C code
    runs then; before, this ended as "error" in the controller, or was swallowed)."""
    import threading
    from biped_cosim.components.controller import solver
    from biped_cosim.cosim import RunInterrupted, run_system
    original, calls = solver.nlp_arguments, []

    def arguments_then_signal(*args, **kwargs):
        calls.append(1)
        if len(calls) == 4:
            threading.Timer(0.001, os.kill, (os.getpid(), getattr(signal, signal_name))).start()
        return original(*args, **kwargs)

    monkeypatch.setattr(solver, "nlp_arguments", arguments_then_signal)
    config = json.loads(nmpc_config(tmp_path).read_text())
    with pytest.raises(RunInterrupted) as caught:
        run_system(config, tmp_path / "out", stop_time=0.6)
    result = caught.value.result
    assert result.status == "interrupted" and result.error is None
    assert result.summary["interrupted_in"] == "controller.do_step"
    assert len(calls) == 4  # no solve after the signal
    out = tmp_path / "out"
    rows = (out / "results.csv").read_text().splitlines()
    assert result.sim_time_s == float(rows[-1].split(",")[0])
    assert result.steps_taken == len(rows) - 2


@pytest.mark.slow
def test_signals_at_random_moments_of_thirty_nmpc_runs(tmp_path):
    rng = random.Random(SEED + 1)
    summaries = interrupt_runs(tmp_path, ["nmpc"] * 30, rng)
    places = [s.get("interrupted_in") for _, s in summaries]
    assert places.count("controller.do_step") >= 5, places
