"""The plant's hybrid events and their physics: touchdown, impact, double support, lift-off."""

import numpy as np
import pytest

from biped_cosim.core.plant_checks import LIFT_OFF_GRACE_S
from biped_cosim.components.reference_gait import walk
from plant_situations import (MODEL, angular_momentum_about, dsp_torques, make_plant, recording,
                              set_torques, single_support_plant, theta_dot_of, theta_of)


def test_touchdown_on_flat_ground_is_located_and_starts_double_support():
    plant, u = single_support_plant(swing_at=(0.25, 0.002), swing_velocity=(0.0, -0.1),
                                    impact_model="paper")
    events = recording(plant)
    set_torques(plant, u)
    plant.do_step(0.0, 0.03)
    touchdowns = [e for e in events if e.kind == "touchdown"]
    assert len(touchdowns) == 1
    # the ankle was 2 mm above the ground at 0.1 m/s: about 20 ms (the foot speeds up a little)
    assert 0.015 < touchdowns[0].time < 0.021
    out = plant.get_outputs()
    assert out["phase"] == 1 and out["step_count"] == 1 and not out["fallen"]
    assert out["swing_tip_z"] == pytest.approx(0.0, abs=1e-9)
    assert abs(out["swing_tip_vx"]) < 1e-8 and abs(out["swing_tip_vz"]) < 1e-8
    assert out["front_fz"] > 0.0
    assert out["stairs_ascended"] == 0 and out["stairs_descended"] == 0


def test_touchdown_going_up_counts_a_stair_ascended():
    # the swing ankle over a 5 cm step whose riser is between the feet
    plant, u = single_support_plant(swing_at=(0.3, 0.052), swing_velocity=(0.0, -0.1),
                                    stairs="0.05:0.4", stairs_start_x=0.25, impact_model="paper")
    events = recording(plant)
    set_torques(plant, u)
    plant.do_step(0.0, 0.03)
    assert [e.kind for e in events] == ["touchdown"]
    out = plant.get_outputs()
    assert out["swing_tip_z"] == pytest.approx(0.05, abs=1e-9)
    assert out["stairs_ascended"] == 1 and out["stairs_descended"] == 0


def test_touchdown_going_down_counts_a_stair_descended():
    plant, u = single_support_plant(swing_at=(0.3, -0.048), swing_velocity=(0.0, -0.1),
                                    hip=(0.1, 0.9),
                                    stairs="-0.05:0.4", stairs_start_x=0.25, impact_model="paper")
    events = recording(plant)
    set_torques(plant, u)
    plant.do_step(0.0, 0.03)
    assert [e.kind for e in events] == ["touchdown"]
    out = plant.get_outputs()
    assert out["swing_tip_z"] == pytest.approx(-0.05, abs=1e-9)
    assert out["stairs_descended"] == 1 and out["stairs_ascended"] == 0


def test_a_swing_foot_behind_the_stance_ankle_does_not_touch_down():
    # the foot just lifted behind the stance foot, moving down: no touchdown (it is not a step)
    plant, u = single_support_plant(swing_at=(-0.25, 0.0005), swing_velocity=(0.0, 0.0))
    events = recording(plant)
    set_torques(plant, u)
    plant.do_step(0.0, 0.005)
    assert not [e for e in events if e.kind == "touchdown"]


def test_impact_stops_the_foot_and_does_not_add_kinetic_energy():
    plant, u = single_support_plant(swing_at=(0.25, 0.002), swing_velocity=(0.05, -0.3),
                                    impact_model="paper")
    set_torques(plant, u)
    plant.do_step(0.0, 0.03)
    _, theta, minus, plus, impulse = plant.backend.last_impact
    J = MODEL.swing_ankle_jacobian(theta)
    assert np.abs(J @ minus).max() > 0.25
    np.testing.assert_allclose(J @ plus, 0.0, atol=1e-12)        # plastic: the foot stops
    assert MODEL.kinetic_energy(theta, plus) < MODEL.kinetic_energy(theta, minus)
    assert impulse[1] > 0.0                                       # it pushes into the ground


