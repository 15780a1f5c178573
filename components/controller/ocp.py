"""The NMPC's optimal control problem of one phase (single or double support), built once.

Formulation (docs/nmpc.md gives the reasons):

* Inverse dynamics, condensed. The decision variables are the joint accelerations ``a_k``
  (k = 0..Np-1), in double support also the front foot's ground force ``lambda_k``, and one slack
  ``s_k`` per stage for the absolute value of the ZMP error plus one L1 slack ``sigma_k`` per node
  for the state constraints. Constant acceleration over each 30 ms interval makes the prediction
  linear, so the states are eliminated:
  ``v_{k+1} = v_k + dt a_k``, ``q_{k+1} = q_k + dt v_k + dt^2/2 a_k`` from the measured ``q_0,
  v_0``. The torques are expressions, ``u_k = ID(q_k, v_k, a_k, lambda_k; p)`` from the hand-derived
  model (`SymbolicBiped.inverse_dynamics`), and the robot's parameter vector ``p`` is an NLP
  parameter.
* Cost (5)-(6): ``Q sum_k (exp(D_k) - exp(0)) / (exp(w/2) - exp(0)) + sum_{k<Nc} u_k' R u_k`` with
  ``D_k = |x_b + w/2 - x_cop,k|`` written as ``s_k >= +-(x_cop,k - x_b - w/2)`` (exact at the
  optimum, smooth), plus the optional progress term ``w_v sum_k (v_COM,x - v_ref)^2`` (paper: off).
* Constraints (7)-(15), the CoP inside each actuated foot, the normal forces and friction, and the
  double-support closure ``J a + Jdot v = 0``. (12)-(15) are written without IF: smooth max, smooth
  clips and logistic switches of width `settings.SMOOTHING_M`.

All positions are relative to the stance ankle (x forward, z up); the terrain reading and the
swing-phase data enter as named NLP parameters (`ParameterLayout`).
"""

from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from biped_cosim.components.controller.ocp_build import OcpConstruction
from biped_cosim.components.controller.ocp_layout import (LAYOUT, TERRAIN_NAMES, ConstraintBlock,
                                                         ParameterLayout)
from biped_cosim.components.controller.settings import SMOOTHING_M, NmpcSettings
from biped_cosim.components.controller.swing_geometry import SwingGeometry, smooth_max, smooth_min
from biped_cosim.core.biped_model import SymbolicBiped
from biped_cosim.core.robot import PARAMETER_LAYOUT, RobotParameters

SINGLE_SUPPORT = 0
DOUBLE_SUPPORT = 1
__all__ = ["PhaseOcp", "LAYOUT", "TERRAIN_NAMES", "ConstraintBlock", "ParameterLayout",
           "SwingGeometry", "SINGLE_SUPPORT", "DOUBLE_SUPPORT"]

