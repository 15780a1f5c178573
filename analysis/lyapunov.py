"""The Lyapunov condition of the paper's Theorem 1, checked on a recorded run.

The paper's V (23) is the normalised ZMP cost of the optimal plan over the horizon; Theorem 1
argues Delta V(x(k)) = V(x(k)) - V(x(k-1)) <= 0 inside the stability region (40). The controller
outputs V every step (`controller.lyapunov_value`, docs/nmpc.md); this module reads a run's
results.csv and counts how often the claim holds: over all steps, and over the steps inside one
phase (a touchdown or a lift-off changes the OCP, so V jumps there by construction).

    lyapunov_report(run_dir) -> dict      (`biped-cosim analyze lyapunov --run DIR --json FILE`)
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

V_COLUMN = "controller.lyapunov_value"
NEEDED = (V_COLUMN, "plant.phase", "plant.step_count")


class LyapunovError(ValueError):
    """The run cannot be analysed (the message names the file and the column)."""


def read_columns(results_csv: Path, names=NEEDED) -> dict[str, np.ndarray]:
    if not results_csv.is_file():
        raise LyapunovError(f"{results_csv}: no such file (run `biped-cosim run CONFIG --out DIR` "
                            f"first)")
    with open(results_csv, newline="") as handle:
        reader = csv.DictReader(handle)
        missing = [n for n in names if n not in (reader.fieldnames or [])]
        if missing:
            raise LyapunovError(f"{results_csv}: column(s) {', '.join(missing)} not recorded (add "
                                f"them to the config's record list)")
        rows = list(reader)
    return {n: np.array([float(r[n]) for r in rows]) for n in ("time", *names)}


def _stats(delta: np.ndarray) -> dict:
    if delta.size == 0:
        return {"steps": 0, "fraction_non_increasing": None, "median_delta": None,
                "max_delta": None}
    return {"steps": int(delta.size),
            "fraction_non_increasing": float(np.mean(delta <= 1e-12)),
            "median_delta": float(np.median(delta)), "max_delta": float(delta.max())}


def lyapunov_report(run_dir: str | Path) -> dict:
    """Delta V statistics of a run directory (its results.csv)."""
    columns = read_columns(Path(run_dir) / "results.csv")
    v = columns[V_COLUMN]
    phase = columns["plant.phase"]
    steps = columns["plant.step_count"]
    if v.size < 2:
        raise LyapunovError(f"{run_dir}: fewer than two recorded steps")
    delta = np.diff(v)
    same = (phase[1:] == phase[:-1]) & (steps[1:] == steps[:-1])
    within = {name: _stats(delta[same & (phase[1:] == code)])
              for name, code in (("single_support", 0), ("double_support", 1))}
    return {
        "run": str(run_dir),
        "definition": "Delta V(k) = V(k) - V(k-1), V = controller.lyapunov_value, (23)",
        "all_steps": _stats(delta),
        "within_one_phase": _stats(delta[same]),
        **within,
        "V": {"median": float(np.median(v)), "max": float(np.max(v)),
              "finite": bool(np.all(np.isfinite(v)))},
        "claim_holds_everywhere": bool(np.all(delta[same] <= 1e-12)) if same.any() else None,
    }


def format_report(report: dict) -> str:
    def line(name, s):
        if not s["steps"]:
            return f"  {name}: no steps"
        return (f"  {name}: {s['steps']} steps, Delta V <= 0 in {100 * s['fraction_non_increasing']:.1f} %"
                f" (median {s['median_delta']:+.3g}, max {s['max_delta']:+.3g})")
    parts = [f"Lyapunov check of {report['run']} ({report['definition']}):",
             line("all steps", report["all_steps"]),
             line("within one phase", report["within_one_phase"]),
             line("single support", report["single_support"]),
             line("double support", report["double_support"])]
    return "\n".join(parts)
