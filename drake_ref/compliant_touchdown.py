"""A touchdown on compliant ground in Drake (SAP): does a loaded rear foot stay down?

The rigid unilateral impact (docs/plant.md) releases the rear foot wherever map (4) would pull
it. That map's impact is instantaneous: the rear foot carries the robot's weight just before it,
but a force acting for zero time gives no impulse. On a compliant contact the front foot's
impact lasts a finite time, and over it the rear foot's load acts as well. This module measures
which effect wins, with Drake's own contact solver and no hand-derived quantity:

- a discrete MultibodyPlant (SAP) of drake_ref/floating.py's model (the rear ankle on an x-z
  carriage, free to leave the ground);
- a point contact (a 1 mm sphere) under each ankle, against a box tread under each foot. The
  contacts are compliant (`stiffness_npm`, SAP's linear model with the dissipation time scale
  `dissipation_s`), with friction high enough to stick;
- the robot starts in single support at the pre-impact state, the rear contact at rest under
  its static load (compressed by F_z / k), the front ankle `approach_gap_m` above its tread
  and moving down;
- held joint torques: the ones that give zero joint accelerations with the rear ankle at rest
  (Drake's bias and gravity terms), so that the robot approaches the touchdown smoothly.

`compliant_touchdown` returns the rear foot's normal force and lift over the touchdown, and the
front impulse. `touchdown_sweep` runs it over stiffnesses, beside the rigid prediction (the
rear impulse under the pinned map, from floating.py).
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import AddContactMaterial, Box, ProximityProperties, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from biped_cosim.drake_ref import coordinates
from biped_cosim.drake_ref.floating import floating_model_text
from biped_cosim.drake_ref.reference import JOINT_NAMES, SWING_ANKLE_IN_SHANK

_XZ = [0, 2]
SPHERE_RADIUS_M = 1e-3
#: a friction coefficient high enough that the feet stick (the normal force alone is studied)
STICKING_FRICTION = 5.0
#: m: each tread box is this long, centred under its ankle (the feet are >= 0.2 m apart)
TREAD_LENGTH_M = 0.16
TREAD_THICKNESS_M = 0.2


class _TouchdownPlant:
    """The discrete floating biped with a sphere under each ankle and a box tread under each."""

    def __init__(self, stiffness_npm: float, dissipation_s: float, time_step_s: float,
                 gravity_mps2: float, friction: float = STICKING_FRICTION):
        builder = DiagramBuilder()
        config = MultibodyPlantConfig(time_step=time_step_s, discrete_contact_approximation="sap")
        plant, _ = AddMultibodyPlant(config, builder)
        Parser(plant).AddModelsFromString(floating_model_text(), "sdf")
        plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -gravity_mps2])
        self.properties = ProximityProperties()
        AddContactMaterial(dissipation=0.0, point_stiffness=stiffness_npm,
                           friction=CoulombFriction(friction, friction),
                           properties=self.properties)
        self.properties.AddProperty("material", "relaxation_time", dissipation_s)
        self.rear_body = plant.GetBodyByName("stance_shank")
        self.front_body = plant.GetBodyByName("swing_shank")
        # a sphere centred on each ankle: its bottom SPHERE_RADIUS_M below the ankle
        plant.RegisterCollisionGeometry(self.rear_body, RigidTransform(), Sphere(SPHERE_RADIUS_M),
                                        "rear_foot", self.properties)
        plant.RegisterCollisionGeometry(self.front_body, RigidTransform(SWING_ANKLE_IN_SHANK),
                                        Sphere(SPHERE_RADIUS_M), "front_foot", self.properties)
        self.plant, self.builder = plant, builder
        self.names = ("rear_ankle_x", "rear_ankle_z") + JOINT_NAMES

    def add_tread(self, name: str, x_centre: float, top_z: float) -> None:
        pose = RigidTransform([x_centre, 0.0, top_z - 0.5 * TREAD_THICKNESS_M])
        self.plant.RegisterCollisionGeometry(
            self.plant.world_body(), pose, Box(TREAD_LENGTH_M, 1.0, TREAD_THICKNESS_M), name,
            self.properties)

    def finalize(self):
        self.plant.Finalize()
        self.diagram = self.builder.Build()
        plant = self.plant
        self.q_index = [plant.GetJointByName(n).position_start() for n in self.names]
        self.v_index = [plant.GetJointByName(n).velocity_start() for n in self.names]
        self.actuated = [plant.GetJointByName(n).velocity_start() for n in JOINT_NAMES]


def _ankles(plant, context, rear_body, front_body):
    """((x, z) rear ankle, (x, z) front ankle, (vx, vz) rear, (vx, vz) front) in the world."""
    out = []
    for body, point in ((rear_body, np.zeros(3)), (front_body, SWING_ANKLE_IN_SHANK)):
        frame = body.body_frame()
        out.append(plant.CalcPointsPositions(context, frame, point, plant.world_frame())[_XZ, 0])
    for body, point in ((rear_body, np.zeros(3)), (front_body, SWING_ANKLE_IN_SHANK)):
        jacobian = plant.CalcJacobianTranslationalVelocity(
            context, JacobianWrtVariable.kV, body.body_frame(), point, plant.world_frame(),
            plant.world_frame())
        out.append((jacobian @ plant.GetVelocities(context))[_XZ])
    return out


def _normal_forces(plant, context, rear_body, front_body) -> tuple[float, float]:
    """The ground's normal force (N, +z) on the rear and on the front foot."""
    results = plant.get_contact_results_output_port().Eval(context)
    forces = {rear_body.index(): 0.0, front_body.index(): 0.0}
    for i in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(i)
        force_on_b = float(info.contact_force()[2])
        if info.bodyB_index() in forces:
            forces[info.bodyB_index()] += force_on_b
        if info.bodyA_index() in forces:
            forces[info.bodyA_index()] -= force_on_b
    return forces[rear_body.index()], forces[front_body.index()]


