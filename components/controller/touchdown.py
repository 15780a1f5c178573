"""The touchdown maps: what the plant would do if the swing foot touched down now or at the end of
this step (numeric, computed from the measured and the predicted state, NLP parameters).

An impact at (q, v) gives v+ = Pi v and the impulse Gamma v (the pinned-model map (4)); the double
support at (q, v+) under a held torque u gives the front force lambda and the rear foot's force F
linearly: (lambda, F) = M u + m, from its KKT system.
"""

from __future__ import annotations

import numpy as np

#: The touchdown maps' vector: per node 0 and 1 the 4x5 matrix (row-major) and 4-vector giving
#: (front Fx, front Fz, rear Fx, rear Fz) of the double support under u_0; for node 1 also the
#: impulse map (2x5, row-major) and the torso's post-impact velocity row (1x5), both on v_1, and
#: the rear impulse gain A (2x2, row-major: P_rear = A P_front, BipedModel.rear_impulse_gain).
TOUCHDOWN_LAYOUT = {
    "forces_matrix_0": slice(0, 20), "forces_offset_0": slice(20, 24),
    "forces_matrix_1": slice(24, 44), "forces_offset_1": slice(44, 48),
    "impulse_1": slice(48, 58), "torso_velocity_1": slice(58, 63),
    "rear_gain_1": slice(63, 67),
}
TOUCHDOWN_MAP_SIZE = 67

#: impact_model = "unilateral": the nodes past node 1 at which a touchdown's impulses are checked
#: too (ocp_build.impact_ahead_rows), each with its impulse map Gamma_k (2x5) and rear impulse gain
#: A_k (2x2), row-major, at the previous plan's prediction of node k
IMPACT_AHEAD_NODES = (2, 3, 4, 5)
IMPACT_AHEAD_SIZE = 14
IMPACT_AHEAD_MAP_SIZE = IMPACT_AHEAD_SIZE * len(IMPACT_AHEAD_NODES)


def impact_terms(model, q, v) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Map (4) at (q, v) (rad, rad/s): (Gamma, Pi, A) with the impulse Gamma v (2x5), v+ = Pi v
    (5x5) and the rear impulse gain A = m J_com D^-1 J^T - I (P_rear = A P_front,
    BipedModel.rear_impulse_gain, 2x2)."""
    D, _, J, _, Jc, _ = model._terms(q, v)
    Dinv_Jt = np.linalg.solve(D, J.T)
    gamma = -np.linalg.solve(J @ Dinv_Jt, J)
    return gamma, np.eye(5) + Dinv_Jt @ gamma, model.total_mass * Jc @ Dinv_Jt - np.eye(2)


def touchdown_maps(model, theta0, theta_dot0, theta1, theta_dot1) -> np.ndarray:
    """The touchdown maps as one vector (numeric; `model` is a BipedModel).

    An impact at (q, v) gives v+ = Pi v and the impulse Gamma v (pinned-model map (4)); the double
    support at (q, v+) under a held torque u gives the front force lambda and the rear foot's force
    F linearly: (lambda, F) = M u + m, from its KKT system."""
    parts = []
    maps = {}
    for node, (q, v) in enumerate(((theta0, theta_dot0), (theta1, theta_dot1))):
        q = np.asarray(q, float)
        v = np.asarray(v, float)
        gamma, pi, rear_gain = impact_terms(model, q, v)
        v_plus = pi @ v
        D, bias, J, jdot_v, Jc, jcdot_v = model._terms(q, v_plus)
        kkt = np.zeros((7, 7))
        kkt[:5, :5], kkt[:5, 5:], kkt[5:, :5] = D, -J.T, J
        rhs_u = np.vstack([model.actuation_matrix, np.zeros((2, 5))])
        rhs_0 = np.concatenate([-bias.ravel(), -jdot_v.ravel()])
        sol_u = np.linalg.solve(kkt, rhs_u)  # (7, 5)
        sol_0 = np.linalg.solve(kkt, rhs_0)  # (7,)
        mass = model.total_mass
        gvec = np.array([0.0, -model.parameters.gravity_mps2])
        # front force lambda = sol[5:7]; rear force = m (Jc a + jcdot v - g) - lambda
        lam_u, lam_0 = sol_u[5:7], sol_0[5:7]
        rear_u = mass * (Jc @ sol_u[:5]) - lam_u
        rear_0 = mass * (Jc @ sol_0[:5] + jcdot_v.ravel() - gvec) - lam_0
        matrix = np.vstack([lam_u, rear_u])
        offset = np.concatenate([lam_0, rear_0])
        parts += [matrix.ravel(), offset]
        maps[node] = (gamma, pi, rear_gain)
    gamma1, pi1, rear_gain1 = maps[1]
    parts += [gamma1.ravel(), pi1[2], rear_gain1.ravel()]
    return np.concatenate(parts)


def impact_maps_ahead(model, thetas, theta_dots) -> np.ndarray:
    """For each node k of IMPACT_AHEAD_NODES: the impulse map Gamma_k (impulse = Gamma_k v_k) and
    the rear impulse gain A_k = m J_com D^-1 J^T - I (P_rear = A_k P_front) of map (4) at
    (thetas[k], theta_dots[k]) (rad, rad/s; node 0 the measured state); zeros past the horizon."""
    parts = np.zeros(IMPACT_AHEAD_MAP_SIZE)
    for j, k in enumerate(IMPACT_AHEAD_NODES):
        if k >= len(thetas):
            break
        q, v = np.asarray(thetas[k], float), np.asarray(theta_dots[k], float)
        gamma, _, rear_gain = impact_terms(model, q, v)
        parts[j * IMPACT_AHEAD_SIZE:(j + 1) * IMPACT_AHEAD_SIZE] = np.concatenate(
            [gamma.ravel(), rear_gain.ravel()])
    return parts
