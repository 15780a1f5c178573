"""The NMPC controller: the pure controller (`Nmpc`) and its co-simulation component (`Controller`).

Every 30 ms the controller reads the measured state (absolute angles, stance ankle pinned), the
phase and the stair sensor, solves the OCP of that phase (`ocp.PhaseOcp`, built once per phase)
from the shifted previous solution and applies the first torque. No trajectory is planned
off-line: gait, step length and speed come out of the cost and the constraints of every solve.

On a failed solve, or in real-time use (`deadline_ms` > 0) a solve slower than its deadline, the
next torque of the previous plan is applied (the shifted plan), and `solver_failures` counts it.
In simulation (the default, no deadline) nothing depends on the wall clock: the solver's own
status and iteration budget decide the fallback, so a run gives the same result on any load.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from biped_cosim.core import rbf
from biped_cosim.core.biped_model import BipedModel, relabel
from biped_cosim.interface.component import (Component, ComponentError, ComponentStepError, Port,
                                             vector_ports)
from biped_cosim.components.controller.delay import OneStepPredictor
from biped_cosim.components.controller.disturbance import DisturbanceEstimator
from biped_cosim.components.controller.lift_off import DoubleSupportState, lift_off_requested
from biped_cosim.components.controller.ocp import DOUBLE_SUPPORT, LAYOUT, SINGLE_SUPPORT, PhaseOcp
from biped_cosim.components.controller.touchdown import impact_maps_ahead, touchdown_maps
from biped_cosim.components.controller.settings import FRONT_MIN_FORCE_FRACTION, NmpcSettings
from biped_cosim.components.controller.solver import (STATUS_FAILED, STATUS_LATE,
                                                      STATUS_NOT_CONVERGED, STATUS_OK,
                                                      make_solver)
from biped_cosim.components.controller.safety import TorqueProjection
from biped_cosim.components.controller.terrain_view import NO_CORNER_Z, StairReading, TerrainView
from biped_cosim.core.robot import RobotParameters

#: at most this many SQP iterations right after a phase change (cold start; stops when converged)
TRANSITION_ITERATIONS = 30
#: m: the foothold target is the COM's capture point plus this (step placement, foothold_weight);
#: minus this with lift_off_rule = "at_impact", so that the new stance leg can carry the COM over
#: it after the leg exchange (the capture point past its ankle)
FOOTHOLD_OFFSET_M = 0.10
#: v_ref is multiplied by this while a lower tread is ahead or aimed at, or the swing foot leaves a
#: higher tread (descending, the COM must not pass the stance toe before the foot is down)
DESCENDING_SPEED_FACTOR = 0.7
#: deg: stepping up, theta1's upper limit is the measured theta1 plus this (a funnel), between
#: Table 2's limit and stepping_theta1_max_deg
THETA1_FUNNEL_MARGIN_DEG = 1.0
#: m/s: v_ref of the progress term (com_velocity_weight; Herdt et al. 2010), times
#: DESCENDING_SPEED_FACTOR while descending
COM_VELOCITY_REFERENCE_MPS = 0.35
#: m: touchdown_torque: the torque for after a touchdown is solved while the swing heel is ahead of
#: the stance ankle, below TOUCHDOWN_TORQUE_HEIGHT_M above its destination's height, and either the
#: plan lands it before node 1 or it is below TOUCHDOWN_NEAR_M now (a foot falling faster than
#: planned)
TOUCHDOWN_TORQUE_HEIGHT_M = 0.05
TOUCHDOWN_NEAR_M = 0.02
#: double support after a step back or while the COM moves back: the front foot's least normal
#: force / weight (instead of settings.FRONT_MIN_FORCE_FRACTION), so that the CoP can go back
#: nearly to the rear heel
FRONT_RELIEVED_FORCE_FRACTION = 0.05


@dataclass
class ControlOutput:
    u: np.ndarray
    lift_off_request: bool
    status: int
    solve_ms: float
    cost: float
    lyapunov: float
    plan: dict = field(default_factory=dict)
    #: touchdown_torque: the torque for after a touchdown within the step (the phase and labels
    #: after it), when one may come
    touchdown_u: np.ndarray | None = None


class Nmpc:
    """The controller without ports: `step(...)` -> `ControlOutput`."""

    def __init__(self, settings: NmpcSettings | None = None, robot: RobotParameters | None = None):
        self.settings = settings or NmpcSettings()
        self.robot = robot or RobotParameters()
        self.model = BipedModel(self.robot)
        self.weight = self.robot.total_mass_kg * self.robot.gravity_mps2
        self.ocps = {phase: PhaseOcp(self.settings, phase, self.robot)
                     for phase in (SINGLE_SUPPORT, DOUBLE_SUPPORT)}
        self.solvers = {phase: make_solver(ocp) for phase, ocp in self.ocps.items()}
        self.projection = TorqueProjection(self.settings, self.model)
        #: the identifier's RBF network (core/rbf.py), read by the "rbf" predictor; the
        #: Controller sets it from its rbf[...] inputs before every step
        self.network = np.zeros(rbf.NETWORK_SIZE)
        #: the external disturbance estimate (disturbance.py) for the torque projection, in the
        #: labelling being solved
        self.disturbance_estimator = DisturbanceEstimator(self.model, self.settings.dt)
        self.disturbance = np.zeros(5)
        # cold starts (phase changes) may iterate longer; their solvers use the main solvers'
        # (compiled) functions and keep their own QP hot starts
        if self.settings.solver == "sqp-rti":
            from biped_cosim.components.controller.solver import RealTimeIteration
            self.cold_solvers = {phase: RealTimeIteration(ocp, TRANSITION_ITERATIONS,
                                                          like=self.solvers[phase])
                                 for phase, ocp in self.ocps.items()}
        elif self.settings.solver == "sqp":
            from biped_cosim.components.controller.solver import SqpMethod
            self.cold_solvers = {phase: SqpMethod(ocp, max(TRANSITION_ITERATIONS,
                                                           self.settings.sqp_max_iter),
                                                  like=self.solvers[phase])
                                 for phase, ocp in self.ocps.items()}
        else:
            self.cold_solvers = self.solvers
        self.reset()

    def reset(self) -> None:
        self.terrain = TerrainView(self.settings, self.robot.foot_length_m)
        self.disturbance_estimator.set_state(None)
        self.disturbance = np.zeros(5)
        self.memory = {
            "phase": None, "stance_x": None, "w": None, "lam": None,
            "swing_start_z": None, "failures": 0, "solve_ms": [],
        }

    # -- state ---------------------------------------------------------------------------------
    def get_state(self) -> dict:
        """The controller's state (its warm start included). The QP solvers' hot starts cannot be
        saved: they are reset here and in `set_state`, so that a restored run continues exactly
        as the run did after this call (a reset changes a solve by round-off)."""
        self._reset_solver_memory()
        return {"memory": copy.deepcopy(self.memory), "terrain": self.terrain.get_state(),
                "disturbance": copy.deepcopy(self.disturbance_estimator.get_state())}

    def _reset_solver_memory(self) -> None:
        for solver in {id(s): s for s in (*self.solvers.values(),
                                          *self.cold_solvers.values())}.values():
            solver.reset_memory()
        self.projection.reset_memory()

    def set_state(self, state: dict) -> None:
        self._reset_solver_memory()
        self.memory = copy.deepcopy(state["memory"])
        self.terrain.set_state(state["terrain"])
        self.disturbance_estimator.set_state(copy.deepcopy(state.get("disturbance")))

    @property
    def foothold_offset_m(self) -> float:
        """The foothold target's offset from the capture point (m; FOOTHOLD_OFFSET_M)."""
        at_impact = self.settings.lift_off_rule == "at_impact"
        return -FOOTHOLD_OFFSET_M if at_impact else FOOTHOLD_OFFSET_M

    @property
    def failures(self) -> int:
        return self.memory["failures"]

    def summary(self) -> dict:
        times = np.asarray(self.memory["solve_ms"], dtype=float)
        if times.size == 0:
            stats = {"median": 0.0, "p95": 0.0, "max": 0.0}
        else:
            stats = {"median": float(np.median(times)), "p95": float(np.percentile(times, 95)),
                     "max": float(times.max())}
        return {"nmpc_solve_ms": stats, "solver_failures": int(self.memory["failures"])}

    # -- one control step ------------------------------------------------------------------------
    def parameters(self, theta, theta_dot, phase: int, reading: StairReading,
                   model_p: np.ndarray | None = None, swing_start_z: float | None = None,
                   remember: bool = True) -> np.ndarray:
        """The NLP parameter vector of this step (`remember`: record the reading's treads)."""
        st = self.settings
        if remember:
            self.terrain.update(reading)
        p = self.model.p if model_p is None else np.asarray(model_p, dtype=float)
        points = self.model.points(theta)
        front_z = points["ankle_swing"][1] if phase == DOUBLE_SUPPORT else None
        destination = None
        if phase == SINGLE_SUPPORT:
            destination = self._destination(theta, theta_dot, reading, points)
        terrain = self.terrain.parameters(reading, swing_start_z, points["hip"][1], front_z,
                                          destination)
        offset = -FOOTHOLD_OFFSET_M if destination == "behind" else self.foothold_offset_m
        terrain.update(v_ref=COM_VELOCITY_REFERENCE_MPS, w_v=st.com_velocity_weight,
                       w_f=st.foothold_weight, xi_offset=offset,
                       w_td=st.foothold_weight, lift_flag=0.0, td_enable=1.0)
        if phase == SINGLE_SUPPORT:
            terrain["lift_flag"] = self._lift_flag(theta, theta_dot, reading)
        if destination == "behind":  # a step back: the step, not the COM's progress, comes first
            terrain["v_ref"] = 0.0
        if phase == DOUBLE_SUPPORT and (self.memory.get("stepped_back") or float(
                self.model.com_velocity(theta, theta_dot)[0]) < 0.0):
            # after a step back (the front foot is the old stance foot) or while the COM moves
            # back, the front foot need not stay loaded: the CoP may go back to the rear heel
            terrain["front_relief"] = FRONT_MIN_FORCE_FRACTION - FRONT_RELIEVED_FORCE_FRACTION
        if (phase == SINGLE_SUPPORT and st.stair_swing_rules
                and terrain["dest_z"] < -1e-3 and terrain["corner1_z"] > NO_CORNER_Z + 1.0
                and min(points["ankle_swing"][0], points["knee_swing"][0])
                > terrain["corner1_x"] + st.edge_margin_m):
            # stepping down past the stance tread's rear corner: (14) for it would keep the swing
            # ankle above the stance tread (docs/nmpc.md 4b, the rear corner release)
            terrain["corner1_z"] = NO_CORNER_Z
        if (phase == SINGLE_SUPPORT and st.stair_swing_rules and terrain["dest_z"] < 1e-3
                and terrain["y_start"] > 1e-3
                and points["ankle_swing"][0] > terrain["corner1_x"] + st.edge_margin_m):
            # leaving a higher tread for the stance tread or a lower one, the heel past the stance
            # tread's rear edge: the lift half's y0 and H_m from the stance tread (below the tread
            # it left, (12) would hold the foot still; docs/nmpc.md 4b)
            terrain["y_start"] = 0.0
            terrain["h_apex"] = st.swing_apex_m
        from_above = (phase == SINGLE_SUPPORT and swing_start_z is not None
                      and swing_start_z > reading.stance_z + 1e-3)
        if terrain["dest_z"] < -1e-3 or reading.ahead_z < reading.stance_z - 1e-3 or from_above:
            # a lower tread ahead or aimed at, or the swing foot leaving a higher tread: slower
            # (docs/nmpc.md, descending)
            terrain["v_ref"] *= DESCENDING_SPEED_FACTOR
        from_below = (phase == SINGLE_SUPPORT and swing_start_z is not None
                      and swing_start_z < reading.stance_z - 1e-3)
        front_higher = phase == DOUBLE_SUPPORT and front_z is not None and front_z > 1e-3
        low = np.deg2rad(np.array(st.theta_min_deg, dtype=float))
        high = np.deg2rad(np.array(st.theta_max_deg, dtype=float))
        if terrain["dest_z"] < -1e-3:  # stepping down: the stance shank may lean further
            high[0] = max(high[0], np.deg2rad(st.stepping_theta1_max_deg))
        if from_below or front_higher or theta[0] > high[0]:
            # stepping up the stance shank may lean as it landed, and a shank past its limit is
            # not thrown back by the limit's L1 penalty: a funnel, the limit starts where the
            # shank is (plus a margin), capped
            funnel = min(float(theta[0]) + np.deg2rad(THETA1_FUNNEL_MARGIN_DEG),
                         np.deg2rad(st.stepping_theta1_max_deg))
            high[0] = max(high[0], funnel)
        return LAYOUT.pack(theta, theta_dot, p, terrain, limits=(low, high), network=self.network)

    def _destination(self, theta, theta_dot, reading, points) -> str:
        """The tread the swing foot aims at: the one whose landing window holds the foothold target
        (capture point + offset, from the measured state) at the start of the swing, then kept
        (a destination that changes mid-swing moves y0 and H_m of (12)-(13) under the foot), except
        while a higher tread is ahead and the heel is behind the stance ankle (the capture point
        grows as the COM speeds up after lift-off); it only moves on to the next tread once the heel
        is past the stance tread's window. A step back ("behind", `_steps_back`) is chosen at any
        time of the swing and kept until the touchdown."""
        mem = self.memory
        capture_x = self._capture_point_x(theta, theta_dot, points)
        if self._steps_back(reading, capture_x) or (
                mem.get("destination") == "behind" and mem.get("destination_stance")
                == reading.stance_x):
            mem["destination"], mem["destination_stance"] = "behind", reading.stance_x
            return "behind"
        kept = (mem.get("destination") is not None
                and mem.get("destination_stance") == reading.stance_x)
        if kept and reading.ahead_z > reading.stance_z + 1e-3 and points["ankle_swing"][0] <= 0.0:
            kept = False  # a higher tread ahead: chosen afresh while the heel is behind the ankle
        if kept:
            low, high = self.terrain.landing_windows(reading)["here"]
            if mem["destination"] == "here" and points["ankle_swing"][0] > high:
                mem["destination"] = "ahead"  # already past the stance tread's window
            return mem["destination"]
        target = capture_x + self.foothold_offset_m
        mem["destination"] = self.terrain.choose_destination(reading, target)
        mem["destination_stance"] = reading.stance_x
        return mem["destination"]

    def _capture_point_x(self, theta, theta_dot, points) -> float:
        """The COM's instantaneous capture point x + xdot / omega, omega = sqrt(g / z_COM),
        relative to the stance ankle (m)."""
        com = points["com"]
        com_vx = float(self.model.com_velocity(theta, theta_dot)[0])
        omega = np.sqrt(self.robot.gravity_mps2 / max(float(com[1]), 0.3))
        return float(com[0]) + com_vx / omega

    def _steps_back(self, reading: StairReading, capture_x: float) -> bool:
        """Step placement (foothold_weight > 0) steps back when the capture point is behind the
        stance foot's rearmost CoP (its heel plus cop_margin_m), so that no stance torque can
        bring the COM forward over the foot, and the stance tread has room behind the foot
        (`TerrainView.step_back_window`). Pratt et al. 2006: the foot must go to the capture
        point; behind the foot is where it is after a backward push."""
        if self.settings.foothold_weight <= 0.0 or capture_x >= self.settings.cop_margin_m:
            return False
        low, high = self.terrain.step_back_window(reading)
        return high >= low

    def _set_touchdown_maps(self, ocp, w, P, theta, theta_dot) -> None:
        """P's touchdown maps: at the measured state (node 0) and at w's prediction of node 1 (and,
        impact_model "unilateral", of the nodes ahead)."""
        values = ocp.evaluate(w, P)
        qs, vs = np.asarray(values[1]), np.asarray(values[2])
        P[LAYOUT.slices["touchdown"]] = touchdown_maps(self.model, theta, theta_dot, qs[:, 1],
                                                       vs[:, 1])
        if self.settings.impact_model == "unilateral":
            P[LAYOUT.slices["impact_ahead"]] = impact_maps_ahead(self.model, qs.T, vs.T)

    def _near_touchdown(self, theta, P, height: float = 0.03) -> bool:
        """The swing heel is ahead of the stance ankle and within `height` of its destination."""
        ankle = self.model.points(theta)["ankle_swing"]
        dest_z = float(P[LAYOUT.slices["dest_z"]][0])
        return ankle[0] > 0.0 and ankle[1] - dest_z < height

    def _lift_flag(self, theta, theta_dot, reading) -> float:
        """1.0 when the swing foot rests on a tread behind the stance foot (just lifted off)."""
        ankle = self.model.points(theta)["ankle_swing"]
        velocity = self.model.swing_ankle_jacobian(theta) @ theta_dot
        tread = self.terrain.tread_below(reading.stance_x + ankle[0])
        resting = tread is not None and (reading.stance_z + ankle[1] - tread.z) < 2e-3 \
            and abs(velocity[1]) < 0.05 and ankle[0] < 0.0
        return float(resting)

    def step(self, theta, theta_dot, phase: int, reading: StairReading,
             model_p: np.ndarray | None = None) -> ControlOutput:
        """One control step: the torque to hold over the next dt (and the lift-off request)."""
        theta = np.asarray(theta, dtype=float)
        theta_dot = np.asarray(theta_dot, dtype=float)
        if phase not in (SINGLE_SUPPORT, DOUBLE_SUPPORT):
            raise ValueError(f"phase must be 0 or 1, got {phase!r}")
        self.terrain.update(reading)
        self.disturbance = self.disturbance_estimator.estimate(theta, theta_dot, phase, reading,
                                                               self.terrain)
        out = self._phase_step(theta, theta_dot, phase, reading, model_p)
        self.disturbance_estimator.record(theta, theta_dot, phase, reading, out.u,
                                          out.lift_off_request, out.touchdown_u is not None)
        return out

    def _phase_step(self, theta, theta_dot, phase: int, reading: StairReading,
                    model_p) -> ControlOutput:
        """`step` after the disturbance estimate: single support (with the torque for after a
        touchdown), or double support (with the lift-off rule and the single support after it)."""
        st = self.settings
        mem = self.memory
        if phase == SINGLE_SUPPORT:
            mem["stepped_back"] = False
            out = self._solve(SINGLE_SUPPORT, theta, theta_dot, reading, model_p)
            heights = self._touchdown_heights(out, theta) if st.touchdown_torque else None
            if heights is not None:
                self._add_touchdown_torque(out, theta, theta_dot, reading, model_p, heights)
            mem["solve_ms"].append(out.solve_ms)
            return out
        if mem.get("destination") == "behind":  # this double support follows a step back
            mem["destination"], mem["stepped_back"] = None, True
        out = self._solve(DOUBLE_SUPPORT, theta, theta_dot, reading, model_p)
        total_ms = out.solve_ms
        new_reading = self._reading_after_lift_off(theta, reading)
        if self._lift_off_now(out, theta, theta_dot, new_reading):
            # the plant lifts the rear foot at the start of this step and holds our torque in the
            # single support that follows: solve that OCP for the relabelled state
            new_theta, new_theta_dot = relabel(theta, theta_dot)
            saved = copy.deepcopy(mem)
            # start from the double-support plan's accelerations, relabelled (a permutation)
            acc_guess = np.asarray(out.plan["w"])[:5 * st.Np].reshape(st.Np, 5)[:, ::-1].T
            measured_labels = self.disturbance
            self.disturbance = measured_labels[::-1]  # the relabelled state's
            ssp = self._solve(SINGLE_SUPPORT, new_theta, new_theta_dot, new_reading, model_p,
                              swing_start_z=reading.stance_z, remember=False,
                              acc_guess=acc_guess)
            self.disturbance = measured_labels
            total_ms += ssp.solve_ms
            if ssp.status in (STATUS_OK, STATUS_NOT_CONVERGED) and ssp.plan:
                ssp.lift_off_request = True
                ssp.solve_ms = total_ms
                mem["solve_ms"].append(total_ms)
                return ssp
            self.memory = saved  # no usable single-support torque: stay in double support
            mem = self.memory
        out.solve_ms = total_ms
        mem["solve_ms"].append(total_ms)
        return out

    def _add_touchdown_torque(self, out: ControlOutput, theta, theta_dot, reading, model_p,
                              heights: tuple[float, float]) -> None:
        """`out.touchdown_u`: the torque for after a touchdown within this step, solved at the
        touchdown state (`_touchdown_state`): the double-support OCP after the pinned impact (4),
        or, with lift_off_rule = "at_impact" where map (4) would pull the rear foot, the
        single-support OCP of the released, relabelled state (the new stance leg). The memory is
        kept as it was (the plant's next state tells which way the step went)."""
        theta, theta_dot = self._touchdown_state(out, theta, theta_dot, heights)
        v_plus, impulse = self.model.impact_map(theta, theta_dot)
        saved = copy.deepcopy(self.memory)
        if (self.settings.lift_off_rule == "at_impact"
                and self.model.rear_impact_impulse(theta, theta_dot, v_plus, impulse)[1] < 0.0):
            released, _, _ = self.model.released_impact_map(theta, theta_dot)
            new_theta, new_theta_dot = relabel(theta, released)
            after = self._solve(SINGLE_SUPPORT, new_theta, new_theta_dot,
                                self._reading_after_lift_off(theta, reading), model_p,
                                swing_start_z=reading.stance_z, remember=False)
        else:
            after = self._solve(DOUBLE_SUPPORT, theta, v_plus, reading, model_p, remember=False)
        self.memory = saved
        out.solve_ms += after.solve_ms
        if after.status in (STATUS_OK, STATUS_NOT_CONVERGED) and after.plan:
            out.touchdown_u = after.u

    def _touchdown_heights(self, out: ControlOutput, theta) -> tuple[float, float] | None:
        """If a touchdown may come within this step (TOUCHDOWN_TORQUE_HEIGHT_M, TOUCHDOWN_NEAR_M):
        the swing heel's height (m) above its destination's height now and at the plan's node 1;
        else None."""
        if not out.plan:
            return None
        ankle = self.model.points(theta)["ankle_swing"]
        dest_z = float(out.plan["P"][LAYOUT.slices["dest_z"]][0])
        now = float(ankle[1]) - dest_z
        backward = float(out.plan["P"][LAYOUT.slices["direction"]][0]) < 0.0
        if ankle[0] <= 0.0 or now >= TOUCHDOWN_TORQUE_HEIGHT_M or backward:
            return None
        then = float(self.model.points(np.asarray(out.plan["q"])[:, 1])["ankle_swing"][1]) - dest_z
        return (now, then) if then <= 0.0 or now < TOUCHDOWN_NEAR_M else None

    def _touchdown_state(self, out: ControlOutput, theta, theta_dot, heights):
        """Where the plan's swing heel reaches its destination's height within this step (heights:
        now and at node 1): the state linear between the measured one and the plan's node 1; else
        the measured state."""
        q, v = np.asarray(out.plan["q"]), np.asarray(out.plan["v"])
        now, then = heights
        if now > 0.0 >= then:
            s = now / (now - then)
            return (1 - s) * theta + s * q[:, 1], (1 - s) * theta_dot + s * v[:, 1]
        return theta, theta_dot

    def _lift_off_now(self, out: ControlOutput, theta, theta_dot,
                      reading_after: StairReading) -> bool:
        """The lift-off rule (lift_off.py) at the measured state, under this step's double-support
        plan; `reading_after` is what the sensor will report after the lift-off
        (`_reading_after_lift_off`): the swing then steps up if the front foot's tread has no room
        for a step and the tread ahead of it is higher."""
        if not out.plan:
            return False
        points = self.model.points(theta)
        step_up_next = self.terrain.steps_up_next(reading_after)
        com_vx = float(self.model.com_velocity(theta, theta_dot)[0])
        state = DoubleSupportState(float(out.plan["force"][1, 0]), self.weight,
                                   float(points["com"][0]), float(points["ankle_swing"][0]),
                                   com_vx,
                                   float(points["com"][1] - points["ankle_swing"][1]),
                                   self.robot.gravity_mps2, float(points["ankle_swing"][1]),
                                   step_up_next)
        return lift_off_requested(self.settings, state)

    def _reading_after_lift_off(self, theta, reading: StairReading) -> StairReading:
        """What the stair sensor will report once the front foot is the stance foot: the tread
        under it from memory; the tread after it if known, else (for this one step) its
        continuation."""
        front = self.model.points(theta)["ankle_swing"]
        x = reading.stance_x + float(front[0])
        tread = self.terrain.tread_below(x)
        if tread is None:
            return StairReading(x, reading.stance_z + float(front[1]), reading.ahead_z,
                                reading.ahead_x + reading.ahead_depth, reading.ahead_z,
                                reading.ahead_x + reading.ahead_depth, 1000.0)
        following = [t for t in self.terrain.treads if abs(t.x_start - tread.x_end) < 1e-6]
        if following:
            nxt = following[0]
            return StairReading(x, tread.z, tread.z, tread.x_end, nxt.z, nxt.x_start,
                                nxt.x_end - nxt.x_start)
        return StairReading(x, tread.z, tread.z, tread.x_end, tread.z, tread.x_end, 1000.0)

    def _solve(self, phase: int, theta, theta_dot, reading: StairReading, model_p=None,
               swing_start_z: float | None = None, remember: bool = True,
               acc_guess: np.ndarray | None = None) -> ControlOutput:
        """Solve the OCP of `phase` from the shifted previous solution (or cold) and apply the
        fallback on a failure. Updates the warm start memory."""
        st = self.settings
        mem = self.memory
        new_stance = mem["stance_x"] is None or abs(reading.stance_x - mem["stance_x"]) > 1e-6
        continuing = mem["phase"] == phase and not new_stance and mem["w"] is not None
        if phase == SINGLE_SUPPORT and not continuing:
            if swing_start_z is None:
                ankle = self.model.points(theta)["ankle_swing"]
                swing_start_z = reading.stance_z + float(ankle[1])
            mem["swing_start_z"] = swing_start_z
        ocp = self.ocps[phase]
        P = self.parameters(theta, theta_dot, phase, reading, model_p, mem["swing_start_z"],
                            remember)
        if continuing:
            guess, lam = ocp.shifted(mem["w"]), mem["lam"]
            solver = self.solvers[phase]
        else:
            hold = mem.get("last_u") if phase == DOUBLE_SUPPORT else None
            guess, lam = ocp.initial_guess(theta, theta_dot, P, hold), None
            if acc_guess is not None:
                parts = ocp.split(guess)
                guess = ocp.consistent(ocp.join(acc_guess, parts.get("lam"), parts["s"],
                                                parts["sigma"], parts["t"], parts["c"],
                                                parts["e"]), P)
            solver = self.cold_solvers[phase]
        if phase == SINGLE_SUPPORT:
            # the touchdown maps: at the measured state and at the guess's prediction of node 1
            self._set_touchdown_maps(ocp, guess, P, theta, theta_dot)
        self.last_problem = (phase, P, guess, lam)  # for diagnostics only (not part of the state)
        result = solver.solve(P, guess, lam)
        if phase == SINGLE_SUPPORT and result.usable and self._near_touchdown(theta, P):
            # the node-1 touchdown maps were evaluated at the guess: refresh them at the solution's
            # own prediction of node 1 and solve again from it (the touchdown rows depend on them)
            self._set_touchdown_maps(ocp, result.w, P, theta, theta_dot)
            again = self.solvers[phase].solve(P, result.w, result.lam_g)
            again.time_ms += result.time_ms
            result = again if again.usable else result
        status = result.status
        if result.usable and 0.0 < st.deadline_ms < result.time_ms:
            status = STATUS_LATE  # real-time use only: the wall clock decides
        plan = None
        if result.usable and status != STATUS_LATE:
            plan = self._plan(ocp, result.w, P)
            if not np.all(np.isfinite(plan["u"])):
                status, plan = STATUS_FAILED, None
        if plan is not None:
            mem["w"], mem["lam"] = result.w, result.lam_g
            u = plan["u"][:, 0]
        else:
            # fallback: the shifted previous plan, applied as its ACCELERATIONS through the
            # inverse dynamics at the measured state (its stored torques belong to the predicted
            # state and are inconsistent with the present one)
            mem["failures"] += 1
            if continuing:
                values = ocp.evaluate(guess, P)
                u = np.asarray(values[0])[:, 0]
                mem["w"] = guess
            else:
                u = np.asarray(mem.get("last_u") or np.zeros(5))
                mem["w"] = None
            mem["lam"] = None
            if status not in (STATUS_FAILED, STATUS_LATE):
                status = STATUS_FAILED
        u = self._project(u, theta, theta_dot, phase, P)
        u = np.clip(u, -st.torque_limit_nm, st.torque_limit_nm)
        mem["last_u"] = u.tolist()
        mem["phase"], mem["stance_x"] = phase, reading.stance_x
        cost = plan["cost"] if plan is not None else float("nan")
        lyapunov = plan["lyapunov"] if plan is not None else float("nan")
        return ControlOutput(u, False, status, result.time_ms, cost, lyapunov, plan or {})

    def _project(self, u, theta, theta_dot, phase: int, P) -> np.ndarray:
        """`u` projected onto the OCP's own constraints at the measured state (safety.py)."""
        lift = phase == SINGLE_SUPPORT and bool(P[LAYOUT.slices["lift_flag"]][0] > 0.5)
        td_map = None
        if phase == SINGLE_SUPPORT and self._near_touchdown(theta, P, 0.02):
            td_map = np.asarray(P[LAYOUT.slices["touchdown"]])[:24]
        u, changed = self.projection.project(u, theta, theta_dot, phase, lift, td_map,
                                             float(P[LAYOUT.slices["front_relief"]][0]),
                                             self.disturbance)
        self.memory["projections"] = self.memory.get("projections", 0) + int(changed)
        return u

    def _plan(self, ocp: PhaseOcp, w, P) -> dict:
        names = ocp.evaluate.name_out()
        values = ocp.evaluate(w, P)
        out = {}
        for name, value in zip(names, values):
            array = np.asarray(value, dtype=float)
            out[name] = float(array.ravel()[0]) if array.size == 1 else array
        out["w"] = np.asarray(w)
        out["P"] = np.asarray(P)
        return out


