"""The planned swing path (components/controller/swing_reference.py): geometry and timing."""

import numpy as np
import pytest

from biped_cosim.components.controller.swing_reference import (minimum_jerk, swing_path,
                                                               swing_reference)

FOOT, APEX, MARGIN = 0.2, 0.06, 0.02
NO_CORNER = {"corner1_x": -10.0, "corner1_z": -10.0}


def terrain(dest_z, dest_lo, y_start=0.0, **extra):
    return {"dest_z": dest_z, "dest_lo": dest_lo, "y_start": y_start, **NO_CORNER, **extra}


def points_along(path, n=400):
    return np.array([path.at(f) for f in np.linspace(0.0, 1.0, n)])


def test_minimum_jerk_runs_from_0_to_1_monotonically():
    values = [minimum_jerk(t) for t in np.linspace(-0.5, 1.5, 201)]
    assert values[0] == 0.0 and values[-1] == 1.0
    assert minimum_jerk(0.5) == pytest.approx(0.5)
    assert np.all(np.diff(values) >= 0.0)


def test_stepping_up_the_toe_stays_behind_the_riser_until_the_foot_is_above_it():
    riser_x, rise = 0.10, 0.25
    path = swing_path((-0.30, 0.0), 0.30, terrain(rise, riser_x), FOOT, APEX, MARGIN, 0.01, 0.03)
    for heel_x, heel_z in points_along(path):
        if heel_x + FOOT > riser_x - MARGIN + 1e-9:   # toe within the margin of the riser
            assert heel_z >= rise + APEX - 1e-9 or heel_x > riser_x + MARGIN - 1e-9
    end = path.at(1.0)
    assert end == pytest.approx([0.30, rise - 0.01])


def test_from_a_lower_tread_the_stance_treads_riser_is_cleared_first():
    # the swing foot leaves a tread 0.2 m below the stance tread, whose riser is 5 cm behind the
    # stance ankle; the destination is 0.2 m higher still
    ground = terrain(0.2, 0.30, corner1_x=-0.05, corner1_z=0.0)
    path = swing_path((-0.30, -0.20), 0.35, ground, FOOT, APEX, MARGIN, 0.01, 0.03)
    for heel_x, heel_z in points_along(path):
        if heel_x + FOOT > -0.05 - MARGIN + 1e-9:
            assert heel_z >= 0.0 - 1e-9               # above the stance tread past its riser


def test_stepping_down_the_heel_passes_the_nose_before_it_descends():
    nose_x, drop = 0.15, -0.2
    path = swing_path((-0.30, 0.0), 0.35, terrain(drop, nose_x), FOOT, APEX, MARGIN, 0.01, 0.03)
    for heel_x, heel_z in points_along(path):
        if heel_x < nose_x + MARGIN - 1e-9:
            assert heel_z >= 0.0 - 1e-9               # still above the stance tread


def test_the_reference_follows_the_path_in_time_and_ends_at_the_foothold():
    path = swing_path((-0.30, 0.0), 0.30, terrain(0.0, 0.0), FOOT, APEX, MARGIN, 0.01, 0.03)
    start = swing_reference(path, 0.0, 0.5, 0.03, 5)
    assert start.shape == (2, 5)
    assert np.all(np.diff(start[0]) > 0.0)           # moving forward
    late = swing_reference(path, 0.6, 0.5, 0.03, 5)
    assert late == pytest.approx(np.tile([[0.30], [-0.01]], (1, 5)))
