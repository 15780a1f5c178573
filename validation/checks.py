"""Cross-validation of the hand-derived model against the Drake reference.

This is the only code that sees both sides: `biped_cosim.core.biped_model` (hand-derived, CasADi)
and `drake_ref` (built from drake_ref/biped.sdf and Drake alone). Each check returns a `CheckResult`
with the largest error found, its tolerance and where the worst case was.

States: `STATE_COUNT` seeded random states inside Table 2's limits (converted to this project's
convention) with joint rates in +-3 rad/s, and as many outside them (angles in +-pi, rates in
+-6 rad/s), so that the agreement does not depend on the operating region.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from biped_cosim.core.biped_model import POINT_NAMES, BipedModel
from biped_cosim.core.robot import TORQUE_LIMIT_NM, table2_limits_rad
from biped_cosim.validation.result import CheckResult, _result

STATE_COUNT = 200
SEED = 20261213


def sample_states(count: int = STATE_COUNT, seed: int = SEED):
    """(label, theta, theta_dot, u) tuples: `count` inside Table 2, `count` outside it."""
    rng = np.random.default_rng(seed)
    low, high = table2_limits_rad()
    states = []
    for _ in range(count):
        states.append(("inside", rng.uniform(low, high), rng.uniform(-3, 3, 5),
                       rng.uniform(-TORQUE_LIMIT_NM, TORQUE_LIMIT_NM, 5)))
    for _ in range(count):
        states.append(("outside", rng.uniform(-np.pi, np.pi, 5), rng.uniform(-6, 6, 5),
                       rng.uniform(-TORQUE_LIMIT_NM, TORQUE_LIMIT_NM, 5)))
    return states


def _worst(name, tolerance, states, difference: Callable) -> CheckResult:
    worst, where = -1.0, None
    for index, (label, theta, theta_dot, u) in enumerate(states):
        error = float(np.max(np.abs(difference(theta, theta_dot, u))))
        if not np.isfinite(error):
            return _result(name, np.inf, tolerance, worst_state=index, region=label)
        if error > worst:
            worst, where = error, (index, label)
    return _result(name, worst, tolerance, states=len(states), worst_state=where[0],
                   region=where[1])


def check_mass_matrix(hand, drake, states):
    return _worst("mass_matrix", 1e-9, states,
                  lambda th, dth, u: hand.mass_matrix(th) - drake.mass_matrix(th))


def check_coriolis(hand, drake, states):
    return _worst("coriolis", 1e-9, states,
                  lambda th, dth, u: hand.coriolis_matrix(th, dth) @ dth
                  - drake.coriolis_times_velocity(th, dth))


def check_gravity(hand, drake, states):
    return _worst("gravity", 1e-9, states,
                  lambda th, dth, u: hand.gravity_vector(th) - drake.gravity_vector(th))


def check_foot_positions(hand, drake, states):
    def difference(th, dth, u):
        mine, theirs = hand.points(th), drake.points(th)
        return np.concatenate([mine[name] - theirs[name] for name in POINT_NAMES])
    return _worst("foot_positions", 1e-9, states, difference)


def check_foot_jacobian(hand, drake, states):
    def difference(th, dth, u):
        return np.concatenate([
            (hand.swing_ankle_jacobian(th) - drake.swing_ankle_jacobian(th)).ravel(),
            hand.swing_ankle_jdot_v(th, dth) - drake.swing_ankle_jdot_v(th, dth),
            hand.com_velocity(th, dth) - drake.com_velocity(th, dth),
        ])
    return _worst("foot_jacobian", 1e-9, states, difference)


def check_impact_map(hand, drake, states):
    """Hand map vs the map built from Drake's M and J; plus the map's own invariants."""
    map_error, residual_velocity, energy_gain = 0.0, 0.0, -np.inf
    for _, th, dth, _ in states:
        mine, impulse = hand.impact_map(th, dth)
        theirs, drake_impulse = drake.impact_map(th, dth)
        map_error = max(map_error, np.abs(mine - theirs).max(),
                        np.abs(impulse - drake_impulse).max())
        residual_velocity = max(residual_velocity,
                                np.abs(drake.swing_ankle_jacobian(th) @ mine).max())
        energy_gain = max(energy_gain,
                          drake.kinetic_energy(th, mine) - drake.kinetic_energy(th, dth))
    result = _result("impact_map", map_error, 1e-9, states=len(states),
                     post_impact_swing_velocity=residual_velocity,
                     post_impact_swing_velocity_tolerance=1e-12,
                     max_kinetic_energy_gain_j=energy_gain)
    result.passed = result.passed and residual_velocity <= 1e-12 and energy_gain <= 1e-9
    return result


def check_dsp_dynamics(hand, drake, states):
    def difference(th, dth, u):
        mine_acc, mine_force = hand.dsp_dynamics(th, dth, u)
        their_acc, their_force = drake.dsp_dynamics(th, dth, u)
        return np.concatenate([mine_acc - their_acc, mine_force - their_force])
    return _worst("dsp_dynamics", 1e-9, states, difference)


def check_zmp(hand, drake, states):
    """Stance-foot ground force (N) and CoP (m): hand dynamics vs Drake's reaction-force port."""
    def difference(th, dth, u):
        acceleration = hand.ssp_acceleration(th, dth, u)
        force = hand.stance_ground_force(th, dth, acceleration)
        cop = hand.stance_cop_offset(u[0], force[1])
        drake_force, drake_cop = drake.stance_ground_force_and_cop(th, dth, u)
        # the CoP is only defined with the foot loaded: compare it where F_z > 5 % of the weight
        weight = hand.total_mass * hand.parameters.gravity_mps2
        cop_error = cop - drake_cop if force[1] > 0.05 * weight else 0.0
        return np.concatenate([force - drake_force, [cop_error]])
    return _worst("zmp", 1e-9, states, difference)


