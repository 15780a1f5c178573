"""A full disk cannot leave a run without its end (issue 31, item 10): the space of the final
record (summary.json, the final run.json) is reserved before the run starts, every failed write
names its file, and a plot that does not fit leaves no partial file.

Each run is on a tmpfs of a chosen size, mounted in a private mount namespace
(`unshare -rm`: nothing is mounted outside the test); its files are copied out for the checks.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OSCILLATOR = ROOT / "configs" / "examples" / "oscillator_pd.toml"
CLI = Path(sys.executable).parent / "biped-cosim"
#: the record's reserve of the oscillator's run: two summaries of 1 MiB
#: (cosim.results.SUMMARY_RESERVE_BYTES) and its run.json, in 4 kB pages
RESERVE = 2 * (1 << 20) + 3 * 4096

pytestmark = pytest.mark.skipif(
    subprocess.run(["unshare", "-rm", "true"], capture_output=True).returncode != 0,
    reason="no private mount namespace (unshare -rm) to mount a small tmpfs in")


def run_on_tmpfs(tmp_path: Path, size: int, args: list[str], filled: bool = False,
                 before: str = "") -> dict:
    """`biped-cosim run CONFIG --out MNT/run ARGS` on a tmpfs of `size` bytes (all of it taken
    by a filler file first if `filled`; the shell commands `before` run first, with $MNT set).
    Returns rc, stdout, stderr and the run directory copied to tmp_path/run."""
    mount, copy = tmp_path / "mnt", tmp_path / "copy"
    mount.mkdir()
    copy.mkdir()
    out = mount / "run"
    command = [str(CLI), "run", *args, "--out", str(out)]
    script = "\n".join([
        "set -e",
        f"mount -t tmpfs -o size={size} tmpfs {mount}",
        f"MNT={mount}",
        before,
        f"if [ {int(filled)} = 1 ]; then head -c {size} /dev/zero > {mount}/filler || true; fi",
        "set +e",
        f"{shlex.join(command)} > {copy}/stdout 2> {copy}/stderr",
        f"echo $? > {copy}/rc",
        f"df -B1 --output=avail {mount} | tail -1 > {copy}/free",
        f"if [ -d {out} ]; then cp -a {out} {copy}/run; fi",
    ])
    done = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    return {"rc": int((copy / "rc").read_text()), "stdout": (copy / "stdout").read_text(),
            "stderr": (copy / "stderr").read_text(), "run": copy / "run", "out": out}


def read(directory: Path, name: str) -> dict:
    return json.loads((directory / name).read_text())


def long_oscillator(tmp_path: Path, stop_time: float) -> Path:
    path = tmp_path / "long.toml"
    path.write_text(OSCILLATOR.read_text().replace("stop_time = 3.0", f"stop_time = {stop_time}"))
    return path


def test_a_disk_that_fills_mid_run_leaves_the_record_of_the_error_naming_results_csv(tmp_path):
    run = run_on_tmpfs(tmp_path, RESERVE + 160 * 1024, [str(long_oscillator(tmp_path, 600.0))])
    directory, out = run["run"], run["out"]
    assert run["rc"] == 1, run["stderr"]
    assert f"cannot write {out / 'results.csv'}" in run["stderr"]
    # before: no summary.json, run.json "running" (read as killed), the failure nowhere
    summary = read(directory, "summary.json")
    assert summary["status"] == "error"
    assert f"cannot write {out / 'results.csv'}" in summary["error"]["message"]
    assert "No space left on device" in summary["error"]["message"]
    assert read(directory, "run.json")["status"] == "error"
    assert "disk filled up" in summary["plots"]["error"]  # not drawn into the record's room
    text = (directory / "results.csv").read_text()
    assert text.endswith("\n")
    rows = text.splitlines()
    assert summary["steps_taken"] == len(rows) - 2 and summary["sim_time_s"] > 0
    assert not (directory / ".record_reserve").exists()


def test_a_disk_that_fills_while_plotting_keeps_the_completed_run_and_no_partial_png(tmp_path):
    run = run_on_tmpfs(tmp_path, RESERVE + 48 * 1024, [str(OSCILLATOR)])
    directory, out = run["run"], run["out"]
    # before: exit 1 (summary.json could not be rewritten) and a 0-byte PNG
    assert run["rc"] == 0, run["stderr"]
    assert "completed: 3.000 s simulated" in run["stdout"]
    summary = read(directory, "summary.json")
    assert summary["status"] == "completed"
    assert read(directory, "run.json")["status"] == "completed"
    message = summary["plots"]["error"]
    assert f"cannot write {out / 'plots'}/" in message and "No space left on device" in message
    assert f"plots failed: {message}" in run["stderr"]
    assert [p.name for p in (directory / "plots").iterdir() if p.stat().st_size == 0] == []
    assert not (directory / ".record_reserve").exists()


def test_a_disk_without_a_byte_free_is_refused_naming_the_file(tmp_path):
    run = run_on_tmpfs(tmp_path, 256 * 1024, [str(OSCILLATOR)], filled=True,
                       before="mkdir $MNT/run")
    out = run["out"]
    # before: "biped-cosim: error: OSError: [Errno 28] No space left on device", no file named
    assert run["rc"] == 2, run["stderr"]
    assert (f"--out {out}: cannot write {out / '.lock'}: No space left on device"
            in run["stderr"])


def test_a_disk_without_room_for_the_record_refuses_the_run_and_keeps_the_former_run(tmp_path):
    former = tmp_path / "former"
    done = subprocess.run([str(CLI), "run", str(OSCILLATOR), "--out", str(former), "--no-plots",
                           "--quiet"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    run = run_on_tmpfs(tmp_path, RESERVE - 64 * 1024, [str(OSCILLATOR), "--no-plots"],
                       before=f"cp -a {former} $MNT/run")
    out = run["out"]
    assert run["rc"] == 2, run["stderr"]
    assert f"--out {out}: cannot reserve" in run["stderr"]
    assert f"for the run's record ({out / '.record_reserve'}): No space left" in run["stderr"]
    # nothing of the former run touched: its record still says how it ended
    assert read(run["run"], "summary.json")["status"] == "completed"
    assert read(run["run"], "run.json")["status"] == "completed"
    assert not (run["run"] / ".record_reserve").exists()
