"""The construction of one phase's NLP, in sections (CasADi's examples' layout).

Decision variables; predicted states; per stage k the dynamics rows (8), the feet's forces and
centres of pressure, the interval's end and the cost terms (5)-(6); the touchdown rows; per node
the state rows (7), (9)-(11), the swing rows (12)-(15) and the progress terms; then the objective,
the bounds and the Gauss-Newton Hessian. The rows of g are added in this order, which fixes the
NLP (and its compiled code) exactly. `PhaseOcp` (ocp.py) holds the result.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from biped_cosim.components.controller.ocp_layout import TERRAIN_NAMES, ConstraintBlock
from biped_cosim.components.controller.settings import (
    FRONT_FRICTION_COEFFICIENT, FRONT_MIN_FORCE_FRACTION, LIFT_START_ACCELERATION_MPS2,
    REAR_MIN_FORCE_FRACTION, SMOOTHING_M, STANCE_MIN_FORCE_FRACTION, SWITCH_WIDTH_M,
    TOUCHDOWN_FORCE_FRACTION, TOUCHDOWN_FRICTION_COEFFICIENT)
from biped_cosim.components.controller.swing_geometry import logistic, smooth_max
from biped_cosim.components.controller.touchdown import (IMPACT_AHEAD_NODES, IMPACT_AHEAD_SIZE,
                                                        TOUCHDOWN_LAYOUT)
from biped_cosim.core import rbf
from biped_cosim.core.robot import PARAMETER_LAYOUT

#: the L1 penalty of the safety slacks sigma; the shaping slacks rho cost a tenth of it
SOFT_WEIGHT = 1e5
#: s: a touchdown may not send the torso out of its bound within this time (its angle plus this
#: times its post-impact velocity, in the touchdown rows)
TORSO_LOOKAHEAD_S = 0.05
#: Levenberg-Marquardt term added to the Gauss-Newton Hessian
HESSIAN_REGULARIZATION = 1e-6


class OcpConstruction:
    """Builds the NLP of `ocp` (a PhaseOcp with settings, phase, layout, model, geometry)."""

    def __init__(self, ocp):
        self.ocp = ocp
        self.st = ocp.settings
        self.N, self.dt = self.st.Np, self.st.dt
        self.double = ocp.phase == 1
        self.w_foot = ocp.foot_length
        self.model = ocp.model
        self.P = ca.SX.sym("P", ocp.layout.size)
        self.par = {name: ocp.layout.symbol(self.P, name) for name in ocp.layout.slices}
        self.p = self.par["model"]
        masses, gravity = self.p[PARAMETER_LAYOUT["masses"]], self.p[PARAMETER_LAYOUT["gravity"]]
        self.weight = ca.sum1(masses) * gravity
        self.g, self.lbg, self.ubg, self.blocks = [], [], [], []
        self.torques, self.forces, self.cops, self.zmp_errors = [], [], [], []
        self.end_forces = []  # the stance foot's load at node k + 1 (end of stage k)
        self.residuals, self.exp_terms, self.progress = [], [], []

    # -- rows of g ------------------------------------------------------------------------------
    def add(self, name, expr, low, high, index, soft=False):
        expr = ca.vec(expr)
        n = expr.numel()
        start = sum(e.numel() for e in self.g)
        self.g.append(expr)
        self.lbg.extend(np.broadcast_to(low, (n,)).tolist())
        self.ubg.extend(np.broadcast_to(high, (n,)).tolist())
        self.blocks.append(ConstraintBlock(name, start, start + n, index, soft))

    def stage(self, name, expr, low, high, k, hard=None):
        """A physical constraint of stage k. Hard at the start of stage 0 (the torque applied now;
        these rows are linear in a_0, lambda_0 and jointly feasible); softened by the L1 slack of
        node max(k, 1) otherwise (a linearisation far from the solution may be incompatible with
        move blocking)."""
        if hard if hard is not None else k == 0:
            self.add(name, expr, low, high, k)
            return
        sig = self.sigma[max(k, 1) - 1]
        expr = ca.vec(expr)
        if np.isfinite(low) and np.isfinite(high) and low != high:
            self.add(name, ca.vertcat(expr - low, high - expr) + sig, 0.0, np.inf, k, soft=True)
        elif np.isfinite(low):
            self.add(name, expr + sig, low, np.inf, k, soft=True)
        else:
            self.add(name, expr - sig, -np.inf, high, k, soft=True)

    # -- variables and states -------------------------------------------------------------------
    def variables(self) -> None:
        """w = [a (5 N), lambda (2 N, double support), s (N), sigma (N), t, c, e, rho (N),
        tau (N)]."""
        N, double = self.N, self.double
        self.acc = ca.SX.sym("a", 5, N)
        self.lam = ca.SX.sym("lam", 2, N) if double else ca.SX.zeros(2, N)
        self.slack_zmp = ca.SX.sym("s", N)
        # L1 slacks per node: sigma for the safety rows (forces, CoP, clearances, landing, joint
        # limits), rho for the shaping rows ((12)-(13), the hip band, (9)), 10x cheaper to violate
        self.sigma = ca.SX.sym("sigma", N)
        self.rho = ca.SX.sym("rho", N)
        # the torso's bound (10) has its own L1 slack: with one slack per node, a row that cannot
        # hold (a joint starting outside its limit) would let the torso break its bound for free
        self.tau = ca.SX.sym("tau", N)
        self.slack_td = ca.SX.sym("t", 0 if double else N)
        # touchdown compatibility (single support): the L1 slack of the node-0 touchdown rows
        self.compat = ca.SX.sym("c", 0 if double else 1)
        # the end of the first interval under the held u_0: accelerations (and front force)
        self.end0 = ca.SX.sym("e", 7 if double else 5)
        blocks = [self.acc.reshape((-1, 1))]
        if double:
            blocks.append(self.lam.reshape((-1, 1)))
        blocks += [self.slack_zmp, self.sigma, self.slack_td, self.compat, self.end0, self.rho,
                   self.tau]
        self.w = ca.vertcat(*blocks)
        index = {"a": (0, 5 * N)}
        offset = 5 * N
        if double:
            index["lam"] = (offset, offset + 2 * N)
            offset += 2 * N
        for name, size in (("s", N), ("sigma", N), ("t", self.slack_td.numel()),
                           ("c", self.compat.numel()), ("e", self.end0.numel()), ("rho", N),
                           ("tau", N)):
            index[name] = (offset, offset + size)
            offset += size
        self.index, self.nw = index, offset

    def states(self) -> None:
        """The eliminated states: constant acceleration over each interval."""
        dt = self.dt
        self.q, self.v = [self.par["theta"]], [self.par["theta_dot"]]
        for k in range(self.N):
            self.q.append(self.q[k] + dt * self.v[k] + 0.5 * dt ** 2 * self.acc[:, k])
            self.v.append(self.v[k] + dt * self.acc[:, k])

    def torque(self, qk, vk, ak, lk):
        """The predictor: inverse dynamics of the hand-derived model (parameters p), plus the
        identifier's RBF torque residual with model = "rbf" (core/rbf.py)."""
        u = self.model.inverse_dynamics(qk, vk, ak, lk, self.p)
        if self.st.model == "rbf":
            u = u + rbf.residual_expression(qk, vk, ak, self.par["network"])
        return u

    # -- stage rows: (8), the feet, the interval's end, the cost (5)-(6) --------------------------
    def stage_rows(self, k: int) -> None:
        u, error, cop = self.stage_forces(k)
        self.interval_end(k, u)
        self.cops.append(cop)
        self.zmp_errors.append(error)
        self.zmp_cost(k, u, error)

    def stage_forces(self, k: int):
        """(8) and the stance foot's ground force at the stage's start: CoP inside the foot,
        friction, normal force; in double support the front foot's force and the closure.
        Returns (u_k, the ZMP error of (5)-(6), the stance CoP)."""
        st, weight, w_foot = self.st, self.weight, self.w_foot
        q, v, acc, lam, p = self.q, self.v, self.acc, self.lam, self.p
        u = self.torque(q[k], v[k], acc[:, k], lam[:, k])
        force = self.model.stance_ground_force(q[k], v[k], acc[:, k], lam[:, k], p)
        fx, fz = force[0], force[1]
        self.torques.append(u)
        self.forces.append(force)
        self.stage("torque", u / st.torque_limit_nm, -1.0, 1.0, k)
        scale = self.load_scale(fz)
        self.cop_rows(u[0], fz, scale, k, None)
        mu = st.friction_coefficient
        self.stage("friction", ca.vertcat(mu * fz - fx, mu * fz + fx) / weight, 0.0, np.inf, k)
        if not self.double:
            self.stage("normal_force", fz / weight, STANCE_MIN_FORCE_FRACTION, np.inf, k)
            if st.capture_point_cop:
                self.capture_point_row(k, u, fz)
            cop = -u[0] / fz
            return u, cop - 0.5 * w_foot, cop
        # the rear foot stays loaded until it lifts off: its CoP -u1/Fz is defined only under a load
        self.stage("normal_force", fz / weight, REAR_MIN_FORCE_FRACTION, np.inf, k)
        # front_relief (after a step back, the front foot is the one that will leave) lowers it
        self.stage("front_normal_force", lam[1, k] / weight + self.par["front_relief"],
                   FRONT_MIN_FORCE_FRACTION, np.inf, k)
        mu_f = FRONT_FRICTION_COEFFICIENT
        self.stage("front_friction", ca.vertcat(mu_f * lam[1, k] - lam[0, k],
                                                mu_f * lam[1, k] + lam[0, k]) / weight,
                   0.0, np.inf, k)
        jac = self.model.swing_ankle_jacobian(q[k], p)
        jdv = self.model.swing_ankle_jdot_v(q[k], v[k], p)
        self.add("closure", jac @ acc[:, k] + jdv, 0.0, 0.0, k)
        # load-weighted ZMP error of the rear foot (its CoP is undefined when unloaded)
        error = (-u[0] - 0.5 * w_foot * fz) / weight
        return u, error, -u[0] / ca.fmax(fz, 1e-3 * weight)

    def load_scale(self, fz):
        """max(Fz, the rear foot's least load REAR_MIN_FORCE_FRACTION x weight) (N): the
        actuated foot's CoP rows are divided by its load, not by the weight, so that a violation
        of the soft rows costs as much under a small load as under the whole weight (divided by
        the weight, a CoP 4 cm past the toe of a foot carrying 1 % of it cost as little as a
        0.4 mm one under the whole weight). Its friction rows stay divided by the weight: per load
        they did not pay on the campaign (docs/campaign.md)."""
        return ca.fmax(fz, REAR_MIN_FORCE_FRACTION * self.weight)

    def cop_rows(self, u1, fz, scale, k: int, hard, suffix: str = "") -> None:
        """(7): the actuated foot's CoP x_b - u1/Fz inside [x_b + m, x_b + w - m], written
        u1 + m Fz <= 0 <= u1 + (w - m) Fz, divided by `scale` = load_scale(Fz): in metres of
        CoP."""
        margin, w_foot = self.st.cop_margin_m, self.w_foot
        self.stage(f"cop_heel{suffix}", (u1 + margin * fz) / scale, -np.inf, 0.0, k, hard)
        self.stage(f"cop_toe{suffix}", (u1 + (w_foot - margin) * fz) / scale, 0.0, np.inf, k,
                   hard)

    def capture_point_row(self, k: int, u, fz) -> None:
        """capture_point_cop: the stance CoP -u1/Fz at or behind the capture point
        x_COM + xdot_COM / omega, omega = sqrt(g / z_COM) (relative to the stance ankle): the
        capture point then moves forward. Written (x_cp Fz + u1) / weight >= 0, softened by the
        shaping slack rho of node max(k, 1): it cannot hold when the capture point is already
        behind the heel's CoP limit, and is off during a step back (`direction` = -1)."""
        capture_point = self.ocp.capture_point(self.q[k], self.v[k], self.p)
        forward = 0.5 * (1.0 + self.par["direction"])  # off during a step back
        self.add("capture_point", forward * (capture_point * fz + u[0]) / self.weight
                 + self.rho[max(k, 1) - 1], 0.0, np.inf, k, soft=True)

    def interval_end(self, k: int, u) -> None:
        """The plant holds u_k over the whole interval: the feet at its end as well. For k = 0 with
        the end state's true accelerations under u_0 (auxiliary variables e); for the predicted
        stages with the interval's acceleration."""
        st, weight, p = self.st, self.weight, self.p
        if k == 0:
            acc_end, lam_end = self.interval_end_dynamics(u)
        else:
            acc_end, lam_end = self.acc[:, k], self.lam[:, k]
        end_force = self.model.stance_ground_force(self.q[k + 1], self.v[k + 1], acc_end,
                                                   lam_end, p)
        if k == 0:
            self.end_force_0 = end_force  # the stance foot's load at node 1 under u_0
        self.end_forces.append(end_force)
        mu, scale = st.friction_coefficient, self.load_scale(end_force[1])
        self.cop_rows(u[0], end_force[1], scale, k, False, "_end")
        self.stage("friction_end", ca.vertcat(mu * end_force[1] - end_force[0],
                                              mu * end_force[1] + end_force[0]) / weight,
                   0.0, np.inf, k, False)
        minimum = REAR_MIN_FORCE_FRACTION if self.double else STANCE_MIN_FORCE_FRACTION
        self.stage("normal_force_end", end_force[1] / weight, minimum, np.inf, k, False)

    def interval_end_dynamics(self, u0):
        """The rows that make e the accelerations (and front force) at the end of stage 0 under
        the held u_0; returns (acceleration, front force) there."""
        st, weight, p, q, v = self.st, self.weight, self.p, self.q, self.v
        acc_end = self.end0[0:5]
        lam_end = self.end0[5:7] if self.double else ca.SX.zeros(2)
        self.add("end_dynamics", (self.torque(q[1], v[1], acc_end, lam_end) - u0)
                 / st.torque_limit_nm, 0.0, 0.0, 0)
        if self.double:
            self.add("end_closure", self.model.swing_ankle_jacobian(q[1], p) @ acc_end
                     + self.model.swing_ankle_jdot_v(q[1], v[1], p), 0.0, 0.0, 0)
            self.add("front_normal_force_end", lam_end[1] / weight + self.par["front_relief"]
                     + self.sigma[0],
                     FRONT_MIN_FORCE_FRACTION, np.inf, 0, soft=True)
            mu_f = FRONT_FRICTION_COEFFICIENT
            self.add("front_friction_end", ca.vertcat(mu_f * lam_end[1] - lam_end[0],
                                                      mu_f * lam_end[1] + lam_end[0]) / weight
                     + self.sigma[0], 0.0, np.inf, 0, soft=True)
        return acc_end, lam_end

    def zmp_cost(self, k: int, u, error) -> None:
        """(5)-(6): Q (exp(D_k) - 1)/(exp(w/2) - 1) with D_k = |error| as the slack s_k, and the
        torque term u' R u over the control horizon (move blocking after it)."""
        st, s = self.st, self.slack_zmp
        self.add("zmp_slack", ca.vertcat(s[k] - error, s[k] + error), 0.0, np.inf, k)
        self.exp_terms.append(st.Q * (ca.exp(s[k]) - 1.0) / (np.exp(0.5 * self.w_foot) - 1.0))
        if k < st.Nc:
            self.residuals.append(np.sqrt(np.asarray(st.R, dtype=float)) * u)
        else:
            self.add("move_blocking", (u - self.torques[st.Nc - 1]) / st.torque_limit_nm,
                     0.0, 0.0, k)

    # -- touchdown ------------------------------------------------------------------------------
    def touchdown_rows(self) -> None:
        """Single support: the touchdown compatibility at nodes 0 and 1, and the lift start."""
        if self.double:
            return
        for node in (0, 1):
            self.touchdown_compatibility(node, self.sigma[0] if node else self.compat[0])
        # lift start: the resting swing foot is accelerated upwards by a margin
        jac0 = self.model.swing_ankle_jacobian(self.q[0], self.p)
        jdv0 = self.model.swing_ankle_jdot_v(self.q[0], self.v[0], self.p)
        lift_acc = (jac0 @ self.acc[:, 0] + jdv0)[1]
        self.add("lift_start", lift_acc + 100.0 * (1.0 - self.par["lift_flag"]),
                 LIFT_START_ACCELERATION_MPS2, np.inf, 0)

    def touchdown_compatibility(self, node: int, sig) -> None:
        """If the swing foot touched down at `node` (0: now, 1: at the end of this step), the plant
        would hold u_0 in the double support that follows the impact (4): the impulse must push
        into the ground inside the friction cone, and under u_0 the front normal force must stay
        above a margin, both feet inside their friction cones and the rear CoP inside its foot;
        the torso must not be sent out of its bounds by the post-impact velocity.

        The impact and the double support's forces are linear maps (touchdown.py, numeric
        parameters): (lambda, F_rear) = M_n u_0 + m_n; at node 1 the impulse Gamma v_1 and the
        torso's post-impact velocity pi v_1, with the maps evaluated at the previous plan's
        prediction of node 1 (at node 0 they are exact: the measured state). The rows switch on
        smoothly as the heel comes within ~2 cm of the destination tread ahead of the stance
        ankle (td_enable = 0 switches them off); node 1's rows are softened by sigma_1."""
        st, par, weight = self.st, self.par, self.weight
        qn, vn, u0 = self.q[node], self.v[node], self.torques[0]
        maps = par["touchdown"]
        matrix = ca.reshape(maps[TOUCHDOWN_LAYOUT[f"forces_matrix_{node}"]], 5, 4).T  # row-major
        offset = maps[TOUCHDOWN_LAYOUT[f"forces_offset_{node}"]]
        forces = matrix @ u0 + offset
        lam_x, lam_z, rear_x, rear_z = forces[0], forces[1], forces[2], forces[3]
        heel = self.model.points(qn, self.p)[:, 4]
        height = heel[1] - par["dest_z"]
        ramp = 0.5 * (1.0 + ca.tanh((height - 0.015) / 0.005))  # 0 below ~1 cm, 1 above ~2 cm
        # ahead of the stance ankle; behind it for a step back (the same pinned impact (4))
        active = (par["td_enable"] * logistic(par["direction"] * heel[0], SWITCH_WIDTH_M)
                  * (1.0 - ramp))
        # relaxed by up to 3 weight units when inactive, quadratically (tight once active); node 0
        # (linear in u_0) has its own slack with a 10x heavier penalty, node 1 uses sigma_1
        off = 3.0 * (1.0 - active) ** 2 + sig
        mu = TOUCHDOWN_FRICTION_COEFFICIENT
        rows = [lam_z / weight - TOUCHDOWN_FORCE_FRACTION,
                (mu * lam_z - lam_x) / weight, (mu * lam_z + lam_x) / weight]
        margin = st.cop_margin_m
        rows += [-(u0[0] + margin * rear_z) / weight,
                 (u0[0] + (self.w_foot - margin) * rear_z) / weight,
                 (mu * rear_z - rear_x) / weight, (mu * rear_z + rear_x) / weight]
        if node > 0:
            gamma = ca.reshape(maps[TOUCHDOWN_LAYOUT["impulse_1"]], 5, 2).T
            impulse = gamma @ vn
            momentum = weight * 0.1  # N s scale of the impulse
            rows += [impulse[1] / momentum, (mu * impulse[1] - impulse[0]) / momentum,
                     (mu * impulse[1] + impulse[0]) / momentum]
            if st.impact_model == "unilateral":
                rows += self.rear_impulse_rows(maps, impulse, momentum, mu)
            low = np.deg2rad(st.theta_min_deg[2] + st.torso_margin_deg)
            high = np.deg2rad(st.theta_max_deg[2] - st.torso_margin_deg)
            torso_ahead = qn[2] + TORSO_LOOKAHEAD_S * ca.dot(
                maps[TOUCHDOWN_LAYOUT["torso_velocity_1"]], vn)
            rows += [torso_ahead - low, high - torso_ahead]
        self.add("td_compatibility", ca.vertcat(*rows) + off, 0.0, np.inf, node, soft=True)

    def rear_impulse_rows(self, maps, front_impulse, momentum: float, mu: float) -> list:
        """impact_model = "unilateral": a touchdown at node 1 keeps the rear foot down only where
        its impulse over the impact, P = A P_front + impact_duration_s F_rear- (A the rear impulse
        gain at node 1, F_rear- the stance foot's load there under u_0; the plant's rule,
        core/plant_checks.resolve_impact), pushes inside the friction cone: P_z >= 0 and
        |P_x| <= mu P_z, in units of `momentum` (N s)."""
        gain = ca.reshape(maps[TOUCHDOWN_LAYOUT["rear_gain_1"]], 2, 2).T  # row-major
        rear = gain @ front_impulse + self.st.impact_duration_s * self.end_force_0
        return [rear[1] / momentum, (mu * rear[1] - rear[0]) / momentum,
                (mu * rear[1] + rear[0]) / momentum]

    def impact_ahead_rows(self) -> None:
        """impact_model = "unilateral", single support: a touchdown at node k of
        IMPACT_AHEAD_NODES (within the horizon) must push the front foot inside its friction cone
        and keep the rear foot down inside its own (as node 1's rows), so that the landing is
        shaped before it is one sample away: front impulse Gamma_k v_k, rear impulse
        A_k Gamma_k v_k + impact_duration_s F_k (F_k the stance load at node k), the maps at the
        previous plan's node k. On where the heel at node k is within ~1-2 cm of its destination
        (off above, and below ~1.5 cm, a prediction already past its touchdown), softened by
        sigma_k."""
        if self.double or self.st.impact_model != "unilateral":
            return
        par, weight = self.par, self.weight
        mu, momentum = TOUCHDOWN_FRICTION_COEFFICIENT, weight * 0.1
        for j, k in enumerate(IMPACT_AHEAD_NODES):
            if k > self.N:
                break
            block = par["impact_ahead"][j * IMPACT_AHEAD_SIZE:(j + 1) * IMPACT_AHEAD_SIZE]
            gamma = ca.reshape(block[:10], 5, 2).T  # row-major
            gain = ca.reshape(block[10:14], 2, 2).T
            impulse = gamma @ self.v[k]
            rear = gain @ impulse + self.st.impact_duration_s * self.end_forces[k - 1]
            heel = self.model.points(self.q[k], self.p)[:, 4]
            height = heel[1] - par["dest_z"]
            near = (0.5 * (1.0 - ca.tanh((height - 0.015) / 0.005))
                    * 0.5 * (1.0 + ca.tanh((height + 0.015) / 0.005)))
            active = par["td_enable"] * logistic(par["direction"] * heel[0], SWITCH_WIDTH_M) * near
            rows = ca.vertcat(impulse[1], mu * impulse[1] - impulse[0],
                              mu * impulse[1] + impulse[0], rear[1], mu * rear[1] - rear[0],
                              mu * rear[1] + rear[0]) / momentum
            self.add("impact_ahead", rows + 3.0 * (1.0 - active) ** 2 + self.sigma[k - 1], 0.0,
                     np.inf, k, soft=True)

    # -- node rows: (7), (9)-(11), (12)-(15), progress -----------------------------------------
    def node_rows(self, k: int, terrain: dict) -> None:
        points = self.model.points(self.q[k], self.p)
        com_vx = (self.model.com_jacobian(self.q[k], self.p) @ self.v[k])[0]
        self.state_limits(k, points, com_vx)
        foothold = None if self.double else self.ocp.foothold_error(self.q[k], self.v[k], self.p,
                                                                      terrain)
        self.swing_rows(k, points, com_vx, terrain, foothold)
        self.progress_terms(k, points, com_vx, terrain, foothold)

    def state_limits(self, k: int, points, com_vx) -> None:
        """(7) and (10): the joint limits (NLP parameters; the torso's tightened by the margin),
        (9) the COM's forward velocity, (11) the hip band; softened by sigma_k and rho_k."""
        st, par, q = self.st, self.par, self.q
        sig, rho = self.sigma[k - 1], self.rho[k - 1]
        slack = ca.vertcat(sig, sig, self.tau[k - 1], sig, sig)  # the torso's own
        self.add("joint_low", q[k] - self.theta_low + slack, 0.0, np.inf, k, soft=True)
        self.add("joint_high", self.theta_high - q[k] + slack, 0.0, np.inf, k, soft=True)
        forward = 0.5 * (1.0 + par["direction"])  # (9) is off during a step back
        self.add("com_vx", forward * (com_vx - st.com_velocity_min_mps) + rho, 0.0, np.inf, k,
                 soft=True)
        hip = points[:, 1]
        self.add("hip_band", ca.vertcat(hip[1] - par["hip_low"], par["hip_high"] - hip[1]) + rho,
                 0.0, np.inf, k, soft=True)

    def swing_rows(self, k: int, points, com_vx, terrain: dict, foothold) -> None:
        """(12)-(13) the swing foot's velocity envelopes, (14)-(15) its clearances over the
        treads and corners (single support), and the stance shank behind the nose ahead.
        `foothold`: foothold_error at node k (single support; None in double support)."""
        sig, rho = self.sigma[k - 1], self.rho[k - 1]
        geometry = self.ocp.geometry
        if not self.double:
            knee_swing, ankle_swing = points[:, 3], points[:, 4]
            swing_velocity = self.model.swing_ankle_jacobian(self.q[k], self.p) @ self.v[k]
            self.add("swing_envelope", geometry.velocity_envelopes(
                ankle_swing, swing_velocity, com_vx, terrain, -foothold[0]) + rho, 0.0, np.inf, k,
                soft=True)
            self.add("swing_clearance", geometry.swing_clearances(
                ankle_swing, knee_swing, terrain, swing_velocity) + sig, 0.0, np.inf, k,
                soft=True)
            if self.st.landing_funnel_height_m > 0.0:
                self.add("landing_funnel", geometry.landing_funnel(
                    ankle_swing, swing_velocity, terrain) + sig, 0.0, np.inf, k, soft=True)
        # the stance shank must not touch the nose of the tread ahead either
        self.add("stance_shank_clearance", geometry.shank_corner_clearance(
            ca.DM.zeros(2), points[:, 0], terrain["corner2_x"], terrain["corner2_z"]) + sig,
            0.0, np.inf, k, soft=True)

    def progress_terms(self, k: int, points, com_vx, terrain: dict, foothold) -> None:
        """The least-squares terms that make the robot walk (each weight a parameter, 0 = the
        paper): COM velocity reference, the foothold at the horizon's end, and the touchdown slack
        once the heel is past its target (`foothold`: as in swing_rows)."""
        par = self.par
        self.progress.append(ca.sqrt(par["w_v"]) * (com_vx - par["v_ref"]))
        if self.double:
            return
        ahead, height = foothold
        ahead = par["direction"] * ahead  # a step back: how far the heel is behind its target
        if k == self.N:  # the heel should be at (or past) its target at the horizon's end
            self.progress.append(ca.sqrt(par["w_f"]) * smooth_max(-ahead, 0.0, SMOOTHING_M))
        # touchdown: t_k >= the heel's height above the destination once past the target
        past_target = logistic(ahead, SWITCH_WIDTH_M)
        self.add("touchdown_slack", self.slack_td[k - 1] - past_target * height, 0.0, np.inf, k)

    # -- objective, bounds, Hessian --------------------------------------------------------------
    def objective(self):
        self.residuals.append(ca.vertcat(*self.progress))
        self.residual = ca.vertcat(*self.residuals)
        objective = (ca.sumsqr(self.residual) + ca.sum1(ca.vertcat(*self.exp_terms))
                     + SOFT_WEIGHT * ca.sum1(self.sigma) + 0.1 * SOFT_WEIGHT * ca.sum1(self.rho)
                     + SOFT_WEIGHT * ca.sum1(self.tau))
        if not self.double:
            objective += (self.par["w_td"] * ca.sum1(self.slack_td)
                          + 10 * SOFT_WEIGHT * self.compat[0])
        return objective

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lbw = np.full(self.nw, -np.inf)
        ubw = np.full(self.nw, np.inf)
        for name in ("s", "sigma", "t", "c", "rho", "tau"):
            lbw[self.index[name][0]:self.index[name][1]] = 0.0
        # accelerations: a generous box keeps the QPs bounded (rad/s^2)
        lbw[:5 * self.N] = -200.0
        ubw[:5 * self.N] = 200.0
        return lbw, ubw

    def gauss_newton_hessian(self):
        """2 J_r' J_r + the exact curvature of the exp terms (diagonal in s) + regularisation."""
        jr = ca.jacobian(self.residual, self.w)
        hess = 2 * (jr.T @ jr)
        s_lo, s_hi = self.index["s"]
        curvature = self.st.Q * ca.exp(self.slack_zmp) / (np.exp(0.5 * self.w_foot) - 1.0)
        hess[s_lo:s_hi, s_lo:s_hi] += ca.diag(curvature)
        hess += HESSIAN_REGULARIZATION * ca.SX.eye(self.nw)
        return ca.densify(hess)

    # -- the whole problem ------------------------------------------------------------------------
    def build(self) -> None:
        """Every section in order; the results go to the PhaseOcp."""
        self.variables()
        self.states()
        for k in range(self.N):
            self.stage_rows(k)
        self.touchdown_rows()
        self.impact_ahead_rows()
        # joint limits (7), (10) are parameters (the controller relaxes theta1 when descending);
        # the torso's are tightened by the margin
        margin = np.zeros(5)
        margin[2] = np.deg2rad(self.st.torso_margin_deg)
        self.theta_low = self.par["theta_low"] + margin
        self.theta_high = self.par["theta_high"] - margin
        terrain = {name: self.par[name] for name in TERRAIN_NAMES}
        for k in range(1, self.N + 1):
            self.node_rows(k, terrain)
        objective = self.objective()
        lbw, ubw = self.bounds()
        self.publish(objective, ca.vertcat(*self.g), lbw, ubw, self.gauss_newton_hessian())

    def publish(self, objective, gvec, lbw, ubw, hessian) -> None:
        ocp, w, P = self.ocp, self.w, self.P
        ocp.index = self.index
        ocp.w, ocp.P = w, P
        ocp.nw, ocp.ng = self.nw, gvec.numel()
        ocp.f, ocp.g = objective, gvec
        ocp.lbg, ocp.ubg = np.array(self.lbg), np.array(self.ubg)
        ocp.lbw, ocp.ubw = lbw, ubw
        ocp.blocks = self.blocks
        ocp.hessian_gn = hessian
        ocp.residual = self.residual
        torques = ca.horzcat(*self.torques)
        q, v = ca.horzcat(*self.q), ca.horzcat(*self.v)
        zmp_errors = ca.vertcat(*self.zmp_errors)
        residuals = self.residuals
        torque_cost = ca.sumsqr(ca.vertcat(*residuals[:-1])) if len(residuals) > 1 else ca.SX(0)
        normalised = (ca.exp(ca.fabs(zmp_errors)) - 1.0) / (np.exp(0.5 * self.w_foot) - 1.0)
        ocp.evaluate = ca.Function(
            "evaluate", [w, P],
            [torques, q, v, ca.horzcat(*self.forces), self.lam, ca.vertcat(*self.cops),
             zmp_errors, objective, ca.sum1(normalised), torque_cost,
             ca.sum1(self.sigma) + ca.sum1(self.compat) + ca.sum1(self.rho)
             + ca.sum1(self.tau), gvec],
            ["w", "P"],
            ["u", "q", "v", "force", "lam", "cop", "zmp_error", "cost", "lyapunov", "torque_cost",
             "soft_violation", "g"])
