"""A computed-torque walker for tests and data collection (NOT the product's controller).

It drives the Plant through its ports only (theta, theta_dot, phase, stance and swing tips) along
a hand-made flat-ground gait, deterministically: the same outputs give the same torques, so a
recorded torque sequence is reproducible (`walk` below; the Drake backend's `hybrid_trajectory`
check replays it).

The gait, in task coordinates relative to the stance ankle:
- single support: COM x, hip height, torso angle, swing ankle x and z (5 tasks for 5 torques),
  each a polynomial from the state measured at the phase's start to its target; the swing ankle
  lifts, travels `step_length` ahead of the stance ankle and comes down at `landing_speed`;
- double support: COM x, hip height, torso angle (3 tasks); the two remaining degrees of freedom
  of the torques set the force split: the front foot's share of the vertical load ramps from
  `first_front_share` to `last_front_share` (clipped so that the rear centre of pressure stays in
  [cop_min, cop_max]) and the horizontal forces are in proportion to the vertical ones. When the
  planned duration is over, the walker requests lift-off and sends the new stance leg's
  single-support torques.
Computed torque: theta_ddot from the task accelerations (PD on the task errors), u by inverse
dynamics (held for the macro step). In single support the ankle torque is clamped so that the
predicted centre of pressure stays within [cop_min, cop_max] of the stance foot; the other four
tasks are then met with the remaining four torques.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from biped_cosim.core.biped_model import ACTUATION_MATRIX, BipedModel
from biped_cosim.interface.component import Component, Port, vector_ports
from biped_cosim.core.robot import RobotParameters

SINGLE, DOUBLE = 0, 1


@dataclass(frozen=True)
class GaitSettings:
    """The hand-made gait (m, s, rad)."""

    step_length: float = 0.25
    ssp_duration: float = 0.5
    dsp_duration: float = 0.3
    first_dsp_duration: float = 0.6
    hip_height: float = 0.97
    swing_clearance: float = 0.05
    landing_speed: float = 0.1
    walking_speed: float = 0.3
    ssp_com_end: float = 0.16       # COM x at the end of single support, from the stance heel
    dsp_com_end: float = -0.005     # COM x at the end of double support, from the FRONT heel
    first_front_share: float = 0.2   # front foot's share of the load at double support's start
    last_front_share: float = 0.9    # ... and at its planned end
    cop_min: float = 0.01
    cop_max: float = 0.185
    omega: float = 10.0             # task-space PD natural frequency (rad/s)
    zeta: float = 1.0
    macro_step: float = 0.03        # the torques are held this long (s)
    landing_press: float = 4.0      # downward swing-foot acceleration in the landing step (m/s^2)


def _cubic(y0, v0, y1, v1, duration, t):
    """Hermite cubic from (y0, v0) at 0 to (y1, v1) at `duration`; extrapolated linearly after."""
    if t >= duration:
        return y1 + v1 * (t - duration), v1, 0.0
    s = t / duration
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    a00, a10, a01, a11 = 12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2
    T = duration
    y = h00 * y0 + h10 * T * v0 + h01 * y1 + h11 * T * v1
    v = (d00 * y0 + d10 * T * v0 + d01 * y1 + d11 * T * v1) / T
    a = (a00 * y0 + a10 * T * v0 + a01 * y1 + a11 * T * v1) / T**2
    return y, v, a


def _min_jerk(y0, y1, duration, t):
    if t >= duration:
        return y1, 0.0, 0.0
    s = t / duration
    d = y1 - y0
    return (y0 + d * (10 * s**3 - 15 * s**4 + 6 * s**5),
            d * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration,
            d * (60 * s - 180 * s**2 + 120 * s**3) / duration**2)


def _swing_height(clearance, landing_speed, duration, t):
    """0 with zero velocity at t=0, `clearance` near the middle, 0 at `duration` moving down at
    `landing_speed` (and on down at that speed after)."""
    T = duration
    if t >= T:
        return -landing_speed * (t - T), -landing_speed, 0.0
    s = t / T
    z = 16 * clearance * s**2 * (1 - s)**2 + landing_speed * T * s**2 * (1 - s)
    dz = (16 * clearance * (2 * s * (1 - s)**2 - 2 * s**2 * (1 - s))
          + landing_speed * T * (2 * s - 3 * s**2)) / T
    ddz = (16 * clearance * (2 * (1 - s)**2 - 8 * s * (1 - s) + 2 * s**2)
           + landing_speed * T * (2 - 6 * s)) / T**2
    return z, dz, ddz


class ComputedTorqueWalker:
    """`walker(t, outputs) -> (u, lift_off_request)` from the Plant's outputs (a dict)."""

    def __init__(self, settings: GaitSettings | None = None, robot: RobotParameters | None = None):
        self.settings = settings or GaitSettings()
        self.model = BipedModel(robot or RobotParameters())
        self.lengths = self.model.parameters.lengths_m
        self._phase_key = None
        self._plan = None
        self._first = True

    # -- task kinematics (relative to the stance ankle) --------------------------------------
    def _tasks(self, theta, theta_dot, single: bool):
        terms = self.model.symbolic.dynamics_terms(theta, theta_dot, self.model.p)
        D, bias, J, jdot_v, Jc, jcdot_v = [np.array(m.full()) for m in terms]
        l1, l2 = self.lengths[0], self.lengths[1]
        com = self.model.symbolic.com(theta, self.model.p).full().ravel()
        hip_z = l1 * math.cos(theta[0]) + l2 * math.cos(theta[1])
        hip_row = np.array([-l1 * math.sin(theta[0]), -l2 * math.sin(theta[1]), 0, 0, 0])
        hip_bias = (-l1 * math.cos(theta[0]) * theta_dot[0]**2
                    - l2 * math.cos(theta[1]) * theta_dot[1]**2)
        rows = [Jc[0], hip_row, np.eye(5)[2]]
        y = [com[0], hip_z, theta[2]]
        bias_y = [jdot_v_com_x := jcdot_v.ravel()[0], hip_bias, 0.0]
        del jdot_v_com_x
        if single:
            ankle = self.model.points(theta)["ankle_swing"]
            rows += [J[0], J[1]]
            y += [ankle[0], ankle[1]]
            bias_y += [jdot_v.ravel()[0], jdot_v.ravel()[1]]
        Jy = np.array(rows)
        return dict(D=D, bias=bias.ravel(), J=J, jdot_v=jdot_v.ravel(), Jc=Jc,
                    jcdot_v=jcdot_v.ravel(), y=np.array(y), ydot=Jy @ theta_dot, Jy=Jy,
                    bias_y=np.array(bias_y))

    # -- plans -------------------------------------------------------------------------------
    def _new_plan(self, t, phase, theta, theta_dot):
        g = self.settings
        k = self._tasks(theta, theta_dot, phase == SINGLE)
        y0, v0 = k["y"], k["ydot"]
        if phase == SINGLE:
            return dict(phase=SINGLE, t0=t, y0=y0, v0=v0, duration=g.ssp_duration)
        front_x = float(self.model.points(theta)["ankle_swing"][0])
        duration = g.first_dsp_duration if self._first else g.dsp_duration
        return dict(phase=DOUBLE, t0=t, y0=y0, v0=v0, duration=duration, front_x=front_x)

    def _desired(self, plan, t):
        g = self.settings
        tau = t - plan["t0"]
        T = plan["duration"]
        y0, v0 = plan["y0"], plan["v0"]
        targets = []
        if plan["phase"] == SINGLE:
            targets.append(_cubic(y0[0], v0[0], g.ssp_com_end, g.walking_speed, T, tau))
        else:
            targets.append(_cubic(y0[0], v0[0], plan["front_x"] + g.dsp_com_end, g.walking_speed,
                                  T, tau))
        targets.append(_cubic(y0[1], v0[1], g.hip_height, 0.0, T, tau))
        targets.append(_cubic(y0[2], v0[2], 0.0, 0.0, T, tau))
        if plan["phase"] == SINGLE:
            targets.append(_min_jerk(y0[3], g.step_length, T, tau))
            z, dz, ddz = _swing_height(g.swing_clearance, g.landing_speed, T, tau)
            targets.append((y0[4] + z, dz, ddz))
        return np.array(targets)

    # -- torques -------------------------------------------------------------------------------
    def _torques(self, plan, t, theta, theta_dot, stance_x, press=False):
        g = self.settings
        single = plan["phase"] == SINGLE
        k = self._tasks(theta, theta_dot, single)
        desired = self._desired(plan, t)
        kp, kd = g.omega**2, 2 * g.zeta * g.omega
        a_task = desired[:, 2] + kd * (desired[:, 1] - k["ydot"]) + kp * (desired[:, 0] - k["y"])
        if press:
            a_task[3] = -kd * k["ydot"][3]
            a_task[4] = -g.landing_press
        D, bias, B = k["D"], k["bias"], ACTUATION_MATRIX
        m = self.model.total_mass
        gravity = self.model.parameters.gravity_mps2
        if single:
            theta_ddot = np.linalg.solve(k["Jy"], a_task - k["bias_y"])
            u = np.linalg.solve(B, D @ theta_ddot + bias)
            a_com = k["Jc"] @ theta_ddot + k["jcdot_v"]
            fz = m * (a_com[1] + gravity)
            u1_lo, u1_hi = -g.cop_max * fz, -g.cop_min * fz
            if not u1_lo <= u[0] <= u1_hi:
                u1 = min(max(u[0], u1_lo), u1_hi)
                # unknowns theta_ddot (5) and u2..u5 (4): dynamics (5) and tasks 2..5 (4)
                A = np.zeros((9, 9))
                A[:5, :5] = D
                A[:5, 5:] = -B[:, 1:]
                A[5:, :5] = k["Jy"][1:]
                rhs = np.concatenate([B[:, 0] * u1 - bias, (a_task - k["bias_y"])[1:]])
                solution = np.linalg.solve(A, rhs)
                u = np.concatenate([[u1], solution[5:]])
            return u
        # double support: unknowns theta_ddot (5), u (5), lambda (2); the front foot's share
        # of the load follows a ramp, clipped so that the rear centre of pressure stays inside
        J, jdot_v = k["J"], k["jdot_v"]
        f_total = m * np.array([a_task[0], gravity])
        ratio = f_total[0] / f_total[1]

        def solve(front_load):
            A = np.zeros((12, 12))
            rhs = np.zeros(12)
            A[:5, :5] = D
            A[:5, 5:10] = -B
            A[:5, 10:] = -J.T
            rhs[:5] = -bias
            A[5:7, :5] = J
            rhs[5:7] = -jdot_v
            A[7:10, :5] = k["Jy"]
            rhs[7:10] = a_task - k["bias_y"]
            A[10, 11] = 1.0
            rhs[10] = front_load
            A[11, 10] = 1.0
            A[11, 11] = -ratio       # lambda_x = ratio * lambda_z: same friction use on both feet
            return np.linalg.solve(A, rhs)

        total = f_total[1]
        s0, s1 = solve(0.0), solve(total)
        # u1 and the rear normal force are affine in the front load L:
        # u1 = a + b L, F_rear = total - L; keep -cop_max F_rear <= u1 <= -cop_min F_rear
        a, b = s0[5], (s1[5] - s0[5]) / total
        lo, hi = 0.0, total
        for c in (g.cop_min, g.cop_max):
            # u1 + c (total - L) = (a + c total) + (b - c) L has to be <= 0 for cop_min, >= 0 for
            # cop_max
            slope, offset = b - c, a + c * total
            if abs(slope) > 1e-12:
                root = -offset / slope
                if (c == g.cop_min) == (slope > 0):
                    hi = min(hi, root)
                else:
                    lo = max(lo, root)
        share = min(1.0, max(0.0, (t - plan["t0"]) / plan["duration"]))
        wanted = (g.first_front_share + (g.last_front_share - g.first_front_share) * share) * total
        feasible = lo <= hi
        load = min(max(wanted, lo), hi) if feasible else hi
        self._last_split = (load / total, feasible)
        return solve(load)[5:10]

    # -- the controller's call ----------------------------------------------------------------
    def __call__(self, t: float, outputs: dict):
        theta = np.array([outputs[f"theta[{i}]"] for i in range(1, 6)])
        theta_dot = np.array([outputs[f"theta_dot[{i}]"] for i in range(1, 6)])
        phase = int(outputs["phase"])
        key = (phase, int(outputs["stance_leg"]), int(outputs["step_count"]))
        if key != self._phase_key:
            self._plan = self._new_plan(t, phase, theta, theta_dot)
            self._phase_key = key
        plan = self._plan
        if phase == DOUBLE:
            # lift off when the planned time is over or the rear foot is nearly unloaded
            u = self._torques(plan, t, theta, theta_dot, outputs["stance_tip_x"])
            share, feasible = self._last_split
            lift = (t - plan["t0"] >= plan["duration"] - 1e-9 or not feasible
                    or share > self.settings.last_front_share)
            if not lift:
                return tuple(float(v) for v in u), False
            # lift-off: the single-support torques of the new stance leg (relabelled state)
            theta_new, theta_dot_new = theta[::-1].copy(), theta_dot[::-1].copy()
            self._first = False
            self._plan = self._new_plan(t, SINGLE, theta_new, theta_dot_new)
            self._phase_key = (SINGLE, 1 - key[1], key[2])
            u = self._torques(self._plan, t, theta_new, theta_dot_new, outputs["swing_tip_x"])
            return tuple(float(v) for v in u), True
        if phase == SINGLE and self._landing_expected(plan, t, outputs):
            # the touchdown falls inside this macro step: accelerate the swing foot down, so that
            # the held torques press the front foot onto the ground after the impact
            u = self._torques(plan, t, theta, theta_dot, outputs["stance_tip_x"], press=True)
            return tuple(float(v) for v in u), False
        u = self._torques(plan, t, theta, theta_dot, outputs["stance_tip_x"])
        return tuple(float(v) for v in u), False

    def _landing_expected(self, plan, t, outputs) -> bool:
        g = self.settings
        if t - plan["t0"] < 0.6 * plan["duration"] or outputs["swing_tip_vz"] >= 0.0:
            return False
        height = outputs["swing_tip_z"] - outputs["stance_tip_z"] - plan["y0"][4]
        return height < -outputs["swing_tip_vz"] * g.macro_step


