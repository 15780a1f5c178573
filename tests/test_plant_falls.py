"""Each assumption of the rigid model, broken on purpose: the plant falls and says why."""

import math

import numpy as np
import pytest

from biped_cosim.components.plant import standing_posture
from biped_cosim.core.plant_checks import impulse_violation
from plant_situations import (MODEL, dsp_torques, make_plant, set_torques,
                              single_support_plant)


def fall_after(plant, u, step=0.03, request=False):
    set_torques(plant, u, request)
    plant.do_step(0.0, step)
    out = plant.get_outputs()
    assert out["fallen"], "expected a fall"
    return out["fall_reason"]


def default_dsp_torques(plant, **kwargs):
    state = plant.hybrid_state
    return dsp_torques(np.array(state.theta), np.array(state.theta_dot), **kwargs)


def test_centre_of_pressure_past_the_heel_tips_the_stance_foot():
    plant = make_plant()
    u = default_dsp_torques(plant, rear_force=(0.0, 250.0), ankle_torque=+5.0)
    reason = fall_after(plant, u)
    assert "would tip" in reason and "heel" in reason and "t=0.0000 s" in reason


def test_centre_of_pressure_past_the_toe_tips_the_stance_foot_when_it_gets_there():
    # in single support with a small forward lean, an ankle torque holding the CoP at 0.19 m: as
    # the robot moves the normal force changes and the CoP crosses the toe inside the step
    plant, u = single_support_plant(swing_at=(0.0, 0.15), swing_velocity=(0.0, 0.0))
    u = np.array(u)
    u[0] = -0.199 * MODEL.total_mass * 9.81
    reason = fall_after(plant, u, step=0.3)
    assert "stance foot would tip" in reason and "toe" in reason
    t = float(reason.rsplit("t=", 1)[1].split()[0])
    assert 0.0 < t < 0.3


def test_a_negative_stance_normal_force_is_a_lift_off_of_the_stance_foot():
    # every link spinning forward at 4 rad/s about the stance ankle: the centripetal acceleration
    # of the COM exceeds g, the ground would have to pull
    theta = np.array(standing_posture(0.0, 0.05, 0.97, front_z=0.15))
    omega = np.full(5, 4.0)
    plant = make_plant(initial_phase="single", initial_theta=tuple(theta),
                       initial_theta_dot=tuple(omega))
    u = MODEL.inverse_dynamics(theta, omega, np.zeros(5))
    reason = fall_after(plant, u)
    assert "would lift off the ground" in reason


def test_a_horizontal_force_outside_the_friction_cone_slips_the_stance_foot():
    plant, u = single_support_plant(swing_at=(0.0, 0.15), swing_velocity=(0.0, 0.0),
                                    friction_coefficient=0.01, force_tolerance=0.0)
    u = np.array(u)
    u[1] += 40.0          # the knee pushes the body forward: F_x of tens of N
    reason = fall_after(plant, u)
    assert "stance foot would slip" in reason


def test_the_front_foot_lifting_in_double_support_is_a_fall_in_the_paper_model():
    plant = make_plant(impact_model="paper")
    # the rear foot takes more than the weight: the front foot would have to pull
    u = default_dsp_torques(plant, rear_force=(0.0, 700.0), ankle_torque=-40.0)
    reason = fall_after(plant, u)
    assert "front foot would lift" in reason


def test_the_front_foot_slipping_in_double_support_is_a_fall():
    plant = make_plant(friction_coefficient=0.5)
    # no horizontal force on the rear foot; the torso thrown back makes the front foot push
    u = default_dsp_torques(plant, rear_force=(0.0, 250.0), ankle_torque=-20.0, torso_acc=-20.0,
                            hip_acc=-3.0)
    reason = fall_after(plant, u)
    assert "front foot would slip" in reason


def test_a_touchdown_impulse_outside_the_friction_cone_is_a_fall():
    plant, u = single_support_plant(swing_at=(0.25, 0.002), swing_velocity=(1.5, -0.1),
                                    friction_coefficient=0.3)
    reason = fall_after(plant, u)
    assert "touchdown impulse outside the friction cone" in reason


