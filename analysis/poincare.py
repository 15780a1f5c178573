"""Poincare-map analysis of the closed loop (the paper's Section 5.2, eqs. (56)-(65)).

The return map P takes the robot's state on a section of one step to its state on the same section
one step later, with the controller (and the identifier) in the loop. The paper's recipe:
the fixed point is the mean of the section states over many walks from different initial
conditions (57)-(60); the Jacobian of P at it by central differences with Delta x_i = 0.05
(62)-(63); the walk is locally stable if every eigenvalue lies inside the unit circle (64)-(65).

The section (a deviation, docs/analysis.md): the paper uses the state just before each impact.
Here the plant and the controller only meet every 30 ms, a touchdown falls inside a macro step,
and the closed-loop state (warm start, terrain memory, identifier weights) exists only at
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from biped_cosim.cosim.clock import to_seconds
from biped_cosim.cosim.parallel import ClusterError, map_tasks

STATE_NAMES = (tuple(f"theta[{i}]" for i in range(1, 6))
               + tuple(f"theta_dot[{i}]" for i in range(1, 6)))
INSTANCES = ("plant", "controller")  # required; "identifier" is used when present
EXPECTED_COMPONENTS = {"plant": "biped_cosim.components.plant:Plant",
                       "identifier": "biped_cosim.components.identifier:Identifier",
                       "controller": "biped_cosim.components.controller.nmpc:Controller"}


class AnalysisError(ValueError):
    """The config or the settings cannot be analysed (the message names what and where)."""


@dataclass(frozen=True)
class PoincareSettings:
    """Settings of the analysis (SI units: s, rad, rad/s)."""

    walks: int = 50
    walk_time_s: float = 8.0
    skip_steps: int = 3                 # section points before this many touchdowns are transients
    section_offset_steps: int = 5       # the section: this many macro steps after each lift-off
    delta: float = 0.05                 # central-difference step (paper (62): 0.05)
    initial_rate_spread: float = 0.05   # walk i > 0: rates + U(-spread, spread) rad/s at its first
    #                                     section point (different initial conditions)
    seed: int = 0
    step_s: float = 0.03

    def __post_init__(self):
        problems = []
        if self.walks < 1:
            problems.append(f"walks must be >= 1, got {self.walks}")
        for name in ("walk_time_s", "delta", "step_s"):
            if not (getattr(self, name) > 0.0 and math.isfinite(getattr(self, name))):
                problems.append(f"{name} must be a positive number, got {getattr(self, name)!r}")
        for name in ("skip_steps", "section_offset_steps"):
            if getattr(self, name) < 0:
                problems.append(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.section_offset_steps < 1:
            problems.append("section_offset_steps must be >= 1 (the lift-off step itself has the "
                            "controller's lift-off decision in it)")
        if problems:
            raise AnalysisError("bad Poincare settings: " + "; ".join(problems))


@dataclass
class SectionPoint:
    time_s: float
    step_count: int
    state: np.ndarray                  # (10,) theta, theta_dot (present labelling)
    snapshot: Any = field(repr=False, default=None)   # the loop just before the section's step
    stance_x: float = 0.0


def load_closed_loop(config, overrides=(), stop_time_s: float = 900.0):
    """The scenario's System (cosim.checking.System), validated as `biped-cosim run` would, with
    the instances plant and controller of the biped (identifier optional) stepped Gauss-Seidel."""
    from biped_cosim.cosim.checking import load_system

    system = load_system(config, overrides, stop_time_s)
    missing = [name for name in INSTANCES if name not in system.instances]
    if missing:
        raise AnalysisError(f"{system.config.file}: the Poincare analysis needs the instances "
                            f"{', '.join(INSTANCES)} (and optionally identifier); missing: "
                            f"{', '.join(missing)}")
    for name, component in EXPECTED_COMPONENTS.items():
        plan = system.instances.get(name)
        spec = getattr(plan.source, "spec", plan.component) if plan is not None else None
        if plan is not None and spec != component:
            raise AnalysisError(f'{system.config.file}: instance "{name}" is "{spec}"; the '
                                f'Poincare analysis needs "{component}"')
    if system.algorithm != "gauss-seidel" or system.order[-1] != "controller":
        raise AnalysisError(f"{system.config.file}: the Poincare analysis needs Gauss-Seidel "
                            f"stepping with the controller last in the order")
    return system


def instance_parameters(config, overrides=()) -> dict[str, dict]:
    """{instance: parameters} of a scenario config after `overrides` (checked as by `run`)."""
    system = load_closed_loop(config, overrides)
    return {name: dict(plan.parameters) for name, plan in system.instances.items()
            if name in EXPECTED_COMPONENTS}


class ClosedLoop:
    """The scenario's system on the co-simulation master, with the section logic.

    `advance(perturb)` runs one macro step. `perturb(outputs)`, if given, is called once the plant
    and the identifier have stepped and before the controller reads the plant, on a step that
    reaches the section; a state it returns (10 angles and rates) replaces the plant's."""

    def __init__(self, config, overrides=(), section_offset_steps: int = 5):
        from biped_cosim.cosim.master import Master

        self.master = Master(load_closed_loop(config, overrides))
        self.master.instantiate()
        self.master.initialize()
        self.plant = self.master.components["plant"]
        self.section_offset_steps = section_offset_steps
        self.steps_since_lift_off = None
        self.on_section = False   # the last step reached the section

    def snapshot(self) -> tuple:
        return (self.master.get_state(), self.steps_since_lift_off)

    def restore(self, snapshot: tuple) -> None:
        state, self.steps_since_lift_off = snapshot
        self.master.set_state(state)

    def advance(self, perturb: Callable[[dict], np.ndarray | None] | None = None) -> dict:
        """One macro step; returns the plant's outputs at its end."""
        requested = self.master.outputs["controller"]["lift_off_request"]
        before_phase = self.master.outputs["plant"]["phase"]
        before_controller = self.master.system.order[-2]

        def after(master, name):
            if name != "plant" and name != before_controller:
                return
            if name == "plant":
                measured = master.outputs["plant"]
                if before_phase == 1 and requested and measured["phase"] == 0:  # lifted off
                    self.steps_since_lift_off = 1
                elif self.steps_since_lift_off is not None:
                    self.steps_since_lift_off += 1
                self.on_section = (self.steps_since_lift_off == self.section_offset_steps
                                   and measured["phase"] == 0 and not measured["fallen"])
            if name == before_controller and self.on_section and perturb is not None:
                replacement = perturb(master.outputs["plant"])
                if replacement is not None:
                    self.set_plant_state(replacement)

        self.master.step(after=after)
        return self.master.outputs["plant"]

    def set_plant_state(self, state: np.ndarray) -> None:
        """Replace the plant's angles and rates (present labelling; the stance foot stays)."""
        self.plant.replace_state(state[:5], state[5:])
        self.master.refresh_outputs("plant")

    def close(self) -> None:
        self.master.terminate()


