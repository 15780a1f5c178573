"""Signals outside the run loop (issue 31, item 11): before the run (while the command line
starts, while matplotlib imports), after its record is final (the process's last moments, a
second signal), inherited ignores (`nohup`), and the first NMPC compile (gcc's children)."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OSCILLATOR = ROOT / "configs" / "examples" / "oscillator_pd.toml"
CLI = Path(sys.executable).parent / "biped-cosim"

# the command line as the program (main() with sys.argv), with a signal sent to itself when a
# module is first imported: a deterministic "signal at that moment"
SIGNAL_AT_IMPORT = textwrap.dedent("""
    import importlib.abc, os, signal, sys, time
    MODULE, SIGNAL, AS_IMPORT_ERROR = sys.argv[1], getattr(signal, sys.argv[2]), sys.argv[3] == "1"

    class SignalAtImport(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name != MODULE:
                return None
            sys.meta_path.remove(self)
            try:
                os.kill(os.getpid(), SIGNAL)
                time.sleep(0.2)  # the handler runs here, inside the import
            except KeyboardInterrupt as interrupt:
                if AS_IMPORT_ERROR:  # a library that made an ImportError of it
                    raise ImportError(f"cannot import {name} (initialisation failed)") from None
                raise
            return None

    sys.meta_path.insert(0, SignalAtImport())
    del sys.argv[1:4]
    from biped_cosim.app.cli import main
    sys.exit(main())
""")

# the program, with signals sent to itself after main() returned (from an atexit function:
# the interpreter is shutting down, the record is final)
SIGNALS_AT_EXIT = textwrap.dedent("""
    import atexit, os, signal, sys, time

    def late_signals():
        for name in ("SIGTERM", "SIGINT", "SIGHUP"):
            os.kill(os.getpid(), getattr(signal, name))
            time.sleep(0.05)

    atexit.register(late_signals)
    from biped_cosim.app.cli import main
    sys.exit(main())
""")


def long_oscillator(directory: Path, stop_time: float) -> Path:
    path = directory / "long.toml"
    path.write_text(OSCILLATOR.read_text().replace("stop_time = 3.0", f"stop_time = {stop_time}"))
    return path


def statuses(out: Path) -> tuple[str, str]:
    """(run.json's status, summary.json's status)."""
    return (json.loads((out / "run.json").read_text())["status"],
            json.loads((out / "summary.json").read_text())["status"])


@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_a_signal_while_the_command_line_builds_its_parser_is_one_line_and_130(tmp_path,
                                                                                signal_name):
    done = subprocess.run([sys.executable, "-c", SIGNAL_AT_IMPORT, "biped_cosim.app.campaign",
                           signal_name, "0", "run", str(OSCILLATOR), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    # before: a KeyboardInterrupt traceback (SIGINT), killed by the signal (SIGTERM, -15)
    assert done.returncode == 130, (done.returncode, done.stderr)
    assert "Traceback" not in done.stderr
    label = "Ctrl-C" if signal_name == "SIGINT" else signal_name
    assert done.stderr.strip() == f"biped-cosim: interrupted ({label})"
    assert not (tmp_path / "o").exists()  # no run had started


def test_a_signal_that_an_import_turned_into_an_import_error_is_an_interrupt(tmp_path):
    # matplotlib is imported when the run has ended and its plots start (issue 30: not before
    # the first step): the run is then interrupted while drawing its plots
    done = subprocess.run([sys.executable, "-c", SIGNAL_AT_IMPORT, "matplotlib.figure", "SIGINT",
                           "1", "run", str(OSCILLATOR), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    # before: "biped-cosim: error: ImportError: ..." and exit 1
    assert done.returncode == 130, (done.returncode, done.stderr)
    assert "ImportError" not in done.stderr
    assert done.stderr.strip().startswith("interrupted at t = 3.000 s"), done.stderr
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert "while drawing the plots" in summary["stop_reason"]
    assert summary["plots"] == {"files": [], "interrupted": True}
    assert statuses(tmp_path / "o") == ("interrupted", "interrupted")


def test_signals_after_the_run_is_recorded_change_neither_the_status_nor_the_exit(tmp_path):
    out = tmp_path / "o"
    done = subprocess.run([sys.executable, "-c", SIGNALS_AT_EXIT, "run", str(OSCILLATOR),
                           "--out", str(out), "--no-plots", "--quiet"],
                          capture_output=True, text=True, timeout=120)
    # before: killed by the late SIGTERM (-15) with the files saying "completed"
    assert done.returncode == 0, (done.returncode, done.stderr)
    assert statuses(out) == ("completed", "completed")


def test_a_second_signal_after_an_interrupted_run_is_recorded_does_not_kill_it(tmp_path):
    out = tmp_path / "o"
    process = subprocess.Popen([sys.executable, "-c", SIGNALS_AT_EXIT, "run",
                                str(long_oscillator(tmp_path, 3000.0)), "--out", str(out),
                                "--no-plots", "--quiet"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out / "results.csv").exists() or (out / "results.csv").stat().st_size < 2000:
        assert time.monotonic() < deadline and process.poll() is None
        time.sleep(0.02)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=60)
    # before: the second SIGTERM (at exit) killed it: -15
    assert process.returncode == 130, (process.returncode, err)
    assert statuses(out) == ("interrupted", "interrupted")


@pytest.mark.parametrize("ignored", ["HUP", "INT"])
def test_a_signal_the_run_inherited_as_ignored_stays_ignored(tmp_path, ignored):
    """`nohup` ignores SIGHUP; a shell script's background job (`&`) ignores SIGINT."""
    out = tmp_path / "o"
    command = (f'trap "" {ignored}; exec "{CLI}" run "{long_oscillator(tmp_path, 60.0)}" '
               f'--out "{out}" --no-plots --quiet')
    process = subprocess.Popen(["sh", "-c", command], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out / "results.csv").exists() or (out / "results.csv").stat().st_size < 2000:
        assert time.monotonic() < deadline and process.poll() is None
        time.sleep(0.02)
    process.send_signal(getattr(signal, f"SIG{ignored}"))
    _, err = process.communicate(timeout=120)
    # before: the guard replaced the ignore, and the run ended "interrupted" (exit 130)
    assert process.returncode == 0, (process.returncode, err)
    assert statuses(out) == ("completed", "completed")


# -- the first NMPC compile ------------------------------------------------------------------
COMPILE = textwrap.dedent("""
    import casadi as ca, sys
    from biped_cosim.components.controller import codegen
    from biped_cosim.cosim.interrupts import InterruptGuard
    InterruptGuard().install()  # as a run does: SIGTERM and SIGHUP interrupt as SIGINT does
    x = ca.SX.sym("x")
    try:
        codegen.compiled(ca.Function("signal_probe", [x], [x * x]))
    except KeyboardInterrupt:
        print("interrupted")
        sys.exit(130)
""")


def fake_compiler(directory: Path) -> Path:
    """A "gcc" that, as gcc does with cc1, runs its work in a child and waits for it; it
    writes the child's pid to $GRANDCHILD_PID."""
    path = directory / "slow_cc"
    path.write_text('#!/bin/sh\nsleep 60 &\necho $! > "$GRANDCHILD_PID"\nwait\n')
    path.chmod(path.stat().st_mode | stat.S_IEXEC)
    return path


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_a_signal_during_the_compile_ends_the_compilers_children_too(tmp_path, signal_name):
    pid_file = tmp_path / "grandchild.pid"
    env = {**os.environ, "CC": str(fake_compiler(tmp_path)), "GRANDCHILD_PID": str(pid_file),
           "BIPED_NMPC_CACHE": str(tmp_path / "cache")}
    process = subprocess.Popen([sys.executable, "-c", COMPILE], env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not pid_file.exists() or not pid_file.read_text().strip():
        assert time.monotonic() < deadline and process.poll() is None, process.communicate()
        time.sleep(0.02)
    grandchild = int(pid_file.read_text())
    try:
        process.send_signal(getattr(signal, signal_name))  # to the Python process, as `kill`
        out, err = process.communicate(timeout=60)
        assert process.returncode == 130 and "interrupted" in out, err
        deadline = time.monotonic() + 5
        while alive(grandchild) and time.monotonic() < deadline:
            time.sleep(0.05)
        # before: subprocess.run killed the compiler alone; its child went on (cc1: 15 s)
        assert not alive(grandchild)
        assert not list((tmp_path / "cache").glob(".*partial"))
    finally:
        if alive(grandchild):
            os.kill(grandchild, signal.SIGKILL)
