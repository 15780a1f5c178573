"""The one place where Drake's relative joint angles meet the project's absolute angles.

Drake's generalized coordinates are the relative joint angles ``q`` of drake_ref/biped.sdf
(joints stance_ankle, stance_knee, stance_hip, swing_hip, swing_knee, all revolute about +y).
The project's coordinates are the absolute link angles ``theta`` of docs/conventions.md
(from the upward vertical, positive when the link's upper end is ahead in +x).  Because each
joint's parent is the previous link of the chain (the swing thigh's parent is the torso)::

    theta = A q,   theta_dot = A v,   theta_ddot = A v_dot,   A = lower-triangular ones,
    q = A^-1 theta,  (A^-1 q)_i = theta_i - theta_{i-1}.

Equating the kinetic energy and the virtual work in both coordinates gives the transforms of
the equations of motion ``M_q v_dot + C_q(q, v) - tau_g(q) = u`` (Drake: M from
CalcMassMatrix, C_q from CalcBiasTerm, tau_g from CalcGravityGeneralizedForces, actuation
matrix identity) into ``D theta_ddot + H theta_dot + G = B u``::

    D = A^-T M_q A^-1          (a matrix acting on velocities, on both sides)
    H theta_dot = A^-T C_q     (a generalized force: co-vector)
    G = -A^-T tau_g            (G on the left-hand side)
    B = A^-T                   ((B u)_i = u_i - u_{i+1})
    J_theta = J_q A^-1         (a Jacobian: p_dot = J_q v = J_q A^-1 theta_dot)
    J_dot v is the same vector in both coordinates (A is constant).

A generalized force ``f_q`` (co-vector on q) becomes ``f_theta = A^-T f_q``.
"""

from __future__ import annotations

import numpy as np

NUM_LINKS = 5

#: theta = A q.
A = np.tril(np.ones((NUM_LINKS, NUM_LINKS)))
#: q = A_INV theta (the first-difference matrix).
A_INV = np.linalg.inv(A)
#: generalized force on theta from a generalized force on q (= the actuation matrix B).
A_INV_T = A_INV.T


def theta_from_q(q: np.ndarray) -> np.ndarray:
    """Absolute link angles from Drake's relative joint angles (also velocities, accelerations)."""
    return A @ np.asarray(q, dtype=float)


def q_from_theta(theta: np.ndarray) -> np.ndarray:
    """Drake's relative joint angles from absolute link angles (also velocities, accelerations)."""
    return A_INV @ np.asarray(theta, dtype=float)


def matrix_to_theta(matrix_q: np.ndarray) -> np.ndarray:
    """A matrix acting on velocities on both sides (mass matrix): D = A^-T M_q A^-1."""
    return A_INV_T @ matrix_q @ A_INV


def force_to_theta(force_q: np.ndarray) -> np.ndarray:
    """A generalized force (co-vector) on q to the same force on theta: A^-T f_q."""
    return A_INV_T @ force_q


def jacobian_to_theta(jacobian_q: np.ndarray) -> np.ndarray:
    """A Jacobian with respect to v to the Jacobian with respect to theta_dot: J_q A^-1."""
    return jacobian_q @ A_INV