def _state(outputs) -> np.ndarray:
    return np.array([outputs[n] for n in STATE_NAMES], dtype=float)


def walk_sections(loop: ClosedLoop, settings: PoincareSettings, until_one: bool = False,
                  max_time_s: float | None = None) -> tuple[list[SectionPoint], dict]:
    """Run the loop; the section points it crosses, each with the loop's snapshot just before the
    macro step that reached it. `until_one`: stop at the first. Returns (points, the plant's last
    outputs)."""
    points: list[SectionPoint] = []
    limit = int(round((max_time_s or settings.walk_time_s) / settings.step_s))
    measured = loop.master.outputs["plant"]
    for _ in range(limit):
        since = loop.steps_since_lift_off
        may_reach = settings.section_offset_steps == 1 or (
            since is not None and since + 1 == settings.section_offset_steps)
        before = loop.snapshot() if may_reach else None
        measured = loop.advance()
        if measured["fallen"]:
            break
        if before is not None and loop.on_section:
            points.append(SectionPoint(time_s=to_seconds(loop.master.tick),
                                       step_count=int(measured["step_count"]),
                                       state=_state(measured), snapshot=before,
                                       stance_x=float(measured["stance_tip_x"])))
            if until_one:
                break
    return points, measured


def perturb_at_next_section(loop: ClosedLoop, change: Callable[[np.ndarray], np.ndarray],
                            settings: PoincareSettings) -> dict:
    """Step until the next section point and put the plant at change(its state) there, before
    the controller reads it. Returns the plant's outputs after that step (or at a fall)."""
    done = []

    def perturb(outputs):
        done.append(True)
        return change(_state(outputs))

    measured = loop.master.outputs["plant"]
    for _ in range(int(round(settings.walk_time_s / settings.step_s))):
        measured = loop.advance(perturb)
        if done or measured["fallen"]:
            break
    return measured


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
        "section": f"the communication point {settings.section_offset_steps} macro steps "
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


def write_json(result: dict, path: str | Path) -> None:
    import json

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(result, indent=2) + "\n")


def print_progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)
