"""Drake reference of the 5-link biped: every quantity from drake_ref/biped.sdf and Drake alone.

`DrakeBiped` loads the model file into a continuous MultibodyPlant (the stance ankle pinned at
the world origin by its revolute joint) and returns, in the project's convention
(docs/conventions.md: absolute angles ``theta``, positions (x, z) relative to the stance
ankle, SI units, radians), the terms of

    single support  D(theta) theta_ddot + H(theta, theta_dot) theta_dot + G(theta) = B u
    double support  the same + J^T lam,  J theta_ddot = -J_dot theta_dot
    impact          theta_dot+ = theta_dot- - D^-1 J^T (J D^-1 J^T)^-1 J theta_dot-

The conversion between Drake's relative joint angles q and theta lives in
drake_ref/coordinates.py.  This module never imports the hand-derived model (components/).
"""

from __future__ import annotations

from pathlib import Path
import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, RotationalInertia, SpatialInertia

from biped_cosim.drake_ref import coordinates

#: The model file of the Table-1 robot.
MODEL_FILE = Path(__file__).with_name("biped.sdf")

#: Link bodies in the order of theta (index 0..4 = links 1..5).
LINK_NAMES = ("stance_shank", "stance_thigh", "torso", "swing_thigh", "swing_shank")
#: Joints in the order of q and of the actuation vector u.
JOINT_NAMES = ("stance_ankle", "stance_knee", "stance_hip", "swing_hip", "swing_knee")

#: Named points: (body, position in the body frame, m).  The body frames sit at each body's
#: joint with its parent (see biped.sdf).
POINTS_IN_BODY = {
    "knee_stance": ("stance_thigh", (0.0, 0.0, 0.0)),
    "hip": ("torso", (0.0, 0.0, 0.0)),
    "head": ("torso", (0.0, 0.0, 0.7)),
    "knee_swing": ("swing_shank", (0.0, 0.0, 0.0)),
    "ankle_swing": ("swing_shank", (0.0, 0.0, -0.54)),
}
SWING_ANKLE_IN_SHANK = np.array([0.0, 0.0, -0.54])

_XZ = [0, 2]  # rows of a 3-vector in the x-z plane


def load_biped(plant: MultibodyPlant):
    """Add drake_ref/biped.sdf to ``plant`` (not yet finalized); returns its model instance."""
    (model_instance,) = Parser(plant).AddModels(str(MODEL_FILE))
    return model_instance


def set_link_inertias(plant: MultibodyPlant, context, masses=None, inertias=None) -> list:
    """Give the five links (LINK_NAMES) of a finalized `plant` these masses (kg) and planar
    inertias about their COM (kg m^2) in `context` (None: the model file's, Table 1); the COM
    positions stay the file's. Returns the link bodies. Raises ValueError on a mass or an
    inertia that is not > 0."""
    links = [plant.GetBodyByName(name) for name in LINK_NAMES]
    for i, body in enumerate(links):
        default = body.default_spatial_inertia()
        mass = default.get_mass() if masses is None else float(masses[i])
        com = default.get_com()
        inertia = default.Shift(com).CalcRotationalInertia()  # about the COM
        if inertias is not None:
            value = float(inertias[i])
            inertia = RotationalInertia(value, value, inertia.get_moments()[2])  # planar link
        if not (mass > 0.0 and inertia.get_moments()[1] > 0.0):
            raise ValueError(f"link {LINK_NAMES[i]}: mass and inertia must be > 0, got "
                             f"{mass!r} kg, {inertia.get_moments()[1]!r} kg m^2")
        body.SetSpatialInertiaInBodyFrame(
            context, SpatialInertia.MakeFromCentralInertia(mass, com, inertia))
    return links


