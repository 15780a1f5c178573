"""The Drake-backed hybrid plant of the 5-link biped: a LeafSystem in the compass-gait pattern.

Drake's `examples/compass_gait` is a LeafSystem whose constructor declares its state, ports and a
witness function ("foot collision") that pairs a guard with a reset (the impact map and the leg
swap), both named methods. `DrakeHybridBiped` follows it for the 5-link biped on stairs. Its
dynamics come from a continuous MultibodyPlant of drake_ref/biped.sdf (the stance ankle pinned at
the origin by its revolute joint), asked at every derivative evaluation for the mass matrix,
C(q, v) v, the gravity forces and, in double support, the front ankle's Jacobian and bias
acceleration. A MultibodyPlant cannot be re-rooted at run time, so the MultibodyPlant is not in
the diagram: this system owns it with a scratch context, and relabels the legs itself.

Phases and events (the same rules as the hand-derived backend, docs/plant.md):

- single support: ``D theta_ddot + H theta_dot + G = B u + e_3 tau_torso``.
- touchdown: witness ``touchdown_guard`` (the swing sole's clearance above the terrain, armed
  once the swing ankle is ahead of the stance ankle) reaches zero from above; reset
  ``touchdown_reset``: the landing must rest the sole on one tread, then the plastic impact (4)
  with Drake's D and J (the stance ankle stays pinned), whose impulse must push into the ground
  inside the friction cone; double support.
- double support: both ankles pinned, the KKT system of (3); lam is the front foot's force.
- unilateral contacts (``checks.impact_model = "unilateral"``, the default; docs/plant.md): the
  impact releases the rear foot where map (4) would pull it (``unilateral_impact``: the rear
  impulse and the released map from drake_ref/floating.py, the free-ankle plant), a released foot
  coming back down re-lands (``_relanding``), and witness ``front_normal_force`` (reset
  ``front_lift_off_reset``) lets the front foot leave in double support.
- lift-off: witness ``rear_normal_force`` (the ground's normal force on the rear foot) reaches
  zero from above, reset ``lift_off_reset``; or ``lift_off_request`` at initialization (the
  start of a macro step, ``lift_off_on_request``). Both call ``relabel``: theta and theta_dot
  reversed, the stance ankle moves to the old front ankle, the other physical leg is in stance.
- the assumptions of core/plant_checks.py: witness ``assumption_margin`` (the smallest
  margin) reaches zero from above, reset ``fall_reset``: the state is held from then on.
- at every segment start (initialization and after each reset): the margins are checked, and a
  double support whose rear foot is already unloaded lifts off at once (``settle``).

Joint torques are a zero-order hold: the initialization event (run by Simulator.Initialize() at
each macro step's start) latches the ``joint_torques`` input into the mode; a lift-off by the
normal force maps the held torques to the new labels
(biped_cosim.core.plant_backend.relabel_torques).

Ports (vectors in the project's convention: absolute angles theta, SI units)::

    input  joint_torques       (5)  u (N m), latched at initialization (labelling at that instant,
                                    after a requested lift-off)
    input  torso_torque        (1)  external torque on the torso (N m), a generalized force on
                                    theta3
    input  lift_off_request    (1)  > 0.5: end double support at initialization
    output state               (10) [theta (rad), theta_dot (rad/s)]
    output stance_ankle_position (2) stance (rear) ankle (x, z) in the world (m)
    output swing_ankle_position  (2) swing (front) ankle (x, z) in the world (m)
    output ground_forces       (4)  ground's force on the stance foot (F_x, F_z) and on the
                                    front foot (F_x, F_z) (N; the front one is 0 in single support)
    output mode                (abstract) `HybridMode`

State::

    continuous  theta (5), theta_dot (5)  (Drake's q, v only inside the dynamics terms,
                                           converted by drake_ref/coordinates.py)
    discrete    stance_ankle (2): the stance ankle's world (x, z) (m)
    abstract    mode: `HybridMode` (phase, stance leg, held torques, counters, fall, events)

This module builds its model from biped.sdf and Drake; it imports the shared non-physics pieces
(biped_cosim.core.terrain, biped_cosim.core.plant_checks, biped_cosim.core.plant_backend's plain
data), never the hand-derived model.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import (BasicVector, EventStatus, LeafSystem,
                                       UnrestrictedUpdateEvent, WitnessFunctionDirection)

from biped_cosim.core.contact_restore import restore_front_contact
from biped_cosim.core.plant_backend import (DOUBLE_SUPPORT, SINGLE_SUPPORT, HybridEvent,
                                      relabel_torques)
from biped_cosim.core.plant_checks import (BEHIND, EVENT_PROBE_S, CheckSettings,
                                           ContactSample, assumption_margins, classify_landing,
                                           describe_violation, effective_mass_z, fall_reason,
                                           is_new_step, just_lifted, min_margin, resolve_impact,
                                           sole_support, touchdown_witness, violated,
                                           violated_at_event)
from biped_cosim.core.terrain import Terrain
from biped_cosim.drake_ref import coordinates
from biped_cosim.drake_ref.floating import DrakeFloatingBiped
from biped_cosim.drake_ref.reference import (SWING_ANKLE_IN_SHANK,
                                             check_coordinate_order, load_biped,
                                             set_link_inertias)

NUM_LINKS = coordinates.NUM_LINKS
_XZ = [0, 2]  # rows of a 3-vector in the x-z plane
#: Downward acceleration (m/s^2) of a just-lifted foot beyond which a requested lift-off is a fall
#: (the torques would press it into the ground); the hand backend's value.
LIFT_OFF_ACCELERATION_TOLERANCE = 1e-9
#: Phase changes at one instant beyond which the run is a numerical failure (chattering).
MAX_EVENTS_AT_ONE_INSTANT = 4
#: Named points of ContactSample.points other than the stance ankle: (body, point in body frame).
_POINTS_IN_BODY = (
    ("knee_stance", "stance_thigh", (0.0, 0.0, 0.0)),
    ("hip", "torso", (0.0, 0.0, 0.0)),
    ("head", "torso", (0.0, 0.0, 0.7)),
    ("knee_swing", "swing_shank", (0.0, 0.0, 0.0)),
    ("swing_ankle", "swing_shank", tuple(SWING_ANKLE_IN_SHANK)),
)


def _kkt_matrix(mass: np.ndarray, jacobian: np.ndarray) -> np.ndarray:
    """[[D, -J^T], [J, 0]] (7x7) of double support."""
    kkt = np.zeros((NUM_LINKS + 2, NUM_LINKS + 2))
    kkt[:NUM_LINKS, :NUM_LINKS] = mass
    kkt[:NUM_LINKS, NUM_LINKS:] = -jacobian.T
    kkt[NUM_LINKS:, :NUM_LINKS] = jacobian
    return kkt


@dataclass(frozen=True)
class HybridMode:
    """The discrete part of the hybrid state (abstract state ``mode``).

    ``phase``: SINGLE_SUPPORT (0) or DOUBLE_SUPPORT (1). ``stance_leg``: the physical leg (0 or 1)
    in stance (the rear leg in double support); theta's links 1-2 belong to it. ``torques``: the
    joint torques in force (N m, present labelling). ``step_count``, ``stairs_ascended``,
    ``stairs_descended``: touchdowns. ``fallen``, ``fall_reason``: an assumption broke (the
    state is held). ``events``: the `HybridEvent`s since the last initialization.
    """

    phase: int = SINGLE_SUPPORT
    stance_leg: int = 0
    torques: tuple[float, ...] = (0.0,) * NUM_LINKS
    step_count: int = 0
    stairs_ascended: int = 0
    stairs_descended: int = 0
    fallen: bool = False
    fall_reason: str = ""
    events: tuple[HybridEvent, ...] = ()
    front_lift_x: float | None = None   # biped_cosim.core.plant_backend.HybridState.front_lift_x
    rear_lift_time: float | None = None  # biped_cosim.core.plant_backend.HybridState.rear_lift_time


@dataclass(frozen=True)
class Evaluation:
    """Everything at one state (relative to the stance ankle unless said; m, m/s, N, rad/s^2)."""

    theta_ddot: np.ndarray
    stance_force: np.ndarray           # ground on the stance (rear) foot (F_x, F_z)
    front_force: np.ndarray            # ground on the front foot (zeros in single support)
    points: dict                       # knee_stance, hip, head, knee_swing, swing_ankle
    swing_ankle_velocity: np.ndarray
    swing_ankle_acceleration: np.ndarray
    com: np.ndarray
    com_velocity: np.ndarray


@dataclass
class _Working:
    """A hybrid state being transformed by a reset (plain numpy values)."""

    time: float
    theta: np.ndarray
    theta_dot: np.ndarray
    stance_ankle: np.ndarray
    mode: HybridMode
    torso_torque: float = 0.0
    new_events: list = field(default_factory=list)
    #: held from a touchdown in this step (the labels after it), or None: the torques held so
    #: far (relabelled at a release)
    touchdown_torques: tuple | None = None


class DrakeHybridBiped(LeafSystem):
    """The hybrid 5-link biped on a `Terrain`; see the module docstring for ports and state.

    Parameters
    ----------
    terrain:
        The stairs (core/terrain.py); flat ground by default.
    checks:
        Limits and tolerances of core/plant_checks.py (friction, hip height, foot length...).
    link_masses_kg, link_inertias_kgm2:
        Masses (kg) and inertias about each COM (kg m^2) of the five links in theta order; None
        keeps biped.sdf's (Table 1). The geometry (lengths, COM positions) is always the file's.
    gravity_mps2:
        Magnitude of gravity (m/s^2), along -z.
    macro_step_s, latch_delay_s:
        For a Diagram with a sampled controller (app/drake_diagram.py): also latch the joint
        torques and apply a requested lift-off periodically, every `macro_step_s` from
        `latch_delay_s` on (the controller's discrete update at the same instant runs after the
        unrestricted updates, hence the small delay). None (default): only at initialization, as
        the Plant component's backend drives it (one Simulator.Initialize per macro step).
    """

    def __init__(self, terrain: Terrain | None = None, checks: CheckSettings | None = None,
                 link_masses_kg=None, link_inertias_kgm2=None, gravity_mps2: float = 9.81,
                 macro_step_s: float | None = None, latch_delay_s: float = 1e-9):
        super().__init__()
        self.terrain = terrain if terrain is not None else Terrain.flat()
        self.checks = checks if checks is not None else CheckSettings()
        self.foot_length = float(self.checks.foot_length)
        self.gravity_mps2 = float(gravity_mps2)
        self._build_multibody_plant(link_masses_kg, link_inertias_kgm2)
        #: the extended model (free rear ankle) for the unilateral impact
        self.floating = DrakeFloatingBiped(link_masses_kg, link_inertias_kgm2, gravity_mps2)
        #: the last impact's ImpactOutcome (diagnostics and tests)
        self.last_impact_outcome = None

        # -- state
        self.DeclareContinuousState(NUM_LINKS, NUM_LINKS, 0)  # theta (as q), theta_dot (as v)
        self._stance_index = self.DeclareDiscreteState(2)
        self._mode_index = self.DeclareAbstractState(AbstractValue.Make(HybridMode()))

        # -- inputs
        self.joint_torques_port = self.DeclareVectorInputPort("joint_torques", NUM_LINKS)
        self.torso_torque_port = self.DeclareVectorInputPort("torso_torque", 1)
        self.lift_off_request_port = self.DeclareVectorInputPort("lift_off_request", 1)
        #: [valid (1.0) or not, then the 5 torques held from a touchdown in the step to its end,
        #: in the labels after it]
        self.touchdown_torques_port = self.DeclareVectorInputPort("touchdown_torques",
                                                                  NUM_LINKS + 1)

        # -- outputs
        self.DeclareVectorOutputPort("state", 2 * NUM_LINKS, self._calc_state_output,
                                     prerequisites_of_calc={self.xc_ticket()})
        self.DeclareVectorOutputPort("stance_ankle_position", 2, self._calc_stance_ankle_output,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("swing_ankle_position", 2, self._calc_swing_ankle_output,
                                     prerequisites_of_calc={self.xc_ticket(), self.xd_ticket()})
        self.DeclareVectorOutputPort("ground_forces", 4, self._calc_ground_forces_output)
        self.DeclareAbstractOutputPort("mode", lambda: AbstractValue.Make(HybridMode()),
                                       self._calc_mode_output,
                                       prerequisites_of_calc={self.xa_ticket()})

        # -- events: each witness pairs a guard with a reset (named methods below)
        self.touchdown_witness = self.MakeWitnessFunction(
            "touchdown", WitnessFunctionDirection.kPositiveThenNonPositive,
            self.touchdown_guard, UnrestrictedUpdateEvent(self.touchdown_reset))
        self.lift_off_witness = self.MakeWitnessFunction(
            "rear foot lift-off", WitnessFunctionDirection.kPositiveThenNonPositive,
            self.rear_normal_force, UnrestrictedUpdateEvent(self.lift_off_reset))
        self.front_lift_off_witness = self.MakeWitnessFunction(
            "front foot lift-off", WitnessFunctionDirection.kPositiveThenNonPositive,
            self.front_normal_force, UnrestrictedUpdateEvent(self.front_lift_off_reset))
        self.assumption_witness = self.MakeWitnessFunction(
            "assumption violated", WitnessFunctionDirection.kPositiveThenNonPositive,
            self.assumption_margin, UnrestrictedUpdateEvent(self.fall_reset))
        self.DeclareInitializationUnrestrictedUpdateEvent(self.lift_off_on_request)
        if macro_step_s is not None:
            self.DeclarePeriodicUnrestrictedUpdateEvent(float(macro_step_s), float(latch_delay_s),
                                                        self.lift_off_on_request)
        self._cache_key = None
        self._cache_value = None

    # ---- the MultibodyPlant behind the dynamics -----------------------------------------------

    def _build_multibody_plant(self, masses, inertias) -> None:
        plant = MultibodyPlant(time_step=0.0)
        load_biped(plant)
        plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -self.gravity_mps2])
        plant.Finalize()
        check_coordinate_order(plant)
        self.multibody_plant = plant
        self._scratch = plant.CreateDefaultContext()
        self._world = plant.world_frame()
        self._links = set_link_inertias(plant, self._scratch, masses, inertias)
        self.total_mass = float(plant.CalcTotalMass(self._scratch))
        self._swing_shank = plant.GetBodyByName("swing_shank").body_frame()
        self._point_frames = [(name, plant.GetBodyByName(body).body_frame(), np.array(point))
                              for name, body, point in _POINTS_IN_BODY]
        #: B: generalized force on theta per unit joint torque (Drake's actuation matrix, = A^-T).
        self.actuation_matrix = coordinates.force_to_theta(plant.MakeActuationMatrix())
        #: Generalized force on theta per unit torque about +y on the torso (= e_3), from Drake.
        torso_angular = plant.CalcJacobianAngularVelocity(
            self._scratch, JacobianWrtVariable.kV, self._links[2].body_frame(), self._world,
            self._world)
        self.torso_torque_direction = coordinates.force_to_theta(torso_angular[1, :])
        self._gravity_vector = np.array([0.0, -self.gravity_mps2])

    def _load(self, theta, theta_dot) -> None:
        """Write theta, theta_dot into the scratch context as Drake's q, v (the one conversion)."""
        self.multibody_plant.SetPositionsAndVelocities(
            self._scratch, np.concatenate([coordinates.q_from_theta(theta),
                                           coordinates.q_from_theta(theta_dot)]))

    # ---- Drake's dynamics terms, in theta coordinates (scratch context loaded) ----------------

    def _mass_and_bias(self) -> tuple[np.ndarray, np.ndarray]:
        """(D, H theta_dot + G): mass matrix and left-hand-side bias plus gravity."""
        plant, context = self.multibody_plant, self._scratch
        mass = coordinates.matrix_to_theta(plant.CalcMassMatrix(context))
        bias = coordinates.force_to_theta(plant.CalcBiasTerm(context)
                                          - plant.CalcGravityGeneralizedForces(context))
        return mass, bias

    def _swing_jacobian_and_bias(self) -> tuple[np.ndarray, np.ndarray]:
        """(J (2x5) on theta_dot, J_dot theta_dot (2,)) of the swing ankle."""
        plant, context = self.multibody_plant, self._scratch
        jacobian = plant.CalcJacobianTranslationalVelocity(
            context, JacobianWrtVariable.kV, self._swing_shank, SWING_ANKLE_IN_SHANK,
            self._world, self._world)[_XZ, :]
        bias = plant.CalcBiasTranslationalAcceleration(
            context, JacobianWrtVariable.kV, self._swing_shank, SWING_ANKLE_IN_SHANK,
            self._world, self._world)[_XZ, 0]
        return coordinates.jacobian_to_theta(jacobian), bias

    def generalized_force(self, torques, torso_torque: float) -> np.ndarray:
        """B u + e_3 tau_torso (N m on theta)."""
        return (self.actuation_matrix @ np.asarray(torques, float)
                + self.torso_torque_direction * float(torso_torque))

    def acceleration(self, theta, theta_dot, torques, torso_torque, phase: int):
        """(theta_ddot, lam, J, J_dot theta_dot) of the phase; lam = (F_x, F_z) on the front foot.

        Single support: D theta_ddot = B u + e_3 tau - (H theta_dot + G). Double support:

            [D  -J^T] [theta_ddot]   [B u + e_3 tau - H theta_dot - G]
            [J   0  ] [lam       ] = [-J_dot theta_dot               ]
        """
        self._load(theta, theta_dot)
        mass, bias = self._mass_and_bias()
        jacobian, jdot_v = self._swing_jacobian_and_bias()
        force = self.generalized_force(torques, torso_torque) - bias
        if phase == SINGLE_SUPPORT:
            return np.linalg.solve(mass, force), np.zeros(2), jacobian, jdot_v
        solution = np.linalg.solve(_kkt_matrix(mass, jacobian), np.concatenate([force, -jdot_v]))
        return solution[:NUM_LINKS], solution[NUM_LINKS:], jacobian, jdot_v

    def impact_map(self, theta, theta_dot_minus) -> tuple[np.ndarray, np.ndarray]:
        """Plastic impact of the swing ankle with the stance ankle still pinned (eq. 4):
        theta_dot+ = theta_dot- - D^-1 J^T (J D^-1 J^T)^-1 J theta_dot-, Drake's D and J.
        Returns (theta_dot_plus, impulse (x, z) of the ground on the front foot, N s)."""
        theta_dot_minus = np.asarray(theta_dot_minus, float)
        self._load(theta, theta_dot_minus)
        mass, _ = self._mass_and_bias()
        jacobian, _ = self._swing_jacobian_and_bias()
        mass_inv_jt = np.linalg.solve(mass, jacobian.T)
        impulse = -np.linalg.solve(jacobian @ mass_inv_jt, jacobian @ theta_dot_minus)
        return theta_dot_minus + mass_inv_jt @ impulse, impulse

    def swing_ankle_velocity(self, theta, theta_dot) -> np.ndarray:
        """The swing ankle's (x, z) velocity (m/s), Drake's Jacobian."""
        theta_dot = np.asarray(theta_dot, float)
        self._load(theta, theta_dot)
        jacobian, _ = self._swing_jacobian_and_bias()
        return jacobian @ theta_dot

    def swing_ankle_offset(self, theta) -> np.ndarray:
        """The swing ankle's (x, z) relative to the stance ankle (m)."""
        self._load(theta, np.zeros(NUM_LINKS))
        return self.multibody_plant.CalcPointsPositions(
            self._scratch, self._swing_shank, SWING_ANKLE_IN_SHANK, self._world)[_XZ, 0].copy()

    def kinetic_energy(self, theta, theta_dot) -> float:
        """Kinetic energy (J), CalcKineticEnergy."""
        self._load(theta, theta_dot)
        return float(self.multibody_plant.CalcKineticEnergy(self._scratch))

    def potential_energy(self, theta) -> float:
        """Gravitational potential energy (J), zero at the stance ankle's height
        (CalcPotentialEnergy)."""
        self._load(theta, np.zeros(NUM_LINKS))
        return float(self.multibody_plant.CalcPotentialEnergy(self._scratch))

    def evaluate(self, theta, theta_dot, torques, torso_torque, phase: int) -> Evaluation:
        """Accelerations, ground forces, points and velocities at one state (cached for the last).

        The stance foot's force is F = m_total (a_COM - g_vec) - lam, the ground's force on the
        whole robot minus the front foot's share (lam = 0 in single support).
        """
        theta = np.asarray(theta, float)
        theta_dot = np.asarray(theta_dot, float)
        torques = np.asarray(torques, float)
        key = (theta.tobytes(), theta_dot.tobytes(), torques.tobytes(), float(torso_torque), phase)
        if key == self._cache_key:
            return self._cache_value
        theta_ddot, lam, jacobian, jdot_v = self.acceleration(theta, theta_dot, torques,
                                                              torso_torque, phase)
        plant, context = self.multibody_plant, self._scratch
        com_jacobian = coordinates.jacobian_to_theta(
            plant.CalcJacobianCenterOfMassTranslationalVelocity(
                context, JacobianWrtVariable.kV, self._world, self._world)[_XZ, :])
        com_bias = plant.CalcBiasCenterOfMassTranslationalAcceleration(
            context, JacobianWrtVariable.kV, self._world, self._world)[_XZ]
        com_acceleration = com_jacobian @ theta_ddot + com_bias
        points = {name: plant.CalcPointsPositions(context, frame, point, self._world)[_XZ, 0].copy()
                  for name, frame, point in self._point_frames}
        value = Evaluation(
            theta_ddot=theta_ddot,
            stance_force=self.total_mass * (com_acceleration - self._gravity_vector) - lam,
            front_force=lam,
            points=points,
            swing_ankle_velocity=jacobian @ theta_dot,
            swing_ankle_acceleration=jacobian @ theta_ddot + jdot_v,
            com=plant.CalcCenterOfMassPositionInWorld(context)[_XZ].copy(),
            com_velocity=com_jacobian @ theta_dot)
        self._cache_key, self._cache_value = key, value
        return value

    def contact_sample(self, time, theta, theta_dot, stance_ankle, mode: HybridMode,
                       torso_torque: float) -> tuple[ContactSample, Evaluation]:
        """The world-frame `ContactSample` of core/plant_checks.py, and the evaluation."""
        value = self.evaluate(theta, theta_dot, mode.torques, torso_torque, mode.phase)
        ax, az = float(stance_ankle[0]), float(stance_ankle[1])
        points = {"stance_ankle": (ax, az)}
        for name, offset in value.points.items():
            points[name] = (ax + float(offset[0]), az + float(offset[1]))
        sample = ContactSample(
            t=float(time), phase=mode.phase, points=points,
            stance_force=(float(value.stance_force[0]), float(value.stance_force[1])),
            front_force=(float(value.front_force[0]), float(value.front_force[1])),
            stance_ankle_torque=float(mode.torques[0]),
            stance_tread_z=self.terrain.tread_at(ax).z,
            stance_support=sole_support(self.terrain, ax, self.foot_length))
        return sample, value

    # ---- context accessors --------------------------------------------------------------------

    def get_mode(self, context) -> HybridMode:
        return context.get_abstract_state(self._mode_index).get_value()

    def set_mode(self, context, mode: HybridMode) -> None:
        context.SetAbstractState(self._mode_index, mode)

    def get_stance_ankle(self, context) -> np.ndarray:
        return context.get_discrete_state(self._stance_index).CopyToVector()

    def _torso_torque(self, context) -> float:
        return float(self.torso_torque_port.Eval(context)[0])

    def _read(self, context) -> _Working:
        x = context.get_continuous_state_vector().CopyToVector()
        touchdown = None  # the port may stay unconnected (then: the torques held so far)
        if self.touchdown_torques_port.HasValue(context):
            value = self.touchdown_torques_port.Eval(context)
            touchdown = tuple(float(v) for v in value[1:]) if value[0] > 0.5 else None
        return _Working(context.get_time(), x[:NUM_LINKS], x[NUM_LINKS:],
                        self.get_stance_ankle(context), self.get_mode(context),
                        self._torso_torque(context), touchdown_torques=touchdown)

    def _write(self, state, working: _Working) -> None:
        """Write a transformed hybrid state into the State of an unrestricted update."""
        state.get_mutable_continuous_state().SetFromVector(
            np.concatenate([working.theta, working.theta_dot]))
        state.get_mutable_discrete_state(self._stance_index).SetFromVector(working.stance_ankle)
        mode = replace(working.mode, events=working.mode.events + tuple(working.new_events))
        state.get_mutable_abstract_state(self._mode_index).set_value(mode)

    def set_hybrid_state(self, context, time: float, theta, theta_dot, stance_ankle,
                         mode: HybridMode) -> None:
        """Write a whole hybrid state into ``context`` (an initial or a restored state; the time is
        set only on a root context: inside a Diagram the Simulator owns it)."""
        try:
            context.SetTime(float(time))
        except RuntimeError:  # a subsystem's context: time belongs to the Diagram's root
            pass
        context.SetContinuousState(np.concatenate([np.asarray(theta, float),
                                                   np.asarray(theta_dot, float)]))
        context.SetDiscreteState(self._stance_index, np.asarray(stance_ankle, float))
        context.SetAbstractState(self._mode_index, mode)

    def sample_at(self, context) -> tuple[ContactSample, Evaluation]:
        """The `ContactSample` and `Evaluation` at the context's state."""
        w = self._read(context)
        return self.contact_sample(w.time, w.theta, w.theta_dot, w.stance_ankle, w.mode,
                                   w.torso_torque)

    # ---- the guards (witness functions) -------------------------------------------------------

    def touchdown_guard(self, context) -> float:
        """The swing sole's clearance above the terrain (m), armed once the swing ankle is ahead
        of the stance ankle (+1 before): ``z_ankle - max height under [x_ankle, x_ankle + w]``.
        Single support."""
        theta = context.get_continuous_state_vector().CopyToVector()[:NUM_LINKS]
        stance = self.get_stance_ankle(context)
        ankle = stance + self.swing_ankle_offset(theta)
        return touchdown_witness(self.terrain, self.checks, self.foot_length, float(stance[0]),
                                 float(ankle[0]), float(ankle[1]),
                                 self.get_mode(context).front_lift_x,
                                 just_lifted(self.get_mode(context).rear_lift_time,
                                             float(context.get_time())))

    def rear_normal_force(self, context) -> float:
        """The ground's normal force on the rear (stance) foot in double support (N)."""
        sample, _ = self.sample_at(context)
        return float(sample.stance_force[1])

    def front_normal_force(self, context) -> float:
        """The ground's normal force on the front foot in double support (N)."""
        sample, _ = self.sample_at(context)
        return float(sample.front_force[1])

    def assumption_margin(self, context) -> float:
        """The smallest margin of components/plant_checks.assumption_margins (>= 0 while every
        assumption holds)."""
        sample, _ = self.sample_at(context)
        return float(min_margin(assumption_margins(sample, self.terrain, self.checks)))

    def DoGetWitnessFunctions(self, context):
        mode = self.get_mode(context)
        if mode.fallen:
            return []
        if mode.phase == SINGLE_SUPPORT:
            return [self.touchdown_witness, self.assumption_witness]
        if self.checks.unilateral:
            return [self.lift_off_witness, self.front_lift_off_witness, self.assumption_witness]
        return [self.lift_off_witness, self.assumption_witness]

    # ---- the resets (unrestricted updates) ----------------------------------------------------

    def touchdown_reset(self, context, event, state) -> None:
        """Landing checks, plastic impact (4) from Drake's D and J, double support; then the
        segment-start checks."""
        working = self._read(context)
        self._touchdown(working)
        self.settle(working)
        self._write(state, working)

    def lift_off_reset(self, context, event, state) -> None:
        """The rear foot's normal force reached zero: relabel (the held torques too)."""
        working = self._read(context)
        self.relabel(working, keep_torques=False)
        working.new_events.append(HybridEvent(
            working.time, "lift_off_force",
            f"rear normal force reached zero; stance foot now at x={working.stance_ankle[0]:.4f} "
            f"m"))
        self.settle(working)
        self._write(state, working)

    def front_lift_off_reset(self, context, event, state) -> None:
        """Unilateral: the front foot's normal force reached zero: single support on the rear
        foot."""
        working = self._read(context)
        self.lift_front(working, "front normal force reached zero")
        self.settle(working)
        self._write(state, working)

    def fall_reset(self, context, event, state) -> None:
        """An assumption broke: record why; the state is held from now on."""
        working = self._read(context)
        sample, _ = self.contact_sample(working.time, working.theta, working.theta_dot,
                                        working.stance_ankle, working.mode, working.torso_torque)
        margins = assumption_margins(sample, self.terrain, self.checks)
        theta_dot = np.asarray(working.theta_dot, dtype=float)
        probe, _ = self.contact_sample(working.time + EVENT_PROBE_S,
                                       np.asarray(working.theta) + EVENT_PROBE_S * theta_dot,
                                       theta_dot, working.stance_ankle, working.mode,
                                       working.torso_torque)
        names, sample = violated_at_event(sample, margins, probe,
                                          assumption_margins(probe, self.terrain, self.checks))
        self._fall(working, self._reason(names, sample))
        self._write(state, working)

    def lift_off_on_request(self, context, state):
        """Initialization (a macro step's start): latch the joint torques, clear the event log,
        lift off if requested in double support, and run the segment-start checks."""
        working = self._read(context)
        mode = working.mode
        working.mode = replace(mode, events=())
        if mode.fallen:
            self._write(state, working)
            return EventStatus.Succeeded()
        torques = tuple(float(v) for v in self.joint_torques_port.Eval(context))
        working.mode = replace(working.mode, torques=torques)
        if mode.phase == DOUBLE_SUPPORT and self.lift_off_request_port.Eval(context)[0] > 0.5:
            self.relabel(working, keep_torques=True)
            working.new_events.append(HybridEvent(
                working.time, "lift_off_request",
                f"stance foot now at x={working.stance_ankle[0]:.4f} m"))
            self._check_requested_lift_off(working)
        self.settle(working)
        self._write(state, working)
        return EventStatus.Succeeded()

    # ---- discrete transitions on a working state ----------------------------------------------

    def _reason(self, names, sample) -> str:
        return fall_reason(names, sample, self.terrain, self.checks)

    def _fall(self, working: _Working, reason: str) -> None:
        working.new_events.append(HybridEvent(working.time, "fall", reason))
        working.mode = replace(working.mode, fallen=True, fall_reason=reason)

    def _touchdown(self, working: _Working) -> None:
        theta, mode = working.theta, working.mode
        ax, az = working.stance_ankle
        offset = self.swing_ankle_offset(theta)
        ankle = (ax + float(offset[0]), az + float(offset[1]))
        w = self.foot_length
        landing = self.swing_ankle_velocity(theta, working.theta_dot)
        if ankle[0] <= ax:
            self._relanding(working, ankle, landing)
            return
        # a foot that left in place comes back 0.05 mm in (touchdown_witness): the slack's tolerance
        tolerance = (self.checks.contact_tolerance
                     if is_new_step(mode.front_lift_x, ankle[0], w)
                     else self.checks.penetration_tolerance)
        clearance = self.terrain.segment_clearance(ankle, (ankle[0] + w, ankle[1]))
        if clearance < -tolerance:
            sample, _ = self.contact_sample(working.time, theta, working.theta_dot,
                                            working.stance_ankle, mode, working.torso_torque)
            self._fall(working, describe_violation("swing foot", sample, self.terrain, self.checks))
            return
        reason = classify_landing(self.terrain, ankle, w, tolerance, self.checks.min_sole_on_tread)
        if reason is not None:
            self._fall(working, f"{reason} at t={working.time:.4f} s")
            return
        outcome = self.unilateral_impact(theta, working.theta_dot,
                                         rear_load=self._stance_load(working))
        if outcome.violation is not None:
            self._fall(working, f"{outcome.violation} at x={ankle[0]:.4f} m, t={working.time:.4f} "
                                f"s")
            return
        impulse = outcome.front_impulse
        new_z = self.terrain.tread_at(ankle[0]).z
        old_z = self.terrain.tread_at(ax).z
        counts = is_new_step(mode.front_lift_x, ankle[0], self.foot_length)
        working.new_events.append(HybridEvent(
            working.time, "touchdown", f"swing foot at x={ankle[0]:.4f} m on the tread at "
            f"z={new_z:.4f} m, landing at ({landing[0]:.3g}, {landing[1]:.3g}) m/s, impulse "
            f"({impulse[0]:.4g}, {impulse[1]:.4g}) N.s"))
        working.theta_dot = np.array(outcome.theta_dot_plus)
        working.mode = replace(
            mode, phase=DOUBLE_SUPPORT, step_count=mode.step_count + (1 if counts else 0),
            front_lift_x=None, rear_lift_time=None,
            stairs_ascended=mode.stairs_ascended + (1 if counts and new_z > old_z + 1e-9 else 0),
            stairs_descended=mode.stairs_descended + (1 if counts and new_z < old_z - 1e-9 else 0))
        if not outcome.released:
            self._on_treads(working)
        else:
            self.relabel(working, keep_torques=False)
            vx, vz = outcome.rear_velocity
            working.new_events.append(HybridEvent(
                working.time, "release_rear", f"the ground cannot hold the rear foot down: "
                f"released at ({vx:.4g}, {vz:.4g}) m/s; stance foot now at "
                f"x={working.stance_ankle[0]:.4f} m"))
        if working.touchdown_torques is not None:  # the controller's torque for after it
            working.mode = replace(working.mode, torques=working.touchdown_torques)

    def _stance_load(self, working: _Working) -> np.ndarray:
        """The ground's force (F_x, F_z) (N) on the stance foot in single support at the working
        state with the torques in force (the load before a touchdown's impact)."""
        return self.evaluate(working.theta, working.theta_dot, working.mode.torques,
                             working.torso_torque, SINGLE_SUPPORT).stance_force

    def unilateral_impact(self, theta, theta_dot_minus, released_foot: str = "rear foot",
                          rear_load=(0.0, 0.0)):
        """`resolve_impact` on Drake's maps: map (4) from the pinned plant's D and J (the paper's),
        the stance ankle's impulse and the released map from the free-ankle plant (floating.py);
        `rear_load` (N): the staying foot's ground force before the impact (impact_duration_s)."""
        theta_dot_plus, impulse = self.impact_map(theta, theta_dot_minus)
        if self.checks.unilateral:
            rear = self.floating.impact(theta, theta_dot_minus, rear_pinned=True)[2]
        else:
            rear = np.zeros(2)

        def release():
            after, front, _, velocity = self.floating.impact(theta, theta_dot_minus,
                                                             rear_pinned=False)
            return after, front, velocity
        self._load(theta, theta_dot_minus)
        landing_mass = effective_mass_z(self._mass_and_bias()[0],
                                        self._swing_jacobian_and_bias()[0])
        outcome = resolve_impact((theta_dot_plus, impulse, rear), release, self.checks,
                                 released_foot, rear_load=rear_load,
                                 effective_mass_kg=landing_mass)
        self.last_impact_outcome = outcome
        return outcome

    def _relanding(self, working: _Working, ankle, landing) -> None:
        """The swing foot came down behind the stance foot (see the hand backend's `_relanding`):
        impact, then the landed foot is the rear (stance) foot."""
        reason = classify_landing(self.terrain, ankle, self.foot_length,
                                  self.checks.penetration_tolerance, self.checks.min_sole_on_tread)
        if reason is not None:
            self._fall(working, f"{BEHIND}: {reason} at t={working.time:.4f} s")
            return
        outcome = self.unilateral_impact(working.theta, working.theta_dot, "front foot",
                                         rear_load=self._stance_load(working))
        if outcome.violation is not None:
            self._fall(working, f"{BEHIND}: {outcome.violation} at x={ankle[0]:.4f} m, "
                       f"t={working.time:.4f} s")
            return
        rear_x = float(ankle[0])
        old_stance_x = float(working.stance_ankle[0])
        working.theta = working.theta[::-1].copy()
        working.theta_dot = np.array(outcome.theta_dot_plus)[::-1].copy()
        working.stance_ankle = np.array([rear_x, self.terrain.tread_at(rear_x).z])
        mode = working.mode
        working.mode = replace(mode, stance_leg=1 - mode.stance_leg,
                               torques=tuple(relabel_torques(mode.torques)),
                               phase=SINGLE_SUPPORT if outcome.released else DOUBLE_SUPPORT,
                               front_lift_x=old_stance_x if outcome.released else mode.front_lift_x,
                               rear_lift_time=None)
        if not outcome.released:
            self._on_treads(working)
        working.new_events.append(HybridEvent(
            working.time, "relanding_rear", f"the {BEHIND} at x={rear_x:.4f} m, landing at "
            f"({landing[0]:.3g}, {landing[1]:.3g}) m/s, impulse "
            f"({outcome.front_impulse[0]:.4g}, {outcome.front_impulse[1]:.4g}) N.s"
            + ("; the front foot left the ground" if outcome.released else "; double support")))

    def _on_treads(self, working: _Working) -> None:
        """Double support with the front ankle on its tread, the velocities on the contact again
        (core/contact_restore.py), on Drake's kinematics."""
        ax, az = working.stance_ankle
        front_x = float(ax + self.swing_ankle_offset(working.theta)[0])
        target_z = self.terrain.max_height(front_x, front_x + self.foot_length) - az

        def mass_and_jacobian(theta):
            self._load(theta, np.zeros(NUM_LINKS))
            return self._mass_and_bias()[0], self._swing_jacobian_and_bias()[0]
        working.theta = restore_front_contact(working.theta, target_z, self.swing_ankle_offset,
                                              mass_and_jacobian)
        working.theta_dot = self.impact_map(working.theta, working.theta_dot)[0]

    def lift_front(self, working: _Working, why: str) -> None:
        """Unilateral double support: the front foot leaves the ground; single support on the
        rear (stance) foot, labels and held torques unchanged."""
        front_x = float(working.stance_ankle[0] + self.swing_ankle_offset(working.theta)[0])
        working.mode = replace(working.mode, phase=SINGLE_SUPPORT,
                               front_lift_x=float(front_x))
        working.new_events.append(HybridEvent(
            working.time, "lift_off_front", f"{why}; the front foot leaves x={front_x:.4f} m"))

    def relabel(self, working: _Working, keep_torques: bool) -> None:
        """End of double support: theta, theta_dot reversed (docs/conventions.md), the stance
        ankle moves to the old front ankle (on its tread), the other physical leg is in stance;
        the held torques are mapped to the new labels unless ``keep_torques``."""
        offset = self.swing_ankle_offset(working.theta)
        front_x = float(working.stance_ankle[0] + offset[0])
        working.stance_ankle = np.array([front_x, self.terrain.tread_at(front_x).z])
        working.theta = working.theta[::-1].copy()
        working.theta_dot = working.theta_dot[::-1].copy()
        mode = working.mode
        torques = mode.torques if keep_torques else relabel_torques(mode.torques)
        working.mode = replace(mode, phase=SINGLE_SUPPORT, stance_leg=1 - mode.stance_leg,
                               torques=tuple(torques), rear_lift_time=float(working.time))

    def _check_requested_lift_off(self, working: _Working) -> None:
        """A requested lift-off must not press the lifted foot into the ground."""
        value = self.evaluate(working.theta, working.theta_dot, working.mode.torques,
                              working.torso_torque, SINGLE_SUPPORT)
        az = float(value.swing_ankle_acceleration[1])
        if az < -LIFT_OFF_ACCELERATION_TOLERANCE:
            self._fall(working, f"lift-off requested at t={working.time:.4f} s but the torques "
                       f"press the rear foot into the ground (its vertical acceleration would be "
                       f"{az:.4g} m/s^2 < 0)")

    def settle(self, working: _Working) -> None:
        """The checks at a segment's start: a finite state, a double support whose rear foot is
        unloaded lifts off at once, every assumption's margin (a violation is a fall)."""
        for _ in range(MAX_EVENTS_AT_ONE_INSTANT + 1):
            if working.mode.fallen:
                return
            if not (np.all(np.isfinite(working.theta)) and np.all(np.isfinite(working.theta_dot))):
                self._fall(working, f"numerical failure: the state is not finite at "
                           f"t={working.time:.4f} s")
                return
            sample, _ = self.contact_sample(working.time, working.theta, working.theta_dot,
                                            working.stance_ankle, working.mode,
                                            working.torso_torque)
            if working.mode.phase == DOUBLE_SUPPORT and sample.stance_force[1] <= 0.0:
                self.relabel(working, keep_torques=False)
                working.new_events.append(HybridEvent(
                    working.time, "lift_off_force",
                    "rear foot unloaded at the start of double support"))
                continue
            if (working.mode.phase == DOUBLE_SUPPORT and self.checks.unilateral
                    and sample.front_force[1] <= 0.0):
                self.lift_front(working, "front foot unloaded at the start of double support")
                continue
            names = violated(assumption_margins(sample, self.terrain, self.checks))
            if names:
                self._fall(working, self._reason(names, sample))
            return
        self._fall(working, f"numerical failure: phase chattering at t={working.time:.4f} s")

    # ---- dynamics -----------------------------------------------------------------------------

    def DoCalcTimeDerivatives(self, context, derivatives) -> None:
        x = context.get_continuous_state_vector().CopyToVector()
        mode = self.get_mode(context)
        if mode.fallen:
            derivatives.get_mutable_vector().SetFromVector(np.zeros(2 * NUM_LINKS))
            return
        theta, theta_dot = x[:NUM_LINKS], x[NUM_LINKS:]
        self._load(theta, theta_dot)
        mass, bias = self._mass_and_bias()
        force = self.generalized_force(mode.torques, self._torso_torque(context)) - bias
        if mode.phase == SINGLE_SUPPORT:
            theta_ddot = np.linalg.solve(mass, force)
        else:
            jacobian, jdot_v = self._swing_jacobian_and_bias()
            theta_ddot = np.linalg.solve(_kkt_matrix(mass, jacobian),
                                         np.concatenate([force, -jdot_v]))[:NUM_LINKS]
        derivatives.get_mutable_vector().SetFromVector(np.concatenate([theta_dot, theta_ddot]))

    # ---- outputs ------------------------------------------------------------------------------

    def _calc_state_output(self, context, output: BasicVector) -> None:
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    def _calc_stance_ankle_output(self, context, output: BasicVector) -> None:
        output.SetFromVector(self.get_stance_ankle(context))

    def _calc_swing_ankle_output(self, context, output: BasicVector) -> None:
        theta = context.get_continuous_state_vector().CopyToVector()[:NUM_LINKS]
        output.SetFromVector(self.get_stance_ankle(context) + self.swing_ankle_offset(theta))

    def _calc_ground_forces_output(self, context, output: BasicVector) -> None:
        sample, _ = self.sample_at(context)
        output.SetFromVector(np.array([*sample.stance_force, *sample.front_force]))

    def _calc_mode_output(self, context, output) -> None:
        output.set_value(self.get_mode(context))
