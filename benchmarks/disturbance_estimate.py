"""Cost of the NMPC's disturbance estimate per control step (components/controller/disturbance.py;
not a timed test).

Runs the flat-ground walk with a 100 N m torso push for 0.15 s at 2 s (6 s, the default
controller), then replays its recorded states through a DisturbanceEstimator: record at each
step, estimate at the next one, as `Nmpc.step` does. Times the estimates (median, p90, max, and
how many were computed, i.e. not skipped at a phase change or a lift-off) and reports the largest
estimated torso component during the push and outside it.

    .venv/bin/python benchmarks/disturbance_estimate.py [--json FILE]
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from biped_cosim.components.controller.disturbance import DisturbanceEstimator
from biped_cosim.components.controller.settings import NmpcSettings
from biped_cosim.components.controller.terrain_view import StairReading, TerrainView
from biped_cosim.core.biped_model import BipedModel
from biped_cosim.cosim.run import run_system

ROOT = Path(__file__).resolve().parents[1]
PUSH = {"plant.push_torque": 100.0, "plant.push_start": 2.0, "plant.push_duration": 0.15}
READING = ("stance_tip_x", "stance_tip_z", "tread_here_z", "tread_here_end_x", "tread_ahead_z",
           "tread_ahead_x", "tread_ahead_depth")


def vector(row: dict, name: str) -> np.ndarray:
    return np.array([float(row[f"{name}[{i}]"]) for i in range(1, 6)])


def replay(rows: list[dict]) -> dict:
    """Time the estimates over consecutive recorded steps."""
    estimator = DisturbanceEstimator(BipedModel(), NmpcSettings().dt)
    view = TerrainView(NmpcSettings())
    times_ms, during, outside, computed = [], 0.0, 0.0, 0
    for row in rows:
        theta, theta_dot = vector(row, "plant.theta"), vector(row, "plant.theta_dot")
        phase = int(float(row["plant.phase"]))
        reading = StairReading.from_inputs({k: float(row["plant." + k]) for k in READING})
        view.update(reading)
        had_record = estimator.get_state() is not None
        start = time.perf_counter()
        d = estimator.estimate(theta, theta_dot, phase, reading, view)
        if had_record:
            times_ms.append(1e3 * (time.perf_counter() - start))
            computed += 1
        t = float(row["time"])
        pushed = PUSH["plant.push_start"] < t <= PUSH["plant.push_start"] + 0.18
        if pushed:
            during = max(during, abs(float(d[2])))
        else:
            outside = max(outside, float(np.max(np.abs(d))))
        estimator.record(theta, theta_dot, phase, reading, vector(row, "controller.u"),
                         float(row["controller.lift_off_request"]) > 0.5,
                         float(row["controller.u_touchdown_valid"]) > 0.5)
    times = np.array(times_ms)
    return {"steps": len(rows), "estimates": computed,
            "median_ms": float(np.median(times)), "p90_ms": float(np.percentile(times, 90)),
            "max_ms": float(times.max()), "max_torso_during_push_nm": during,
            "max_outside_push_nm": outside}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as out:
        run_system(ROOT / "configs" / "flat_ground.toml", out, PUSH, stop_time=6.0)
        rows = list(csv.DictReader(open(Path(out) / "results.csv")))
    figures = replay(rows)
    figures["machine"] = platform.processor() or platform.machine()
    print(f"{figures['estimates']} estimates over {figures['steps']} steps: median "
          f"{figures['median_ms']:.2f} ms, p90 {figures['p90_ms']:.2f}, max "
          f"{figures['max_ms']:.1f}; largest |d_3| during the push "
          f"{figures['max_torso_during_push_nm']:.1f} N m, largest |d| outside it "
          f"{figures['max_outside_push_nm']:.3g} N m")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))


if __name__ == "__main__":
    main()
