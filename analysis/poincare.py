"""Poincare-map analysis of the closed loop (the paper's Section 5.2, eqs. (56)-(65)).

The return map P takes the robot's state on a section of one step to its state on the same section
one step later, with the controller (and the identifier) in the loop. The paper's recipe:
the fixed point is the mean of the section states over many walks from different initial
conditions (57)-(60); the Jacobian of P at it by central differences with Delta x_i = 0.05
(62)-(63); the walk is locally stable if every eigenvalue lies inside the unit circle (64)-(65).

Two sections (`PoincareSettings.section`). "pre_impact" (the default, the paper's): the state just
before each touchdown, analysis/pre_impact.py and analysis/pre_impact_protocols.py. This module
is the other, "after_lift_off" (the closed loop both walk is analysis/closed_loop.py): the
plant and the controller only meet every 30 ms, a touchdown falls inside a macro step, and the
closed-loop state (warm start, terrain memory, identifier weights) exists only at
communication points. So the section is the communication point `section_offset_steps` macro
steps after each lift-off (lift-offs happen at communication points, decided by the controller):
the state there is the plant's 10 angles and rates in the present labelling, and the rest of the
closed loop's state is carried along. A perturbation replaces the plant's angles and rates at a
recorded section point (the stance foot stays where it is) before the controller computes its
torque, and the loop runs to the next section.

    run_poincare(config, walks=50, ...) -> dict    (what `biped-cosim analyze poincare` writes)
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

# the closed loop both sections walk (re-exported: STATE_NAMES, AnalysisError, ...)
from biped_cosim.analysis.closed_loop import (  # noqa: F401
    SECTIONS, STATE_NAMES, AnalysisError, ClosedLoop, PoincareSettings, instance_parameters,
    perturb_at_next_section, walk_sections)
from biped_cosim.cosim.parallel import ClusterError, map_tasks


def _one_walk(args) -> dict:
    """One walk. Walk 0 starts from the config's state; walk i > 0 has its rates perturbed by
    U(-spread, spread) rad/s at its first section point (in single support, where any rate is
    admissible: a double-support start at rest cannot take a rate change)."""
    config, overrides, settings, index = args
    loop = ClosedLoop(config, overrides, settings.section_offset_steps)
    rng = np.random.default_rng([settings.seed, index])

    def spread_rates(state):
        state = state.copy()
        state[5:] += rng.uniform(-settings.initial_rate_spread, settings.initial_rate_spread, 5)
        return state

    try:
        measured = loop.master.outputs["plant"]
        if index > 0:
            measured = perturb_at_next_section(loop, spread_rates, settings)
        points = []
        if not measured["fallen"]:
            points, measured = walk_sections(loop, settings)
    finally:
        loop.close()
    kept = [p for p in points if p.step_count >= settings.skip_steps]
    return {"index": index, "fell": bool(measured["fallen"]),
            "fall_reason": measured["fall_reason"] or None,
            "points": [(p.time_s, p.step_count, p.state.tolist()) for p in kept],
            "snapshots": [p.snapshot for p in kept]}


def return_map(loop: ClosedLoop, snapshot: tuple, state: np.ndarray,
               settings: PoincareSettings) -> np.ndarray | None:
    """P(state): from a recorded section point with the plant's state replaced, the state on the
    next section (None if the robot fell before reaching it)."""
    loop.restore(snapshot)
    measured = perturb_at_next_section(loop, lambda _: state, settings)
    if measured["fallen"]:
        return None
    points, _ = walk_sections(loop, settings, until_one=True, max_time_s=3.0)
    if not points:
        return None
    return points[0].state


def _map_walks(tasks, jobs: int, scheduler: str | None):
    """The walks' results as they finish: here (jobs 1), on `jobs` local processes or on a Dask
    cluster (`scheduler`: an address or "local"; biped_cosim.cosim.parallel.map_tasks)."""
    try:
        yield from map_tasks(_one_walk, tasks, jobs, scheduler)
    except ClusterError as error:
        raise AnalysisError(str(error)) from None


def run_poincare(config, walks: int = 50, overrides=(), settings: PoincareSettings | None = None,
                 jobs: int = 1, progress: Callable[[str], None] | None = None,
                 scheduler: str | None = None) -> dict:
    """The whole analysis; returns the JSON-able result (see docs/analysis.md)."""
    settings = settings or PoincareSettings(walks=walks)
    if settings.walks != walks:
        settings = PoincareSettings(**{**settings.__dict__, "walks": walks})
    say = progress or (lambda text: None)
    instance_parameters(config, overrides)  # the config's problems before any walk starts
    if settings.section == "pre_impact":
        from biped_cosim.analysis.pre_impact_protocols import run_pre_impact
        return run_pre_impact(config, overrides, settings, jobs, say, scheduler)
    started = time.perf_counter()
    tasks = [(config, tuple(overrides), settings, i) for i in range(settings.walks)]
    results = []
    for result in _map_walks(tasks, jobs, scheduler):
        results.append(result)
        say(f"walk {len(results)}/{settings.walks}: {len(result['points'])} section points"
            f"{', fell' if result['fell'] else ''}")
    results.sort(key=lambda r: r["index"])  # the same fixed point whatever order they finished in
    all_points = [(r["index"], j, np.array(p[2]))
                  for r in results for j, p in enumerate(r["points"])]
    summary = {
        "config": str(config), "overrides": list(overrides),
        "settings": dict(settings.__dict__),
        "section": f"after_lift_off: the communication point {settings.section_offset_steps} "
                   f"macro steps "
                   f"({settings.section_offset_steps * settings.step_s:.2f} s) after each "
                   f"lift-off, from the {settings.skip_steps}th touchdown on",
        "state_names": list(STATE_NAMES),
        "walks": [{"index": r["index"], "fell": r["fell"], "fall_reason": r["fall_reason"],
                   "section_points": len(r["points"])} for r in results],
        "walks_fallen": sum(1 for r in results if r["fell"]),
        "section_points": len(all_points),
    }
    if not all_points:
        summary.update(fixed_point=None, jacobian=None, eigenvalues=None,
                       max_abs_eigenvalue=None, stable=None,
                       error="no section point was reached (every walk fell or was too short)")
        summary["wall_time_s"] = time.perf_counter() - started
        return summary
    states = np.array([p[2] for p in all_points])
    fixed = states.mean(axis=0)
    spread = states.std(axis=0)
    nearest = int(np.argmin(np.linalg.norm((states - fixed) / np.maximum(spread, 1e-6), axis=1)))
    walk_index, point_index, _ = all_points[nearest]
    snapshot = next(r for r in results if r["index"] == walk_index)["snapshots"][point_index]
    say(f"fixed point from {len(all_points)} section points; Jacobian by central differences "
        f"(delta = {settings.delta})")
    image, jacobian, failed = _linearise(config, overrides, snapshot, fixed, settings, say)
    summary.update(
        fixed_point=fixed.tolist(), fixed_point_spread=spread.tolist(),
        image_of_fixed_point=None if image is None else image.tolist(),
        fixed_point_residual=None if image is None else float(np.linalg.norm(image - fixed)),
        jacobian=[[None if not math.isfinite(v) else float(v) for v in row] for row in jacobian],
        columns_failed=failed)
    if failed:
        summary.update(eigenvalues=None, max_abs_eigenvalue=None, stable=None,
                       error=f"the robot fell from the perturbed states of {', '.join(failed)}: "
                             f"try a smaller delta")
    else:
        eigenvalues = np.linalg.eigvals(jacobian)
        order = np.argsort(-np.abs(eigenvalues))
        summary.update(
            eigenvalues=[{"re": float(e.real), "im": float(e.imag), "abs": float(abs(e))}
                         for e in eigenvalues[order]],
            max_abs_eigenvalue=float(np.abs(eigenvalues).max()),
            stable=bool(np.abs(eigenvalues).max() < 1.0))
        summary["quadratic_lyapunov"] = step_to_step_lyapunov(jacobian)
    summary["delta_sweep"] = [{"delta": settings.delta, "eigenvalues": summary["eigenvalues"],
                               "max_abs_eigenvalue": summary["max_abs_eigenvalue"]}]
    summary["warnings"] = []
    summary["wall_time_s"] = time.perf_counter() - started
    return summary


def _linearise(config, overrides, snapshot, fixed: np.ndarray, settings: PoincareSettings, say):
    """(P(fixed), the Jacobian of P at `fixed` by central differences of `settings.delta`, the
    state names whose perturbed walks fell), from the section snapshot nearest to `fixed`."""
    loop = ClosedLoop(config, overrides, settings.section_offset_steps)
    try:
        image = return_map(loop, snapshot, fixed, settings)
        jacobian = np.full((10, 10), np.nan)
        failed = []
        for i in range(10):
            step = np.zeros(10)
            step[i] = settings.delta
            plus = return_map(loop, snapshot, fixed + step, settings)
            minus = return_map(loop, snapshot, fixed - step, settings)
            if plus is None or minus is None:
                failed.append(STATE_NAMES[i])
                continue
            jacobian[:, i] = (plus - minus) / (2.0 * settings.delta)
            say(f"column {i + 1}/10 ({STATE_NAMES[i]})")
    finally:
        loop.close()
    return image, jacobian, failed


def step_to_step_lyapunov(jacobian: np.ndarray) -> dict:
    """A quadratic Lyapunov function of the linearised return map dx' = J dx: the solution P of
    J' P J - P = -I (python-control's dlyap). It exists with P > 0 exactly when every eigenvalue of
    J is inside the unit circle; then V(dx) = dx' P dx decreases by |dx|^2 every step."""
    import control

    if np.abs(np.linalg.eigvals(jacobian)).max() >= 1.0:
        return {"exists": False, "reason": "an eigenvalue of J is on or outside the unit circle"}
    P = control.dlyap(jacobian.T, np.eye(len(jacobian)))
    P = 0.5 * (P + P.T)
    eig = np.linalg.eigvalsh(P)
    residual = float(np.abs(jacobian.T @ P @ jacobian - P + np.eye(len(P))).max())
    return {"exists": bool(eig.min() > 0.0), "min_eigenvalue": float(eig.min()),
            "max_eigenvalue": float(eig.max()), "equation_residual": residual,
            "matrix": P.tolist()}


def parse_numbers(text: str, name: str) -> tuple[float, ...]:
    """"0.05,0.02" -> (0.05, 0.02); AnalysisError naming `name` if it is not such a list."""
    try:
        values = tuple(float(item) for item in str(text).split(",") if item.strip())
    except ValueError:
        values = ()
    if not values:
        raise AnalysisError(f"{name} needs numbers separated by commas, got {text!r}")
    return values


def write_json(result: dict, path: str | Path) -> None:
    import json

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(result, indent=2) + "\n")


def print_progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)
