"""The step planner: where (which sensed tread, which foothold) and when the swing foot lands.

Every sample of single support, from the measured COM only, on the linear inverted pendulum of
the divergent component of motion (DCM, capture point) xi = x + xdot / omega, omega = sqrt(g / z):
with the stance CoP held at u0, xi(T) = u0 + (xi0 - u0) exp(omega T). The step-timing adaptation
of Khadiv et al. (2016) chooses the foothold x_f, tau = exp(omega T) and the DCM offset
b = xi(T) - x_f (the offset the next step starts with) by the small QP

    min  w_x (x_f - x_nom)^2 + w_tau (tau - tau_nom)^2 + w_b (b - b_nom)^2
    s.t. x_f + b = u0 + (xi0 - u0) tau,   x_f in the tread's landing window,   T in [T_min, T_max]

solved in closed form for each sensed tread the foot may land on (the tread enumeration of
footstep planners over convex safe regions, Deits and Tedrake 2014); the tread of least cost
wins. Nominal values: step length L = v_ref T_cycle, x_nom = u0 + L; b_nom is a setting, not
L / (tau_nom - 1): that value holds for an instantaneous double support, while this gait's
double support carries the COM forward (the capture point is behind the new foot's centre at
touchdown, then the CoP moves back under the rear foot and it moves ahead). u0 is the stance
heel's CoP limit (the NMPC moves the CoP within the foot; the heel is the least forward push).

Positions are the foot's CoP centre (heel + half the foot), relative to the stance ankle, m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StepTiming:
    """Nominal step of the planner (SI units)."""

    single_support_s: float  # nominal single-support duration
    cycle_s: float  # nominal step period (single + double support)
    speed_mps: float  # nominal walking speed (v_ref)
    min_remaining_s: float  # the touchdown is at least this far ahead
    max_single_support_s: float  # a swing lasts at most this long
    dcm_offset_m: float  # b_nom: the capture point's offset from the new foot's centre at touchdown
    cop_m: float  # u0: the stance CoP, relative to the stance ankle (the heel)
    weights: tuple[float, float, float] = (1.0, 10.0, 100.0)  # (w_x, w_tau, w_b)


@dataclass(frozen=True)
class StepPlan:
    destination: str  # the tread: "here" (the stance tread) or "ahead"
    heel_x_m: float  # the foothold: heel x relative to the stance ankle
    remaining_s: float  # time until the touchdown
    cost: float


def _box_qp(hessian: np.ndarray, gradient: np.ndarray, low: np.ndarray, high: np.ndarray):
    """min 0.5 z'Hz + g'z over a 2-D box (H positive definite): the interior optimum, else the
    best of the four edges' 1-D optima (exact for a convex QP in two variables)."""
    z = np.linalg.solve(hessian, -gradient)
    if np.all(z >= low - 1e-12) and np.all(z <= high + 1e-12):
        return z
    best, best_value = None, np.inf
    for fixed in (0, 1):
        free = 1 - fixed
        for value in (low[fixed], high[fixed]):
            candidate = np.empty(2)
            candidate[fixed] = value
            candidate[free] = np.clip(-(gradient[free] + hessian[free, fixed] * value)
                                      / hessian[free, free], low[free], high[free])
            objective = 0.5 * candidate @ hessian @ candidate + gradient @ candidate
            if objective < best_value:
                best, best_value = candidate, objective
    return best


def plan_on_window(timing: StepTiming, omega: float, xi0: float, u0: float, elapsed_s: float,
                   window: tuple[float, float]) -> tuple[float, float, float]:
    """(x_f, T, cost) of the step-timing QP with x_f in `window` (CoP-centre positions)."""
    w_x, w_tau, w_b = timing.weights
    step = timing.speed_mps * timing.cycle_s
    tau_nom = math.exp(omega * max(timing.single_support_s - elapsed_s,
                                   timing.min_remaining_s))
    b_nom = timing.dcm_offset_m
    x_nom = u0 + step
    a = xi0 - u0  # b = u0 + a tau - x_f
    # cost in z = (x_f, tau): w_x (x_f - x_nom)^2 + w_tau (tau - tau_nom)^2
    #                          + w_b (u0 + a tau - x_f - b_nom)^2
    hessian = 2.0 * np.array([[w_x + w_b, -w_b * a], [-w_b * a, w_tau + w_b * a * a]])
    c = u0 - b_nom
    gradient = 2.0 * np.array([-w_x * x_nom - w_b * c, -w_tau * tau_nom + w_b * a * c])
    t_high = max(timing.max_single_support_s - elapsed_s, timing.min_remaining_s)
    low = np.array([window[0], math.exp(omega * timing.min_remaining_s)])
    high = np.array([window[1], math.exp(omega * t_high)])
    x_f, tau = _box_qp(hessian, gradient, low, high)
    b = u0 + a * tau - x_f
    cost = w_x * (x_f - x_nom) ** 2 + w_tau * (tau - tau_nom) ** 2 + w_b * (b - b_nom) ** 2
    return float(x_f), float(math.log(tau) / omega), float(cost)


def plan_step(timing: StepTiming, com_x: float, com_z: float, com_vx: float, foot_length: float,
              elapsed_s: float, windows: dict[str, tuple[float, float]],
              gravity: float = 9.81) -> StepPlan | None:
    """The step of least cost over the treads with room for a foot (`windows`: heel windows,
    relative to the stance ankle); None when no tread has room."""
    omega = math.sqrt(gravity / max(com_z, 0.3))
    xi0 = com_x + com_vx / omega
    half = 0.5 * foot_length
    best = None
    for name, (low, high) in windows.items():
        if high < low:
            continue
        x_f, remaining, cost = plan_on_window(timing, omega, xi0, timing.cop_m, elapsed_s,
                                              (low + half, high + half))
        if best is None or cost < best.cost:
            best = StepPlan(name, x_f - half, remaining, cost)
    return best
