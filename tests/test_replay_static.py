"""`biped-cosim replay DIR` writes a static file: it announces no Meshcat server (issue 31, 6)."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from biped_cosim.cosim.run import run_system

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

ROOT = Path(__file__).resolve().parents[1]
CLI = Path(sys.executable).parent / "biped-cosim"


def test_replay_prints_no_meshcat_listening_line_and_serves_no_other_host(tmp_path):
    run_system(ROOT / "configs" / "examples" / "reference_walker.toml", tmp_path, stop_time=0.3)
    done = subprocess.run([str(CLI), "replay", str(tmp_path)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    # before: "INFO:drake:Meshcat listening for connections at http://localhost:7000" on stderr,
    # for a server that the static replay.html never talks to
    assert "listening" not in done.stdout + done.stderr
    assert "http://" not in done.stdout + done.stderr
    assert done.stdout.strip() == f"replay written to {tmp_path / 'replay.html'} (open it in a " \
                                  "browser)"
    assert "set_animation" in (tmp_path / "replay.html").read_text()


def test_the_replay_meshcat_listens_on_the_loopback_address_only():
    """Drake's default host "*" listens on every interface (its port taken on 127.0.0.2 too): a
    replay must not open a port to the network for a file it writes."""
    from biped_cosim.app.replay import static_meshcat
    meshcat = static_meshcat()
    with socket.socket() as probe:
        probe.bind(("127.0.0.2", meshcat.port()))  # free: only 127.0.0.1 is taken
