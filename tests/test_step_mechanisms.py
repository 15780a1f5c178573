"""The step-timing and landing mechanisms of the NMPC, at known states: the landing funnel, the
swept edge zone, the whole sole over the edge, the step-up envelope, the capture-point lift-off
rule and the rear foot's load in double support."""

import casadi as ca
import numpy as np
import pytest

from biped_cosim.components.controller.lift_off import (LIFT_OFF_CAPTURE_MARGIN_M,
                                                       DoubleSupportState, lift_off_requested)
from biped_cosim.components.controller.ocp import SwingGeometry
from biped_cosim.components.controller.settings import REAR_MIN_FORCE_FRACTION, NmpcSettings
from biped_cosim.components.controller.terrain_view import StairReading, TerrainView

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
    heel_x = x_low + st.edge_margin_m + 0.01  # just past the zone, below the tread's surface
    heel, toe = ca.DM([heel_x, z - 0.01]), ca.DM([heel_x + 0.2, z - 0.01])
    plain = [float(r) for r in geometry.landing_clearance(heel, toe, z, x_low, 0.8)]
    assert min(plain[:2]) > 0.0  # the rows alone cannot tell it came through the edge
    sweep = 1.5 * st.dt  # 1.5 m/s forward: 4.5 cm in one interval
    swept = [float(r) for r in geometry.landing_clearance(heel, toe, z, x_low, 0.8, sweep)]
    assert swept[0] < 0.0


def test_landing_zone_holds_the_toe_until_the_heel_is_past_the_edge():
    """The toe over the tread may come down to it only once the heel is past the near edge's
    zone: with the heel 4 cm short of the riser the sole would rest on the edge."""
    st = NmpcSettings()
    geometry = SwingGeometry(st, 0.2)
    x_low, z = 0.30, 0.2
    rows = lambda heel_x, height: [float(r) for r in geometry.landing_clearance(
        ca.DM([heel_x, z + height]), ca.DM([heel_x + 0.2, z + height]), z, x_low, 0.8)]
    assert rows(x_low - 0.04, 0.005)[1] < 0.0  # heel short: the toe may not touch down
    assert rows(x_low - 0.04, 0.02)[1] > 0.0  # 2 cm above the tread: clear
    assert min(rows(x_low + st.edge_margin_m + 0.01, 0.005)) > 0.0  # heel past: it may land
    assert rows(x_low - 0.3, -0.1)[1] > 0.0  # the whole foot behind the riser: no bound


def test_step_up_envelope_opens_above_the_destination():
    """stair_swing_rules: stepping up 0.2 m, (12) lets the foot move forward only once it is above
    the destination tread; the paper's (12) opens above the stance tread."""
    step_up = {"y_start": 0.0, "dest_z": 0.2, "h_apex": 0.36, "dest_lo": 0.3}
    level = dict(step_up, dest_z=0.0, h_apex=0.16)

    def horizontal(settings, ankle, terrain):  # (12)'s rows: [xdot >= low, xdot <= high]
        geometry = SwingGeometry(settings, 0.2)
        rows = geometry.velocity_envelopes(ca.DM(ankle), ca.DM([1.0, 0.5]), 0.3, terrain)
        return np.array(rows).ravel()[:2]

    rules, paper = NmpcSettings(), NmpcSettings(stair_swing_rules=False)
    below = (-0.2, 0.1)  # above the stance tread, below the destination
    assert horizontal(rules, below, step_up)[1] < 0.0  # 1 m/s forward is too fast there
    assert horizontal(paper, below, step_up).min() > 0.0
    assert horizontal(rules, (-0.2, 0.3), step_up).min() > 0.0  # above the destination: open
    assert np.allclose(horizontal(rules, below, level), horizontal(paper, below, level))


