"""Why a touchdown of this robot releases its rear foot (docs/plant.md, "Why every touchdown
releases the rear foot"): under the pinned map (4) the rear ankle's impulse is P_rear = A P_front,
and for the double-support postures of a walk A pulls the rear foot down for every front impulse
inside the friction cone."""

import numpy as np
import pytest

from biped_cosim.core.biped_model import BipedModel
from biped_cosim.core.robot import RobotParameters

MODEL = BipedModel()
MU = 0.8  # the plant's friction coefficient


def _leg_angles(base, hip, lower, upper):
    """Absolute angles (lower link, upper link) of a two-link leg from `base` (its ankle) to `hip`,
    knee forward of the ankle-hip line; angles lean forward from the vertical (rad)."""
    d = np.asarray(hip, float) - np.asarray(base, float)
    reach = np.hypot(*d)
    bend = np.arccos((lower ** 2 + reach ** 2 - upper ** 2) / (2 * lower * reach))
    lower_angle = np.arctan2(d[0], d[1]) + bend
    knee = np.asarray(base, float) + lower * np.array([np.sin(lower_angle), np.cos(lower_angle)])
    upper_d = np.asarray(hip, float) - knee
    return lower_angle, np.arctan2(upper_d[0], upper_d[1])


def double_support_posture(front_x, front_z, hip_height, hip_fraction=0.5, torso=0.0):
    """theta (rad) with the rear (stance) ankle at the origin, the front ankle at (front_x,
    front_z) and the hip `hip_height` above the higher ankle, `hip_fraction` of the way forward."""
    a, b = RobotParameters().lengths_m[0], RobotParameters().lengths_m[1]
    hip = (hip_fraction * front_x, max(0.0, front_z) + hip_height)
    theta1, theta2 = _leg_angles((0.0, 0.0), hip, a, b)
    theta5, theta4 = _leg_angles((front_x, front_z), hip, a, b)
    theta = np.array([theta1, theta2, torso, theta4, theta5])
    front = MODEL.points(theta)["ankle_swing"]
    assert np.allclose(front, (front_x, front_z), atol=1e-9)
    return theta


def test_the_rear_impulse_gain_gives_the_pinned_maps_rear_impulse():
    rng = np.random.default_rng(3)
    for _ in range(20):
        theta = rng.uniform(-0.6, 0.6, 5)
        theta_dot = rng.uniform(-2.0, 2.0, 5)
        after, front = MODEL.impact_map(theta, theta_dot)
        rear = MODEL.rear_impact_impulse(theta, theta_dot, after, front)
        assert np.allclose(MODEL.rear_impulse_gain(theta) @ front, rear, atol=1e-10)


@pytest.mark.parametrize("front_z", [-0.17, 0.0, 0.17])
@pytest.mark.parametrize("front_x", [0.2, 0.3, 0.4])
@pytest.mark.parametrize("hip_fraction", [0.3, 0.5, 0.7])
def test_a_walking_touchdown_pulls_the_rear_foot_for_every_landing_in_the_cone(
        front_x, front_z, hip_fraction):
    """A_zz + mu |A_zx| < 0: no front impulse (P_x, P_z), P_z > 0, |P_x| <= mu P_z, leaves the
    rear foot pushed, so the unilateral plant releases it at every such touchdown."""
    theta = double_support_posture(front_x, front_z, 0.8 if front_z else 0.9, hip_fraction)
    gain = MODEL.rear_impulse_gain(theta)
    assert gain[1, 1] + MU * abs(gain[1, 0]) < 0.0, gain


def test_the_touchdown_maps_carry_the_models_rear_impulse_gain():
    """The controller's touchdown maps (components/controller/touchdown.py) compute the rear
    impulse gain from the terms they already hold: the same as BipedModel.rear_impulse_gain."""
    from biped_cosim.components.controller.touchdown import TOUCHDOWN_LAYOUT, touchdown_maps
    from biped_cosim.components.plant import DEFAULT_INITIAL_THETA
    theta0 = np.array(DEFAULT_INITIAL_THETA)
    theta1 = theta0 + np.array([0.02, -0.01, 0.0, 0.03, -0.02])
    rates = np.array([0.3, 0.6, -0.1, 1.5, -0.6])
    maps = touchdown_maps(MODEL, theta0, rates, theta1, rates)
    gain = maps[TOUCHDOWN_LAYOUT["rear_gain_1"]].reshape(2, 2)
    np.testing.assert_allclose(gain, MODEL.rear_impulse_gain(theta1), atol=1e-12)
