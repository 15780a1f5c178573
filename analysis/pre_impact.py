"""The Poincare map on the paper's section: the state just before each touchdown (Section 5.2).

The section S is the set of single-support states whose swing sole rests on the terrain under it
(the touchdown witness is zero); a section point is the pre-impact state the plant logged at a
touchdown that is a step ahead (`Plant.pre_impact_records`). The return map P takes a section
point to the next one (the one-step map), or to the one after (the stride map, two steps), with
the whole closed loop (plant, identifier, controller) in between.

How P(x) is evaluated. A touchdown falls inside a 30 ms macro step [t_n, t_n+1] and the loop's
state exists only at communication points, so a *context* is kept: the master's snapshot at t_n
of a recorded touchdown at t_td, and the torques the plant holds over that step (computed by the
controller at t_n). For a state x: its angles are projected onto S (the swing ankle moved
vertically onto the terrain, minimally in the metric of the mass matrix); the state is integrated
backwards in single support under the held torques from t_td to t_n (the hand-derived model with
the plant's true robot); the loop is restored to the snapshot, the plant put at that state
(`Plant.replace_state`) and stepped: the plant reaches the section again at t_td at x (checked:
`section_error`), and the loop runs on to the next touchdown(s). Everything else in the loop (the
stance foot, the controller's warm start and terrain memory, the identifier) is the context's.

Two protocols (docs/analysis.md):
- the paper's: the fixed point is the mean of the section points of many walks (57)-(60), the
  Jacobian central differences with Delta = 0.05 (62)-(63);
- a fixed point of P by damped Newton on P(x) = x (forward-difference Jacobians), then central
  differences over a sweep of Delta, accepted where the largest |eigenvalue| forms a plateau.

Every evaluation logs the loop's discrete decisions (the macro steps of lift-offs and touchdowns
after t_n, the solver failures), so a difference that crosses a decision is seen (`branches`).
Because of the projection, one eigenvalue of a 10 x 10 Jacobian is 0 by construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from scipy.integrate import solve_ivp

from biped_cosim.cosim.clock import to_seconds

#: |x reached - x asked| (rad, rad/s) above which an evaluation did not start where it was asked
SECTION_ERROR_LIMIT = 1e-6
#: simulated time (s) an evaluation may take per step of the map before it counts as failed
MAX_TIME_PER_STEP_S = 3.0
#: the relative agreement of max |lambda| between neighbouring Deltas that makes a plateau
PLATEAU_TOLERANCE = 0.10
MAP_NAMES = {1: "step", 2: "stride"}


@dataclass(frozen=True)
class SectionContext:
    """A recorded touchdown and the loop at the communication point t_n before it (SI units)."""

    snapshot: Any = field(repr=False)    # ClosedLoop.snapshot() at t_n
    tick: int                            # the master's tick at t_n
    start_time_s: float                  # t_n
    touchdown_time_s: float              # t_td, t_n <= t_td < t_n + h
    state: tuple                         # the pre-impact state recorded (10: rad, rad/s)
    torques: tuple                       # u held over [t_n, t_n+1] (N m, present labelling)
    torso_torque: float                  # external torque on the torso over the step (N m)
    walk: int = 0
    touchdown: int = 0                   # its number in the walk (1: the first)


@dataclass
class Evaluation:
    """P^steps(x) from a context: `image` (None if it failed), the section points reached,
    `signature` (the decisions: "L<j>" lift-off, "T<j>" touchdown after macro step j of the
    evaluation, "F<n>" solver failures), `section_error` (|start reached - start asked|)."""

    start: np.ndarray
    image: np.ndarray | None = None
    points: list = field(default_factory=list)
    signature: str = ""
    section_error: float = math.nan
    failure: str | None = None

    @property
    def branch(self) -> str:
        """The controller's decisions that make the map's branch: its lift-off macro steps and
        solver failures (a touchdown's macro step follows from the physics and is only logged)."""
        return " ".join(word for word in self.signature.split() if word[0] in "LF")


def record_state(record: dict) -> np.ndarray:
    """The 10-vector (rad, rad/s) of a `Plant.pre_impact_records` item."""
    return np.array([*record["theta"], *record["theta_dot"]], dtype=float)


def counted_records(plant, measured: dict) -> list[dict]:
    """The pre-impact records of the plant's last macro step whose touchdown counted as a step."""
    return [r for r in plant.pre_impact_records if r["step_count"] < int(measured["step_count"])]


def project_onto_section(plant, state: np.ndarray) -> np.ndarray:
    """`state` with its angles moved onto the section: the swing ankle at the height of the
    terrain under its sole, its x unchanged (contact_restore.restore_front_contact: the smallest
    change in the metric of the mass matrix). Rates unchanged. Units rad, rad/s."""
    from biped_cosim.core.contact_restore import restore_front_contact

    model = _model(plant)
    ax, az = plant.hybrid_state.stance_ankle
    w = plant.robot.foot_length_m
    theta = np.array(state[:5], dtype=float)
    ankle_x = ax + float(model.points(theta)["ankle_swing"][0])
    target = plant.terrain.max_height(ankle_x, ankle_x + w) - az
    theta = restore_front_contact(
        theta, target, lambda th: model.points(th)["ankle_swing"],
        lambda th: (model.mass_matrix(th), model.swing_ankle_jacobian(th)))
    return np.r_[theta, np.asarray(state[5:], dtype=float)]


def _model(plant):
    """The hand-derived model of the plant's true robot (cached on the plant)."""
    model = getattr(plant, "_poincare_model", None)
    if model is None:
        from biped_cosim.core.biped_model import BipedModel
        model = BipedModel(plant.robot)
        plant._poincare_model = model
    return model


def integrate_back(plant, context: SectionContext, state: np.ndarray) -> np.ndarray:
    """The single-support state at t_n from which the held torques bring the plant to `state` at
    t_td (s): the dynamics (1) integrated backwards (DOP853, rtol = atol = 1e-12)."""
    from biped_cosim.core.robot import TORSO

    model = _model(plant)
    u = np.asarray(context.torques, dtype=float)
    torso = np.zeros(5)
    torso[TORSO] = context.torso_torque

    def rhs(_t, x):
        theta, theta_dot = x[:5], x[5:]
        acc = model.ssp_acceleration(theta, theta_dot, u)
        if context.torso_torque:
            acc = acc + np.linalg.solve(model.mass_matrix(theta), torso)
        return np.r_[theta_dot, acc]

    if context.touchdown_time_s <= context.start_time_s:
        return np.array(state, dtype=float)
    solution = solve_ivp(rhs, (context.touchdown_time_s, context.start_time_s),
                         np.asarray(state, dtype=float), method="DOP853", rtol=1e-12, atol=1e-12)
    if solution.status != 0:
        raise ArithmeticError(f"backward integration failed: {solution.message}")
    return solution.y[:, -1]


def capture_context(loop, walk: int = 0, touchdown: int = 0) -> SectionContext | None:
    """Step the loop once from here; if a counted touchdown happens in that macro step, the
    context of it (the loop restored to before the step), else None (the loop has stepped)."""
    snapshot = loop.snapshot()
    tick = loop.master.tick
    start = to_seconds(tick)
    sent = loop.master.outputs["controller"]
    torques = tuple(float(sent[f"u[{i}]"]) for i in range(1, 6))
    external = float(loop.plant.inputs.get("torso_torque_ext", 0.0) or 0.0)
    measured = loop.advance()
    records = counted_records(loop.plant, measured)
    if not records or measured["fallen"]:
        return None
    p = loop.plant.parameters
    if p.push_duration > 0.0 and p.push_start < records[0]["time_s"] and (
            p.push_start + p.push_duration > start):
        return None  # a push inside the step: the held torque is not one torque
    record = records[0]
    context = SectionContext(snapshot=snapshot, tick=tick, start_time_s=start,
                             touchdown_time_s=float(record["time_s"]),
                             state=tuple(record_state(record)), torques=torques,
                             torso_torque=external, walk=walk, touchdown=touchdown)
    loop.restore(snapshot)
    return context


def evaluate(loop, context: SectionContext, x: np.ndarray, steps: int = 1,
             step_s: float = 0.03) -> Evaluation:
    """P^steps(x) from `context` (see the module docstring); never raises for a failed walk."""
    from biped_cosim.interface.component import ComponentError

    loop.restore(context.snapshot)
    start = project_onto_section(loop.plant, np.asarray(x, dtype=float))
    result = Evaluation(start=start)
    try:
        loop.set_plant_state(integrate_back(loop.plant, context, start))
    except (ComponentError, ArithmeticError, np.linalg.LinAlgError) as error:
        result.failure = f"cannot start there: {error}"
        return result
    decisions = []
    failures_before = int(loop.master.outputs["controller"].get("solver_failures", 0))
    for j in range(int(round(steps * MAX_TIME_PER_STEP_S / step_s))):
        measured = loop.advance()
        if loop.steps_since_lift_off == 1:
            decisions.append(f"L{j}")
        for record in counted_records(loop.plant, measured):
            result.points.append(record_state(record))
            decisions.append(f"T{j}")
        if measured["fallen"]:
            result.failure = f"fell: {measured['fall_reason']}"
            break
        if len(result.points) > steps:
            break
    failures = int(loop.master.outputs["controller"].get("solver_failures", 0)) - failures_before
    result.signature = " ".join(decisions + ([f"F{failures}"] if failures else []))
    if result.points:
        result.section_error = float(np.abs(result.points[0] - start).max())
    if result.failure is None and len(result.points) <= steps:
        result.failure = f"no section point within {steps * MAX_TIME_PER_STEP_S} s"
    elif result.failure is None and not result.section_error <= SECTION_ERROR_LIMIT:
        result.failure = (f"started {result.section_error:.2e} from the asked state (the first "
                          f"touchdown moved: {result.signature})")
    if result.failure is None:
        result.image = result.points[steps]
    return result


def eigen_list(matrix: np.ndarray) -> list[dict]:
    """The eigenvalues as {"re", "im", "abs"}, largest modulus first."""
    values = np.linalg.eigvals(matrix)
    values = values[np.argsort(-np.abs(values), kind="stable")]
    return [{"re": float(v.real), "im": float(v.imag), "abs": float(abs(v))} for v in values]


def plateau(sweep: list[dict], tolerance: float = PLATEAU_TOLERANCE) -> dict:
    """Where max |lambda| of neighbouring Deltas (largest first in `sweep`) agree within
    `tolerance` (relative): the smallest Delta of the smallest such pair is accepted.
    `two_smallest_agree`: the issue's test on the two smallest Deltas."""
    values = [(s["delta"], s["max_abs_eigenvalue"]) for s in sweep]
    ordered = sorted(values, key=lambda item: item[0])

    def agree(a, b):
        return (a is not None and b is not None
                and abs(a - b) <= tolerance * max(abs(a), abs(b)))

    accepted = None
    for (small, a), (_, b) in zip(ordered, ordered[1:]):
        if agree(a, b):
            accepted = small
            break
    two = len(ordered) >= 2 and agree(ordered[0][1], ordered[1][1])
    return {"accepted_delta": accepted, "two_smallest_agree": bool(two)}


Evaluate = Callable[[list, int], list]