def test_impact_changes_angular_momentum_only_through_the_ankle_impulses():
    """About the front ankle, L is conserved except for the moment of the stance ankle's impulse
    (the pinned map (4) keeps the stance ankle down, so it feels an impulse too: L about the front
    ankle is conserved exactly only when that impulse vanishes); about the stance ankle, L changes
    by the front impulse's moment."""
    plant, u = single_support_plant(swing_at=(0.25, 0.002), swing_velocity=(0.05, -0.3),
                                    impact_model="paper")
    set_torques(plant, u)
    plant.do_step(0.0, 0.03)
    _, theta, minus, plus, front_impulse = plant.backend.last_impact
    front = MODEL.points(theta)["ankle_swing"]
    total = MODEL.total_mass * (MODEL.com_velocity(theta, plus) - MODEL.com_velocity(theta, minus))
    stance_impulse = total - front_impulse

    def moment(r, p):              # about +y (the +theta sense): r_z p_x - r_x p_z
        return r[1] * p[0] - r[0] * p[1]

    about_front = (angular_momentum_about(theta, plus, front)
                   - angular_momentum_about(theta, minus, front))
    assert about_front == pytest.approx(moment(-front, stance_impulse), abs=1e-6)
    origin = np.zeros(2)
    about_stance = (angular_momentum_about(theta, plus, origin)
                    - angular_momentum_about(theta, minus, origin))
    assert about_stance == pytest.approx(moment(front, front_impulse), abs=1e-6)
    assert abs(about_front) < abs(about_stance)    # the rear impulse is the smaller one here


def test_lift_off_by_request_relabels_at_once():
    from biped_cosim.components.plant import standing_posture
    # double support at rest with the COM over the front foot, so that the rear one can lift
    plant = make_plant(initial_theta=standing_posture(0.28, 0.32, 0.95))
    before = plant.get_outputs()
    assert before["com_x"] > before["swing_tip_x"] + 0.02
    theta = theta_of(before)
    # single-support torques of the NEW stance leg (the old front one) lifting the rear foot
    from plant_situations import holding_torques
    new_theta = theta[::-1].copy()
    u = holding_torques(new_theta, np.zeros(5), swing_acceleration=(0.0, 2.0))
    events = recording(plant)
    set_torques(plant, u, lift_off_request=True)
    plant.do_step(0.0, 1e-9)
    after = plant.get_outputs()
    assert [e.kind for e in events] == ["lift_off_request"] and events[0].time == 0.0
    assert after["phase"] == 0 and after["stance_leg"] == 1 - before["stance_leg"]
    np.testing.assert_allclose(theta_of(after), theta[::-1], atol=1e-12)
    assert after["stance_tip_x"] == pytest.approx(before["swing_tip_x"], abs=1e-12)
    assert after["swing_tip_x"] == pytest.approx(before["stance_tip_x"], abs=1e-9)
    assert after["swing_tip_vz"] > 0.0 or after["swing_tip_z"] >= 0.0
    assert after["front_fz"] == 0.0 and after["stance_fz"] > 0.0
    plant.do_step(1e-9, 0.03)                   # the foot keeps rising: no fall
    assert not plant.get_output("fallen") and plant.get_output("swing_tip_z") > 1e-4


def test_a_lift_off_request_that_presses_the_rear_foot_down_is_a_fall():
    plant = make_plant()
    set_torques(plant, np.zeros(5), lift_off_request=True)
    plant.do_step(0.0, 0.03)
    reason = plant.get_output("fall_reason")
    assert plant.get_output("fallen")
    assert "lift-off requested" in reason and "into the ground" in reason


def test_lift_off_request_in_single_support_is_ignored():
    plant, u = single_support_plant(swing_at=(0.25, 0.05), swing_velocity=(0.0, 0.0))
    events = recording(plant)
    set_torques(plant, u, lift_off_request=True)
    plant.do_step(0.0, 0.01)
    assert events == [] and plant.get_output("phase") == 0


def test_lift_off_when_the_rear_normal_force_reaches_zero():
    plant = make_plant()
    state = plant.hybrid_state
    # rear foot nearly unloaded (0.5 N, no horizontal force, no ankle torque) and the hip
    # accelerating up: the rear normal force falls through zero within the step
    u = dsp_torques(np.array(state.theta), np.array(state.theta_dot), (0.0, 0.5), hip_acc=1.0)
    before = plant.get_outputs()
    events = recording(plant)
    set_torques(plant, u)
    plant.do_step(0.0, 0.03)
    kinds = [e.kind for e in events]
    assert kinds == ["lift_off_force"], events
    assert 0.0 < events[0].time < 0.03
    after = plant.get_outputs()
    assert after["phase"] == 0 and after["stance_leg"] == 1 and not after["fallen"]
    assert after["stance_tip_x"] == pytest.approx(before["swing_tip_x"], abs=1e-9)
    # the held torques were relabelled: the new stance ankle (passive before) carries none
    assert plant.hybrid_state.torques[0] == 0.0
    assert plant.hybrid_state.torques[1:] == pytest.approx((-u[4], -u[3], -u[2], -u[1]))


