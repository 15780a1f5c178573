"""The step back (docs/nmpc.md 4g), at known states: when it is chosen, the mirrored swing rows,
its terrain parameters and the front foot's relieved load in the double support after it."""

import casadi as ca
import numpy as np
import pytest

from biped_cosim.components.controller.nmpc import FRONT_RELIEVED_FORCE_FRACTION, Nmpc
from biped_cosim.components.controller.ocp import LAYOUT, SwingGeometry
from biped_cosim.components.controller.settings import FRONT_MIN_FORCE_FRACTION, NmpcSettings
from biped_cosim.components.controller.terrain_view import (FAR, NO_CORNER_Z, StairReading,
                                                            TerrainView)

SETTINGS = NmpcSettings()
MARGIN = SETTINGS.edge_margin_m
FLAT = StairReading(1.0, 0.0, 0.0, 1001.0, 0.0, 1001.0, 1000.0)  # endless flat ground
# a stair tread from x = 0.90 to 1.20 m, 0.1 m up, stance heel at 1.0 m; its start once sensed
TREAD = StairReading(1.0, 0.1, 0.1, 1.2, 0.2, 1.2, 0.3)


def view_with(*readings):
    view = TerrainView(SETTINGS)
    for reading in readings:
        view.update(reading)
    return view


def test_step_back_window_on_flat_ground_and_on_a_tread():
    low, high = view_with(FLAT).step_back_window(FLAT)
    assert high == pytest.approx(-2 * MARGIN)
    assert low < -5.0  # the tread's start was never sensed
    view = view_with(StairReading(0.6, 0.0, 0.0, 0.9, 0.1, 0.9, 0.3), TREAD)
    low, high = view.step_back_window(TREAD)
    assert low == pytest.approx(0.9 - 1.0 + 2 * MARGIN)  # 6 cm behind the heel: room
    assert high >= low
    # the heel 2 cm past the tread's rear edge: no room behind
    heel_at_edge = StairReading(0.92, 0.1, 0.1, 1.2, 0.2, 1.2, 0.3)
    low, high = view.step_back_window(heel_at_edge)
    assert high < low


def test_steps_back_only_with_the_capture_point_behind_the_heels_cop_limit():
    nmpc = Nmpc(SETTINGS)
    nmpc.terrain.update(FLAT)
    limit = SETTINGS.cop_margin_m
    assert nmpc._steps_back(FLAT, limit - 1e-3)
    assert not nmpc._steps_back(FLAT, limit + 1e-3)
    paper = Nmpc(NmpcSettings(foothold_weight=0.0))  # no step placement: never
    paper.terrain.update(FLAT)
    assert not paper._steps_back(FLAT, -0.5)


def test_terrain_parameters_of_a_step_back():
    view = view_with(StairReading(0.6, 0.0, 0.0, 0.9, 0.1, 0.9, 0.3), TREAD)
    values = view.parameters(TREAD, 0.1, 0.9, None, "behind")
    assert values["direction"] == -1.0 and values["front_relief"] == 0.0
    assert values["dest_z"] == 0.0
    assert values["dest_lo"] == pytest.approx(-0.1) and values["dest_hi"] == pytest.approx(0.2)
    assert values["corner1_z"] == NO_CORNER_Z  # (14) keeps no shank behind the rear corner
    assert values["swing_room"] == 0.0 and values["swing_v_floor"] == 0.0
    geometry = SwingGeometry(SETTINGS, 0.2)
    low, high = (float(v) for v in geometry.heel_window(values))
    assert (low, high) == pytest.approx(view.step_back_window(TREAD))
    forward = view.parameters(TREAD, 0.1, 0.9, None, "here")
    assert forward["direction"] == 1.0 and forward["dest_lo"] == 0.0
    assert view.parameters(FLAT, 0.0, 0.9, None, "behind")["dest_lo"] == -FAR


def envelope(ankle, velocity, com_vx, direction):
    terrain = view_with(FLAT).parameters(FLAT, 0.0, 0.9, None,
                                         "behind" if direction < 0 else "here")
    rows = SwingGeometry(SETTINGS, 0.2).velocity_envelopes(ca.DM(ankle), ca.DM(velocity),
                                                           com_vx, terrain)
    return np.array(rows).ravel()


def test_the_swing_envelopes_are_mirrored_for_a_step_back():
    # the foot 10 cm up, 5 cm ahead of the stance ankle, moving back at 0.3 m/s, the COM moving
    # back at 0.05 m/s: inside (12) stepping back, outside it stepping forward
    back = envelope((0.05, 0.10), (-0.3, 0.0), -0.05, -1.0)
    assert back[:2].min() >= 0.0
    assert envelope((0.05, 0.10), (-0.3, 0.0), -0.05, +1.0)[:2].min() < 0.0
    # and the mirror image of a forward step holds the same rows
    forward = envelope((-0.05, 0.10), (0.3, 0.0), 0.05, +1.0)
    np.testing.assert_allclose(back[:2], forward[:2], atol=1e-12)
    # behind the stance ankle the landing half of (13): the foot must come down (here at least
    # delta sin(0.15 pi) sin(pi/2 0.1 / H_m) = 0.56 m/s), as it must ahead of it stepping forward
    assert envelope((-0.15, 0.10), (-0.2, -0.5), -0.05, -1.0)[3] < 0.0
    assert envelope((-0.15, 0.10), (-0.2, -0.6), -0.05, -1.0)[3] >= 0.0



def test_the_front_foot_is_relieved_after_a_step_back_and_while_the_com_moves_back():
    from biped_cosim.components.controller.safety import TorqueProjection
    from biped_cosim.core.biped_model import BipedModel

    assert 0.0 < FRONT_RELIEVED_FORCE_FRACTION < FRONT_MIN_FORCE_FRACTION
    model = BipedModel()
    weight = model.total_mass * model.parameters.gravity_mps2
    theta = np.array([0.2, 0.2, 0.0, -0.2, -0.2])  # both feet on flat ground, 0.41 m apart
    front_force = lambda u: float(model.dsp_dynamics(theta, np.zeros(5), u)[1][1])
    base = front_force(np.zeros(5))
    gradient = np.array([front_force(np.eye(5)[i]) - base for i in range(5)])  # affine in u
    light = (0.1 * weight - base) * gradient / gradient.dot(gradient)  # 10 % on the front foot
    assert front_force(light) == pytest.approx(0.1 * weight, abs=1e-6)
    projection = TorqueProjection(SETTINGS, model)
    projected, _ = projection.project(light, theta, np.zeros(5), 1)
    assert front_force(projected) >= FRONT_MIN_FORCE_FRACTION * weight - 1e-6
    relief = FRONT_MIN_FORCE_FRACTION - FRONT_RELIEVED_FORCE_FRACTION
    projected, _ = projection.project(light, theta, np.zeros(5), 1, front_relief=relief)
    assert front_force(projected) < 0.2 * weight
    # the controller relieves it while the COM moves back, and not while it moves on
    nmpc = Nmpc(SETTINGS)
    reading = StairReading(0.0, 0.0, 0.0, 1000.0, 0.0, 1000.0, 1000.0)
    row = np.array([model.com_velocity(theta, np.eye(5)[i])[0] for i in range(5)])  # linear
    theta_dot_back = -0.1 * row / row.dot(row)  # the COM moving back at 0.1 m/s
    for theta_dot, expected in ((theta_dot_back, relief), (-theta_dot_back, 0.0)):
        P = nmpc.parameters(theta, theta_dot, 1, reading)
        assert P[LAYOUT.slices["front_relief"]][0] == pytest.approx(expected)