def check_coordinate_order(plant: MultibodyPlant) -> None:
    """Raise if Drake's q, v or actuation order is not JOINT_NAMES (the conversion assumes it)."""
    for i, name in enumerate(JOINT_NAMES):
        joint = plant.GetJointByName(name)
        if joint.position_start() != i or joint.velocity_start() != i:
            raise RuntimeError(f"joint {name} is at q[{joint.position_start()}], expected q[{i}]")
        actuator = plant.GetJointActuatorByName(name)
        if actuator.input_start() != i:
            raise RuntimeError(f"actuator {name} is at u[{actuator.input_start()}], expected "
                               f"u[{i}]")


class DrakeBiped:
    """The pinned 5-link biped in a continuous MultibodyPlant, answered in theta coordinates.

    Parameters
    ----------
    gravity_mps2:
        Magnitude of gravity (m/s^2), along -z.  9.81 like the project's RobotParameters.

    All methods take ``theta`` (5,) absolute angles (rad) and ``theta_dot`` (5,) (rad/s);
    ``u`` (5,) are the joint torques of docs/conventions.md (N m), equal to Drake's
    actuation vector.  Results are numpy arrays.  Not thread-safe (one shared context).
    """

    def __init__(self, gravity_mps2: float = 9.81):
        self.plant = MultibodyPlant(time_step=0.0)
        load_biped(self.plant)
        self.plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -gravity_mps2])
        self.plant.Finalize()
        check_coordinate_order(self.plant)
        self.gravity_mps2 = float(gravity_mps2)
        self.context = self.plant.CreateDefaultContext()
        self._world = self.plant.world_frame()
        self._links = [self.plant.GetBodyByName(name) for name in LINK_NAMES]
        self._swing_shank_frame = self.plant.GetBodyByName("swing_shank").body_frame()
        self._stance_ankle = self.plant.GetJointByName("stance_ankle")
        self._actuation = self.plant.get_actuation_input_port()
        self._actuation.FixValue(self.context, np.zeros(coordinates.NUM_LINKS))
        self.total_mass = float(sum(body.default_mass() for body in self._links))

    # ---- state -------------------------------------------------------------------------

    def _set(self, theta, theta_dot=None, u=None) -> None:
        """Load theta (and theta_dot, u) into the shared context as Drake's q, v, actuation."""
        self.plant.SetPositions(self.context, coordinates.q_from_theta(theta))
        velocity = np.zeros(5) if theta_dot is None else coordinates.q_from_theta(theta_dot)
        self.plant.SetVelocities(self.context, velocity)
        self._actuation.FixValue(self.context, np.zeros(5) if u is None else np.asarray(u, float))

    # ---- dynamics terms ----------------------------------------------------------------

    def mass_matrix(self, theta) -> np.ndarray:
        """D(theta) (5x5, kg m^2) = A^-T M_q A^-1, M_q from CalcMassMatrix."""
        self._set(theta)
        return coordinates.matrix_to_theta(self.plant.CalcMassMatrix(self.context))

    def coriolis_times_velocity(self, theta, theta_dot) -> np.ndarray:
        """H(theta, theta_dot) theta_dot (5,, N m) = A^-T C_q, C_q from CalcBiasTerm (left side)."""
        self._set(theta, theta_dot)
        return coordinates.force_to_theta(self.plant.CalcBiasTerm(self.context))

    def gravity_vector(self, theta) -> np.ndarray:
        """G(theta) (5,, N m) on the LEFT-hand side: -A^-T CalcGravityGeneralizedForces."""
        self._set(theta)
        return -coordinates.force_to_theta(self.plant.CalcGravityGeneralizedForces(self.context))

    def actuation_matrix(self) -> np.ndarray:
        """B (5x5): generalized force on theta per unit joint torque, A^-T MakeActuationMatrix."""
        return coordinates.force_to_theta(self.plant.MakeActuationMatrix())

    def ssp_acceleration(self, theta, theta_dot, u) -> np.ndarray:
        """theta_ddot in single support from Drake's forward dynamics (CalcTimeDerivatives)."""
        self._set(theta, theta_dot, u)
        derivatives = self.plant.AllocateTimeDerivatives()
        self.plant.CalcTimeDerivatives(self.context, derivatives)
        return coordinates.theta_from_q(derivatives.get_vector().CopyToVector()[5:])

    # ---- kinematics --------------------------------------------------------------------

    def points(self, theta) -> dict[str, np.ndarray]:
        """Named points (x, z) in m relative to the stance ankle.

        Keys: knee_stance, hip, head, knee_swing, ankle_swing, com (whole robot) and
        com_link1 .. com_link5 (links in theta order).
        """
        self._set(theta)
        result = {}
        for name, (body, p_body) in POINTS_IN_BODY.items():
            frame = self.plant.GetBodyByName(body).body_frame()
            p_world = self.plant.CalcPointsPositions(self.context, frame, np.array(p_body),
                                                     self._world)
            result[name] = p_world[_XZ, 0].copy()
        result["com"] = self.plant.CalcCenterOfMassPositionInWorld(self.context)[_XZ]
        for i, body in enumerate(self._links):
            p_com = body.CalcCenterOfMassInBodyFrame(self.context)
            p_world = self.plant.CalcPointsPositions(self.context, body.body_frame(), p_com,
                                                     self._world)
            result[f"com_link{i + 1}"] = p_world[_XZ, 0].copy()
        return result

    def swing_ankle_jacobian(self, theta) -> np.ndarray:
        """J (2x5, m/rad): d(x, z)_swing_ankle / d theta = J_q A^-1
        (CalcJacobianTranslationalVelocity)."""
        self._set(theta)
        jacobian_q = self.plant.CalcJacobianTranslationalVelocity(
            self.context, JacobianWrtVariable.kV, self._swing_shank_frame, SWING_ANKLE_IN_SHANK,
            self._world, self._world)
        return coordinates.jacobian_to_theta(jacobian_q[_XZ, :])

    def swing_ankle_jdot_v(self, theta, theta_dot) -> np.ndarray:
        """J_dot theta_dot (2,, m/s^2): the swing ankle's bias acceleration (x, z)."""
        self._set(theta, theta_dot)
        bias = self.plant.CalcBiasTranslationalAcceleration(
            self.context, JacobianWrtVariable.kV, self._swing_shank_frame, SWING_ANKLE_IN_SHANK,
            self._world, self._world)
        return bias[_XZ, 0].copy()

    def swing_ankle_velocity(self, theta, theta_dot) -> np.ndarray:
        """Swing ankle velocity (x, z) in m/s: Drake's translational Jacobian times v."""
        self._set(theta, theta_dot)
        return self.plant.CalcJacobianTranslationalVelocity(
            self.context, JacobianWrtVariable.kV, self._swing_shank_frame, SWING_ANKLE_IN_SHANK,
            self._world, self._world)[_XZ, :] @ self.plant.GetVelocities(self.context)

    def com_velocity(self, theta, theta_dot) -> np.ndarray:
        """Whole-robot COM velocity (x, z) in m/s (CalcCenterOfMassTranslationalVelocityInWorld)."""
        self._set(theta, theta_dot)
        return self.plant.CalcCenterOfMassTranslationalVelocityInWorld(self.context)[_XZ]

    # ---- energies ----------------------------------------------------------------------

    def kinetic_energy(self, theta, theta_dot) -> float:
        """Kinetic energy (J), CalcKineticEnergy."""
        self._set(theta, theta_dot)
        return float(self.plant.CalcKineticEnergy(self.context))

    def potential_energy(self, theta) -> float:
        """Gravitational potential energy (J), zero at the stance ankle's height
        (CalcPotentialEnergy)."""
        self._set(theta)
        return float(self.plant.CalcPotentialEnergy(self.context))

    # ---- double support, impact, ground force ------------------------------------------

    def dsp_dynamics(self, theta, theta_dot, u) -> tuple[np.ndarray, np.ndarray]:
        """Both ankles pinned: solve the KKT system

            [D  -J^T] [theta_ddot]   [B u - H theta_dot - G]
            [J   0  ] [lam       ] = [-J_dot theta_dot     ]

        with Drake's D, H theta_dot, G, B, J, J_dot theta_dot.  Returns (theta_ddot (5,),
        lam (2,)), lam = (F_x, F_z) the ground's force on the front (swing) foot in N.
        """
        mass = self.mass_matrix(theta)
        jacobian = self.swing_ankle_jacobian(theta)
        rhs_dynamics = (self.actuation_matrix() @ np.asarray(u, float)
                        - self.coriolis_times_velocity(theta,
                                                       theta_dot) - self.gravity_vector(theta))
        kkt = np.block([[mass, -jacobian.T], [jacobian, np.zeros((2, 2))]])
        rhs = np.concatenate([rhs_dynamics, -self.swing_ankle_jdot_v(theta, theta_dot)])
        solution = np.linalg.solve(kkt, rhs)
        return solution[:5], solution[5:]

    def impact_map(self, theta, theta_dot_minus) -> tuple[np.ndarray, np.ndarray]:
        """Plastic impact of the swing ankle, stance ankle still pinned (eq. 4).

        theta_dot+ = theta_dot- - D^-1 J^T (J D^-1 J^T)^-1 J theta_dot-, with Drake's D and J.
        Returns (theta_dot_plus (5,), impulse (2,)): impulse = -(J D^-1 J^T)^-1 J theta_dot-
        is the ground's impulse (x, z) on the front foot in N s.  Afterwards J theta_dot+ = 0.
        """
        theta_dot_minus = np.asarray(theta_dot_minus, float)
        mass = self.mass_matrix(theta)
        jacobian = self.swing_ankle_jacobian(theta)
        mass_inv_jt = np.linalg.solve(mass, jacobian.T)
        impulse = -np.linalg.solve(jacobian @ mass_inv_jt, jacobian @ theta_dot_minus)
        return theta_dot_minus + mass_inv_jt @ impulse, impulse

    def stance_ankle_reaction(self, theta, theta_dot, u) -> tuple[np.ndarray, float]:
        """Drake's stance-ankle joint reaction in single support, in world axes.

        From get_reaction_forces_output_port(): F_CJc_Jc, the spatial force of the parent
        (the world, i.e. the foot on the ground) on the child (stance shank) at the ankle,
        rotated to world.  Returns (force (F_x, F_z) in N, moment about +y in N m).
        """
        self._set(theta, theta_dot, u)
        reactions = self.plant.get_reaction_forces_output_port().Eval(self.context)
        spatial_force = reactions[int(self._stance_ankle.index())]
        rotation = self.plant.EvalBodyPoseInWorld(self.context, self._links[0]).rotation().matrix()
        force_world = rotation @ spatial_force.translational()
        moment_world = rotation @ spatial_force.rotational()
        return force_world[_XZ].copy(), float(moment_world[1])

    def stance_ground_force_and_cop(self, theta, theta_dot, u) -> tuple[np.ndarray, float]:
        """Ground force on the stance foot and its centre of pressure, single support.

        The foot is massless, so the ground's force on it equals the force the foot passes to
        the shank: Drake's stance-ankle reaction force (see `stance_ankle_reaction`).  Moment
        balance of the foot about the ankle (on the sole) with the shank's moment -u1 on it
        gives x_cop = x_ankle - u1 / F_z (x_ankle = 0 here).  The moment used is the reaction's
        own moment about +y: in Drake 1.58 it includes the joint actuator's torque, so it
        equals u1 (to round-off).  Sign check: u1 > 0 turns the
        shank forward (+theta) and by reaction tips the foot's toe up, so the ground must push
        harder under the heel: the CoP moves behind the ankle, x_cop < 0, as the formula says.

        Returns (force (F_x, F_z) in N, x_cop in m relative to the stance ankle).
        """
        force, ankle_moment = self.stance_ankle_reaction(theta, theta_dot, u)
        return force, -ankle_moment / float(force[1])
