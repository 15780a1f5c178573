"""A simulation's result depends on its config only: not on the machine's load, not on what ran
before in the same process (issue 30).

Each test compares results.csv bit for bit, without the timing column (the NMPC's solve time,
a wall-clock measurement), of the same walk run
- in a fresh process and after other walks (another staircase, a push, another controller) in one
  process, as a campaign's worker runs them;
- alone and while every core is busy with other processes (a solve that takes longer is not
  rejected: the controller has no wall-clock deadline unless `controller.deadline_ms` is set).
"""

from __future__ import annotations

import csv
import multiprocessing
import subprocess
import sys
from pathlib import Path

from biped_cosim.app.cli import main

ROOT = Path(__file__).resolve().parents[1]
EVERYDAY = str(ROOT / "configs" / "everyday_stairs.toml")
#: the walk compared: over the first riser and onto the second tread (about 2 s of wall time)
WALK = ("run", EVERYDAY, "--stop-time", "2.7", "--no-plots", "--quiet")
#: walks a campaign worker may run before it: other stairs, a push, the RBF predictor
BEFORE = (
    ("run", str(ROOT / "configs" / "random_stairs.toml"), "--stop-time", "1.5", "--no-plots",
     "--quiet", "--set", "plant.random_stairs_seed=7"),
    ("run", EVERYDAY, "--stop-time", "1.5", "--no-plots", "--quiet", "--set",
     "plant.push_torque=-100", "--set", "plant.push_start=0.6", "--set",
     "plant.push_duration=0.15"),
    ("run", EVERYDAY, "--stop-time", "1.0", "--no-plots", "--quiet", "--set",
     'controller.model="rbf"'),
)
TIMING_COLUMNS = {"controller.solve_time_ms"}


def rows_without_timing(directory: Path) -> list[list[str]]:
    """results.csv of a run directory, the wall-clock columns left out."""
    with open(directory / "results.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    keep = [i for i, name in enumerate(rows[0]) if name not in TIMING_COLUMNS]
    assert len(keep) < len(rows[0]), "results.csv has no solve-time column to leave out"
    return [[row[i] for i in keep] for row in rows]


def fresh_run(out: Path) -> list[list[str]]:
    """WALK in a new interpreter."""
    completed = subprocess.run([sys.executable, "-m", "biped_cosim", *WALK[:2], "--out",
                                str(out), *WALK[2:]], capture_output=True, text=True,
                               timeout=600, cwd=ROOT)
    assert completed.returncode == 0, completed.stderr
    return rows_without_timing(out)


def first_difference(a: list[list[str]], b: list[list[str]]) -> str | None:
    if len(a) != len(b):
        return f"{len(a)} rows against {len(b)}"
    for k, (row_a, row_b) in enumerate(zip(a, b)):
        if row_a != row_b:
            columns = [a[0][i] for i, (x, y) in enumerate(zip(row_a, row_b)) if x != y]
            return f"row {k} (t = {row_a[0]} s) differs in {columns[:5]}"
    return None


def test_a_walk_after_other_walks_in_one_process_equals_a_walk_in_a_fresh_process(tmp_path):
    fresh = fresh_run(tmp_path / "fresh")
    for k, argv in enumerate(BEFORE):
        assert main([*argv[:2], "--out", str(tmp_path / f"before_{k}"), *argv[2:]]) == 0
    assert main([*WALK[:2], "--out", str(tmp_path / "after"), *WALK[2:]]) == 0
    after = rows_without_timing(tmp_path / "after")
    assert len(fresh) > 80  # the walk ran (0.03 s rows)
    assert first_difference(fresh, after) is None, first_difference(fresh, after)


def _spin(seconds: float) -> None:
    import time
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def test_a_walk_on_a_machine_whose_cores_are_all_busy_equals_the_walk_alone(tmp_path):
    alone = fresh_run(tmp_path / "alone")
    hogs = [multiprocessing.get_context("spawn").Process(target=_spin, args=(300.0,), daemon=True)
            for _ in range(2 * (multiprocessing.cpu_count() or 1))]
    for hog in hogs:
        hog.start()
    try:
        loaded = fresh_run(tmp_path / "loaded")
    finally:
        for hog in hogs:
            hog.terminate()
        for hog in hogs:
            hog.join(10)
    assert first_difference(alone, loaded) is None, first_difference(alone, loaded)
