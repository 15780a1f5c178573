"""The hand-derived model of the 5-link planar biped, pinned at the stance ankle.

Derived once by a Lagrangian in CasADi symbolics (SX), so that the same expressions serve the
plant (numeric evaluation), the NMPC (symbolic calls inside an NLP) and code generation. Every
CasADi function takes the robot's parameter vector `p` (`RobotParameters.as_vector()`) as its last
argument, so a controller can carry its model as NLP parameters.

Conventions (docs/conventions.md): absolute angles `theta` from the upward vertical, positive when
a link's upper end is ahead (+x); origin at the stance ankle; x forward, z up; joint torques `u` of
the five actuators act through `B = A^-T` (generalized force `B u` on theta).
"""

from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from biped_cosim.core.robot import PARAMETER_LAYOUT, PARAMETER_VECTOR_SIZE, RobotParameters

POINT_NAMES = ("knee_stance", "hip", "head", "knee_swing", "ankle_swing", "com",
               "com_link1", "com_link2", "com_link3", "com_link4", "com_link5")

#: theta = RELATIVE_TO_ABSOLUTE @ q for the relative joint angles q of the five actuated joints.
RELATIVE_TO_ABSOLUTE = np.tril(np.ones((5, 5)))
#: Generalized force on theta per unit joint torque: B = A^-T, (B u)_i = u_i - u_{i+1}.
ACTUATION_MATRIX = np.linalg.inv(RELATIVE_TO_ABSOLUTE).T


def _unit(angle):
    """Unit vector (x, z) of a link whose upper end leans forward by `angle` from the vertical."""
    return ca.vertcat(ca.sin(angle), ca.cos(angle))


def _derive(theta, dtheta, p):
    """All symbolic expressions of the model, as a dict of SX."""
    layout = PARAMETER_LAYOUT
    lengths, masses = p[layout["lengths"]], p[layout["masses"]]
    inertias, coms = p[layout["inertias"]], p[layout["com_distances"]]
    gravity = p[layout["gravity"]]
    e = [_unit(theta[i]) for i in range(5)]
    ankle = ca.DM.zeros(2, 1)
    knee_stance = ankle + lengths[0] * e[0]
    hip = knee_stance + lengths[1] * e[1]
    head = hip + lengths[2] * e[2]
    knee_swing = hip - lengths[3] * e[3]
    ankle_swing = knee_swing - lengths[4] * e[4]
    com_links = [
        ankle + coms[0] * e[0],
        knee_stance + coms[1] * e[1],
        hip + coms[2] * e[2],
        knee_swing + coms[3] * e[3],
        ankle_swing + coms[4] * e[4],
    ]
    total_mass = ca.sum1(masses)
    com = sum(masses[i] * com_links[i] for i in range(5)) / total_mass

    kinetic = 0
    for i in range(5):
        velocity = ca.jtimes(com_links[i], theta, dtheta)
        kinetic += 0.5 * masses[i] * ca.dot(velocity, velocity) + 0.5 * inertias[i] * dtheta[i] ** 2
    potential = gravity * sum(masses[i] * com_links[i][1] for i in range(5))

    mass_matrix = ca.hessian(kinetic, dtheta)[0]
    # Christoffel symbols: H[k, j] = sum_i 1/2 (dD_kj/dth_i + dD_ki/dth_j - dD_ij/dth_k) dth_i
    # dmass[k][j, i] = dD_jk/dth_i
    dmass = [ca.jacobian(mass_matrix[:, k], theta) for k in range(5)]
    coriolis = ca.SX.zeros(5, 5)
    for k in range(5):
        for j in range(5):
            entry = 0
            for i in range(5):
                entry += 0.5 * (dmass[j][k, i] + dmass[i][k, j] - dmass[j][i, k]) * dtheta[i]
            coriolis[k, j] = entry
    gravity_vector = ca.gradient(potential, theta)

    swing_jacobian = ca.jacobian(ankle_swing, theta)
    swing_jdot_v = ca.jtimes(swing_jacobian @ dtheta, theta, dtheta)
    com_jacobian = ca.jacobian(com, theta)
    com_jdot_v = ca.jtimes(com_jacobian @ dtheta, theta, dtheta)
    points = ca.horzcat(knee_stance, hip, head, knee_swing, ankle_swing, com, *com_links)
    return dict(mass_matrix=mass_matrix, coriolis=coriolis, gravity=gravity_vector,
                points=points, swing_jacobian=swing_jacobian, swing_jdot_v=swing_jdot_v,
                com=com, com_jacobian=com_jacobian, com_jdot_v=com_jdot_v,
                kinetic=kinetic, potential=potential, total_mass=total_mass, gravity_acc=gravity)