def check_impact_unilateral(hand, states):
    """The unilateral impact's two maps against the free-ankle Drake plant (drake_ref/floating.py,
    the model file with the stance ankle on an x-z carriage): the rear ankle's impulse with both
    feet pinned, and the map with the rear foot released (theta_dot+, front impulse, rear ankle
    velocity); the released map's invariants in Drake's terms (front ankle at rest after it, no
    kinetic energy gained); and the same pinned/released decision on both sides."""
    from biped_cosim.core.plant_checks import CheckSettings, resolve_impact
    from biped_cosim.drake_ref.floating import DrakeFloatingBiped

    drake = DrakeFloatingBiped(gravity_mps2=hand.parameters.gravity_mps2)
    settings = CheckSettings()
    error, front_velocity, energy_gain, disagreements, released = 0.0, 0.0, -np.inf, 0, 0
    for _, th, dth, _ in states:
        plus, impulse = hand.impact_map(th, dth)
        rear = hand.rear_impact_impulse(th, dth, plus, impulse)
        free = hand.released_impact_map(th, dth)
        d_pinned = drake.impact(th, dth, rear_pinned=True)
        d_free = drake.impact(th, dth, rear_pinned=False)
        error = max(error, np.abs(rear - d_pinned[2]).max(), np.abs(plus - d_pinned[0]).max(),
                    np.abs(free[0] - d_free[0]).max(), np.abs(free[1] - d_free[1]).max(),
                    np.abs(free[2] - d_free[3]).max())
        _, front_jacobian = drake.ankle_jacobians(th)
        front_velocity = max(front_velocity, float(np.abs(
            front_jacobian @ np.concatenate([free[2], free[0]])).max()))
        energy_gain = max(energy_gain, drake.kinetic_energy(th, free[0], free[2])
                          - drake.kinetic_energy(th, dth))
        mine = resolve_impact((plus, impulse, rear), lambda free=free: free, settings)
        theirs = resolve_impact((d_pinned[0], d_pinned[1], d_pinned[2]),
                                lambda d=d_free: (d[0], d[1], d[3]), settings)
        disagreements += int(mine.released != theirs.released
                             or (mine.violation is None) != (theirs.violation is None))
        released += int(mine.released)
    result = _result("impact_unilateral", error, 1e-9, states=len(states), released=released,
                     decision_disagreements=disagreements,
                     post_impact_front_ankle_velocity=front_velocity,
                     post_impact_front_ankle_velocity_tolerance=1e-12,
                     max_kinetic_energy_gain_j=energy_gain)
    result.passed = (result.passed and disagreements == 0 and front_velocity <= 1e-12
                     and energy_gain <= 1e-9)
    return result


def reference_torque_table(model: BipedModel, theta0, duration_s=0.5, dt=0.03, seed=SEED):
    """A deterministic piecewise-constant torque table (N m, one row per 30 ms): gravity
    compensation of the initial posture plus seeded excitations of +-20 N m."""
    rng = np.random.default_rng(seed)
    hold = model.inverse_dynamics(theta0, np.zeros(5), np.zeros(5))
    rows = int(round(duration_s / dt))
    return hold + rng.uniform(-20, 20, (rows, 5))


