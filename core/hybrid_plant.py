"""The hand-derived hybrid simulation of the biped (the `"hand"` plant backend).

Phases and events, on `biped_cosim.core.biped_model` (docs/plant.md has the full story):

- single support (1): stance ankle pinned. Guard `touchdown_guard`: the swing sole's clearance
  above the terrain, armed once the swing ankle is ahead of the stance ankle; it is located by the
  integrator's event finder (scipy `solve_ivp` events, direction -1).
- touchdown: the landing must rest the sole on one tread (`plant_checks.classify_landing`), then
  the plastic impact: map (4) (`BipedModel.impact_map`), whose impulse must push into the ground
  inside the friction cone, and double support; with unilateral contacts (the default) the rear
  foot is released instead where map (4) would pull it (`plant_checks.resolve_impact`,
  `BipedModel.released_impact_map`): relabel, single support. A released rear foot coming back
  down behind the stance foot re-lands (`_relanding`).
- double support (3): both ankles pinned, KKT (`dsp` dynamics), lambda = force on the front foot.
  Guard `lift_off_guard`: the rear (stance) foot's normal force, direction -1; with unilateral
  contacts also `front_lift_off_guard`, the front foot's (single support on the rear foot).
- lift-off: by the guard, or at once at a macro step's start when `lift_off_request` is true;
  then `relabel` (theta reversed, the stance ankle moves to the old front ankle), single support.
- the assumptions of `biped_cosim.core.plant_checks` are one more terminal event
(`assumption_guard`,
  the smallest margin), so a violation is located in time; a fall holds the state.

The right-hand sides and the per-sample quantities are CasADi Functions called through
`FunctionBuffer` (a few microseconds a call instead of ~40 us through the Python API).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from biped_cosim.core.biped_model import ACTUATION_MATRIX, BipedModel, SymbolicBiped, relabel
from biped_cosim.core.contact_restore import restore_front_contact
from biped_cosim.core.plant_backend import (DOUBLE_SUPPORT, SINGLE_SUPPORT, HybridEvent,
                                            HybridState,
                                      IntegrationSettings, PlantSnapshot, StepReport,
                                      relabel_torques)
from biped_cosim.core.plant_checks import (BEHIND, EVENT_PROBE_S, CheckSettings,
                                           ContactSample, assumption_margins, classify_landing,
                                           describe_violation, effective_mass_z, fall_reason,
                                           is_new_step, just_lifted, min_margin, resolve_impact,
                                           sole_support, touchdown_witness, violated,
                                           violated_at_event, zmp_margin)
from biped_cosim.core.robot import TORSO, RobotParameters
from biped_cosim.core.terrain import Terrain

#: Sample vector layout of the `sample_*` functions (relative to the stance ankle).
_KNEE_S, _HIP, _HEAD, _KNEE_W, _ANKLE_W, _COM = 0, 2, 4, 6, 8, 10
_V_ANKLE_W, _V_COM, _F_STANCE, _F_FRONT, _THETA_DDOT, _A_ANKLE_W = 12, 14, 16, 18, 20, 25
_SAMPLE_SIZE = 27
#: Downward acceleration (m/s^2) of a just-lifted foot beyond which a requested lift-off is refused.
LIFT_OFF_ACCELERATION_TOLERANCE = 1e-9


class _Buffered:
    """A CasADi Function called through FunctionBuffer with numpy arrays as its memory."""

    def __init__(self, function: ca.Function):
        self.function = function
        self._buffer, self._call = function.buffer()
        self.args = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self.res = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        for i, a in enumerate(self.args):
            self._buffer.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self._buffer.set_res(i, memoryview(r))

    def set(self, index: int, value) -> None:
        self.args[index][:] = value

    def __call__(self, x) -> np.ndarray:
        self.args[0][:] = x
        self._call()
        return self.res[0].copy()


def _build_functions():
    """(ssp_rhs, dsp_rhs, ssp_sample, dsp_sample) CasADi Functions of (x, u, torso_torque, p)."""
    symbolic = SymbolicBiped.shared()
    x = ca.SX.sym("x", 10)
    u = ca.SX.sym("u", 5)
    torso_torque = ca.SX.sym("torso_torque")
    p = ca.SX.sym("p", 21)
    theta, theta_dot = x[:5], x[5:]
    D, bias, J, jdot_v, Jc, jcdot_v = symbolic.dynamics_terms(theta, theta_dot, p)
    points = symbolic.points(theta, p)
    generalized = ca.DM(ACTUATION_MATRIX) @ u - bias
    generalized[TORSO] += torso_torque
    total_mass = ca.sum1(p[5:10])
    gvec = ca.vertcat(0, -p[20])
    functions = []
    samples = []
    for phase in (SINGLE_SUPPORT, DOUBLE_SUPPORT):
        if phase == SINGLE_SUPPORT:
            acc = ca.solve(D, generalized)
            lam = ca.SX.zeros(2, 1)
        else:
            kkt = ca.blockcat([[D, -J.T], [J, ca.SX.zeros(2, 2)]])
            solution = ca.solve(kkt, ca.vertcat(generalized, -jdot_v))
            acc, lam = solution[:5], solution[5:]
        a_com = Jc @ acc + jcdot_v
        stance_force = total_mass * (a_com - gvec) - lam
        sample = ca.vertcat(ca.vec(points[:, :6]), J @ theta_dot, Jc @ theta_dot, stance_force,
                            lam, acc, J @ acc + jdot_v)
        args = [x, u, torso_torque, p]
        functions.append(ca.Function(f"rhs_{phase}", args, [ca.vertcat(theta_dot, acc)]))
        samples.append(ca.Function(f"sample_{phase}", args, [sample]))
    return functions[0], functions[1], samples[0], samples[1]


_FUNCTIONS = None


def _functions():
    global _FUNCTIONS
    if _FUNCTIONS is None:
        _FUNCTIONS = _build_functions()
    return _FUNCTIONS


class HandDerivedBackend:
    """The hybrid plant on the hand-derived model (implements `plant_backend.HybridBackend`)."""

    name = "hand"

    def __init__(self, robot: RobotParameters, terrain: Terrain, checks: CheckSettings,
                 integration: IntegrationSettings | None = None):
        self.robot = robot
        self.model = BipedModel(robot)
        self.terrain = terrain
        self.checks = checks
        self.integration = integration or IntegrationSettings()
        self.foot_length = robot.foot_length_m
        ssp_rhs, dsp_rhs, ssp_sample, dsp_sample = _functions()
        self._touchdown_torques = None  # advance's touchdown_torques, for a touchdown in this step
        self._rhs = {SINGLE_SUPPORT: _Buffered(ssp_rhs), DOUBLE_SUPPORT: _Buffered(dsp_rhs)}
        self._sample = {SINGLE_SUPPORT: _Buffered(ssp_sample),
                        DOUBLE_SUPPORT: _Buffered(dsp_sample)}
        for table in (self._rhs, self._sample):
            for f in table.values():
                f.set(3, self.model.p)
        self._state: HybridState | None = None
        self.last_impact = None
        self._torso_torque = 0.0
        self._segment_stance = (0.0, 0.0)
        self._stance_tread_z = 0.0
        self._stance_support = (0.0, self.foot_length)
        #: the last impact's ImpactOutcome (diagnostics and tests)
        self.last_impact_outcome = None
        #: the state just before each touchdown (a step ahead) of the last `advance`, in the
        #: labelling before it (the Poincare section, analysis/poincare.py)
        self.touchdown_states: list[HybridState] = []
        self._cache_key: bytes | None = None
        self._cache_value = None

    # -- the protocol ----------------------------------------------------------------------
    def reset(self, state: HybridState) -> None:
        self._state = state
        self._stance_tread_z = self.terrain.tread_at(state.stance_ankle[0]).z
        self._stance_support = sole_support(self.terrain, state.stance_ankle[0], self.foot_length)

    @property
    def state(self) -> HybridState:
        return self._state

    def snapshot(self) -> PlantSnapshot:
        s = self._state
        self._prepare(s, self._torso_torque)
        vector = self._sample_vector(s.phase, np.r_[s.theta, s.theta_dot])
        sample = self._contact_sample(s.time, s.phase, vector, s.torques[0])
        ax, az = s.stance_ankle
        return PlantSnapshot(
            state=s, sample=sample,
            swing_ankle_velocity=(float(vector[_V_ANKLE_W]), float(vector[_V_ANKLE_W + 1])),
            com=(ax + float(vector[_COM]), az + float(vector[_COM + 1])),
            com_velocity=(float(vector[_V_COM]), float(vector[_V_COM + 1])))

    def advance(self, t0: float, h: float, u, external_torso_torque: float,
                lift_off_request: bool, touchdown_torques=None) -> StepReport:
        report = StepReport()
        self.touchdown_states = []
        self._touchdown_torques = touchdown_torques
        t_end = float(t0) + float(h)
        s = self._state.evolve(time=float(t0))
        self._torso_torque = float(external_torso_torque)
        if s.fallen:
            self._state = s.evolve(time=t_end)
            return report
        s = s.evolve(torques=tuple(float(v) for v in u))
        if lift_off_request and s.phase == DOUBLE_SUPPORT:
            s = self._lift_off(s, keep_torques=True)
            report.events.append(HybridEvent(s.time, "lift_off_request",
                                             f"stance foot now at x={s.stance_ankle[0]:.4f} m"))
            s = self._check_requested_lift_off(s, external_torso_torque, report)
        events_without_progress = 0
        while not s.fallen and s.time < t_end:
            t_before = s.time
            s = self._check_segment_start(s, external_torso_torque, report)
            if s.fallen:
                break
            if s.phase == DOUBLE_SUPPORT and self._rear_normal_force(s,
                                                                     external_torso_torque) <= 0.0:
                s = self._lift_off(s, keep_torques=False)
                report.events.append(HybridEvent(s.time, "lift_off_force",
                                                 "rear foot unloaded at the start of double "
                                                 "support"))
            elif (s.phase == DOUBLE_SUPPORT and self.checks.unilateral
                  and self._front_normal_force(s, external_torso_torque) <= 0.0):
                s = self._lift_front(s, report, "front foot unloaded at the start of double "
                                                "support")
            else:
                s = self._integrate(s, t_end, external_torso_torque, report)
            events_without_progress = events_without_progress + 1 if s.time <= t_before else 0
            if events_without_progress > 4 and not s.fallen:
                s = self._fall(s, f"numerical failure: phase chattering at t={s.time:.4f} s",
                               report)
        self._state = s.evolve(time=t_end)
        return report

    # -- integration of one phase -----------------------------------------------------------
    def _set_inputs(self, u, torso_torque) -> None:
        for table in (self._rhs, self._sample):
            for f in table.values():
                f.set(1, u)
                f.set(2, torso_torque)
        self._cache_key = None

    def _sample_vector(self, phase: int, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        key = (phase, x.tobytes())
        if key != self._cache_key:
            self._cache_value = self._sample[phase](x)
            self._cache_key = key
        return self._cache_value

    def _contact_sample(self, t, phase, vector, u1) -> ContactSample:
        ax, az = self._segment_stance
        v = vector
        points = {
            "stance_ankle": (ax, az),
            "knee_stance": (ax + v[_KNEE_S], az + v[_KNEE_S + 1]),
            "hip": (ax + v[_HIP], az + v[_HIP + 1]),
            "head": (ax + v[_HEAD], az + v[_HEAD + 1]),
            "knee_swing": (ax + v[_KNEE_W], az + v[_KNEE_W + 1]),
            "swing_ankle": (ax + v[_ANKLE_W], az + v[_ANKLE_W + 1]),
        }
        return ContactSample(
            t=float(t), phase=phase, points=points,
            stance_force=(float(v[_F_STANCE]), float(v[_F_STANCE + 1])),
            front_force=(float(v[_F_FRONT]), float(v[_F_FRONT + 1])),
            stance_ankle_torque=float(u1), stance_tread_z=self._stance_tread_z,
            stance_support=self._stance_support)

    def _prepare(self, s: HybridState, torso_torque: float) -> None:
        self._set_inputs(s.torques, torso_torque)
        self._segment_stance = tuple(s.stance_ankle)
        self._stance_tread_z = self.terrain.tread_at(s.stance_ankle[0]).z
        self._stance_support = sole_support(self.terrain, s.stance_ankle[0], self.foot_length)

    def _margins_at(self, s: HybridState, t, x):
        vector = self._sample_vector(s.phase, x)
        sample = self._contact_sample(t, s.phase, vector, s.torques[0])
        return sample, assumption_margins(sample, self.terrain, self.checks)

    def _check_segment_start(self, s: HybridState, torso_torque, report) -> HybridState:
        self._prepare(s, torso_torque)
        x = np.r_[s.theta, s.theta_dot]
        if not np.all(np.isfinite(x)):
            return self._fall(s, f"numerical failure: the state is not finite at t={s.time:.4f} s",
                              report)
        sample, margins = self._margins_at(s, s.time, x)
        if s.phase == DOUBLE_SUPPORT and sample.stance_force[1] <= 0.0:
            return s  # the caller lifts the rear foot off first
        if s.phase == DOUBLE_SUPPORT and self.checks.unilateral and sample.front_force[1] <= 0.0:
            return s  # the caller lifts the front foot off first
        names = violated(margins)
        if names:
            return self._fall(s, self._reason(names, sample), report)
        return s

    def _rear_normal_force(self, s: HybridState, torso_torque) -> float:
        self._prepare(s, torso_torque)
        vector = self._sample_vector(s.phase, np.r_[s.theta, s.theta_dot])
        return float(vector[_F_STANCE + 1])

    def _front_normal_force(self, s: HybridState, torso_torque) -> float:
        self._prepare(s, torso_torque)
        vector = self._sample_vector(s.phase, np.r_[s.theta, s.theta_dot])
        return float(vector[_F_FRONT + 1])

    def _integrate(self, s: HybridState, t_end: float, torso_torque: float, report: StepReport):
        """Integrate the present phase from s.time to t_end or its first event."""
        self._prepare(s, torso_torque)
        phase = s.phase
        rhs = self._rhs[phase]

        def assumption_guard(t, x):
            return min_margin(self._margins_at(s, t, x)[1])

        if phase == SINGLE_SUPPORT:
            def guard(t, x):
                return self._touchdown_witness(self._sample_vector(phase, x), s.stance_ankle,
                                               s.front_lift_x, just_lifted(s.rear_lift_time, t))
        else:
            def guard(t, x):
                return float(self._sample_vector(phase, x)[_F_STANCE + 1])
        events = [guard, assumption_guard]
        if phase == DOUBLE_SUPPORT and self.checks.unilateral:
            def front_lift_off_guard(t, x):
                return float(self._sample_vector(phase, x)[_F_FRONT + 1])
            events.append(front_lift_off_guard)
        for g in events:
            g.terminal = True
            g.direction = -1.0
        x0 = np.r_[s.theta, s.theta_dot]
        settings = self.integration
        try:
            solution = solve_ivp(lambda t, x: rhs(x), (s.time, t_end), x0, method=settings.method,
                                 rtol=settings.rtol, atol=settings.atol, max_step=settings.max_step,
                                 events=events)
        except (ValueError, np.linalg.LinAlgError, ArithmeticError) as error:
            return self._fall(s, f"numerical failure: integration error at t={s.time:.4f} s: "
                                 f"{error}",
                              report)
        times, states = solution.t, solution.y
        finite = np.all(np.isfinite(states), axis=0)
        if not finite.all():
            bad = int(np.argmin(finite))
            good = max(bad - 1, 0)
            s = s.evolve(time=float(times[good]), theta=tuple(states[:5, good]),
                         theta_dot=tuple(states[5:, good]))
            return self._fall(s, f"numerical failure: the state became NaN/inf at "
                              f"t={times[bad]:.4f} s", report)
        self._record(s, times, states, report)
        if solution.status == -1:
            s = s.evolve(time=float(times[-1]), theta=tuple(states[:5, -1]),
                         theta_dot=tuple(states[5:, -1]))
            return self._fall(s, f"numerical failure: integration stopped at t={times[-1]:.4f} s: "
                              f"{solution.message}", report)
        t_last, x_last = float(times[-1]), states[:, -1]
        s_end = s.evolve(time=t_last, theta=tuple(x_last[:5]), theta_dot=tuple(x_last[5:]))
        if solution.status != 1:
            return s_end.evolve(time=t_end)
        if len(solution.t_events[1]):
            probe = self._margins_at(s, t_last + EVENT_PROBE_S,
                                     x_last + EVENT_PROBE_S * rhs(x_last))
            names, sample = violated_at_event(*self._margins_at(s, t_last, x_last), *probe)
            return self._fall(s_end, self._reason(names, sample), report)
        if phase == SINGLE_SUPPORT:
            return self._touchdown(s_end, report)
        if len(solution.t_events) > 2 and len(solution.t_events[2]):
            return self._lift_front(s_end, report, "front normal force reached zero")
        s_new = self._lift_off(s_end, keep_torques=False)
        report.events.append(HybridEvent(t_last, "lift_off_force",
                                         f"rear normal force reached zero; stance foot now at "
                                         f"x={s_new.stance_ankle[0]:.4f} m"))
        return s_new

    def _record(self, s: HybridState, times, states, report: StepReport) -> None:
        """Summary figures over the output points of a segment."""
        for k in range(times.size):
            vector = self._sample_vector(s.phase, states[:, k])
            sample = self._contact_sample(times[k], s.phase, vector, s.torques[0])
            margin = zmp_margin(sample, self.foot_length, self.checks.force_tolerance)
            report.min_zmp_margin = min(report.min_zmp_margin, margin)
            report.min_com_vx = min(report.min_com_vx, float(vector[_V_COM]))
            report.points_checked += 1

    # -- discrete transitions --------------------------------------------------------------------
    def _reason(self, names, sample) -> str:
        return fall_reason(names, sample, self.terrain, self.checks)

    def _fall(self, s: HybridState, reason: str, report: StepReport) -> HybridState:
        report.events.append(HybridEvent(s.time, "fall", reason))
        return s.evolve(fallen=True, fall_reason=reason)

    def touchdown_guard(self, s: HybridState) -> float:
        """The touchdown witness at single-support state s (m): the swing sole's clearance above
        the terrain under it (`plant_checks.touchdown_witness`)."""
        self._prepare(s, self._torso_torque)
        return self._touchdown_witness(
            self._sample_vector(SINGLE_SUPPORT, np.r_[s.theta, s.theta_dot]), s.stance_ankle,
            s.front_lift_x, just_lifted(s.rear_lift_time, s.time))

    def _touchdown_witness(self, vector, stance_ankle, front_lift_x=None,
                           lifted: bool = False) -> float:
        ankle_x = stance_ankle[0] + vector[_ANKLE_W]
        ankle_z = stance_ankle[1] + vector[_ANKLE_W + 1]
        return touchdown_witness(self.terrain, self.checks, self.foot_length, stance_ankle[0],
                                 ankle_x, ankle_z, front_lift_x, lifted)

    def _touchdown(self, s: HybridState, report: StepReport) -> HybridState:
        vector = self._sample_vector(SINGLE_SUPPORT, np.r_[s.theta, s.theta_dot])
        ax, az = s.stance_ankle
        ankle = (ax + float(vector[_ANKLE_W]), az + float(vector[_ANKLE_W + 1]))
        landing = (float(vector[_V_ANKLE_W]), float(vector[_V_ANKLE_W + 1]))  # its velocity
        if ankle[0] <= ax:
            return self._relanding(s, ankle, landing, report)
        # a foot that left in place comes back 0.05 mm in (touchdown_witness): the slack's tolerance
        tolerance = (self.checks.contact_tolerance
                     if is_new_step(s.front_lift_x, ankle[0], self.foot_length)
                     else self.checks.penetration_tolerance)
        clearance = self.terrain.segment_clearance(ankle, (ankle[0] + self.foot_length, ankle[1]))
        if clearance < -tolerance:
            sample = self._contact_sample(s.time, SINGLE_SUPPORT, vector, s.torques[0])
            return self._fall(s,
                              describe_violation("swing foot", sample, self.terrain, self.checks),
                              report)
        reason = classify_landing(self.terrain, ankle, self.foot_length, tolerance,
                                  self.checks.min_sole_on_tread)
        if reason is not None:
            return self._fall(s, f"{reason} at t={s.time:.4f} s", report)
        theta = np.array(s.theta)
        theta_dot_minus = np.array(s.theta_dot)
        outcome, rear = self._impact(theta, theta_dot_minus)
        impulse = np.array(outcome.front_impulse)
        #: the last impact, for diagnostics and tests: (time, theta, theta_dot-, theta_dot+,
        #: impulse)
        self.last_impact = (s.time, theta, theta_dot_minus, np.array(outcome.theta_dot_plus),
                            impulse)
        if outcome.violation is not None:
            return self._fall(s, f"{outcome.violation} at x={ankle[0]:.4f} m, t={s.time:.4f} s",
                              report)
        new_z = self.terrain.tread_at(ankle[0]).z
        old_z = self.terrain.tread_at(ax).z
        counts = is_new_step(s.front_lift_x, ankle[0], self.foot_length)
        ascended = s.stairs_ascended + (1 if counts and new_z > old_z + 1e-9 else 0)
        descended = s.stairs_descended + (1 if counts and new_z < old_z - 1e-9 else 0)
        self.touchdown_states.append(s)  # the pre-impact state
        report.events.append(HybridEvent(
            s.time, "touchdown", f"swing foot at x={ankle[0]:.4f} m on the tread at z={new_z:.4f} "
            f"m, landing at ({landing[0]:.3g}, {landing[1]:.3g}) m/s, impulse ({impulse[0]:.4g}, "
            f"{impulse[1]:.4g}) N.s"))
        s = s.evolve(theta_dot=tuple(outcome.theta_dot_plus), phase=DOUBLE_SUPPORT,
                     step_count=s.step_count + (1 if counts else 0), stairs_ascended=ascended,
                     stairs_descended=descended, front_lift_x=None, rear_lift_time=None)
        if not outcome.released:
            return self._hold_touchdown_torques(self._on_treads(s))
        s = self._lift_off(s, keep_torques=False)
        s = self._hold_touchdown_torques(s)
        vx, vz = outcome.rear_velocity
        report.events.append(HybridEvent(
            s.time, "release_rear", f"the ground cannot hold the rear foot down (pinned impulse "
            f"P = ({rear[0]:.4g}, {rear[1]:.4g}) N.s, its load aside): released at ({vx:.4g}, "
            f"{vz:.4g}) m/s; stance foot now at x={s.stance_ankle[0]:.4f} m"))
        return s

    def _on_treads(self, s: HybridState) -> HybridState:
        """Double support with the front ankle on its tread, the velocities on the contact again
        (contact_restore.py)."""
        ax, az = s.stance_ankle
        front_x = ax + float(self.model.points(np.array(s.theta))["ankle_swing"][0])
        target_z = self.terrain.max_height(front_x, front_x + self.foot_length) - az
        theta = restore_front_contact(
            s.theta, target_z, lambda th: self.model.points(th)["ankle_swing"],
            lambda th: (self.model.mass_matrix(th), self.model.swing_ankle_jacobian(th)))
        theta_dot, _ = self.model.impact_map(theta, np.array(s.theta_dot))
        self._cache_key = None
        return s.evolve(theta=tuple(theta), theta_dot=tuple(theta_dot))

    def _hold_touchdown_torques(self, s: HybridState) -> HybridState:
        """The controller's torque for after a touchdown in this step (the phase and labels after
        it), if it sent one; else the torque held so far (relabelled at a release)."""
        if self._touchdown_torques is None:
            return s
        return s.evolve(torques=tuple(float(v) for v in self._touchdown_torques))

    def _lift_off(self, s: HybridState, keep_torques: bool) -> HybridState:
        """End double support: relabel (the stance ankle moves to the old front ankle)."""
        vector = self._sample[DOUBLE_SUPPORT](np.r_[s.theta, s.theta_dot])
        front = (s.stance_ankle[0] + float(vector[_ANKLE_W]), s.stance_ankle[1]
                 + float(vector[_ANKLE_W + 1]))
        tread = self.terrain.tread_at(front[0])
        front = (front[0], tread.z)  # the pinned front ankle lies on its tread (drift < 1e-9 m)
        theta, theta_dot = relabel(np.array(s.theta), np.array(s.theta_dot))
        torques = s.torques if keep_torques else relabel_torques(s.torques)
        self._cache_key = None
        return s.evolve(theta=tuple(theta), theta_dot=tuple(theta_dot), phase=SINGLE_SUPPORT,
                        stance_leg=1 - s.stance_leg, stance_ankle=front, torques=torques,
                        rear_lift_time=float(s.time))

    def _impact(self, theta, theta_dot_minus, released_foot: str = "rear foot"):
        """The plastic impact at (theta, theta_dot-) with the stance foot pinned, or released where
        the ground would pull it (`resolve_impact`; kept as `last_impact_outcome`). Returns the
        outcome and the stance ankle's impulse under the pinned map (N s)."""
        theta_dot_plus, impulse = self.model.impact_map(theta, theta_dot_minus)
        stance = self.model.rear_impact_impulse(theta, theta_dot_minus, theta_dot_plus, impulse)
        before = self._sample_vector(SINGLE_SUPPORT, np.r_[theta, theta_dot_minus])
        landing_mass = effective_mass_z(self.model.mass_matrix(theta),
                                        self.model.swing_ankle_jacobian(theta))
        outcome = resolve_impact((theta_dot_plus, impulse, stance),
                                 lambda: self.model.released_impact_map(theta, theta_dot_minus),
                                 self.checks, released_foot=released_foot,
                                 rear_load=before[_F_STANCE:_F_STANCE + 2],
                                 effective_mass_kg=landing_mass)
        self.last_impact_outcome = outcome
        return outcome, stance

    def _relanding(self, s: HybridState, ankle, landing, report: StepReport) -> HybridState:
        """The swing foot comes down behind the stance foot (a step back, or a released rear foot;
        not a step), at `ankle` with the velocity `landing` (m, m/s).
        Its landing must rest on its tread; the plastic impact with the stance foot pinned, or
        released where the ground would pull it (`resolve_impact`); then the re-landed foot is the
        rear (stance) foot again: double support, or single support on it if the other left."""
        reason = classify_landing(self.terrain, ankle, self.foot_length,
                                  self.checks.penetration_tolerance, self.checks.min_sole_on_tread)
        if reason is not None:
            return self._fall(s, f"{BEHIND}: {reason} at t={s.time:.4f} s", report)
        outcome, _ = self._impact(np.array(s.theta), np.array(s.theta_dot),
                                  released_foot="front foot")
        if outcome.violation is not None:
            return self._fall(s, f"{BEHIND}: {outcome.violation} at x={ankle[0]:.4f} m, "
                              f"t={s.time:.4f} s", report)
        s = s.evolve(theta_dot=tuple(outcome.theta_dot_plus))
        rear = (float(ankle[0]), self.terrain.tread_at(ankle[0]).z)
        theta_r, theta_dot_r = relabel(np.array(s.theta), np.array(s.theta_dot))
        lifted = float(s.stance_ankle[0]) if outcome.released else s.front_lift_x
        s = s.evolve(theta=tuple(theta_r), theta_dot=tuple(theta_dot_r), stance_ankle=rear,
                     stance_leg=1 - s.stance_leg, torques=relabel_torques(s.torques),
                     phase=SINGLE_SUPPORT if outcome.released else DOUBLE_SUPPORT,
                     front_lift_x=lifted, rear_lift_time=None)
        if not outcome.released:
            s = self._on_treads(s)
        self._cache_key = None
        report.events.append(HybridEvent(
            s.time, "relanding_rear", f"the {BEHIND} at x={rear[0]:.4f} m, landing at "
            f"({landing[0]:.3g}, {landing[1]:.3g}) m/s, impulse "
            f"({outcome.front_impulse[0]:.4g}, {outcome.front_impulse[1]:.4g}) N.s"
            + ("; the front foot left the ground" if outcome.released else "; double support")))
        return s

    def _lift_front(self, s: HybridState, report: StepReport, why: str) -> HybridState:
        """Unilateral double support: the front foot's normal force reached zero, so it leaves the
        ground; single support on the rear (stance) foot, labels and held torques unchanged."""
        vector = self._sample[DOUBLE_SUPPORT](np.r_[s.theta, s.theta_dot])
        front_x = s.stance_ankle[0] + float(vector[_ANKLE_W])
        self._cache_key = None
        report.events.append(HybridEvent(s.time, "lift_off_front",
                                         f"{why}; the front foot leaves x={front_x:.4f} m"))
        return s.evolve(phase=SINGLE_SUPPORT, front_lift_x=float(front_x))

    def _check_requested_lift_off(self, s: HybridState, torso_torque, report) -> HybridState:
        """A requested lift-off must not press the lifted foot into the ground."""
        self._prepare(s, torso_torque)
        vector = self._sample_vector(SINGLE_SUPPORT, np.r_[s.theta, s.theta_dot])
        az = float(vector[_A_ANKLE_W + 1])
        if az < -LIFT_OFF_ACCELERATION_TOLERANCE:
            return self._fall(s, f"lift-off requested at t={s.time:.4f} s but the torques press "
                              f"the rear foot into the ground (its vertical acceleration would be "
                              f"{az:.4g} m/s^2 < 0)", report)
        return s

    # -- helpers for tests and tools -----------------------------------------------------------
    def sample_at(self, s: HybridState, torso_torque: float = 0.0) -> tuple[ContactSample,
                                                                            np.ndarray]:
        """(ContactSample, raw sample vector) at state s with its torques."""
        self._prepare(s, torso_torque)
        vector = self._sample_vector(s.phase, np.r_[s.theta, s.theta_dot])
        return self._contact_sample(s.time, s.phase, vector, s.torques[0]), vector.copy()

    def acceleration(self, s: HybridState, torso_torque: float = 0.0) -> np.ndarray:
        return self.sample_at(s, torso_torque)[1][_THETA_DDOT:_THETA_DDOT + 5]


def front_ankle_world(model: BipedModel, theta, stance_ankle) -> tuple[float, float]:
    point = model.points(theta)["ankle_swing"]
    return (stance_ankle[0] + float(point[0]), stance_ankle[1] + float(point[1]))

