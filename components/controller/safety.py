"""Projection of the applied torque onto the NMPC's own instantaneous constraints.

At the measured state every constraint on the torque applied NOW is linear in that torque u_0:
the accelerations and ground forces of the (single or double support) dynamics are affine in u_0.
The SQP may stop (iteration cap) with u_0 slightly outside them, and the plant checks them at
once. This module solves the small QP

    min ||u - u_nmpc||^2   s.t.   the OCP's rows at t = 0, linear in u

(torque limits (8), the actuated foot's CoP inside it and its normal force (in double support
at least `REAR_MIN_FORCE_FRACTION` of the weight), friction of every
foot in contact, the front foot's normal force in double support, the lifted foot not pressed
into the ground, and, when the heel is about to touch down, the touchdown-compatibility rows of
node 0) and applies its solution. It changes nothing when u_nmpc already satisfies them; it is no
tracking layer (there is no reference: only the OCP's own constraints). If the small QP is
infeasible, u_nmpc is kept.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from biped_cosim.core.biped_model import BipedModel
from biped_cosim.components.controller.settings import (
    FRONT_FRICTION_COEFFICIENT, FRONT_MIN_FORCE_FRACTION, LIFT_START_ACCELERATION_MPS2,
    REAR_MIN_FORCE_FRACTION, STANCE_MIN_FORCE_FRACTION, TOUCHDOWN_FORCE_FRACTION,
    TOUCHDOWN_FRICTION_COEFFICIENT, NmpcSettings)
from biped_cosim.components.controller.solver import quiet_native_stdout
from biped_cosim.components.controller.touchdown import TOUCHDOWN_LAYOUT


class TorqueProjection:
    """Builds and solves the projection QP for one state."""

    def __init__(self, settings: NmpcSettings, model: BipedModel):
        self.settings = settings
        self.model = model
        self.weight = model.total_mass * model.parameters.gravity_mps2
        self._qp = {}

    def reset_memory(self) -> None:
        """Forget the QP solvers' hot starts (see solver.SqpMethod.reset_memory)."""
        self._qp.clear()

    def _solver(self, rows: int) -> ca.Function:
        if rows not in self._qp:
            with quiet_native_stdout():
                self._qp[rows] = ca.conic("torque_projection", "qpoases",
                                          {"h": ca.Sparsity.dense(5, 5),
                                           "a": ca.Sparsity.dense(rows, 5)},
                                          {"printLevel": "none", "error_on_fail": False})
        return self._qp[rows]

    def rows(self, theta, theta_dot, phase: int, lift_flag: bool,
             touchdown_map: np.ndarray | None, front_relief: float = 0.0,
             disturbance=None) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) with the constraints written A u >= b (N, N m units scaled by the weight);
        `front_relief`: the OCP's (the front foot's least load lowered by it, / weight);
        `disturbance`: the OCP's external generalised force d (D a + h = B u + d)."""
        st = self.settings
        model = self.model
        W = self.weight
        D, bias, J, jdot_v, Jc, jcdot_v = model._terms(theta, theta_dot)
        if disturbance is not None:
            bias = bias.ravel() - np.asarray(disturbance, float).ravel()
        B = model.actuation_matrix
        mass = model.total_mass
        gvec = np.array([0.0, -model.parameters.gravity_mps2])
        if phase == 1:  # double support: KKT, (a, lambda) affine in u
            kkt = np.zeros((7, 7))
            kkt[:5, :5], kkt[:5, 5:], kkt[5:, :5] = D, -J.T, J
            sol_u = np.linalg.solve(kkt, np.vstack([B, np.zeros((2, 5))]))
            sol_0 = np.linalg.solve(kkt, np.concatenate([-bias.ravel(), -jdot_v.ravel()]))
            acc_u, acc_0 = sol_u[:5], sol_0[:5]
            lam_u, lam_0 = sol_u[5:], sol_0[5:]
        else:
            acc_u = np.linalg.solve(D, B)
            acc_0 = np.linalg.solve(D, -bias.ravel())
            lam_u, lam_0 = np.zeros((2, 5)), np.zeros(2)
        force_u = mass * (Jc @ acc_u) - lam_u
        force_0 = mass * (Jc @ acc_0 + jcdot_v.ravel() - gvec) - lam_0
        e1 = np.eye(5)[0]
        A, b = [], []

        def ge(row_u, row_0, low):  # row_u u + row_0 >= low
            A.append(np.asarray(row_u, float) / W)
            b.append((low - row_0) / W)

        tau = st.torque_limit_nm
        for i in range(5):
            ge(np.eye(5)[i], 0.0, -tau)
            ge(-np.eye(5)[i], 0.0, -tau)
        w, m = model.foot_length, st.cop_margin_m
        fx_u, fx_0, fz_u, fz_0 = force_u[0], force_0[0], force_u[1], force_0[1]
        ge(-(e1 + m * fz_u), -m * fz_0, 0.0)  # u1 + m Fz <= 0
        ge(e1 + (w - m) * fz_u, (w - m) * fz_0, 0.0)  # u1 + (w - m) Fz >= 0
        mu = st.friction_coefficient
        ge(mu * fz_u - fx_u, mu * fz_0 - fx_0, 0.0)
        ge(mu * fz_u + fx_u, mu * fz_0 + fx_0, 0.0)
        if phase == 1:
            ge(fz_u, fz_0, REAR_MIN_FORCE_FRACTION * W)
            ge(lam_u[1], lam_0[1], (FRONT_MIN_FORCE_FRACTION - front_relief) * W)
            mu_f = FRONT_FRICTION_COEFFICIENT
            ge(mu_f * lam_u[1] - lam_u[0], mu_f * lam_0[1] - lam_0[0], 0.0)
            ge(mu_f * lam_u[1] + lam_u[0], mu_f * lam_0[1] + lam_0[0], 0.0)
        else:
            ge(fz_u, fz_0, STANCE_MIN_FORCE_FRACTION * W)
            if lift_flag:  # the resting swing foot is accelerated upwards by a margin
                az_u = (J @ acc_u)[1]
                az_0 = (J @ acc_0 + jdot_v.ravel())[1]
                ge(az_u * W, az_0 * W, LIFT_START_ACCELERATION_MPS2 * W)
            if touchdown_map is not None:
                M = touchdown_map[TOUCHDOWN_LAYOUT["forces_matrix_0"]].reshape(4, 5)
                c = touchdown_map[TOUCHDOWN_LAYOUT["forces_offset_0"]]
                mu_t = TOUCHDOWN_FRICTION_COEFFICIENT
                lx_u, lz_u, rx_u, rz_u = M
                lx_0, lz_0, rx_0, rz_0 = c
                ge(lz_u, lz_0, TOUCHDOWN_FORCE_FRACTION * W)
                ge(mu_t * lz_u - lx_u, mu_t * lz_0 - lx_0, 0.0)
                ge(mu_t * lz_u + lx_u, mu_t * lz_0 + lx_0, 0.0)
                ge(-(e1 + m * rz_u), -m * rz_0, 0.0)
                ge(e1 + (w - m) * rz_u, (w - m) * rz_0, 0.0)
                ge(mu * rz_u - rx_u, mu * rz_0 - rx_0, 0.0)
                ge(mu * rz_u + rx_u, mu * rz_0 + rx_0, 0.0)
        return np.array(A), np.array(b)

    def project(self, u, theta, theta_dot, phase: int, lift_flag: bool = False,
                touchdown_map: np.ndarray | None = None, front_relief: float = 0.0,
                disturbance=None) -> tuple[np.ndarray, bool]:
        """(u projected, whether it changed)."""
        u = np.asarray(u, dtype=float)
        A, b = self.rows(theta, theta_dot, phase, lift_flag, touchdown_map, front_relief,
                         disturbance)
        if np.all(A @ u >= b - 1e-9):
            return u, False
        qp = self._solver(A.shape[0])
        scale = 1.0 / self.settings.torque_limit_nm ** 2
        result = qp(h=2 * scale * np.eye(5), g=-2 * scale * u, a=A, lba=b, uba=np.inf)
        if not qp.stats().get("success", False):
            del self._qp[A.shape[0]]  # qpOASES cannot hot-start after a failure (solver.py)
            return u, False
        projected = np.asarray(result["x"]).ravel()
        return projected, True
