"""The biped with a FREE rear (stance) ankle, from drake_ref/biped.sdf and Drake alone.

The unilateral impact (docs/plant.md) needs the robot's dynamics with the rear foot not pinned:
the extended model, coordinates (x, z) of the rear ankle and then the link angles. A
MultibodyPlant cannot un-pin a joint at run time, so this module loads a second copy of the model
file in which the stance ankle's revolute joint hangs from a massless planar carriage (a prismatic
joint along x from the world, then one along z) instead of from the world. Its mass matrix and
the ankles' Jacobians are Drake's (CalcMassMatrix, CalcJacobianTranslationalVelocity); nothing
comes from the hand-derived model, so the hand backend's released-impact map is checked against
an independent computation (`biped-cosim validate`, check `impact_unilateral`).

Coordinates: Drake's v = (x_dot, z_dot, q_dot) with q the relative joint angles;
theta-coordinates (x_dot, z_dot, theta_dot) through v = T v_theta, T = blockdiag(I2, A^-1)
(drake_ref/coordinates.py).
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from biped_cosim.drake_ref import coordinates
from biped_cosim.drake_ref.reference import (JOINT_NAMES, MODEL_FILE,
                                             SWING_ANKLE_IN_SHANK, set_link_inertias)

_XZ = [0, 2]
_MASSLESS = """<inertial><mass>0</mass><inertia><ixx>0</ixx><iyy>0</iyy><izz>0</izz>
        <ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia></inertial>"""
_CARRIAGE = f"""
    <link name="rear_ankle_carriage">{_MASSLESS}</link>
    <link name="rear_ankle_base">{_MASSLESS}</link>
    <joint name="rear_ankle_x" type="prismatic">
      <parent>world</parent><child>rear_ankle_carriage</child>
      <axis><xyz expressed_in="__model__">1 0 0</xyz><limit><effort>0</effort></limit></axis>
    </joint>
    <joint name="rear_ankle_z" type="prismatic">
      <parent>rear_ankle_carriage</parent><child>rear_ankle_base</child>
      <axis><xyz expressed_in="__model__">0 0 1</xyz><limit><effort>0</effort></limit></axis>
    </joint>
"""


def floating_model_text() -> str:
    """biped.sdf with the stance ankle hung from the x-z carriage instead of the world."""
    text = MODEL_FILE.read_text()
    anchor = '<joint name="stance_ankle" type="revolute">'
    if text.count("<parent>world</parent>") != 1 or anchor not in text:
        raise RuntimeError(f"{MODEL_FILE}: expected one joint to the world, the stance ankle")
    text = text.replace("<parent>world</parent>", "<parent>rear_ankle_base</parent>")
    return text.replace(anchor, _CARRIAGE + "    " + anchor)


class DrakeFloatingBiped:
    """The extended (free rear ankle) model in a continuous MultibodyPlant, in theta coordinates.

    link_masses_kg, link_inertias_kgm2: as DrakeHybridBiped (None: the file's, Table 1).
    Not thread-safe (one context).
    """

    def __init__(self, link_masses_kg=None, link_inertias_kgm2=None, gravity_mps2: float = 9.81):
        plant = MultibodyPlant(time_step=0.0)
        Parser(plant).AddModelsFromString(floating_model_text(), "sdf")
        plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -gravity_mps2])
        plant.Finalize()
        self.plant = plant
        self.context = plant.CreateDefaultContext()
        self._world = plant.world_frame()
        self._links = set_link_inertias(plant, self.context, link_masses_kg,
                                        link_inertias_kgm2)
        # index maps: Drake's q / v order -> (x, z, q1..q5)
        names = ("rear_ankle_x", "rear_ankle_z") + JOINT_NAMES
        self._q_index = [plant.GetJointByName(n).position_start() for n in names]
        self._v_index = [plant.GetJointByName(n).velocity_start() for n in names]
        self._transform = np.zeros((7, 7))
        self._transform[:2, :2] = np.eye(2)
        self._transform[2:, 2:] = coordinates.A_INV
        self._rear = self._links[0].body_frame()
        self._front = plant.GetBodyByName("swing_shank").body_frame()

    def _set(self, theta) -> None:
        q = np.zeros(7)
        q[self._q_index] = np.concatenate([np.zeros(2), coordinates.q_from_theta(theta)])
        self.plant.SetPositions(self.context, q)

    def _permute(self, matrix_v: np.ndarray) -> np.ndarray:
        """Columns in Drake's v order -> columns in (x, z, q) order."""
        return matrix_v[..., self._v_index]

    def mass_matrix(self, theta) -> np.ndarray:
        """D_e (7x7) on (x_dot, z_dot, theta_dot) of the rear ankle and the links."""
        self._set(theta)
        mass = self.plant.CalcMassMatrix(self.context)[np.ix_(self._v_index, self._v_index)]
        return self._transform.T @ mass @ self._transform

    def ankle_jacobians(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """(J_rear, J_front) (2x7 each): the rear and the front ankle's (x, z) velocity
        Jacobians."""
        self._set(theta)
        result = []
        for frame, point in ((self._rear, np.zeros(3)), (self._front, SWING_ANKLE_IN_SHANK)):
            jacobian = self.plant.CalcJacobianTranslationalVelocity(
                self.context, JacobianWrtVariable.kV, frame, point, self._world, self._world)
            result.append(self._permute(jacobian[_XZ, :]) @ self._transform)
        return result[0], result[1]

    def impact(self, theta, theta_dot_minus, rear_pinned: bool):
        """Plastic impact of the front ankle, the rear ankle at rest before it and pinned
        (`rear_pinned`) or free. Returns (theta_dot_plus (5,), front impulse (2,), rear impulse
        (2,), rear ankle velocity after (2,)); N s and m/s; the rear impulse is zero when free,
        its velocity zero when pinned."""
        mass = self.mass_matrix(theta)
        rear, front = self.ankle_jacobians(theta)
        constraint = np.vstack([rear, front]) if rear_pinned else front
        velocity = np.concatenate([np.zeros(2), np.asarray(theta_dot_minus, float)])
        inv_ct = np.linalg.solve(mass, constraint.T)
        impulse = -np.linalg.solve(constraint @ inv_ct, constraint @ velocity)
        after = velocity + inv_ct @ impulse
        if rear_pinned:
            return after[2:], impulse[2:], impulse[:2], np.zeros(2)
        return after[2:], impulse, np.zeros(2), rear @ after

    def kinetic_energy(self, theta, theta_dot, base_velocity=(0.0, 0.0)) -> float:
        v_theta = np.concatenate([np.asarray(base_velocity, float), np.asarray(theta_dot, float)])
        return float(0.5 * v_theta @ self.mass_matrix(theta) @ v_theta)