def walk(plant, walker=None, duration: float = 3.0, step: float = 0.03, start_time: float = 0.0):
    """Drive an initialized Plant with the walker for `duration` s in macro steps of `step` s.

    Returns a dict of lists: time (s, each step's start), u (5-tuples, N m), lift_off_request,
    and outputs (the Plant's outputs after each step). Times are t0 + n * step (no drift).
    """
    walker = walker or ComputedTorqueWalker()
    record = {"time": [], "u": [], "lift_off_request": [], "outputs": []}
    outputs = plant.get_outputs()
    steps = int(round(duration / step))
    for n in range(steps):
        t = start_time + n * step
        u, request = walker(t, outputs)
        plant.set_inputs({**{f"u[{i + 1}]": u[i] for i in range(5)}, "lift_off_request": request})
        plant.do_step(t, step)
        outputs = plant.get_outputs()
        record["time"].append(t)
        record["u"].append(u)
        record["lift_off_request"].append(request)
        record["outputs"].append(outputs)
        if outputs["fallen"]:
            break
    return record


class ReferenceWalker(Component):
    """The computed-torque walker as a co-simulation component (a test and data-collection tool
    for flat ground, NOT the product's controller; `configs/examples/reference_walker.toml`).

    Inputs: the plant outputs it reads (theta[i], theta_dot[i], phase, stance_leg, step_count,
    stance and swing tips). Outputs: u[1..5] (N.m) and lift_off_request, computed from the inputs
    at the END of each step (Gauss-Seidel after the plant: they drive the plant's next step).
    """

    signal_ports = (
        *vector_ports("theta", 5, "input", "rad", "absolute link angle"),
        *vector_ports("theta_dot", 5, "input", "rad/s", "absolute link angular velocity"),
        Port("phase", "input", "Integer", "", 1, "0 single, 1 double support", 0, 1),
        Port("stance_leg", "input", "Integer", "", 0, "physical leg in stance", 0, 1),
        Port("step_count", "input", "Integer", "", 0, "touchdowns so far", 0),
        *(Port(name, "input", "Real", unit, 0.0, name.replace("_", " "))
          for name, unit in (("stance_tip_x", "m"), ("stance_tip_z", "m"), ("swing_tip_x", "m"),
                             ("swing_tip_z", "m"), ("swing_tip_vz", "m/s"))),
        *vector_ports("u", 5, "output", "N.m", "joint torque"),
        Port("lift_off_request", "output", "Boolean", "", False, "end double support now"),
    )

    def _initialize(self, start_time: float) -> None:
        self.walker = ComputedTorqueWalker()
        self._command(start_time)

    def _do_step(self, current_time: float, step_size: float) -> None:
        self._command(current_time + step_size)

    def _command(self, time: float) -> None:
        u, request = self.walker(time, {**self.inputs, "fallen": False})
        for i in range(5):
            self.outputs[f"u[{i + 1}]"] = float(u[i])
        self.outputs["lift_off_request"] = bool(request)

    #: what the walker changes while it walks (its settings and model are fixed at initialize)
    _WALKER_STATE = ("_phase_key", "_plan", "_first", "_last_split")

    def _get_state(self):
        """The walker's changing attributes only: plain data (its model holds CasADi functions,
        which neither copy nor serialise)."""
        return {name: copy.deepcopy(getattr(self.walker, name)) for name in self._WALKER_STATE
                if hasattr(self.walker, name)}

    def _set_state(self, internal) -> None:
        for name in self._WALKER_STATE:
            if name in internal:
                setattr(self.walker, name, copy.deepcopy(internal[name]))
