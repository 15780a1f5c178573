"""Physics tests of the Drake-backed hybrid plant (drake_ref/hybrid_plant.py, hybrid_backend.py)
and its agreement with the hand-derived plant behind the same Plant component."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

from biped_cosim.components.plant import Plant, standing_posture
from biped_cosim.core.plant_backend import DOUBLE_SUPPORT, SINGLE_SUPPORT, relabel_torques
from biped_cosim.core.plant_checks import CheckSettings
from biped_cosim.components.reference_gait import ComputedTorqueWalker
from biped_cosim.core.robot import RobotParameters
from biped_cosim.core.terrain import Terrain
from biped_cosim.drake_ref.hybrid_backend import DrakeBackend, check_robot_matches_model
from biped_cosim.drake_ref.hybrid_plant import DrakeHybridBiped, HybridMode
from biped_cosim.validation.hybrid import (EVENT_TIME_TOLERANCE, STATE_TOLERANCE,
                                           compare_hybrid_plants, compare_records, run_plant)

#: A double-support posture: rear ankle at (0, 0), front ankle at (0.28, 0), hip at (0.14, 0.97).
POSTURE = np.array(standing_posture())
FEET_APART = 0.28
#: The walk of the short-run tests: the first double support (0.6 s), a swing, a touchdown
#: (about 1.07 s) and a requested lift-off (1.32 s).
SHORT_WALK_STEPS = 48

PAPER = CheckSettings(impact_model="paper")   # the tests of the pinned map (4) and its walker


def make_context(system, theta, theta_dot, stance_ankle, mode=None, torques=(0.0,) * 5,
                 torso_torque=0.0, request=False):
    mode = HybridMode() if mode is None else mode
    context = system.CreateDefaultContext()
    system.set_hybrid_state(context, 0.0, theta, theta_dot, stance_ankle,
                            HybridMode(**{**mode.__dict__, "torques": tuple(torques)}))
    system.joint_torques_port.FixValue(context, np.asarray(torques, float))
    system.torso_torque_port.FixValue(context, [float(torso_torque)])
    system.lift_off_request_port.FixValue(context, [1.0 if request else 0.0])
    return context


def state_of(system, context):
    x = context.get_continuous_state_vector().CopyToVector()
    return x[:5], x[5:], system.get_stance_ankle(context), system.get_mode(context)


def jacobian(system, theta):
    _, _, jac, _ = system.acceleration(theta, np.zeros(5), np.zeros(5), 0.0, SINGLE_SUPPORT)
    return jac


def null_space_velocity(system, theta, seed=0):
    """A theta_dot that keeps the swing (front) ankle at rest (J theta_dot = 0)."""
    jac = jacobian(system, theta)
    _, _, vt = np.linalg.svd(jac)
    return vt[2:].T @ np.random.default_rng(seed).uniform(-1.0, 1.0, 3)


def static_double_support_torques(system, theta, front_share):
    """Torques that hold `theta` at rest in double support with `front_share` of the weight on
    the front foot: B u = G + (H theta_dot = 0) - J^T lam."""
    system._load(theta, np.zeros(5))
    _, bias = system._mass_and_bias()
    lam = np.array([0.0, front_share * system.total_mass * system.gravity_mps2])
    return np.linalg.solve(system.actuation_matrix, bias - jacobian(system, theta).T @ lam)


@pytest.fixture(scope="module")
def system():
    return DrakeHybridBiped(checks=PAPER)


# -- the guard ---------------------------------------------------------------------------------
@pytest.mark.parametrize("height", [0.01, -0.01])
def test_touchdown_guard_is_the_swing_soles_height_above_flat_ground(system, height):
    context = make_context(system, POSTURE, np.zeros(5), (0.0, height))
    assert system.touchdown_guard(context) == pytest.approx(height, abs=1e-12)
    assert np.sign(system.touchdown_guard(context)) == np.sign(height)


def test_touchdown_guard_measures_from_the_tread_under_the_sole():
    # the tread z=0.1 on [0.2, 0.7)
    stairs = DrakeHybridBiped(Terrain.from_string("0.1:0.5", start_x=0.2))
    below = make_context(stairs, POSTURE, np.zeros(5), (0.0, 0.0))
    above = make_context(stairs, POSTURE, np.zeros(5), (0.0, 0.15))
    assert stairs.touchdown_guard(below) == pytest.approx(-0.1, abs=1e-12)
    assert stairs.touchdown_guard(above) == pytest.approx(0.05, abs=1e-12)


def test_touchdown_guard_behind_the_stance_foot_is_the_clearance(system):
    """A step back: behind the stance ankle the guard is the sole's clearance, offset by half the
    penetration slack just after a rear-foot lift-off."""
    behind = POSTURE[::-1].copy()  # the swing ankle 0.28 m behind the stance ankle
    context = make_context(system, behind, np.zeros(5), (0.0, 0.01))  # and 1 cm above the ground
    assert system.swing_ankle_offset(behind)[0] == pytest.approx(-FEET_APART, abs=1e-12)
    assert system.touchdown_guard(context) == pytest.approx(0.01, abs=1e-12)
    context = make_context(system, behind, np.zeros(5), (0.0, 0.01), HybridMode(rear_lift_time=0.0))
    tolerance = CheckSettings().penetration_tolerance
    assert system.touchdown_guard(context) == pytest.approx(0.01 + 0.5 * tolerance, abs=1e-12)


# -- the impact ---------------------------------------------------------------------------------
def test_impact_map_zeroes_the_front_ankle_velocity_and_never_adds_energy(system):
    rng = np.random.default_rng(7)
    for _ in range(20):
        theta = POSTURE + rng.uniform(-0.2, 0.2, 5)
        theta_dot_minus = rng.uniform(-3.0, 3.0, 5)
        theta_dot_plus, impulse = system.impact_map(theta, theta_dot_minus)
        jac = jacobian(system, theta)
        system._load(theta, np.zeros(5))
        mass, _ = system._mass_and_bias()
        assert np.abs(jac @ theta_dot_plus).max() < 1e-12
        np.testing.assert_allclose(mass @ (theta_dot_plus - theta_dot_minus), jac.T @ impulse,
                                   atol=1e-10)
        assert system.kinetic_energy(theta, theta_dot_plus) <= \
            system.kinetic_energy(theta, theta_dot_minus) + 1e-12


def test_touchdown_reset_pins_the_front_foot_and_switches_to_double_support(system):
    theta = POSTURE
    # the swing ankle comes down at 0.3 m/s, moving forward at 0.05 m/s
    theta_dot = np.linalg.pinv(jacobian(system, theta)) @ np.array([0.05, -0.3]) \
        + 0.1 * null_space_velocity(system, theta)
    context = make_context(system, theta, theta_dot, (0.0, 0.0), torques=(-5.0, 0, 0, 0, 0))
    energy_before = system.kinetic_energy(theta, theta_dot)
    system.touchdown_reset(context, None, context.get_mutable_state())
    theta_after, theta_dot_after, stance, mode = state_of(system, context)
    assert not mode.fallen, mode.fall_reason
    assert mode.phase == DOUBLE_SUPPORT and mode.step_count == 1
    assert [e.kind for e in mode.events] == ["touchdown"]
    np.testing.assert_array_equal(theta_after, theta)
    np.testing.assert_array_equal(stance, [0.0, 0.0])
    assert np.abs(jacobian(system, theta) @ theta_dot_after).max() < 1e-12
    assert system.kinetic_energy(theta, theta_dot_after) < energy_before


# -- the relabelling ------------------------------------------------------------------------------
def test_lift_off_reset_relabels_moves_the_stance_ankle_and_maps_the_torques(system):
    theta_dot = 0.2 * null_space_velocity(system, POSTURE)
    torques = static_double_support_torques(system, POSTURE, 0.6)
    double = HybridMode(phase=DOUBLE_SUPPORT, stance_leg=0, step_count=3)
    context = make_context(system, POSTURE, theta_dot, (0.5, 0.0), double, torques)
    system.lift_off_reset(context, None, context.get_mutable_state())
    theta_after, theta_dot_after, stance, mode = state_of(system, context)
    np.testing.assert_array_equal(theta_after, POSTURE[::-1])
    np.testing.assert_array_equal(theta_dot_after, theta_dot[::-1])
    np.testing.assert_allclose(stance, [0.5 + FEET_APART, 0.0], atol=1e-12)
    assert mode.phase == SINGLE_SUPPORT and mode.stance_leg == 1 and mode.step_count == 3
    np.testing.assert_allclose(mode.torques, relabel_torques(torques), atol=0.0)
    assert mode.events[0].kind == "lift_off_force"
    # the new swing ankle is the old stance ankle, behind the new stance foot
    np.testing.assert_allclose(stance + system.swing_ankle_offset(theta_after), [0.5, 0.0],
                               atol=1e-12)


def lifting_torques(system, theta):
    """Single-support torques at rest that lift the swing ankle straight up at 1 m/s^2 with the
    stance shank and the torso not accelerating and the centre of pressure mid-foot. Everything
    is affine in the torques at a fixed state: solved from evaluations at the unit torques."""
    def residual(u):
        value = system.evaluate(theta, np.zeros(5), u, 0.0, SINGLE_SUPPORT)
        return np.array([*(value.swing_ankle_acceleration - [0.0, 1.0]),
                         u[0] + 0.1 * value.stance_force[1],
                         value.theta_ddot[0], value.theta_ddot[2]])
    base = residual(np.zeros(5))
    matrix = np.column_stack([residual(e) - base for e in np.eye(5)])
    return np.linalg.solve(matrix, -base)


def test_requested_lift_off_at_initialization_keeps_the_new_labels_torques(system):
    relabelled = POSTURE[::-1].copy()
    torques = lifting_torques(system, relabelled)
    double = HybridMode(phase=DOUBLE_SUPPORT)
    context = make_context(system, POSTURE, np.zeros(5), (0.0, 0.0), double, torques, request=True)
    system.lift_off_on_request(context, context.get_mutable_state())
    theta_after, _, stance, mode = state_of(system, context)
    assert [e.kind for e in mode.events] == ["lift_off_request"], mode.fall_reason
    np.testing.assert_array_equal(theta_after, relabelled)
    np.testing.assert_array_equal(mode.torques, torques)
    np.testing.assert_allclose(stance, [FEET_APART, 0.0], atol=1e-12)
    value = system.evaluate(theta_after, np.zeros(5), mode.torques, 0.0, SINGLE_SUPPORT)
    np.testing.assert_allclose(value.swing_ankle_acceleration, [0.0, 1.0], atol=1e-9)


def test_a_requested_lift_off_that_presses_the_foot_down_is_a_fall(system):
    torques = -lifting_torques(system, POSTURE[::-1].copy())  # ... 1 m/s^2 down
    context = make_context(system, POSTURE, np.zeros(5), (0.0, 0.0),
                           HybridMode(phase=DOUBLE_SUPPORT), torques, request=True)
    system.lift_off_on_request(context, context.get_mutable_state())
    mode = system.get_mode(context)
    assert mode.fallen and "press the rear foot into the ground" in mode.fall_reason


def test_witnesses_follow_the_phase(system):
    single = make_context(system, POSTURE, np.zeros(5), (0.0, 0.01))
    double = make_context(system, POSTURE, np.zeros(5), (0.0, 0.0),
                          HybridMode(phase=DOUBLE_SUPPORT))
    fallen = make_context(system, POSTURE, np.zeros(5), (0.0, 0.0), HybridMode(fallen=True))
    def active(context):
        return system.DoGetWitnessFunctions(context)
    assert active(single)[0] is system.touchdown_witness
    assert active(double)[0] is system.lift_off_witness
    assert active(single)[1] is active(double)[1] is system.assumption_witness
    assert len(active(single)) == len(active(double)) == 2 and active(fallen) == []
    unilateral = DrakeHybridBiped()
    double = make_context(unilateral, POSTURE, np.zeros(5), (0.0, 0.0),
                          HybridMode(phase=DOUBLE_SUPPORT))
    assert unilateral.DoGetWitnessFunctions(double)[1] is unilateral.front_lift_off_witness


# -- double support -------------------------------------------------------------------------------
def simulate(system, context, duration, samples=10, accuracy=1e-12, max_step=1e-3):
    simulator = Simulator(system, context)
    context.SetAccuracy(accuracy)
    ResetIntegratorFromFlags(simulator, "runge_kutta5", max_step).set_target_accuracy(accuracy)
    simulator.Initialize()
    states = []
    for k in range(1, samples + 1):
        simulator.AdvanceTo(duration * k / samples)
        states.append(state_of(system, context))
    return states


def test_double_support_keeps_the_front_ankle_fixed():
    system = DrakeHybridBiped()
    torques = static_double_support_torques(system, POSTURE, 0.6)
    theta_dot = 0.3 * null_space_velocity(system, POSTURE, seed=3)
    context = make_context(system, POSTURE, theta_dot, (0.0, 0.0), HybridMode(phase=DOUBLE_SUPPORT),
                           torques)
    states = simulate(system, context, 0.2)
    moved = 0.0
    for theta, theta_dot_k, stance, mode in states:
        assert mode.phase == DOUBLE_SUPPORT and not mode.fallen, mode.fall_reason
        np.testing.assert_array_equal(stance, [0.0, 0.0])
        front = stance + system.swing_ankle_offset(theta)
        np.testing.assert_allclose(front, [FEET_APART, 0.0], atol=1e-10)
        assert np.abs(jacobian(system, theta) @ theta_dot_k).max() < 1e-9
        moved = max(moved, np.abs(theta - POSTURE).max())
    assert moved > 1e-3  # the robot did move


def test_double_support_conserves_energy_without_torque():
    # no falls: the slack of the friction and centre-of-pressure checks is made huge
    system = DrakeHybridBiped(checks=CheckSettings(force_tolerance=1e4))
    theta_dot = 0.5 * null_space_velocity(system, POSTURE, seed=5)
    context = make_context(system, POSTURE, theta_dot, (0.0, 0.0), HybridMode(phase=DOUBLE_SUPPORT))
    energy = system.kinetic_energy(POSTURE, theta_dot) + system.potential_energy(POSTURE)
    for theta, theta_dot_k, _, mode in simulate(system, context, 0.1):
        assert mode.phase == DOUBLE_SUPPORT and not mode.fallen, mode.fall_reason
        now = system.kinetic_energy(theta, theta_dot_k) + system.potential_energy(theta)
        assert now == pytest.approx(energy, abs=1e-8)


# -- runs of the Plant component on both backends
# ----------------------------------------------------
@pytest.fixture(scope="module")
def short_walk():
    paper = {"impact_model": "paper"}     # the walker is not built for released rear feet
    hand = run_plant("hand", SHORT_WALK_STEPS, walker=ComputedTorqueWalker(), parameters=paper)
    drake = run_plant("drake", SHORT_WALK_STEPS, walker=ComputedTorqueWalker(), parameters=paper)
    return hand, drake


def test_short_walk_goes_through_a_touchdown_and_a_lift_off(short_walk):
    _, drake = short_walk
    kinds = [e.kind for e in drake["events"]]
    assert kinds == ["lift_off_request", "touchdown", "lift_off_request"]
    touchdown, lift_off = drake["events"][1].time, drake["events"][2].time
    outputs = drake["outputs"]
    double = [o for n, o in enumerate(outputs) if touchdown < 0.03 * (n + 1) <= lift_off]
    assert double and all(o["phase"] == DOUBLE_SUPPORT for o in double)
    front = [(o["swing_tip_x"], o["swing_tip_z"]) for o in double]
    np.testing.assert_allclose(front, [front[0]] * len(front), atol=1e-9)  # the front foot stays
    after = outputs[-1]
    assert after["phase"] == SINGLE_SUPPORT and after["step_count"] == 1
    assert after["stance_tip_x"] == pytest.approx(front[0][0], abs=1e-9)
    assert after["stance_leg"] == outputs[0]["stance_leg"]  # two lift-offs: the first leg again


def test_drake_plant_agrees_with_the_hand_plant_on_a_short_walk(short_walk):
    hand, drake = short_walk
    figures = compare_records(hand, drake)
    assert figures["same_events"] and not figures["discrete_mismatches"]
    assert figures["state_error"] < 1e-9
    assert figures["event_time_error"] < 1e-9
    assert figures["output_error"] < 1e-6


def test_lift_off_by_the_rear_normal_force_agrees_with_the_hand_plant():
    # a forward torque on the torso unloads the rear foot; the checks' slack is made large so
    # that the normal force reaches zero before the rear foot slips
    system = DrakeHybridBiped()
    torques = tuple(static_double_support_torques(system, POSTURE, 0.6))
    parameters = {"force_tolerance": 1e4}
    steps = 6
    hand = run_plant("hand", steps, inputs=[(torques, False)] * steps, parameters=parameters,
                     torso_torque=-50.0)
    drake = run_plant("drake", steps, inputs=[(torques, False)] * steps, parameters=parameters,
                      torso_torque=-50.0)
    kinds = [e.kind for e in drake["events"]]
    assert kinds[0] == "lift_off_force"
    figures = compare_records(hand, drake)
    assert figures["same_events"] and figures["event_time_error"] < 1e-9
    assert figures["state_error"] < 1e-9
    lift_off = drake["events"][0]
    assert 0.03 < lift_off.time < 0.18
    assert drake["states"][-1].stance_ankle[0] == pytest.approx(FEET_APART, abs=1e-12)


def test_a_fall_is_located_like_the_hand_plant_and_the_state_is_held():
    parameters = {"initial_phase": "single", "initial_theta": (0.17, -0.1, 0.0, -0.25, 0.05),
                  "initial_theta_dot": (0.8, 0.5, 0.0, 0.0, 0.0), "impact_model": "paper"}
    steps = 14
    zero = [((0.0,) * 5, False)] * steps
    hand = run_plant("hand", steps, inputs=zero, parameters=parameters)
    drake = run_plant("drake", steps, inputs=zero, parameters=parameters)
    figures = compare_records(hand, drake)
    assert [e.kind for e in drake["events"]] == ["touchdown", "fall"]
    assert figures["same_events"] and figures["event_time_error"] < 1e-9
    assert drake["events"][1].detail == hand["events"][1].detail
    assert figures["state_error"] < 1e-9
    fall_step = int(drake["events"][1].time // 0.03)
    held = [s.theta + s.theta_dot for s in drake["states"][fall_step:]]
    assert all(h == held[0] for h in held) and drake["states"][-1].fallen


@pytest.mark.parametrize("rise", [0.02, -0.05])
def test_a_touchdown_on_a_stair_agrees_with_the_hand_plant(rise):
    # falling forward without torque, the swing foot lands 0.5 m ahead, on a stair from x=0.25
    parameters = {"initial_phase": "single", "initial_theta": (0.25, 0.0, 0.0, -0.45, -0.2),
                  "initial_theta_dot": (0.8, 0.5, 0.0, 0.0, 0.0), "stairs": f"{rise}:0.6",
                  "stairs_start_x": 0.25}
    zero = [((0.0,) * 5, False)] * 6
    hand = run_plant("hand", 6, inputs=zero, parameters=parameters)
    drake = run_plant("drake", 6, inputs=zero, parameters=parameters)
    figures = compare_records(hand, drake)
    assert [e.kind for e in drake["events"]][0] == "touchdown"
    assert figures["same_events"] and figures["event_time_error"] < 1e-9
    assert figures["state_error"] < 1e-9 and not figures["discrete_mismatches"]
    last = drake["states"][-1]
    assert (last.stairs_ascended, last.stairs_descended) == ((1, 0) if rise > 0 else (0, 1))


def test_a_paused_run_continues_identically():
    first = run_plant("drake", 30, walker=ComputedTorqueWalker())
    continuation = first["inputs"][20:]
    plant = Plant("plant")
    plant.set_parameters({"backend": "drake"})
    plant.initialize(0.0)
    walker = ComputedTorqueWalker()
    outputs = plant.get_outputs()
    for n in range(20):
        u, request = walker(n * 0.03, outputs)
        plant.set_inputs({**{f"u[{i + 1}]": u[i] for i in range(5)}, "lift_off_request": request})
        plant.do_step(n * 0.03, 0.03)
        outputs = plant.get_outputs()
    saved = plant.get_state()
    restored = Plant("plant")
    restored.set_parameters({"backend": "drake"})
    restored.initialize(0.0)
    restored.set_state(saved)
    for k, (u, request) in enumerate(continuation):
        n = 20 + k
        restored.set_inputs({**{f"u[{i + 1}]": u[i] for i in range(5)},
                             "lift_off_request": request})
        restored.do_step(n * 0.03, 0.03)
        assert restored.hybrid_state == first["states"][n], f"step {n}"
        assert restored.get_outputs() == first["outputs"][n], f"step {n}"


def test_torso_scaling_reaches_the_drake_model():
    base = {"initial_phase": "single", "initial_theta": (0.17, -0.1, 0.0, -0.25, 0.05),
            "initial_theta_dot": (0.8, 0.5, 0.0, 0.0, 0.0)}
    heavy = {**base, "torso_mass_scale": 1.3, "torso_inertia_scale": 1.3}
    zero = [((0.0,) * 5, False)] * 5
    hand = run_plant("hand", 5, inputs=zero, parameters=heavy)
    drake = run_plant("drake", 5, inputs=zero, parameters=heavy)
    nominal = run_plant("drake", 5, inputs=zero, parameters=base)
    assert compare_records(hand, drake)["state_error"] < 1e-9
    assert compare_records(nominal, drake)["state_error"] > 1e-3


def test_a_drake_integration_error_becomes_a_numerical_failure_fall():
    plant = Plant("plant")
    plant.set_parameters({"backend": "drake"})
    plant.initialize(0.0)
    backend = plant.backend

    class FailingSimulator:
        def __init__(self, simulator):
            self.simulator = simulator

        def Initialize(self):
            self.simulator.Initialize()

        def AdvanceTo(self, t):
            raise RuntimeError("simulated step-size failure")

    backend.simulator = FailingSimulator(backend.simulator)
    plant.do_step(0.0, 0.03)
    state = plant.hybrid_state
    assert state.fallen and state.fall_reason.startswith("numerical failure: integration error")
    assert "simulated step-size failure" in plant.get_output("fall_reason")
    plant.do_step(0.03, 0.03)  # a fallen plant only advances time
    assert plant.hybrid_state.time == pytest.approx(0.06)
    assert plant.hybrid_state.theta == state.theta


def test_a_robot_of_another_geometry_is_refused():
    check_robot_matches_model(RobotParameters())
    check_robot_matches_model(RobotParameters().with_torso_scaled(1.3, 1.3))
    with pytest.raises(ValueError, match="knee_stance"):
        check_robot_matches_model(RobotParameters(lengths_m=(0.55, 0.5, 0.7, 0.5, 0.54)))
    with pytest.raises(ValueError, match="com_link3"):
        DrakeBackend(RobotParameters(com_distances_m=(0.285, 0.31, 0.35, 0.31, 0.285)),
                     Terrain.flat(), CheckSettings())


def test_the_hybrid_trajectory_check_passes():
    result = compare_hybrid_plants()
    details = result.details
    assert result.name == "hybrid_trajectory" and result.passed, details
    assert result.error <= STATE_TOLERANCE
    assert details["event_time_error_s"] <= EVENT_TIME_TOLERANCE
    assert details["impacts"] >= 3 and details["completed_double_supports"] >= 1
