"""The `"drake"` plant backend: `DrakeHybridBiped` under a Drake Simulator, behind the seam.

`DrakeBackend` implements `biped_cosim.core.plant_backend.HybridBackend`, so that the Plant
component (`biped_cosim.components.plant`, parameter ``backend = "drake"``) runs the Drake
LeafSystem of drake_ref/hybrid_plant.py behind the same ports, outputs, checks and
get_state/set_state as the hand-derived backend. One `advance(t0, h, ...)`:

1. sets the context's time to t0 and fixes the inputs (joint torques, torso torque, lift-off
   request);
2. resets the integrator (its step-size history: `Simulator.Initialize()` alone keeps it) and
   calls `Simulator.Initialize()`: the LeafSystem's initialization event latches the torques,
   applies a requested lift-off and runs the segment-start checks. The step then depends only
   on the hybrid state and the inputs, so a state restored by `reset` continues exactly (to the
   bit) like the uninterrupted run;
3. `Simulator.AdvanceTo(t0 + h)`: Drake integrates, locates the witness functions' zeros
   (touchdown, lift-off, assumptions) and applies their unrestricted updates;
4. reads the events the LeafSystem logged and the statistics a monitor gathered at every
   integrator step (the smallest centre-of-pressure margin and COM velocity).

The integrator (`DrakeIntegration`) is Drake's error-controlled ``runge_kutta5`` with a target
accuracy and a step cap (drake_ref/simulation.py found that its error control alone does not meet
the target on this robot). The witness functions are isolated to 1 % of the target accuracy in
time (Drake's rule for a context accuracy), i.e. 1e-14 s at 1e-12.

Only the shared plain data of components/ is imported (plant_backend, plant_checks, terrain,
and `RobotParameters` as the seam's argument); never the hand-derived model.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import EventStatus

from biped_cosim.core.plant_backend import (SINGLE_SUPPORT, HybridEvent, HybridState,
                                            IntegrationSettings, PlantSnapshot,
                                      StepReport)
from biped_cosim.core.plant_checks import CheckSettings, zmp_margin
from biped_cosim.core.terrain import Terrain
from biped_cosim.drake_ref.hybrid_plant import NUM_LINKS, DrakeHybridBiped, HybridMode

#: biped.sdf's geometry in RobotParameters' terms: the file cannot change it, so the robot must
#: agree.
_GEOMETRY_TOLERANCE = 1e-12


@dataclass(frozen=True)
class DrakeIntegration:
    """Drake integrator settings of the Drake backend.

    ``integrator``: a ResetIntegratorFromFlags scheme; ``target_accuracy``: its (and the
    context's) accuracy, which also sets the witness isolation (1 % of it, in s);
    ``max_step_size`` (s): the step cap.
    """

    integrator: str = "runge_kutta5"
    target_accuracy: float = 1e-12
    max_step_size: float = 1e-3

    @classmethod
    def from_settings(cls, settings: IntegrationSettings | None) -> "DrakeIntegration":
        """The Drake settings for the Plant's integrator settings: the step cap is the smaller of
        ``max_step`` and the default cap; the accuracy is the default (see
        docs/drake_reference.md: Drake's accuracy is not scipy's rtol)."""
        default = cls()
        if settings is None:
            return default
        return cls(max_step_size=min(float(settings.max_step), default.max_step_size))


def check_robot_matches_model(robot) -> None:
    """Raise ValueError unless the robot's lengths, COM distances and foot are biped.sdf's: the
    Drake backend takes its geometry from the file and only the masses and inertias from
    ``robot``."""
    from biped_cosim.drake_ref.reference import DrakeBiped
    reference = DrakeBiped(robot.gravity_mps2)
    points = reference.points(np.zeros(NUM_LINKS))
    l1, l2, l3, l4, l5 = robot.lengths_m
    c1, c2, c3, c4, c5 = robot.com_distances_m
    expected = {
        "knee_stance": l1, "hip": l1 + l2, "head": l1 + l2 + l3, "knee_swing": l1 + l2 - l4,
        "ankle_swing": l1 + l2 - l4 - l5, "com_link1": c1, "com_link2": l1 + c2,
        "com_link3": l1 + l2 + c3, "com_link4": l1 + l2 - l4 + c4,
        "com_link5": l1 + l2 - l4 - l5 + c5,
    }
    for name, z in expected.items():
        if abs(points[name][1] - z) > _GEOMETRY_TOLERANCE:
            raise ValueError(f"the Drake backend's model (biped.sdf) has {name} at "
                             f"z={points[name][1]!r} m standing straight, the robot parameters at "
                             f"{z!r} m: only masses and inertias can differ from the file")


class DrakeBackend:
    """The hybrid plant on Drake (implements `biped_cosim.core.plant_backend.HybridBackend`).

    Parameters
    ----------
    robot:
        The TRUE plant's `RobotParameters` (torso scaling applied): masses, inertias and gravity
        are taken from it; its geometry must be biped.sdf's (`check_robot_matches_model`).
    terrain, checks:
        The stairs and the assumption checks' settings.
    integration:
        The Plant's integrator settings (`DrakeIntegration.from_settings` maps them).
    drake_integration:
        Overrides the Drake integrator settings.
    """

    name = "drake"

    def __init__(self, robot, terrain: Terrain, checks: CheckSettings,
                 integration: IntegrationSettings | None = None,
                 drake_integration: DrakeIntegration | None = None):
        check_robot_matches_model(robot)
        self.robot = robot
        self.terrain = terrain
        self.checks = checks
        self.settings = drake_integration or DrakeIntegration.from_settings(integration)
        self.system = DrakeHybridBiped(terrain, checks, robot.masses_kg, robot.inertias_kgm2,
                                       robot.gravity_mps2)
        self.simulator = Simulator(self.system)
        self.context = self.simulator.get_mutable_context()
        self.context.SetAccuracy(self.settings.target_accuracy)
        self.integrator = ResetIntegratorFromFlags(self.simulator, self.settings.integrator,
                                                   self.settings.max_step_size)
        self._restart_integrator()
        self._fix_inputs(np.zeros(NUM_LINKS), 0.0, False)
        self._torso_torque = 0.0
        self._report: StepReport | None = None
        #: the state just before each touchdown (a step ahead) of the last `advance`, in the
        #: labelling before it (the Poincare section, analysis/poincare.py): the state at the
        #: monitor call before the one that first sees the touchdown's event (Drake applies a
        #: witness's update at the start of the step after the one that ended at its zero)
        self.touchdown_states: list[HybridState] = []
        self._before_touchdown: HybridState | None = None
        self._touchdowns_seen = 0
        self.simulator.set_monitor(self._monitor)

    # -- the protocol ---------------------------------------------------------------------------
    def reset(self, state: HybridState) -> None:
        mode = HybridMode(phase=int(state.phase), stance_leg=int(state.stance_leg),
                          torques=tuple(float(v) for v in state.torques),
                          step_count=int(state.step_count),
                          stairs_ascended=int(state.stairs_ascended),
                          stairs_descended=int(state.stairs_descended),
                          fallen=bool(state.fallen), fall_reason=str(state.fall_reason),
                          front_lift_x=state.front_lift_x, rear_lift_time=state.rear_lift_time)
        self.system.set_hybrid_state(self.context, state.time, state.theta, state.theta_dot,
                                     state.stance_ankle, mode)

    @property
    def state(self) -> HybridState:
        context = self.context
        x = context.get_continuous_state_vector().CopyToVector()
        mode = self.system.get_mode(context)
        stance = self.system.get_stance_ankle(context)
        return HybridState(
            time=float(context.get_time()), theta=tuple(float(v) for v in x[:NUM_LINKS]),
            theta_dot=tuple(float(v) for v in x[NUM_LINKS:]), phase=int(mode.phase),
            stance_leg=int(mode.stance_leg), stance_ankle=(float(stance[0]), float(stance[1])),
            torques=tuple(float(v) for v in mode.torques), step_count=mode.step_count,
            stairs_ascended=mode.stairs_ascended, stairs_descended=mode.stairs_descended,
            fallen=bool(mode.fallen), fall_reason=mode.fall_reason,
            front_lift_x=mode.front_lift_x, rear_lift_time=mode.rear_lift_time)

    def advance(self, t0: float, h: float, u, external_torso_torque: float,
                lift_off_request: bool, touchdown_torques=None) -> StepReport:
        report = StepReport()
        t_end = float(t0) + float(h)
        context = self.context
        context.SetTime(float(t0))
        self._torso_torque = float(external_torso_torque)
        if self.system.get_mode(context).fallen:
            context.SetTime(t_end)
            return report
        self._fix_inputs(u, external_torso_torque, lift_off_request, touchdown_torques)
        self._report = report
        self.touchdown_states = []
        self._touchdowns_seen = 0
        try:
            self._restart_integrator()
            self.simulator.Initialize()
            self._watch_touchdowns(self.system.get_mode(context))
            if not self.system.get_mode(context).fallen:
                self.simulator.AdvanceTo(t_end)
        except (RuntimeError, ValueError, np.linalg.LinAlgError) as error:
            self._numerical_failure(f"numerical failure: integration error at "
                                    f"t={context.get_time():.4f} s: {error}")
        finally:
            self._report = None
        report.events.extend(self.system.get_mode(context).events)
        context.SetTime(t_end)
        return report

    def snapshot(self) -> PlantSnapshot:
        sample, value = self._sample()
        stance = self.system.get_stance_ankle(self.context)
        return PlantSnapshot(
            state=self.state, sample=sample,
            swing_ankle_velocity=(float(value.swing_ankle_velocity[0]),
                                  float(value.swing_ankle_velocity[1])),
            com=(float(stance[0] + value.com[0]), float(stance[1] + value.com[1])),
            com_velocity=(float(value.com_velocity[0]), float(value.com_velocity[1])))

    # -- helpers --------------------------------------------------------------------------------
    def _restart_integrator(self) -> None:
        """Forget the integrator's step-size history (Simulator.Initialize keeps it), so that a
        macro step depends only on the hybrid state and the inputs: a restored state continues
        exactly like the uninterrupted run."""
        integrator = self.integrator
        integrator.Reset()  # also wipes the settings
        integrator.set_maximum_step_size(self.settings.max_step_size)
        integrator.set_target_accuracy(self.settings.target_accuracy)

    def _fix_inputs(self, u, torso_torque: float, lift_off_request: bool,
                    touchdown_torques=None) -> None:
        system, context = self.system, self.context
        system.joint_torques_port.FixValue(context, np.asarray(u, float).reshape(NUM_LINKS))
        system.torso_torque_port.FixValue(context, np.array([float(torso_torque)]))
        system.lift_off_request_port.FixValue(context, np.array([1.0 if lift_off_request else 0.0]))
        touchdown = (np.zeros(NUM_LINKS + 1) if touchdown_torques is None
                     else np.r_[1.0, np.asarray(touchdown_torques, float).reshape(NUM_LINKS)])
        system.touchdown_torques_port.FixValue(context, touchdown)

    def _sample(self):
        """The ContactSample and Evaluation at the present state (torques in force, last torso
        torque)."""
        system, context = self.system, self.context
        x = context.get_continuous_state_vector().CopyToVector()
        return system.contact_sample(context.get_time(), x[:NUM_LINKS], x[NUM_LINKS:],
                                     system.get_stance_ankle(context), system.get_mode(context),
                                     self._torso_torque)

    def _monitor(self, context):
        """After every integrator step: the step's statistics; stop once fallen."""
        report = self._report
        mode = self.system.get_mode(context)
        self._watch_touchdowns(mode)
        if report is not None and not mode.fallen:
            sample, value = self._sample()
            report.min_zmp_margin = min(report.min_zmp_margin,
                                        zmp_margin(sample, self.checks.foot_length,
                                                   self.checks.force_tolerance))
            report.min_com_vx = min(report.min_com_vx, float(value.com_velocity[0]))
            report.points_checked += 1
        if mode.fallen:
            return EventStatus.ReachedTermination(self.system, mode.fall_reason)
        return EventStatus.DidNothing()

    def _watch_touchdowns(self, mode) -> None:
        """Keep the single-support state of this monitor call; when a new touchdown event
        appears, the state kept at the call before is its pre-impact state."""
        count = sum(1 for event in mode.events if event.kind == "touchdown")
        if count > self._touchdowns_seen and self._before_touchdown is not None:
            self.touchdown_states.append(self._before_touchdown)
        self._touchdowns_seen = count
        single = mode.phase == SINGLE_SUPPORT and not mode.fallen
        self._before_touchdown = self.state if single else None

    def _numerical_failure(self, reason: str) -> None:
        """A Drake integration error: a fall at the last state the simulator reached."""
        mode = self.system.get_mode(self.context)
        event = HybridEvent(float(self.context.get_time()), "fall", reason)
        self.system.set_mode(self.context, replace(mode, fallen=True, fall_reason=reason,
                                                   events=mode.events + (event,)))