class SymbolicBiped:
    """CasADi Functions of the model (shared by every BipedModel; built once per process)."""

    _instance: "SymbolicBiped | None" = None

    def __init__(self):
        theta = ca.SX.sym("theta", 5)
        dtheta = ca.SX.sym("theta_dot", 5)
        ddtheta = ca.SX.sym("theta_ddot", 5)
        u = ca.SX.sym("u", 5)
        lam = ca.SX.sym("lambda", 2)
        p = ca.SX.sym("p", PARAMETER_VECTOR_SIZE)
        x = _derive(theta, dtheta, p)
        B = ca.DM(ACTUATION_MATRIX)
        bias = x["coriolis"] @ dtheta + x["gravity"]
        f = ca.Function
        self.mass_matrix = f("mass_matrix", [theta, p], [x["mass_matrix"]])
        self.coriolis_matrix = f("coriolis_matrix", [theta, dtheta, p], [x["coriolis"]])
        self.gravity_vector = f("gravity_vector", [theta, p], [x["gravity"]])
        self.points = f("points", [theta, p], [x["points"]])
        self.swing_ankle_jacobian = f("swing_ankle_jacobian", [theta, p], [x["swing_jacobian"]])
        self.swing_ankle_jdot_v = f("swing_ankle_jdot_v", [theta, dtheta, p], [x["swing_jdot_v"]])
        self.com = f("com", [theta, p], [x["com"]])
        self.com_jacobian = f("com_jacobian", [theta, p], [x["com_jacobian"]])
        self.com_jdot_v = f("com_jdot_v", [theta, dtheta, p], [x["com_jdot_v"]])
        self.energies = f("energies", [theta, dtheta, p], [x["kinetic"], x["potential"]])
        #: D, H theta_dot + G, J, J_dot theta_dot, J_com, J_com_dot theta_dot in one call (plant hot
        #: path)
        self.dynamics_terms = f(
            "dynamics_terms", [theta, dtheta, p],
            [x["mass_matrix"], bias, x["swing_jacobian"], x["swing_jdot_v"],
             x["com_jacobian"], x["com_jdot_v"]])
        #: joint torques u that produce theta_ddot in single support (with front force lambda)
        self.inverse_dynamics = f(
            "inverse_dynamics", [theta, dtheta, ddtheta, lam, p],
            [ca.DM(RELATIVE_TO_ABSOLUTE.T) @ (x["mass_matrix"] @ ddtheta + bias
                                               - x["swing_jacobian"].T @ lam)])
        #: ground force (Fx, Fz) on the stance foot given accelerations and the front-foot force
        gvec = ca.vertcat(0, -x["gravity_acc"])
        a_com = x["com_jacobian"] @ ddtheta + x["com_jdot_v"]
        self.stance_ground_force = f("stance_ground_force", [theta, dtheta, ddtheta, lam, p],
                                     [x["total_mass"] * (a_com - gvec) - lam])
        self.generalized_force = f("generalized_force", [u], [B @ u])

    @classmethod
    def shared(cls) -> "SymbolicBiped":
        if cls._instance is None:
            cls._instance = cls()
        return cls._instance