def _held_torques_and_load(probe: _TouchdownPlant, context, u) -> tuple[np.ndarray, np.ndarray]:
    """(joint torques, the ground's force (F_x, F_z) on the rear ankle) at the probe's state.

    u None: the torques of zero joint accelerations with the rear ankle at rest. Else the held
    torques u, with the joint accelerations of single support (the rear ankle at rest) from
    Drake's forward dynamics, and the load the carriage rows of M vdot + C v - tau_g - B u."""
    plant = probe.plant
    bias = plant.CalcBiasTerm(context) - plant.CalcGravityGeneralizedForces(context)
    carriage = probe.v_index[:2]
    if u is None:
        return bias[probe.actuated], bias[carriage]
    actuation = plant.MakeActuationMatrix() @ np.asarray(u, float)
    joints = probe.actuated
    mass = plant.CalcMassMatrix(context)
    vdot = np.zeros(plant.num_velocities())
    vdot[joints] = np.linalg.solve(mass[np.ix_(joints, joints)], (actuation - bias)[joints])
    load = (mass @ vdot + bias - actuation)[carriage]
    return np.asarray(u, float), load


def compliant_touchdown(theta, theta_dot, stiffness_npm: float, dissipation_s: float = 0.0,
                        time_step_s: float = 1e-4, u=None, friction: float = STICKING_FRICTION,
                        duration_s: float = 0.04, approach_gap_m: float = 1e-3,
                        gravity_mps2: float = 9.81) -> dict:
    """One touchdown on compliant treads (see the module docstring), as plain data:
    {"rear_load_n" (the rear foot's load (F_x, F_z) before it), "min_rear_force_n" (its least
    normal force after the front's first contact), "rear_lift_m" (the rear ankle's largest rise
    above its loaded rest), "rear_left" (its normal force reached zero), "impact_duration_s"
    (from the front's first contact until its ankle stops moving down), "front_impulse_ns"
    (over that time), "front_contact_s" (the first contact), "rear_slip_m" (the rear ankle's
    largest horizontal travel while it carries load)}. u: the held joint torques (N m, Drake's
    joint order; None: those of zero joint accelerations); friction: both contacts'."""
    theta = np.asarray(theta, float)
    probe = _TouchdownPlant(stiffness_npm, dissipation_s, time_step_s, gravity_mps2)
    probe.finalize()
    context = probe.plant.CreateDefaultContext()
    q = probe.plant.GetPositions(context)
    q[probe.q_index] = np.concatenate([np.zeros(2), coordinates.q_from_theta(theta)])
    v = np.zeros(probe.plant.num_velocities())
    v[probe.v_index] = np.concatenate([np.zeros(2), coordinates.q_from_theta(theta_dot)])
    probe.plant.SetPositions(context, q)
    probe.plant.SetVelocities(context, v)
    torques, load = _held_torques_and_load(probe, context, u)
    rear, front, _, _ = _ankles(probe.plant, context, probe.rear_body, probe.front_body)
    sink = float(load[1]) / stiffness_npm  # the rear contact's static compression
    model = _TouchdownPlant(stiffness_npm, dissipation_s, time_step_s, gravity_mps2, friction)
    model.add_tread("rear_tread", float(rear[0]), float(rear[1]) - SPHERE_RADIUS_M)
    model.add_tread("front_tread", float(front[0]),
                    float(front[1]) - SPHERE_RADIUS_M - sink - approach_gap_m)
    model.finalize()
    plant = model.plant
    simulator = Simulator(model.diagram)
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    q[model.q_index[1]] = -sink
    plant.SetPositions(context, q)
    plant.SetVelocities(context, v)
    plant.get_actuation_input_port().FixValue(context, torques)
    simulator.Initialize()
    rest = _ankles(plant, context, model.rear_body, model.front_body)[0]
    rest_z = float(rest[1])
    first_contact = end = None
    min_rear, lift, impulse, slip = np.inf, 0.0, 0.0, 0.0
    for k in range(1, int(round(duration_s / time_step_s)) + 1):
        simulator.AdvanceTo(k * time_step_s)
        rear_n, front_n = _normal_forces(plant, context, model.rear_body, model.front_body)
        if first_contact is None and front_n > 0.0:
            first_contact = k * time_step_s
        if first_contact is None:
            continue
        min_rear = min(min_rear, rear_n)
        rear_pos, _, _, front_velocity = _ankles(plant, context, model.rear_body,
                                                 model.front_body)
        lift = max(lift, float(rear_pos[1]) - rest_z)
        if rear_n > 0.0:
            slip = max(slip, abs(float(rear_pos[0]) - float(rest[0])))
        if end is None:
            impulse += front_n * time_step_s
            if front_velocity[1] >= 0.0:
                end = k * time_step_s
    return {"stiffness_npm": stiffness_npm, "dissipation_s": dissipation_s,
            "time_step_s": time_step_s, "rear_load_n": [float(x) for x in load],
            "min_rear_force_n": None if first_contact is None else float(min_rear),
            "rear_lift_m": float(lift),
            "rear_left": bool(first_contact is not None and min_rear <= 0.0),
            "impact_duration_s": None if end is None else end - first_contact,
            "front_impulse_ns": float(impulse), "front_contact_s": first_contact,
            "rear_slip_m": float(slip)}


def touchdown_sweep(theta, theta_dot, stiffnesses_npm=(1e4, 1e5, 1e6, 1e7),
                    dissipations_s=(0.0, 0.01), time_step_s: float = 1e-4) -> dict:
    """`compliant_touchdown` over stiffnesses and dissipation time scales, beside the rigid
    prediction: the rear ankle's impulse under the pinned map (floating.py; < 0: released)."""
    from biped_cosim.drake_ref.floating import DrakeFloatingBiped

    rigid = DrakeFloatingBiped().impact(theta, theta_dot, rear_pinned=True)
    cases = [compliant_touchdown(theta, theta_dot, k, d, time_step_s)
             for d in dissipations_s for k in stiffnesses_npm]
    return {"rigid_rear_impulse_ns": rigid[2].tolist(),
            "rigid_front_impulse_ns": rigid[1].tolist(), "cases": cases}
