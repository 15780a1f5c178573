"""The `hybrid_trajectory` check: the hand-derived and the Drake-backed hybrid plants, one walk.

Both are the Plant component (`biped_cosim.components.plant.Plant`), with ``backend = "hand"`` and
``backend = "drake"``, each driven in closed loop for `duration` s of flat-ground walking by its
own instance of the deterministic computed-torque reference walker
(`biped_cosim.components.reference_gait.ComputedTorqueWalker`, which sees only the Plant's outputs).
After every 30 ms macro step the check compares the hybrid states (theta, theta_dot, the stance
ankle's world position; phase, stance leg and step count exactly) and the outputs; over the whole
walk it compares the event sequences (kinds and times: touchdowns, lift-offs, falls) and the two
torque sequences the walkers sent.

Why closed loop and not one torque sequence replayed open loop into both: the held torques do not
stabilise the robot, and an unstable mode at about 9 1/s multiplies any difference by about
3 every 0.12 s. Replaying the hand run's torques into the Drake plant, the difference grows from
1e-14 to 4e-4 in 3 s (measured, docs/drake_reference.md), a property of the open-loop robot,
not of the plants. In closed loop the walkers' torques differ by about 1e-11 N m, so both plants
are driven by the same torque sequence to that level.

`passed` needs all of: the largest state difference <= `STATE_TOLERANCE`, the same events in
the same order with times within `EVENT_TIME_TOLERANCE` s, the same discrete state after every
step, no fall, at least 3 impacts and one completed double support.

This is comparison code: it sees both plants (components/ and drake_ref/).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from biped_cosim.validation.result import CheckResult

NAME = "hybrid_trajectory"
STATE_TOLERANCE = 1e-6
EVENT_TIME_TOLERANCE = 1e-6
DURATION_S = 3.0
MACRO_STEP_S = 0.03
MIN_IMPACTS = 3
MIN_DOUBLE_SUPPORTS = 1
_DISCRETE_OUTPUTS = ("phase", "stance_leg", "step_count", "stairs_ascended", "stairs_descended",
                     "fallen")


class _EventRecorder:
    """Stands in for a Plant's backend and keeps every StepReport's events (the Plant itself
    only counts them)."""

    def __init__(self, backend):
        self.backend = backend
        self.events = []

    def __getattr__(self, name):
        return getattr(self.backend, name)

    def advance(self, *args, **kwargs):
        report = self.backend.advance(*args, **kwargs)
        self.events.extend(report.events)
        return report


def _make_plant(backend: str, parameters: dict | None = None):
    from biped_cosim.components.plant import Plant
    plant = Plant(f"plant_{backend}")
    plant.set_parameters({"backend": backend, **(parameters or {})})
    plant.initialize(0.0)
    recorder = _EventRecorder(plant.backend)
    plant.backend = recorder
    return plant, recorder


def _state_vector(state) -> np.ndarray:
    return np.array([*state.theta, *state.theta_dot, *state.stance_ankle], float)


def run_plant(backend: str, steps: int, inputs=None, walker=None, step: float = MACRO_STEP_S,
              parameters: dict | None = None, torso_torque: float = 0.0) -> dict:
    """Run a Plant for `steps` macro steps: in closed loop with `walker(t, outputs) -> (u,
    request)`, or replaying `inputs` (a list of (u, request)); `torso_torque` (N m) on the
    torso_torque_ext input throughout. Returns the record: inputs, hybrid states and outputs
    after each step, events, wall time per step (s)."""
    plant, recorder = _make_plant(backend, parameters)
    record = {"inputs": [], "states": [], "outputs": [], "step_wall_s": []}
    outputs = plant.get_outputs()
    for n in range(steps):
        t = n * step
        if inputs is not None:
            u, request = inputs[n]
        else:
            u, request = walker(t, outputs)
        plant.set_inputs({**{f"u[{i + 1}]": float(u[i]) for i in range(5)},
                          "lift_off_request": bool(request), "torso_torque_ext": torso_torque})
        start = time.perf_counter()
        plant.do_step(t, step)
        record["step_wall_s"].append(time.perf_counter() - start)
        outputs = plant.get_outputs()
        record["inputs"].append((tuple(float(v) for v in u), bool(request)))
        record["states"].append(plant.hybrid_state)
        record["outputs"].append(outputs)
    record["events"] = list(recorder.events)
    plant.terminate()
    return record


def compare_records(hand: dict, drake: dict) -> dict:
    """Largest state and output differences, discrete mismatches and event-time differences."""
    state_error, output_error, worst_step = 0.0, 0.0, 0
    discrete_mismatches = []
    for n, (a, b) in enumerate(zip(hand["states"], drake["states"])):
        error = float(np.max(np.abs(_state_vector(a) - _state_vector(b))))
        if not np.isfinite(error):
            error = float("inf")
        if error > state_error:
            state_error, worst_step = error, n
        out_a, out_b = hand["outputs"][n], drake["outputs"][n]
        for key, value in out_a.items():
            if key in _DISCRETE_OUTPUTS or isinstance(value, (str, bool)):
                if value != out_b[key]:
                    discrete_mismatches.append(f"step {n}: {key} {value!r} (hand) vs "
                                               f"{out_b[key]!r} (drake)")
            elif isinstance(value, (int, float)):
                output_error = max(output_error, abs(float(value) - float(out_b[key])))
    kinds_hand = [e.kind for e in hand["events"]]
    kinds_drake = [e.kind for e in drake["events"]]
    same_events = kinds_hand == kinds_drake
    if same_events:
        differences = [abs(a.time - b.time) for a, b in zip(hand["events"], drake["events"])]
        event_time_error = max(differences, default=0.0)
    else:
        differences, event_time_error = [], float("inf")
    return dict(state_error=state_error, worst_step=worst_step, output_error=output_error,
                discrete_mismatches=discrete_mismatches, same_events=same_events,
                event_time_differences=differences, event_time_error=event_time_error)


def compare_hybrid_plants(duration: float = DURATION_S, step: float = MACRO_STEP_S,
                          parameters: dict | None = None) -> CheckResult:
    """Hand and Drake hybrid plants over `duration` s of flat-ground walking (see the module).

    `parameters` default to the paper's impact model: the reference walker is not built for
    released rear feet (it falls); `compare_unilateral_transitions` covers the unilateral ones."""
    from biped_cosim.components.reference_gait import ComputedTorqueWalker
    parameters = {"impact_model": "paper"} if parameters is None else parameters
    steps = int(round(duration / step))
    start = time.perf_counter()
    hand = run_plant("hand", steps, walker=ComputedTorqueWalker(), step=step, parameters=parameters)
    hand_wall = time.perf_counter() - start
    start = time.perf_counter()
    drake = run_plant("drake", steps, walker=ComputedTorqueWalker(), step=step,
                      parameters=parameters)
    drake_wall = time.perf_counter() - start
    figures = compare_records(hand, drake)
    torque_difference = max((float(np.max(np.abs(np.subtract(a[0], b[0]))))
                             for a, b in zip(hand["inputs"], drake["inputs"])), default=0.0)
    same_requests = [a[1] for a in hand["inputs"]] == [b[1] for b in drake["inputs"]]

    touchdowns = sum(e.kind == "touchdown" for e in hand["events"])
    lift_offs = sum(e.kind.startswith("lift_off") for e in hand["events"])
    falls = [e for e in hand["events"] + drake["events"] if e.kind == "fall"]
    double_supports = touchdowns + (1 if _initial_phase_double(parameters) else 0)
    completed_double_supports = lift_offs
    enough = touchdowns >= MIN_IMPACTS and completed_double_supports >= MIN_DOUBLE_SUPPORTS
    error = figures["state_error"]
    passed = bool(np.isfinite(error) and error <= STATE_TOLERANCE
                  and figures["event_time_error"] <= EVENT_TIME_TOLERANCE
                  and figures["same_events"] and not figures["discrete_mismatches"]
                  and same_requests and not falls and enough)
    details = {
        "duration_s": duration,
        "macro_step_s": step,
        "macro_steps": steps,
        "torques": "each plant in closed loop with its own "
                   "biped_cosim.components.reference_gait.ComputedTorqueWalker",
        "max_torque_difference_nm": torque_difference,
        "lift_off_requests_match": same_requests,
        "impacts": touchdowns,
        "double_supports": double_supports,
        "completed_double_supports": completed_double_supports,
        "lift_offs_requested": sum(e.kind == "lift_off_request" for e in hand["events"]),
        "lift_offs_by_normal_force": sum(e.kind == "lift_off_force" for e in hand["events"]),
        "falls": [f"{e.time:.6f} s: {e.detail}" for e in falls],
        "event_time_error_s": figures["event_time_error"],
        "event_time_tolerance_s": EVENT_TIME_TOLERANCE,
        "events_match": figures["same_events"],
        "events_hand": [(e.kind, e.time) for e in hand["events"]],
        "events_drake": [(e.kind, e.time) for e in drake["events"]],
        "event_time_differences_s": figures["event_time_differences"],
        "worst_state_step": figures["worst_step"],
        "max_output_difference": figures["output_error"],
        "discrete_mismatches": figures["discrete_mismatches"][:10],
        "wall_time_hand_s": hand_wall,
        "wall_time_drake_s": drake_wall,
        "step_median_ms_hand": 1e3 * statistics.median(hand["step_wall_s"]),
        "step_median_ms_drake": 1e3 * statistics.median(drake["step_wall_s"]),
    }
    return CheckResult(NAME, float(error), STATE_TOLERANCE, passed, details)


def _initial_phase_double(parameters: dict | None) -> bool:
    from biped_cosim.components.plant import PlantParameters
    phase = (parameters or {}).get("initial_phase", PlantParameters().initial_phase)
    return phase == "double"


#: The unilateral transitions' scenarios (flat ground, the reference walker in closed loop):
#: name -> (plant parameters, macro steps, event kinds that must occur on both plants).
UNILATERAL_SCENARIOS = {
    # a small push at 0.715 s: the first touchdown (1.07 s) would pull the rear foot down, so it
    # is released, comes back down 4 ms later (the front foot then leaves) and so on
    "released_rear_foot": (dict(push_torque=15.0, push_start=0.715, push_duration=0.1,
                                impact_duration_s=0.0), 45,
                           ("touchdown", "release_rear", "relanding_rear")),
    # the same touchdown on the default contact (the quarter period of Drake's default stiffness
    # under the landing ankle's effective mass, each plant from its own M and J): the rear
    # foot's load keeps it down, double support follows
    "lasting_impact": (dict(push_torque=15.0, push_start=0.715, push_duration=0.1), 45,
                       ("touchdown", "lift_off_request")),
    # the same touchdown on a fixed impact duration of 7 ms instead of the default sole
    # stiffness's quarter period
    "fixed_duration_impact": (dict(push_torque=15.0, push_start=0.715, push_duration=0.1,
                                   impact_duration_s=0.007), 45,
                              ("touchdown", "lift_off_request")),
    # 300 N m forward on the torso in the initial double support: the front foot unloads at once
    "front_foot_lift_off": (dict(push_torque=300.0, push_start=0.1, push_duration=0.15), 6,
                            ("lift_off_front",)),
}


def compare_unilateral_transitions() -> CheckResult:
    """`hybrid_unilateral`: the hand and Drake plants through the unilateral contacts' transitions
    (a rear foot released at an impact and re-landing, a front foot leaving in double support),
    in closed loop with the reference walker. Falls are allowed (the walker is not built for
    these transitions) but must be the same on both plants: same events in the same order,
    times within EVENT_TIME_TOLERANCE, states within STATE_TOLERANCE, the same discrete state."""
    from biped_cosim.components.reference_gait import ComputedTorqueWalker
    details, passed, worst = {}, True, 0.0
    for name, (parameters, steps, required) in UNILATERAL_SCENARIOS.items():
        parameters = {**parameters, "impact_model": "unilateral"}
        hand = run_plant("hand", steps, walker=ComputedTorqueWalker(), parameters=parameters)
        drake = run_plant("drake", steps, walker=ComputedTorqueWalker(), parameters=parameters)
        figures = compare_records(hand, drake)
        kinds = [e.kind for e in hand["events"]]
        missing = [k for k in required if k not in kinds]
        ok = bool(np.isfinite(figures["state_error"]) and figures["state_error"] <= STATE_TOLERANCE
                  and figures["same_events"] and figures["event_time_error"] <= EVENT_TIME_TOLERANCE
                  and not figures["discrete_mismatches"] and not missing)
        passed = passed and ok
        worst = max(worst, figures["state_error"] if np.isfinite(figures["state_error"])
                    else np.inf)
        details[name] = {
            "parameters": parameters, "macro_steps": steps, "passed": ok,
            "state_error": figures["state_error"],
            "event_time_error_s": figures["event_time_error"],
            "events_match": figures["same_events"], "missing_events": missing,
            "events_hand": [(e.kind, e.time) for e in hand["events"]],
            "events_drake": [(e.kind, e.time) for e in drake["events"]],
            "discrete_mismatches": figures["discrete_mismatches"][:10],
        }
    return CheckResult("hybrid_unilateral", float(worst), STATE_TOLERANCE, passed, details)


#: The step back's start (plant frame, m, m/s): the swing ankle 0.25 m behind the stance ankle and
#: 1 cm above the ground, coming down at 0.3 m/s; the hip 5 cm ahead of the ankle, 0.97 m up.
STEP_BACK_SWING = ((-0.25, 0.01), (0.0, -0.3))
STEP_BACK_STEPS = 4


def step_back_inputs() -> tuple[dict, list]:
    """(plant parameters, replayed inputs) of the step back: single support, the torques that keep
    the stance leg and torso still and press the swing foot down at 3 m/s^2, held throughout."""
    from biped_cosim.components.plant import standing_posture
    from biped_cosim.core.biped_model import BipedModel

    model = BipedModel()
    (x, z), velocity = STEP_BACK_SWING
    theta = np.array(standing_posture(x, 0.05, 0.97, front_z=z))
    jacobian = model.swing_ankle_jacobian(theta)
    theta_dot = np.zeros(5)
    theta_dot[3:] = np.linalg.solve(jacobian[:, 3:], np.asarray(velocity, float))
    theta_ddot = np.zeros(5)
    theta_ddot[3:] = np.linalg.solve(jacobian[:, 3:], np.array([0.0, -3.0])
                                     - model.swing_ankle_jdot_v(theta, theta_dot))
    u = model.inverse_dynamics(theta, theta_dot, theta_ddot)
    parameters = dict(initial_phase="single", initial_theta=tuple(float(v) for v in theta),
                      initial_theta_dot=tuple(float(v) for v in theta_dot), impact_model="paper")
    return parameters, [(tuple(float(v) for v in u), False)] * STEP_BACK_STEPS


def compare_step_back() -> CheckResult:
    """`hybrid_step_back`: the hand and Drake plants through a step back (docs/nmpc.md 4g): a
    swing foot coming down behind the stance foot, map (4), double support on the landed foot
    (the labels exchanged), under map (4) contacts. Same events in the same order, times within
    EVENT_TIME_TOLERANCE, states within STATE_TOLERANCE, the same discrete state."""
    parameters, inputs = step_back_inputs()
    hand = run_plant("hand", STEP_BACK_STEPS, inputs=inputs, parameters=parameters)
    drake = run_plant("drake", STEP_BACK_STEPS, inputs=inputs, parameters=parameters)
    figures = compare_records(hand, drake)
    kinds = [e.kind for e in hand["events"]]
    landed = "relanding_rear" in kinds
    ok = bool(landed and np.isfinite(figures["state_error"])
              and figures["state_error"] <= STATE_TOLERANCE and figures["same_events"]
              and figures["event_time_error"] <= EVENT_TIME_TOLERANCE
              and not figures["discrete_mismatches"])
    details = {"parameters": parameters, "macro_steps": STEP_BACK_STEPS, "landed": landed,
               "event_time_error_s": figures["event_time_error"],
               "events_hand": [(e.kind, e.time) for e in hand["events"]],
               "events_drake": [(e.kind, e.time) for e in drake["events"]],
               "discrete_mismatches": figures["discrete_mismatches"][:10]}
    return CheckResult("hybrid_step_back", float(figures["state_error"]), STATE_TOLERANCE, ok,
                       details)