def relabel(theta: np.ndarray, theta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Swap the legs' roles: with absolute angles this is a pure reversal of the link order."""
    return np.asarray(theta)[::-1].copy(), np.asarray(theta_dot)[::-1].copy()


class _NumericFunction:
    """A CasADi Function evaluated through its FunctionBuffer on numpy memory (dense outputs).

    About ten times cheaper per call than the DM call path; the arithmetic is the same kernel.
    `p` (the robot's parameter vector, the last input) is set once.
    """

    def __init__(self, function: ca.Function, p: np.ndarray):
        inputs = [ca.SX.sym(function.name_in(i), function.sparsity_in(i))
                  for i in range(function.n_in())]
        dense = ca.Function(function.name(), inputs, [ca.densify(out) for out in function(*inputs)]
                            if function.n_out() > 1 else [ca.densify(function(*inputs))])
        self._buffer, self._evaluate = dense.buffer()
        self._args = [np.zeros(dense.nnz_in(i)) for i in range(dense.n_in())]
        self._results = [np.zeros(dense.nnz_out(i)) for i in range(dense.n_out())]
        self._shapes = [dense.size_out(i) for i in range(dense.n_out())]
        for i, array in enumerate(self._args):
            self._buffer.set_arg(i, memoryview(array))
        for i, array in enumerate(self._results):
            self._buffer.set_res(i, memoryview(array))
        self._args[-1][:] = p

    def __call__(self, *args) -> list[np.ndarray]:
        for memory, value in zip(self._args, args):
            memory[:] = np.ravel(value, order="F")
        self._evaluate()
        return [r.reshape(shape, order="F").copy() for r, shape in zip(self._results, self._shapes)]


class BipedModel:
    """Numeric interface to the hand-derived model for one set of robot parameters.

    All arrays are numpy float arrays; positions relative to the stance ankle (m), angles (rad),
    forces (N), torques (N m).
    """

    def __init__(self, parameters: RobotParameters | None = None):
        self.parameters = parameters or RobotParameters()
        self.p = self.parameters.as_vector()
        self.symbolic = SymbolicBiped.shared()
        self.actuation_matrix = ACTUATION_MATRIX.copy()
        self.foot_length = self.parameters.foot_length_m
        fast = {name: _NumericFunction(getattr(self.symbolic, name), self.p) for name in (
            "mass_matrix", "coriolis_matrix", "gravity_vector", "points", "swing_ankle_jacobian",
            "swing_ankle_jdot_v", "com_jacobian", "energies", "dynamics_terms",
            "inverse_dynamics", "stance_ground_force")}
        self._fast = fast

    # -- matrices of (1) ---------------------------------------------------------------
    def mass_matrix(self, theta) -> np.ndarray:
        return self._fast["mass_matrix"](theta)[0]

    def coriolis_matrix(self, theta, theta_dot) -> np.ndarray:
        return self._fast["coriolis_matrix"](theta, theta_dot)[0]

    def gravity_vector(self, theta) -> np.ndarray:
        return self._fast["gravity_vector"](theta)[0].ravel()

    # -- kinematics --------------------------------------------------------------------
    def points(self, theta) -> dict[str, np.ndarray]:
        """Named points (x, z) relative to the stance ankle; see POINT_NAMES."""
        table = self._fast["points"](theta)[0]
        return {name: table[:, i] for i, name in enumerate(POINT_NAMES)}

    def swing_ankle_jacobian(self, theta) -> np.ndarray:
        return self._fast["swing_ankle_jacobian"](theta)[0]

    def swing_ankle_jdot_v(self, theta, theta_dot) -> np.ndarray:
        return self._fast["swing_ankle_jdot_v"](theta, theta_dot)[0].ravel()

    def com_velocity(self, theta, theta_dot) -> np.ndarray:
        return self._fast["com_jacobian"](theta)[0] @ np.asarray(theta_dot, float)

    def kinetic_energy(self, theta, theta_dot) -> float:
        return float(self._fast["energies"](theta, theta_dot)[0][0, 0])

    def potential_energy(self, theta) -> float:
        """Relative to the stance ankle's height (J)."""
        return float(self._fast["energies"](theta, np.zeros(5))[1][0, 0])

    # -- dynamics ----------------------------------------------------------------------
    def _terms(self, theta, theta_dot):
        return self._fast["dynamics_terms"](theta, theta_dot)

    def ssp_acceleration(self, theta, theta_dot, u) -> np.ndarray:
        """theta_ddot of single support (1) under joint torques u."""
        D, bias, *_ = self._terms(theta, theta_dot)
        return np.linalg.solve(D, ACTUATION_MATRIX @ np.asarray(u, float) - bias.ravel())

    def dsp_dynamics(self, theta, theta_dot, u) -> tuple[np.ndarray, np.ndarray]:
        """Double support (3), both ankles pinned: (theta_ddot, the front foot's ground force)."""
        D, bias, J, jdot_v, *_ = self._terms(theta, theta_dot)
        kkt = np.zeros((7, 7))
        kkt[:5, :5] = D
        kkt[:5, 5:] = -J.T
        kkt[5:, :5] = J
        rhs = np.concatenate([ACTUATION_MATRIX @ np.asarray(u, float) - bias.ravel(),
                              -jdot_v.ravel()])
        solution = np.linalg.solve(kkt, rhs)
        return solution[:5], solution[5:]

    def impact_map(self, theta, theta_dot_minus) -> tuple[np.ndarray, np.ndarray]:
        """Plastic impact (4) of the swing ankle, stance ankle pinned: (theta_dot+, impulse N s)."""
        D = self.mass_matrix(theta)
        J = self.swing_ankle_jacobian(theta)
        dminus = np.asarray(theta_dot_minus, float)
        d_inv_jt = np.linalg.solve(D, J.T)
        impulse = -np.linalg.solve(J @ d_inv_jt, J @ dminus)
        return dminus + d_inv_jt @ impulse, impulse

    def rear_impact_impulse(self, theta, theta_dot_minus, theta_dot_plus,
                            front_impulse) -> np.ndarray:
        """The ground's impulse (x, z) on the pinned stance (rear) ankle at an impact (N s): the
        robot's momentum change minus the front foot's impulse, m (J_com (dq+ - dq-)) - P_front
        (the stance ankle is at rest before and after)."""
        jc = self._fast["com_jacobian"](theta)[0]
        change = jc @ (np.asarray(theta_dot_plus, float) - np.asarray(theta_dot_minus, float))
        return self.total_mass * change - np.asarray(front_impulse, float)

    def rear_impulse_gain(self, theta) -> np.ndarray:
        """A (2x2): the rear (stance) ankle's impulse under the pinned map (4) as a function of
        the front one's, P_rear = A P_front, A = m J_com D^-1 J^T - I (N s per N s).

        From (4), D (dq+ - dq-) = J^T P_front, and the robot's momentum change is P_front +
        P_rear = m J_com (dq+ - dq-). A[1, 1] < 0 (the usual case for this robot,
        docs/plant.md) means that a front impulse pushing up pulls the rear foot down."""
        D = self.mass_matrix(theta)
        J = self.swing_ankle_jacobian(theta)
        jc = self._fast["com_jacobian"](theta)[0]
        return self.total_mass * jc @ np.linalg.solve(D, J.T) - np.eye(2)

    def released_impact_map(self, theta, theta_dot_minus) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
        """Plastic impact of the swing ankle with the stance (rear) ankle FREE (the extended model:
        q_e = (x, z) of the rear ankle, then theta): (theta_dot_plus, front impulse (x, z) N s,
        rear ankle velocity (x, z) m/s after the impact).

        Extended mass matrix D_e = [[m I, m J_com], [m J_com^T, D]] (the kinetic energy with a
        moving base), front-ankle Jacobian J_e = [I, J]; the rear ankle is at rest before:
        dq_e- = (0, 0, theta_dot-), dq_e+ = dq_e- + D_e^-1 J_e^T P, J_e dq_e+ = 0.
        """
        D = self.mass_matrix(theta)
        J = self.swing_ankle_jacobian(theta)
        jc = self._fast["com_jacobian"](theta)[0]
        m = self.total_mass
        extended = np.zeros((7, 7))
        extended[:2, :2] = m * np.eye(2)
        extended[:2, 2:] = m * jc
        extended[2:, :2] = m * jc.T
        extended[2:, 2:] = D
        jacobian = np.hstack([np.eye(2), J])
        velocity = np.concatenate([np.zeros(2), np.asarray(theta_dot_minus, float)])
        inv_jt = np.linalg.solve(extended, jacobian.T)
        impulse = -np.linalg.solve(jacobian @ inv_jt, jacobian @ velocity)
        after = velocity + inv_jt @ impulse
        return after[2:], impulse, after[:2]

    def stance_ground_force(self, theta, theta_dot, theta_ddot,
                            front_force=(0.0, 0.0)) -> np.ndarray:
        """Ground force (Fx, Fz) on the stance foot: m (a_COM - g) minus the front foot's share."""
        return self._fast["stance_ground_force"](theta, theta_dot, theta_ddot,
                                                 front_force)[0].ravel()

    def stance_cop_offset(self, u1: float, normal_force: float) -> float:
        """x_cop - x_ankle of the stance foot (m): moment balance of the massless foot."""
        return -float(u1) / float(normal_force)

    def inverse_dynamics(self, theta, theta_dot, theta_ddot, front_force=(0.0, 0.0)) -> np.ndarray:
        """Joint torques u giving theta_ddot (single support, or double with front_force)."""
        return self._fast["inverse_dynamics"](theta, theta_dot, theta_ddot, front_force)[0].ravel()

    @cached_property
    def total_mass(self) -> float:
        return self.parameters.total_mass_kg