def test_an_impulse_that_pulls_on_the_ground_is_refused():
    assert "pull on the ground" in impulse_violation((0.0, -0.01), 0.8, 1e-9)
    assert impulse_violation((0.1, 1.0), 0.8, 1e-9) is None


def test_the_swing_toe_hitting_a_riser_is_a_fall_at_the_right_place_and_time():
    # the swing sole 2 cm above the ground moving forward at 1 m/s towards a 10 cm riser 5 cm ahead
    # of its toe: it hits the riser after ~50 ms
    plant, u = single_support_plant(swing_at=(0.3, 0.02), swing_velocity=(1.0, 0.0),
                                    stairs="0.1:0.4", stairs_start_x=0.55)
    u = np.asarray(u)
    from plant_situations import holding_torques, theta_of, theta_dot_of
    out = plant.get_outputs()
    u = holding_torques(theta_of(out), theta_dot_of(out), swing_acceleration=(0.0, 0.0))
    reason = fall_after(plant, u, step=0.09)
    assert "swing foot" in reason and "riser" in reason and "x=0.5500" in reason
    t = float(reason.rsplit("t=", 1)[1].split()[0])
    assert 0.04 < t < 0.06
    assert plant.get_output("swing_tip_x") + 0.2 == pytest.approx(0.55, abs=1e-6)


def test_the_swing_shank_hitting_a_stair_edge_is_a_fall():
    # descending: stance on the upper tread, the swing ankle beyond and below its edge; the shank
    # from the knee (behind the edge) to the ankle passes under the edge
    theta = np.array(standing_posture(0.36, 0.1, 0.9, front_z=-0.1))
    points = MODEL.points(theta)
    knee, ankle = points["knee_swing"], points["ankle_swing"]
    edge_x = ankle[0] - 0.1 * (ankle[0] - knee[0])
    plant = make_plant(initial_phase="single", initial_theta=tuple(theta),
                       stairs="-0.2:0.5", stairs_start_x=float(edge_x))
    reason = fall_after(plant, MODEL.inverse_dynamics(theta, np.zeros(5), np.zeros(5)))
    assert "swing shank" in reason and "stair edge" in reason


def test_landing_with_the_toe_past_the_tread_end_is_a_fall():
    # a 0.25 m tread at 5 cm from x=0.3 to 0.55; the swing heel comes down at x=0.4
    plant, u = single_support_plant(swing_at=(0.4, 0.052), swing_velocity=(0.0, -0.1),
                                    stairs="0.05:0.25,-0.05:1.0", stairs_start_x=0.3)
    reason = fall_after(plant, u)
    assert "toe past the tread's end" in reason and "0.5500" in reason


def test_landing_with_the_heel_short_of_the_tread_is_a_fall():
    # the tread at 5 cm starts at x=0.35; the swing heel comes down at x=0.3: the sole lands on
    # the stair edge
    plant, u = single_support_plant(swing_at=(0.3, 0.052), swing_velocity=(0.0, -0.1),
                                    stairs="0.05:0.5", stairs_start_x=0.35)
    reason = fall_after(plant, u)
    assert "heel short of the tread" in reason and "stair edge" in reason


def test_a_hip_too_low_is_a_fall():
    plant = make_plant(min_hip_height=0.98)
    reason = fall_after(plant,
                        default_dsp_torques(plant, rear_force=(0.0, 250.0), ankle_torque=-20.0))
    assert "hip too low" in reason and "0.9700" in reason


def test_the_head_below_the_ground_is_a_fall():
    # crouched on the stance leg, the torso pitched forward and down past the horizontal
    theta = np.array(standing_posture(0.0, 0.05, 0.6, front_z=0.3, torso=2.8))
    plant = make_plant(initial_phase="single", initial_theta=tuple(theta), min_hip_height=0.0)
    reason = fall_after(plant, np.zeros(5))
    assert "torso (hip to head)" in reason and "tread" in reason