def integrate_single_support(model: BipedModel, theta0, theta_dot0, torques, dt=0.03):
    """Hand model, single support, torque rows held over dt; states at every row boundary."""
    from scipy.integrate import solve_ivp

    state = np.concatenate([theta0, theta_dot0])
    states = [state]
    for row in torques:
        def rhs(t, x, row=row):
            return np.concatenate([x[5:], model.ssp_acceleration(x[:5], x[5:], row)])
        sol = solve_ivp(rhs, (0.0, dt), state, method="DOP853", rtol=1e-12, atol=1e-12)
        state = sol.y[:, -1]
        states.append(state)
    return np.array(states)


def check_ssp_trajectory(hand, drake, theta0=None, theta_dot0=None):
    theta0 = np.array([0.15, -0.2, 0.0, -0.3, 0.3]) if theta0 is None else theta0
    theta_dot0 = np.array([0.3, 0.2, 0.0, -0.5, 0.4]) if theta_dot0 is None else theta_dot0
    torques = reference_torque_table(hand, theta0)
    mine = integrate_single_support(hand, theta0, theta_dot0, torques)
    from biped_cosim.drake_ref.simulation import TorqueTable, simulate_single_support

    dt = 0.03
    table = TorqueTable(np.arange(len(torques)) * dt, torques)
    trajectory = simulate_single_support(theta0, theta_dot0, table, dt * len(torques),
                                         gravity_mps2=drake.gravity_mps2, sample_period=dt)
    grid = np.arange(len(torques) + 1) * dt
    rows = [int(np.argmin(np.abs(trajectory.times - t))) for t in grid]
    theirs = np.hstack([trajectory.theta[rows], trajectory.theta_dot[rows]])
    error = np.abs(mine - theirs).max()
    return _result("ssp_trajectory", error, 1e-6, duration_s=0.03 * len(torques),
                   samples=len(mine))


def check_contact_impact(hand):
    """Drake's discrete contact/constraint impact vs the analytic map, at shrinking time steps."""
    from biped_cosim.drake_ref.contact_impact import contact_impact_convergence

    study = contact_impact_convergence()
    errors = [case["relative_error"] for case in study["cases"]]
    shrinking = all(b < a for a, b in zip(errors, errors[1:]))
    result = _result("contact_impact", errors[-1], 1e-2, cases=study["cases"], shrinking=shrinking)
    result.passed = result.passed and shrinking
    return result


def check_contact_impact_unilateral():
    """Drake's contact solver decides the rear foot: SAP point contact of a free rear foot at the
    walker's first touchdown (map (4) would pull it) vs the released map, at shrinking steps."""
    from biped_cosim.drake_ref.contact_impact import unilateral_contact_impact_convergence

    study = unilateral_contact_impact_convergence()
    errors = [case["relative_error"] for case in study["cases"]]
    speeds = [case["rear_velocity_error_mps"] for case in study["cases"]]
    shrinking = all(b < a for a, b in zip(errors, errors[1:]))
    lifted = all(case["rear_velocity_contact"][1] > 0.0 for case in study["cases"])
    result = _result("contact_impact_unilateral", errors[-1], 1e-2, cases=study["cases"],
                     released=study["released"], rear_impulse_pinned=study["rear_impulse_pinned"],
                     rear_velocity_error_mps=speeds[-1], shrinking=shrinking,
                     rear_foot_lifts_in_sap=lifted)
    result.passed = result.passed and shrinking and lifted and study["released"]
    return result


def iter_checks(include_contact=True, include_hybrid=True):
    """Yield each CheckResult as soon as it is computed (the report writes them as they come)."""
    from biped_cosim.drake_ref.reference import DrakeBiped

    hand, drake = BipedModel(), DrakeBiped()
    states = sample_states()
    for check in (check_mass_matrix, check_coriolis, check_gravity, check_foot_positions,
                  check_foot_jacobian, check_impact_map, check_dsp_dynamics, check_zmp):
        yield check(hand, drake, states)
    yield check_impact_unilateral(hand, states)
    yield check_ssp_trajectory(hand, drake)
    if include_contact:
        yield check_contact_impact(hand)
        yield check_contact_impact_unilateral()
    if include_hybrid:
        yield check_hybrid_trajectory()
        from biped_cosim.validation.hybrid import compare_step_back, compare_unilateral_transitions
        yield compare_unilateral_transitions()
        yield compare_step_back()


def all_checks(include_contact=True, include_hybrid=True) -> list[CheckResult]:
    return list(iter_checks(include_contact, include_hybrid))


def check_hybrid_trajectory() -> CheckResult:
    """Both hybrid plants (hand, Drake) for 3 s under one torque sequence (the plant issue)."""
    try:
        from biped_cosim.validation.hybrid import compare_hybrid_plants
    except ImportError as error:
        return CheckResult("hybrid_trajectory", float("inf"), 1e-6, False,
                           {"missing": f"the hybrid plant comparison is not available: {error}"})
    return compare_hybrid_plants()