def test_double_support_keeps_the_rear_foot_loaded():
    """The double-support OCP bounds the rear normal force below by REAR_MIN_FORCE_FRACTION of the
    weight (its CoP -u1/Fz is undefined unloaded), and the torque projection restores that load
    when a torque would take it off."""
    from biped_cosim.core.biped_model import BipedModel
    from biped_cosim.components.controller.ocp import DOUBLE_SUPPORT, PhaseOcp
    from biped_cosim.components.controller.safety import TorqueProjection

    assert 0.0 < REAR_MIN_FORCE_FRACTION < 0.03  # below the rear_force lift-off fraction
    ocp = PhaseOcp(NmpcSettings(), DOUBLE_SUPPORT)
    for name in ("normal_force", "normal_force_end"):
        assert np.all(ocp.lbg[ocp.block_rows(name)] == REAR_MIN_FORCE_FRACTION)
    model = BipedModel()
    weight = model.total_mass * model.parameters.gravity_mps2
    theta = np.array([0.2, 0.2, 0.0, -0.2, -0.2])  # both feet on flat ground, 0.41 m apart
    rear_force = lambda u: float(model.stance_ground_force(
        theta, np.zeros(5), *model.dsp_dynamics(theta, np.zeros(5), u))[1])
    base = rear_force(np.zeros(5))
    gradient = np.array([rear_force(np.eye(5)[i]) - base for i in range(5)])  # affine in u
    unloading = (0.005 * weight - base) * gradient / gradient.dot(gradient)  # 0.5 % of the weight
    assert rear_force(unloading) == pytest.approx(0.005 * weight, abs=1e-6)
    projected, changed = TorqueProjection(NmpcSettings(), model).project(unloading, theta,
                                                                         np.zeros(5), 1)
    assert changed
    assert rear_force(projected) >= REAR_MIN_FORCE_FRACTION * weight - 1e-6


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
    # stepping up (the front foot higher) the rear foot carries the COM up: the capture point
    # alone decides, loaded or not
    up = lambda com_vx: DoubleSupportState(rear_normal_force_n=300.0, weight_n=700.0,
                                           com_x_m=0.2, front_ankle_x_m=0.30, com_vx_mps=com_vx,
                                           com_height_m=0.8, front_ankle_z_m=0.2)
    assert lift_off_requested(st, up((0.10 + 0.05) * omega))
    assert not lift_off_requested(st, up((0.10 - 0.01) * omega))
    assert not lift_off_requested(st.with_(lift_off_rule="rear_force"), up(2.0))
    # both feet on one tread and the next swing going up: the capture point alone decides too
    level = lambda com_vx, step_up_next: DoubleSupportState(
        rear_normal_force_n=300.0, weight_n=700.0, com_x_m=0.2, front_ankle_x_m=0.30,
        com_vx_mps=com_vx, com_height_m=0.8, step_up_next=step_up_next)
    assert lift_off_requested(st, level((0.10 + 0.05) * omega, True))
    assert not lift_off_requested(st, level((0.10 + 0.05) * omega, False))
    assert not lift_off_requested(st, level((0.10 - 0.01) * omega, True))


def test_the_next_swing_steps_up_only_without_room_on_the_stance_tread():
    view = TerrainView(NmpcSettings(), foot_length=0.2)
    # stance ankle at 0.76 m, the riser 0.24 m ahead of it (0.04 m past the toe): no room
    close = StairReading(0.76, 0.0, 0.0, 1.0, 0.13, 1.0, 0.3)
    assert not view.has_room_for_a_step(close)
    assert view.steps_up_next(close)
    # the same riser 0.52 m ahead: a step on this tread first
    far = StairReading(0.48, 0.0, 0.0, 1.0, 0.13, 1.0, 0.3)
    assert view.has_room_for_a_step(far) and not view.steps_up_next(far)
    # no room, but the tread ahead is lower: not a step up
    down = StairReading(0.76, 0.3, 0.3, 1.0, 0.13, 1.0, 0.3)
    assert not view.steps_up_next(down)


def test_a_lift_off_accelerates_the_lifted_foot_upwards_by_a_margin():
    """Single support with the swing foot resting on the ground behind (just lifted): the OCP's
    lift-start row and the torque projection ask LIFT_START_ACCELERATION_MPS2 of its upward
    acceleration, so that a foot that barely leaves does not come straight back down."""
    from biped_cosim.components.controller.ocp import SINGLE_SUPPORT, PhaseOcp
    from biped_cosim.components.controller.safety import TorqueProjection
    from biped_cosim.components.controller.settings import LIFT_START_ACCELERATION_MPS2
    from biped_cosim.core.biped_model import BipedModel

    assert LIFT_START_ACCELERATION_MPS2 > 0.0
    ocp = PhaseOcp(NmpcSettings(), SINGLE_SUPPORT)
    assert np.all(ocp.lbg[ocp.block_rows("lift_start")] == LIFT_START_ACCELERATION_MPS2)
    model = BipedModel()
    theta = np.array([-0.2, -0.2, 0.0, 0.2, 0.2])  # the swing foot 0.41 m behind, on the ground
    theta_dot = np.zeros(5)
    assert abs(model.points(theta)["ankle_swing"][1]) < 1e-9
    lift_acc = lambda u: float((model.swing_ankle_jacobian(theta)  # noqa: E731
                                @ model.ssp_acceleration(theta, theta_dot, u))[1])
    base = lift_acc(np.zeros(5))
    gradient = np.array([lift_acc(np.eye(5)[i]) - base for i in range(5)])  # affine in u
    weak = (0.2 - base) * gradient / gradient.dot(gradient)  # 0.2 m/s^2 upwards
    assert lift_acc(weak) == pytest.approx(0.2, abs=1e-9)
    projected, changed = TorqueProjection(NmpcSettings(), model).project(weak, theta, theta_dot,
                                                                         SINGLE_SUPPORT, True)
    assert changed
    assert lift_acc(projected) >= LIFT_START_ACCELERATION_MPS2 - 1e-6
