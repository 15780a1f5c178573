"""Where a macro step's time goes: the master, the plant, the identifier, the controller's Python,
CasADi's function evaluations and the QP solver.

    .venv/bin/python benchmarks/step_profile.py [--config configs/everyday_stairs.toml]
        [--stop-time 6] [--set INSTANCE.PARAM=VALUE ...] [--json FILE]

One closed-loop run through the co-simulation master (Gauss-Seidel, in this process), timed per
macro step with time.perf_counter around each component's do_step and around the master's step.
Inside the controller, the sqp solver's own statistics (CasADi sqpmethod `stats()`: t_wall_QP,
t_wall_nlp_fg, t_wall_nlp_jac_fg, t_wall_nlp_hess_l, t_wall_linesearch) split each solve into the
QP solver (qpOASES), CasADi's evaluations of the NLP's functions and the rest of the solver
(sqpmethod's own work and the Python around the call). The controller's Python is its do_step
minus its solves; the master's share is the step minus the three components.

Prints the median and p95 per macro step (ms) and each part's share of the total; --json writes
every step. Compiled NLP functions come from the cache (BIPED_NMPC_CACHE), so the first steps
include no compilation when the cache is warm; the first 5 steps are left out of the figures.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from biped_cosim.components.controller.nmpc import Controller
from biped_cosim.components.controller.solver import SqpMethod
from biped_cosim.components.identifier import Identifier
from biped_cosim.components.plant import Plant
from biped_cosim.cosim import Master, load_system

ROOT = Path(__file__).resolve().parents[1]
WARM_UP_STEPS = 5
#: CasADi sqpmethod statistics that are evaluations of the NLP's functions (s)
EVALUATIONS = ("t_wall_nlp_fg", "t_wall_nlp_jac_fg", "t_wall_nlp_hess_l", "t_wall_nlp_grad")
PARTS = ("master", "plant", "identifier", "controller_python", "solver_other", "casadi_evaluations",
         "qp_solver")


class StepClock:
    """Accumulates the wall time (s) of the instrumented calls within the current macro step."""

    def __init__(self):
        self.current = dict.fromkeys(("plant", "identifier", "controller", "solve", "qp",
                                      "evaluations", "linesearch"), 0.0)

    def timed(self, key: str, function):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                self.current[key] += time.perf_counter() - start
        return wrapper

    def timed_solve(self, function):
        def wrapper(solver, *args, **kwargs):
            start = time.perf_counter()
            try:
                return function(solver, *args, **kwargs)
            finally:
                self.current["solve"] += time.perf_counter() - start
                try:
                    stats = solver.solver.stats()
                except RuntimeError:  # a failed solve rebuilt its solver: no statistics
                    stats = {}
                self.current["qp"] += float(stats.get("t_wall_QP", 0.0))
                self.current["linesearch"] += float(stats.get("t_wall_linesearch", 0.0))
                self.current["evaluations"] += sum(float(stats.get(k, 0.0)) for k in EVALUATIONS)
        return wrapper

    def take(self) -> dict:
        taken = dict(self.current)
        for key in self.current:
            self.current[key] = 0.0
        return taken


def instrument(clock: StepClock):
    """Wrap the components' do_step and the sqp solver's solve; returns an undo function."""
    originals = [(Plant, "do_step"), (Identifier, "do_step"), (Controller, "do_step"),
                 (SqpMethod, "solve")]
    saved = [(cls, name, cls.__dict__.get(name)) for cls, name in originals]
    Plant.do_step = clock.timed("plant", Plant.do_step)
    Identifier.do_step = clock.timed("identifier", Identifier.do_step)
    Controller.do_step = clock.timed("controller", Controller.do_step)
    SqpMethod.solve = clock.timed_solve(SqpMethod.solve)

    def undo():
        for cls, name, value in saved:
            if value is None:
                delattr(cls, name)
            else:
                setattr(cls, name, value)
    return undo


def profile(config: str, stop_time: float, overrides: list[str]) -> list[dict]:
    """Per macro step: the parts' wall times (ms)."""
    clock = StepClock()
    undo = instrument(clock)
    steps = []
    try:
        system = load_system(config, overrides, stop_time)
        with Master(system) as master:
            while master.tick < system.stop_ticks:
                start = time.perf_counter()
                master.step()
                total = time.perf_counter() - start
                part = clock.take()
                solver_other = part["solve"] - part["qp"] - part["evaluations"]
                steps.append({k: 1e3 * v for k, v in {
                    "total": total,
                    "master": total - part["plant"] - part["identifier"] - part["controller"],
                    "plant": part["plant"], "identifier": part["identifier"],
                    "controller_python": part["controller"] - part["solve"],
                    "solver_other": solver_other, "casadi_evaluations": part["evaluations"],
                    "qp_solver": part["qp"]}.items()})
                if master.outputs.get("plant", {}).get("fallen"):
                    break
    finally:
        undo()
    return steps


def summary(steps: list[dict]) -> dict:
    """Median and p95 per step (ms) and the share of the total time, per part."""
    body = steps[WARM_UP_STEPS:]
    total = sum(s["total"] for s in body)
    out = {"steps": len(body), "total_ms": total}
    for name in ("total",) + PARTS:
        values = np.array([s[name] for s in body])
        out[name] = {"median_ms": float(np.median(values)),
                     "p95_ms": float(np.percentile(values, 95)),
                     "share": float(values.sum() / total) if total > 0 else 0.0}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(ROOT / "configs" / "everyday_stairs.toml"))
    parser.add_argument("--stop-time", type=float, default=6.0)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    steps = profile(args.config, args.stop_time, args.overrides)
    figures = summary(steps)
    print(f"{figures['steps']} macro steps after {WARM_UP_STEPS} of warm-up, "
          f"{figures['total_ms'] / 1e3:.2f} s in all")
    print(f"{'part':20s} {'median ms':>10s} {'p95 ms':>8s} {'share':>7s}")
    for name in ("total",) + PARTS:
        f = figures[name]
        print(f"{name:20s} {f['median_ms']:10.2f} {f['p95_ms']:8.2f} {100 * f['share']:6.1f}%")
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": figures, "steps": steps}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