def test_a_fall_holds_the_state_and_keeps_reporting():
    plant = make_plant()
    set_torques(plant, np.zeros(5))
    for n in range(20):
        plant.do_step(n * 0.03, 0.03)
    held = plant.get_outputs()
    assert held["fallen"] and held["fall_reason"]
    plant.do_step(0.6, 0.03)
    again = plant.get_outputs()
    assert again == held
    summary = plant.summary()
    assert summary["fell"] and summary["fall_reason"] == held["fall_reason"]


def test_a_non_finite_state_is_reported_as_a_numerical_failure_not_propagated():
    plant = make_plant()
    state = plant.get_state()
    import pickle
    snapshot = pickle.loads(state)
    hybrid = snapshot["internal"]["hybrid"]
    snapshot["internal"]["hybrid"] = hybrid.evolve(theta_dot=(math.nan,) + hybrid.theta_dot[1:])
    plant.set_state(pickle.dumps(snapshot))
    set_torques(plant, np.zeros(5))
    plant.do_step(0.0, 0.03)
    out = plant.get_outputs()
    assert out["fallen"] and "numerical failure" in out["fall_reason"]
    assert "not finite" in out["fall_reason"]


@pytest.mark.parametrize("backend", ["hand", "drake"])
def test_the_swing_foot_coming_down_behind_the_stance_foot_is_a_step_back(backend):
    # the swing foot 1 mm above the tread, 0.25 m behind the stance foot, moving down: no fall, a
    # touchdown there (map (4)), then double support with the landed foot as the rear (stance)
    # foot: the labels are exchanged and the stance ankle moves back to it
    plant, u = single_support_plant(swing_at=(-0.25, 0.001), swing_velocity=(0.0, -0.1),
                                    impact_model="paper", backend=backend)
    stance_x = plant.hybrid_state.stance_ankle[0]
    set_torques(plant, u)
    plant.do_step(0.0, 0.03)
    out = plant.get_outputs()
    assert not out["fallen"], out["fall_reason"]
    state = plant.hybrid_state
    assert state.phase == 1 and state.stance_leg == 1
    assert state.stance_ankle[0] == pytest.approx(stance_x - 0.25, abs=1e-3)
    assert state.step_count == 0  # a step back is not a step


def test_a_margin_that_jumps_at_the_event_is_named_from_just_after_it():
    # the event finder stops on the positive side of a jump (a toe crossing a riser below the
    # tread above it): the probe just after the event, not the smallest margin, names the fall
    from biped_cosim.core.plant_checks import violated_at_event
    at_event = {"stance shank": 1e-4, "swing foot": 0.04}
    after = {"stance shank": 1e-4, "swing foot": -0.06}
    assert violated_at_event("event", at_event, "probe", after) == (["swing foot"], "probe")
    assert violated_at_event("event", {"a": -1.0, "b": 2.0}, "probe", after) == (["a"], "event")
    assert violated_at_event("event", at_event, "probe", at_event) == (["stance shank"], "event")


@pytest.mark.parametrize("backend", ["hand", "drake"])
def test_a_toe_reaching_a_riser_below_its_top_is_named_so_on_both_backends(backend):
    # the swing sole 2 cm above the ground at 1 m/s, 5 cm from a 10 cm riser: its margin jumps
    # from +0.02 m to -0.08 m where the toe reaches the riser, while the stance shank, its ankle on
    # the ground, has the smallest positive margin; whichever side of the jump the event finder
    # stops on, both plants must name the swing foot and the riser
    from plant_situations import holding_torques, theta_dot_of, theta_of
    plant, _ = single_support_plant(swing_at=(0.3, 0.02), swing_velocity=(1.0, 0.0),
                                    stairs="0.1:0.4", stairs_start_x=0.55, backend=backend)
    out = plant.get_outputs()
    u = holding_torques(theta_of(out), theta_dot_of(out), swing_acceleration=(0.0, 0.0))
    reason = fall_after(plant, u, step=0.09)
    assert "swing foot" in reason and "riser" in reason and "x=0.5500" in reason, reason
