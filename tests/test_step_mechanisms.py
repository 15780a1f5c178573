"""The step-timing and landing mechanisms of the NMPC, at known states: the landing funnel, the
swept edge zone and the capture-point lift-off rule."""

import casadi as ca
import numpy as np
import pytest

from biped_cosim.components.controller.lift_off import (LIFT_OFF_CAPTURE_MARGIN_M,
                                                       DoubleSupportState, lift_off_requested)
from biped_cosim.components.controller.ocp import SwingGeometry
from biped_cosim.components.controller.settings import NmpcSettings

FUNNEL = NmpcSettings(landing_funnel_height_m=0.03)
TREAD = {"dest_z": 0.2, "dest_lo": 0.3}  # a tread 0.2 m up, its riser 0.3 m ahead


def funnel_rows(ankle, velocity, settings=FUNNEL):
    geometry = SwingGeometry(settings, 0.2)
    return np.array(geometry.landing_funnel(ca.DM(ankle), ca.DM(velocity), TREAD)).ravel()


def test_landing_funnel_lets_a_high_foot_move_fast():
    # 5 cm above the destination, over it: the bound is the free speed, 3 m/s
    assert funnel_rows((0.4, 0.25), (2.5, 0.0)).min() > 0.0
    assert funnel_rows((0.4, 0.25), (3.5, 0.0)).min() < 0.0


def test_landing_funnel_forbids_sliding_onto_the_tread():
    # at 2 mm above the tread: 0.9 m/s forward while coming down at 0.5 m/s (seed 14's landing)
    assert funnel_rows((0.4, 0.202), (0.9, -0.5)).min() < 0.0
    # the same descent with 0.1 m/s forward: allowed (0.1 <= 0.3 * 0.5 + the height share)
    assert funnel_rows((0.4, 0.202), (0.1, -0.5)).min() > 0.0
    # backwards sliding is bounded the same way
    assert funnel_rows((0.4, 0.202), (-0.9, -0.5)).min() < 0.0


def test_landing_funnel_does_not_hold_a_foot_behind_the_riser():
    # behind the destination's near edge (stepping up, still below it): no bound
    assert funnel_rows((0.0, 0.05), (1.5, 0.5)).min() > 0.0


def test_swept_edge_zone_catches_a_path_through_the_edge():
    st = NmpcSettings()
    geometry = SwingGeometry(st, 0.2)
    x_low, z = 0.30, 0.2
    toe_x = x_low + st.edge_margin_m + 0.01  # just past the zone, below the tread's surface
    heel, toe = ca.DM([toe_x - 0.2, z - 0.01]), ca.DM([toe_x, z - 0.01])
    plain = [float(r) for r in geometry.landing_clearance(heel, toe, z, x_low, 0.8)]
    assert plain[1] > 0.0  # the toe row alone cannot tell it came through the edge
    sweep = 1.5 * st.dt  # 1.5 m/s forward: 4.5 cm in one interval
    swept = [float(r) for r in geometry.landing_clearance(heel, toe, z, x_low, 0.8, sweep)]
    assert swept[1] < 0.0


def double_support(com_x, com_vx, rear_force=0.0):
    return DoubleSupportState(rear_normal_force_n=rear_force, weight_n=700.0, com_x_m=com_x,
                              front_ankle_x_m=0.30, com_vx_mps=com_vx,
                              com_height_m=0.8)


def test_capture_point_lift_off_waits_for_the_capture_point():
    st = NmpcSettings(lift_off_rule="capture_point")
    assert LIFT_OFF_CAPTURE_MARGIN_M == pytest.approx(0.03)
    omega = np.sqrt(9.81 / 0.8)
    # rear foot unloaded but the capture point 1 cm behind the front ankle: stay in double support
    behind = double_support(0.30 - 0.10, (0.10 - 0.01) * omega)
    assert double_support(0.2, 0.0).capture_point_x_m == pytest.approx(0.2)
    assert not lift_off_requested(st, behind)
    assert lift_off_requested(st.with_(lift_off_rule="rear_force"), behind)
    # the capture point 5 cm ahead of the front ankle: lift off
    assert lift_off_requested(st, double_support(0.30 - 0.10, (0.10 + 0.05) * omega))
    # still loaded at the rear (and the COM behind the front ankle): no lift-off either way
    assert not lift_off_requested(st, double_support(0.2, 2.0, rear_force=300.0))
