"""The closed loop that the Poincare analyses walk and perturb (analysis/poincare.py,
analysis/pre_impact_protocols.py): its settings, the master built from a scenario config, the
section after each lift-off and the perturbation of the plant's state at a section point.

The plant and the controller only meet every 30 ms, a touchdown falls inside a macro step, and
the closed-loop state (warm start, terrain memory, identifier weights) exists only at
communication points; `ClosedLoop` saves and restores it there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from biped_cosim.cosim.clock import to_seconds

STATE_NAMES = (tuple(f"theta[{i}]" for i in range(1, 6))
               + tuple(f"theta_dot[{i}]" for i in range(1, 6)))
#: the sections: the paper's (the state just before each touchdown, analysis/pre_impact.py) and
#: the communication point `section_offset_steps` after each lift-off (this module)
SECTIONS = ("pre_impact", "after_lift_off")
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
    section: str = "pre_impact"         # SECTIONS: the paper's, or the old one after lift-off
    section_offset_steps: int = 5       # after_lift_off: this many macro steps after each lift-off
    #                                     (also where walk i > 0 has its rates changed)
    delta: float = 0.05                 # central-difference step (paper (62): 0.05)
    deltas: tuple = (0.05, 0.02, 0.01, 0.005, 0.002)   # pre_impact: the sweep at the fixed point
    maps: tuple = (1, 2)                # pre_impact: the maps of a step (1) and a stride (2)
    newton_iterations: int = 6          # pre_impact: damped Newton on P(x) = x
    newton_tolerance: float = 1e-4      # |P(x) - x| (rad, rad/s) at which Newton stops
    newton_delta: float = 0.005         # forward-difference step of Newton's Jacobian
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
        if self.section not in SECTIONS:
            problems.append(f"section must be one of {', '.join(SECTIONS)}, got {self.section!r}")
        if not self.deltas or not all(isinstance(d, (int, float)) and math.isfinite(d) and d > 0
                                      for d in self.deltas):
            problems.append(f"deltas must be positive numbers, got {self.deltas!r}")
        if not self.maps or any(m not in (1, 2) for m in self.maps):
            problems.append(f"maps must be 1 (a step) and/or 2 (a stride), got {self.maps!r}")
        if self.newton_iterations < 0 or not self.newton_tolerance > 0 or not (
                self.newton_delta > 0):
            problems.append("newton_iterations must be >= 0, newton_tolerance and newton_delta "
                            "positive")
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