# -- the component ----------------------------------------------------------------------------
_STAIR_INPUTS = (
    ("stance_tip_x", "stance ankle (tip) x, world"),
    ("stance_tip_z", "stance ankle (tip) z, world"),
    ("tread_here_z", "height of the tread under the stance foot"),
    ("tread_here_end_x", "front edge x of the tread under the stance foot"),
    ("tread_ahead_z", "height of the next tread"),
    ("tread_ahead_x", "start x (riser) of the next tread"),
    ("tread_ahead_depth", "depth of the next tread"),
)


_RBF_INPUTS = tuple(f"rbf[{i}]" for i in range(1, rbf.NETWORK_SIZE + 1))


class Controller(Component):
    """The NMPC as a co-simulation component (instance name `controller` in the scenarios).

    Inputs: theta[1..5] (rad), theta_dot[1..5] (rad/s), phase (0 single, 1 double support), the
    stance tip and the stair sensor (m, world). Outputs: u[1..5] (N.m), lift_off_request,
    solve_time_ms, solver_status (0 ok, 1 not converged, 2 failed, 3 late), solver_failures
    (cumulative), cost, lyapunov_value (V of (23)). Parameters: `NmpcSettings`.
    """

    Parameters = NmpcSettings
    input_delay_parameter = "input_delay_steps"
    required_inputs = ("theta", "theta_dot")  # the measured state: zeros are a singular pose
    recommended_inputs = {"phase": "the controller assumes single support throughout",
                          "tread_ahead_x": "the controller sees no stairs (the stair sensor)"}
    signal_ports = (
        *vector_ports("theta", 5, "input", "rad", "absolute link angle"),
        *vector_ports("theta_dot", 5, "input", "rad/s", "absolute link angular velocity"),
        Port("phase", "input", "Integer", "", 0, "0 single support, 1 double support", 0, 1),
        *(Port(name, "input", "Real", "m", 0.0, text) for name, text in _STAIR_INPUTS),
        *vector_ports("rbf", rbf.NETWORK_SIZE, "input", "",
                      'the identifier\'s RBF network (core/rbf.py), used with model = "rbf"'),
        *vector_ports("u", 5, "output", "N.m", "joint torque"),
        Port("lift_off_request", "output", "Boolean", "", False,
             "true: end double support (lift the rear foot) at the end of this step"),
        *vector_ports("u_touchdown", 5, "output", "N.m", "torque for after a touchdown within "
                      "this step (the phase and labels after it; touchdown_torque)"),
        Port("u_touchdown_valid", "output", "Boolean", "", False,
             "true: u_touchdown holds a torque for this step"),
        Port("solve_time_ms", "output", "Real", "ms", 0.0, "wall time of this step's solve"),
        Port("solver_status", "output", "Integer", "", 0,
             "0 ok, 1 not converged, 2 failed (fallback), 3 late (fallback)"),
        Port("solver_failures", "output", "Integer", "", 0, "failed or late solves so far"),
        Port("cost", "output", "Real", "1", 0.0, "optimal cost of this step's OCP"),
        Port("lyapunov_value", "output", "Real", "1", 0.0,
             "V of (23): the normalised ZMP terms summed over the horizon"),
    )

    def _initialize(self, start_time: float) -> None:
        self.nmpc = Nmpc(self.parameters)
        self.predictor = OneStepPredictor() if self.parameters.input_delay_steps else None
        self.sent = False  # a torque has been sent (the one the plant holds over the next step)
        if self.parameters.model == "rbf" and not any(self._network()):
            raise ComponentError(
                f'{self.name}: model = "rbf" needs the identifier\'s network on the inputs '
                f'rbf[1..{rbf.NETWORK_SIZE}] (connect "identifier.rbf -> controller.rbf"; '
                f'configs/biped_base.toml does); they are all zero')
        if self.inputs_given:
            # FMI semantics: the outputs after initialisation follow from the inputs given, so the
            # plant's first step gets this state's torques rather than the zero start values
            self._do_step(start_time, 0.0)

    def _do_step(self, current_time: float, step_size: float) -> None:
        theta = [self.inputs[f"theta[{i}]"] for i in range(1, 6)]
        theta_dot = [self.inputs[f"theta_dot[{i}]"] for i in range(1, 6)]
        reading = StairReading.from_inputs(self.inputs)
        phase = int(self.inputs["phase"])
        if self.parameters.model == "rbf":
            self.nmpc.network = self._network()
        if self.predictor is not None and self.sent:
            theta, theta_dot, phase, reading = self._predicted(theta, theta_dot, phase, reading)
        try:
            out = self.nmpc.step(theta, theta_dot, phase, reading)
        except np.linalg.LinAlgError as error:
            raise ComponentStepError(
                f"{self.name}: the model cannot be evaluated at the measured state theta = "
                f"{np.round(theta, 4).tolist()} rad, phase {self.inputs['phase']} "
                f"(a kinematic singularity, e.g. straight legs: {error})") from error
        for i in range(5):
            self.outputs[f"u[{i + 1}]"] = float(out.u[i])
        self.outputs["lift_off_request"] = bool(out.lift_off_request)
        touchdown = out.touchdown_u if out.touchdown_u is not None else np.zeros(5)
        self.outputs["u_touchdown_valid"] = out.touchdown_u is not None
        for i in range(5):
            self.outputs[f"u_touchdown[{i + 1}]"] = float(touchdown[i])
        self.outputs["solve_time_ms"] = float(out.solve_ms)
        self.outputs["solver_status"] = int(out.status)
        self.outputs["solver_failures"] = int(self.nmpc.failures)
        self.outputs["cost"] = float(out.cost) if np.isfinite(out.cost) else 0.0
        self.outputs["lyapunov_value"] = float(out.lyapunov) if np.isfinite(out.lyapunov) else 0.0
        self.sent = True

    def _predicted(self, theta, theta_dot, phase, reading):
        """The state at the start of the interval this step's torque will drive (delay.py)."""
        self.nmpc.terrain.update(reading)
        u = [self.outputs[f"u[{i}]"] for i in range(1, 6)]
        new_theta, new_theta_dot, new_phase, lifted = self.predictor.predict(
            theta, theta_dot, phase, reading, self.nmpc.terrain, u,
            self.outputs["lift_off_request"], self.parameters.dt)
        if lifted:
            reading = self.nmpc._reading_after_lift_off(np.asarray(theta, float), reading)
        return new_theta, new_theta_dot, new_phase, reading

    def _network(self) -> np.ndarray:
        return np.array([self.inputs[name] for name in _RBF_INPUTS], dtype=float)

    def _get_state(self):
        return {"nmpc": self.nmpc.get_state(), "sent": self.sent} if self.initialized else None

    def _set_state(self, internal) -> None:
        if internal is not None:
            self.nmpc.set_state(internal["nmpc"])
            self.sent = internal["sent"]

    def summary(self) -> dict:
        if not self.initialized:
            return {"nmpc_solve_ms": {"median": 0.0, "p95": 0.0, "max": 0.0}, "solver_failures": 0}
        return self.nmpc.summary()
