"""The external disturbance estimate of the torque projection (components/controller/
disturbance.py): zero without a disturbance, the torso push when there is one, zero across a
phase change."""

import numpy as np
import pytest

from biped_cosim.components.controller.disturbance import DEADBAND_NM, DisturbanceEstimator
from biped_cosim.components.controller.settings import NmpcSettings
from biped_cosim.components.controller.terrain_view import StairReading, TerrainView
from biped_cosim.core.biped_model import BipedModel
from plant_situations import single_support_plant

DT = 0.03


def flat_reading(stance_x: float) -> StairReading:
    return StairReading(stance_x, 0.0, 0.0, 1000.0, 0.0, 1000.0, 1000.0)


def one_step(torso_torque: float):
    """(estimate, phase after) for one 30 ms single-support step of the hand plant with an
    external torque on the torso, the held torques those of plant_situations."""
    plant, u = single_support_plant(swing_at=(-0.15, 0.05), swing_velocity=(0.3, 0.0))
    backend = plant.backend
    before = backend.state
    reading = flat_reading(before.stance_ankle[0])
    view = TerrainView(NmpcSettings())
    view.update(reading)
    estimator = DisturbanceEstimator(BipedModel(), DT)
    estimator.record(before.theta, before.theta_dot, before.phase, reading, u, False, False)
    backend.advance(0.0, DT, u, torso_torque, False)
    after = backend.state
    estimate = estimator.estimate(after.theta, after.theta_dot, after.phase,
                                  flat_reading(after.stance_ankle[0]), view)
    return estimate, after.phase


def test_no_disturbance_is_estimated_as_none():
    estimate, phase = one_step(0.0)
    assert phase == 0
    assert np.all(estimate == 0.0)


def test_a_torso_push_is_estimated_on_the_torso_coordinate():
    estimate, phase = one_step(100.0)
    assert phase == 0
    assert estimate[2] == pytest.approx(100.0, abs=5.0)  # held over the step: d_3 = the push
    others = np.delete(estimate, 2)
    assert np.max(np.abs(others)) < 5.0


def test_a_small_disturbance_is_below_the_deadband():
    estimate, _ = one_step(0.5 * DEADBAND_NM)
    assert np.all(estimate == 0.0)


def test_no_estimate_across_a_phase_change_or_without_a_record():
    estimator = DisturbanceEstimator(BipedModel(), DT)
    theta = np.array([0.2, -0.2, 0.0, -0.2, 0.2])
    reading = flat_reading(0.0)
    view = TerrainView(NmpcSettings())
    assert np.all(estimator.estimate(theta, np.zeros(5), 0, reading, view) == 0.0)
    estimator.record(theta, np.zeros(5), 0, reading, np.zeros(5), False, False)
    assert np.all(estimator.estimate(theta, np.ones(5), 1, reading, view) == 0.0)  # phase
    estimator.record(theta, np.zeros(5), 0, reading, np.zeros(5), True, False)  # a lift-off
    assert estimator.get_state() is None


def test_the_projection_judges_the_torque_under_the_disturbance():
    from biped_cosim.components.controller.safety import TorqueProjection

    model = BipedModel()
    theta = np.array([0.2, 0.2, 0.0, -0.2, -0.2])  # both feet on flat ground
    projection = TorqueProjection(NmpcSettings(), model)
    A0, b0 = projection.rows(theta, np.zeros(5), 1, False, None)
    A1, b1 = projection.rows(theta, np.zeros(5), 1, False, None,
                             disturbance=np.array([0.0, 0.0, 100.0, 0.0, 0.0]))
    np.testing.assert_array_equal(A0, A1)  # the rows stay affine in u with the same slopes
    assert np.max(np.abs(b1 - b0)) > 1e-3  # their offsets move with the push
    A2, b2 = projection.rows(theta, np.zeros(5), 1, False, None, disturbance=np.zeros(5))
    np.testing.assert_array_equal(b0, b2)  # no disturbance: the same rows to the bit