class PhaseOcp:
    """The NLP of one phase, built once; every measured or sensed quantity is a parameter."""

    def __init__(self, settings: NmpcSettings, phase: int, robot: RobotParameters | None = None):
        if phase not in (SINGLE_SUPPORT, DOUBLE_SUPPORT):
            raise ValueError(f"phase must be 0 (single) or 1 (double support), got {phase!r}")
        self.settings = settings
        self.phase = phase
        self.robot = robot or RobotParameters()
        self.foot_length = self.robot.foot_length_m
        self.layout = LAYOUT
        self.model = SymbolicBiped.shared()
        self.geometry = SwingGeometry(settings, self.foot_length)
        self._build()

    # -- construction (ocp_build.py) -----------------------------------------------------------
    def _build(self):
        OcpConstruction(self).build()

    def capture_point(self, q, v, p, com=None):
        """x_COM + xdot_COM / omega, omega = sqrt(g / z_COM) (z at least 0.3 m), relative to the
        stance ankle: the instantaneous capture point of the linear inverted pendulum (`com`: the
        COM's position when the caller has it)."""
        if com is None:
            com = self.model.points(q, p)[:, 5]
        com_vx = (self.model.com_jacobian(q, p) @ v)[0]
        omega = ca.sqrt(p[PARAMETER_LAYOUT["gravity"]] / ca.fmax(com[1], 0.3))
        return com[0] + com_vx / omega

    def foothold_error(self, q, v, p, terrain):
        """(how far the swing heel is ahead of its target x, its height above the destination
        tread).

        Target: the instantaneous capture point of the predicted COM plus `xi_offset`, clipped
        smoothly to the destination tread (whole foot on it)."""
        eps = SMOOTHING_M
        points = self.model.points(q, p)
        target = self.capture_point(q, v, p, points[:, 5]) + terrain["xi_offset"]
        low, high = self.geometry.heel_window(terrain)
        target = smooth_min(smooth_max(target, low, eps), ca.fmax(high, low), eps)
        heel = points[:, 4]
        return heel[0] - target, heel[1] - terrain["dest_z"]

    # -- helpers ------------------------------------------------------------------------------
    def block_rows(self, name: str, index: int | None = None) -> np.ndarray:
        rows = [np.arange(b.start, b.stop) for b in self.blocks
                if b.name == name and (index is None or b.index == index)]
        if not rows:
            raise KeyError(f"no constraint block {name!r} at {index!r}")
        return np.concatenate(rows)

    def split(self, w: np.ndarray) -> dict[str, np.ndarray]:
        w = np.asarray(w, dtype=float).ravel()
        N = self.settings.Np
        out = {"a": w[0:5 * N].reshape(N, 5).T}
        if "lam" in self.index:
            lo, hi = self.index["lam"]
            out["lam"] = w[lo:hi].reshape(N, 2).T
        for name in ("s", "sigma", "t", "c", "e", "rho", "tau"):
            lo, hi = self.index[name]
            out[name] = w[lo:hi]
        return out

    def join(self, a: np.ndarray, lam: np.ndarray | None, s: np.ndarray, sigma: np.ndarray,
             t: np.ndarray | None = None, c: np.ndarray | None = None,
             e: np.ndarray | None = None) -> np.ndarray:
        parts = [np.asarray(a, float).T.ravel()]
        if "lam" in self.index:
            parts.append(np.asarray(lam, float).T.ravel())
        size = self.index["t"][1] - self.index["t"][0]
        t = np.zeros(size) if t is None else np.asarray(t, float).ravel()
        size = self.index["c"][1] - self.index["c"][0]
        c = np.zeros(size) if c is None else np.asarray(c, float).ravel()
        size = self.index["e"][1] - self.index["e"][0]
        e = np.zeros(size) if e is None else np.asarray(e, float).ravel()
        rho = tau = np.zeros(self.settings.Np)
        parts += [np.asarray(s, float).ravel(), np.asarray(sigma, float).ravel(), t, c, e, rho,
                  tau]
        return np.concatenate(parts)

    @cached_property
    def nlp(self) -> dict:
        return {"x": self.w, "p": self.P, "f": self.f, "g": self.g}

    def shifted(self, w: np.ndarray) -> np.ndarray:
        """The previous solution shifted by one stage (the last stage repeated)."""
        parts = self.split(w)
        shift = lambda m: np.concatenate([m[..., 1:], m[..., -1:]], axis=-1)
        lam = shift(parts["lam"]) if "lam" in parts else None
        t = shift(parts["t"]) if parts["t"].size else parts["t"]
        return self.join(shift(parts["a"]), lam, shift(parts["s"]), np.zeros_like(parts["sigma"]),
                         t, np.zeros_like(parts["c"]), parts["e"])

    def initial_guess(self, theta, theta_dot, P: np.ndarray, u_hold=None) -> np.ndarray:
        """A cold start: the accelerations (and, in double support, the front force) that the
        robot's own dynamics give under the torque `u_hold` held over the horizon (zero
        accelerations and half the weight on the front foot without it)."""
        from biped_cosim.core.biped_model import BipedModel

        N = self.settings.Np
        weight = self.robot.total_mass_kg * self.robot.gravity_mps2
        acc = np.zeros(5)
        front = np.array([0.0, 0.5 * weight])
        if u_hold is not None:
            model = BipedModel(self.robot)
            model.p = np.asarray(P[self.layout.slices["model"]], dtype=float)
            if "lam" in self.index:
                acc, front = model.dsp_dynamics(theta, theta_dot, u_hold)
            else:
                acc = model.ssp_acceleration(theta, theta_dot, u_hold)
            acc = np.clip(acc, self.lbw[0], self.ubw[0])
        lam = np.tile(front.reshape(2, 1), (1, N)) if "lam" in self.index else None
        w = self.join(np.tile(acc.reshape(5, 1), (1, N)), lam, np.zeros(N), np.zeros(N))
        return self.consistent(w, P)

    def consistent(self, w: np.ndarray, P: np.ndarray) -> np.ndarray:
        """`w` with the auxiliary variables (ZMP slacks, touchdown block) made consistent with its
        accelerations and forces (a better start for the first SQP iteration)."""
        from biped_cosim.core.biped_model import BipedModel

        values = dict(zip(self.evaluate.name_out(), self.evaluate(w, P)))
        parts = self.split(w)
        c = parts["c"]
        model = BipedModel()
        model.p = np.asarray(P[self.layout.slices["model"]], dtype=float)
        q1 = np.asarray(values["q"])[:, 1]
        v1 = np.asarray(values["v"])[:, 1]
        u0 = np.asarray(values["u"])[:, 0]
        if "lam" in self.index:
            acc_end, lam_end = model.dsp_dynamics(q1, v1, u0)
            e = np.concatenate([acc_end, lam_end])
        else:
            e = model.ssp_acceleration(q1, v1, u0)
        errors = np.abs(np.asarray(values["zmp_error"]).ravel())
        return self.join(parts["a"], parts.get("lam"), errors, parts["sigma"], parts["t"], c, e)