def test_energy_rate_equals_the_torque_power_in_free_single_support():
    plant, _ = single_support_plant(swing_at=(0.0, 0.15), swing_velocity=(1.0, 0.3))
    # constant: the work is (B u) . (theta1 - theta0)
    u = np.array([-30.0, 60.0, 10.0, -5.0, 8.0])
    theta0, theta_dot0 = theta_of(plant.get_outputs()), theta_dot_of(plant.get_outputs())
    set_torques(plant, u)
    plant.do_step(0.0, 0.1)
    out = plant.get_outputs()
    assert not out["fallen"] and out["phase"] == 0
    theta1, theta_dot1 = theta_of(out), theta_dot_of(out)
    energy = lambda th, thd: MODEL.kinetic_energy(th, thd) + MODEL.potential_energy(th)
    work = (MODEL.actuation_matrix @ u) @ (theta1 - theta0)
    assert abs(work) > 0.3
    assert energy(theta1, theta_dot1) - energy(theta0, theta_dot0) == pytest.approx(work, abs=1e-8)


def test_the_push_adds_its_power_on_the_torso():
    plant, _ = single_support_plant(swing_at=(0.0, 0.15), swing_velocity=(1.0, 0.3),
                                    push_torque=40.0, push_start=0.01, push_duration=0.015)
    u = np.array([-30.0, 60.0, 10.0, -5.0, 8.0])
    out0 = plant.get_outputs()
    set_torques(plant, u)
    plant.do_step(0.0, 0.01)
    mid0 = plant.get_outputs()
    plant.do_step(0.01, 0.015)
    mid1 = plant.get_outputs()
    plant.do_step(0.025, 0.005)
    out1 = plant.get_outputs()
    energy = lambda o: MODEL.kinetic_energy(theta_of(o),
                                            theta_dot_of(o)) + MODEL.potential_energy(theta_of(o))
    Bu = MODEL.actuation_matrix @ u
    work = Bu @ (theta_of(out1) - theta_of(out0)) + 40.0 * (mid1["theta[3]"] - mid0["theta[3]"])
    assert energy(out1) - energy(out0) == pytest.approx(work, abs=1e-8)


def test_the_reference_walker_makes_three_steps_with_double_supports_on_flat_ground():
    plant = make_plant(impact_model="paper")   # the walker is not built for released rear feet
    events = recording(plant)
    record = walk(plant, duration=3.0)
    out = record["outputs"][-1]
    assert not out["fallen"], out["fall_reason"]
    kinds = [e.kind for e in events]
    assert kinds.count("touchdown") >= 3
    assert kinds.count("lift_off_request") + kinds.count("lift_off_force") >= 3
    phases = [o["phase"] for o in record["outputs"]]
    assert phases.count(1) > 10 and phases.count(0) > 10
    assert out["step_count"] >= 3 and out["stance_tip_x"] > 0.7
    summary = plant.summary()
    assert summary["zmp_inside_fraction"] == 1.0 and summary["min_zmp_margin_m"] > 0.0


def test_the_reference_walker_is_deterministic():
    first = walk(make_plant(), duration=1.5)
    second = walk(make_plant(), duration=1.5)
    assert first["u"] == second["u"] and first["lift_off_request"] == second["lift_off_request"]


def test_touchdown_guard_sign_above_below_and_behind():
    for height, sign in ((0.01, 1.0), (-0.00005, -1.0)):   # (the start may be 0.1 mm in)
        plant, _ = single_support_plant(swing_at=(0.25, height), swing_velocity=(0.0, 0.0))
        value = plant.backend.touchdown_guard(plant.hybrid_state)
        assert value == pytest.approx(height, abs=1e-12) and np.sign(value) == sign
    # behind the stance foot (a step back) the clearance itself; offset by half the slack for
    # LIFT_OFF_GRACE_S after a rear-foot lift-off (a foot that left at zero clearance)
    plant, _ = single_support_plant(swing_at=(-0.25, -0.00005), swing_velocity=(0.0, 0.0),
                                    impact_model="paper")
    state = plant.hybrid_state
    assert plant.backend.touchdown_guard(state) == pytest.approx(-0.00005, abs=1e-12)
    lifted = state.evolve(rear_lift_time=state.time - 0.5 * LIFT_OFF_GRACE_S)
    assert plant.backend.touchdown_guard(lifted) == pytest.approx(0.0, abs=1e-12)
    late = state.evolve(rear_lift_time=state.time - LIFT_OFF_GRACE_S)
    assert plant.backend.touchdown_guard(late) == pytest.approx(-0.00005, abs=1e-12)
    # unilateral: armed behind too (a released rear foot re-landing), half the slack below
    plant, _ = single_support_plant(swing_at=(-0.25, 0.001), swing_velocity=(0.0, 0.0))
    assert plant.backend.touchdown_guard(plant.hybrid_state) == pytest.approx(0.001 + 5e-5,
                                                                              abs=1e-12)
    # over a riser the guard is the clearance above the higher tread under the sole
    plant, _ = single_support_plant(swing_at=(0.3, 0.08), swing_velocity=(0.0, 0.0),
                                    stairs="0.05:0.4", stairs_start_x=0.45)
    assert plant.backend.touchdown_guard(plant.hybrid_state) == pytest.approx(0.03, abs=1e-12)
