"""The NMPC's OCP: its constraint functions at known states have the right signs; the solvers agree.

Physics-style checks: a CoP inside/outside the foot, a shank crossing a stair nose, a foot over a
tread's edge, the swing-velocity envelopes of (12)-(13), the touchdown maps against the model.
"""

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from biped_cosim.core.biped_model import BipedModel
from biped_cosim.components.controller.ocp import (DOUBLE_SUPPORT, LAYOUT, SINGLE_SUPPORT, PhaseOcp,
                                                   SwingGeometry)
from biped_cosim.components.controller.touchdown import touchdown_maps
from biped_cosim.components.controller.settings import REAR_MIN_FORCE_FRACTION, NmpcSettings
from biped_cosim.components.controller.solver import (BOUND_TOLERANCE, STATUS_NOT_CONVERGED,
                                                      STATUS_OK, Ipopt, RealTimeIteration,
                                                      SqpMethod, bound_violation)
from biped_cosim.components.controller.terrain_view import (
    DESCENDING_SWING_ROOM_M, DESCENDING_SWING_SPEED_MPS, HIP_FLOOR_M, StairReading, TerrainView)
from biped_cosim.components.controller.nmpc import (COM_VELOCITY_REFERENCE_MPS,
                                                    DESCENDING_SPEED_FACTOR, FOOTHOLD_OFFSET_M,
                                                    THETA1_FUNNEL_MARGIN_DEG)

SETTINGS = NmpcSettings()
MODEL = BipedModel()
MID_STANCE = np.array([0.25, -0.25, 0.0, -0.4, 0.5])  # rad: swing foot behind, 7 cm up
MID_STANCE_RATE = np.array([0.3, 0.3, 0.0, 0.0, 0.0])  # rad/s: the body moves forward ~0.3 m/s


def flat_parameters(theta=MID_STANCE, theta_dot=MID_STANCE_RATE, phase=SINGLE_SUPPORT):
    view = TerrainView(SETTINGS)
    reading = StairReading(0.0, 0.0, 0.0, 50.0, 0.0, 50.0, 1000.0)
    view.update(reading)
    points = MODEL.points(theta)
    front = points["ankle_swing"][1] if phase == DOUBLE_SUPPORT else None
    terrain = view.parameters(reading, 0.0, points["hip"][1], front, "here")
    terrain.update(v_ref=0.35, w_v=SETTINGS.com_velocity_weight, w_f=SETTINGS.foothold_weight,
                   xi_offset=FOOTHOLD_OFFSET_M, w_td=SETTINGS.foothold_weight,
                   lift_flag=0.0, td_enable=1.0)
    maps = touchdown_maps(MODEL, theta, theta_dot, theta, theta_dot)
    return LAYOUT.pack(theta, theta_dot, MODEL.p, terrain, maps)


@pytest.fixture(scope="module")
def ssp():
    return PhaseOcp(SETTINGS, SINGLE_SUPPORT)


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match="Nc"):
        NmpcSettings(Np=3, Nc=4)
    with pytest.raises(ValueError, match="solver"):
        NmpcSettings(solver="fmincon")
    with pytest.raises(ValueError, match="hip_height_min_m"):
        NmpcSettings(hip_height_min_m=1.0, hip_height_max_m=0.9)
    with pytest.raises(ValueError, match="beta_min"):
        NmpcSettings(beta_min=20.0)


@pytest.mark.parametrize("phase", [SINGLE_SUPPORT, DOUBLE_SUPPORT])
def test_ocp_builds_with_the_paper_horizon(phase):
    ocp = PhaseOcp(SETTINGS, phase)
    assert ocp.P.numel() == LAYOUT.size
    assert ocp.lbg.shape == ocp.ubg.shape == (ocp.ng,)
    assert ocp.split(np.arange(ocp.nw, dtype=float))["a"].shape == (5, SETTINGS.Np)


def _with_first_acceleration(ocp, P, acceleration):
    w = ocp.initial_guess(MID_STANCE, MID_STANCE_RATE, P)
    parts = ocp.split(w)
    parts["a"][:, 0] = acceleration
    return ocp.consistent(ocp.join(parts["a"], None, parts["s"], parts["sigma"], parts["t"],
                                   parts["c"], parts["e"]), P)


def test_cop_rows_are_positive_inside_the_foot_and_negative_outside(ssp):
    """The stage-0 CoP rows (u1 + m Fz <= 0, u1 + (w - m) Fz >= 0) against the CoP itself."""
    P = flat_parameters()
    heel = ssp.block_rows("cop_heel", 0)[0]
    toe = ssp.block_rows("cop_toe", 0)[0]
    outside = inside = False
    for ankle_torque in np.linspace(20.0, -140.0, 33):  # CoP from behind the heel past the toe
        acceleration = MODEL.ssp_acceleration(MID_STANCE, MID_STANCE_RATE,
                                              [ankle_torque, 0.0, 0.0, 0.0, 0.0])
        w = _with_first_acceleration(ssp, P, acceleration)
        values = dict(zip(ssp.evaluate.name_out(), ssp.evaluate(w, P)))
        cop = float(np.asarray(values["cop"]).ravel()[0])
        g = np.asarray(values["g"]).ravel()
        margin = SETTINGS.cop_margin_m
        feasible = g[heel] <= 1e-12 and g[toe] >= -1e-12
        assert feasible == (margin - 1e-9 <= cop <= MODEL.foot_length - margin + 1e-9), cop
        # the rows are in metres of CoP (divided by the foot's load): their distance to the limits
        assert g[heel] == pytest.approx(margin - cop, abs=1e-9)
        assert g[toe] == pytest.approx(MODEL.foot_length - margin - cop, abs=1e-9)
        inside |= feasible
        outside |= not feasible
    assert inside and outside  # both signs were seen


def test_cop_rows_are_per_load_under_a_small_load_too():
    """The rear foot's CoP row in double support, (u1 + (w - m) Fz) / max(Fz, the least rear load
    REAR_MIN_FORCE_FRACTION x weight), is in metres of CoP: a CoP past the toe of a lightly
    loaded foot is penalised as under a heavy load (divided by the weight, 1/100 as much at 1 %).
    Its friction rows stay per weight (per load they did not pay on the campaign)."""
    theta = np.array([0.2, 0.2, 0.0, -0.2, -0.2])  # both feet on flat ground, 0.41 m apart
    dsp = PhaseOcp(SETTINGS, DOUBLE_SUPPORT)
    P = flat_parameters(theta, np.zeros(5), DOUBLE_SUPPORT)
    toe = dsp.block_rows("cop_toe", 0)[0]
    friction = dsp.block_rows("friction", 0)
    weight = MODEL.total_mass * MODEL.parameters.gravity_mps2
    rear_force = lambda u: float(MODEL.stance_ground_force(
        theta, np.zeros(5), *MODEL.dsp_dynamics(theta, np.zeros(5), u))[1])
    base = rear_force(np.zeros(5))
    gradient = np.array([rear_force(np.eye(5)[i]) - base for i in range(5)])  # affine in u
    for fraction in (0.005, 0.3):  # below and above the least rear load
        u = (fraction * weight - base) * gradient / gradient.dot(gradient)
        fz = rear_force(u)
        assert fz == pytest.approx(fraction * weight, rel=1e-6)
        w = dsp.initial_guess(theta, np.zeros(5), P, u_hold=u)
        values = dict(zip(dsp.evaluate.name_out(), dsp.evaluate(w, P)))
        u1 = float(np.asarray(values["u"])[0, 0])
        assert u1 == pytest.approx(u[0], abs=1e-6)
        scale = max(fz, REAR_MIN_FORCE_FRACTION * weight)
        expected = (u1 + (MODEL.foot_length - SETTINGS.cop_margin_m) * fz) / scale
        g = np.asarray(values["g"]).ravel()
        assert g[toe] == pytest.approx(expected, abs=1e-6)
        # the friction rows: (mu Fz -+ Fx) / weight
        fx = float(MODEL.stance_ground_force(
            theta, np.zeros(5), *MODEL.dsp_dynamics(theta, np.zeros(5), u))[0])
        mu = SETTINGS.friction_coefficient
        assert g[friction] == pytest.approx([(mu * fz - fx) / weight, (mu * fz + fx) / weight],
                                            abs=1e-6)


def test_capture_point_row_holds_with_the_cop_behind_the_capture_point(ssp):
    """capture_point_cop: the stage-0 row (x_cp Fz + u1) / weight >= 0 against the CoP and the
    capture point x_COM + xdot_COM / omega computed from the model."""
    P = flat_parameters()
    row = ssp.block_rows("capture_point", 0)[0]
    com = MODEL.points(MID_STANCE)["com"]
    omega = np.sqrt(MODEL.parameters.gravity_mps2 / com[1])
    capture_point = com[0] + MODEL.com_velocity(MID_STANCE, MID_STANCE_RATE)[0] / omega
    seen = set()
    for ankle_torque in np.linspace(0.0, -140.0, 29):  # CoP from the heel past the toe
        acceleration = MODEL.ssp_acceleration(MID_STANCE, MID_STANCE_RATE,
                                              [ankle_torque, 0.0, 0.0, 0.0, 0.0])
        w = _with_first_acceleration(ssp, P, acceleration)
        values = dict(zip(ssp.evaluate.name_out(), ssp.evaluate(w, P)))
        cop = float(np.asarray(values["cop"]).ravel()[0])
        holds = float(np.asarray(values["g"]).ravel()[row]) >= 0.0
        assert holds == (cop <= capture_point + 1e-9), (cop, capture_point)
        seen.add(holds)
    assert seen == {True, False}
    paper = PhaseOcp(NmpcSettings(capture_point_cop=False), SINGLE_SUPPORT)
    with pytest.raises(KeyError):
        paper.block_rows("capture_point")


def test_shank_crossing_the_stair_nose_has_negative_clearance():
    geometry = SwingGeometry(SETTINGS, 0.2)
    corner = (0.30, 0.20)  # the nose of a 0.2 m riser 0.3 m ahead
    clear = lambda ankle, knee: float(geometry.shank_corner_clearance(
        ca.DM(ankle), ca.DM(knee), *corner))
    assert clear((0.10, 0.05), (0.20, 0.55)) > 0.0   # shank behind the nose
    assert clear((0.20, 0.05), (0.45, 0.50)) < 0.0   # shank through the nose
    assert clear((0.35, 0.25), (0.50, 0.75)) > 0.0   # ankle above the tread


def test_point_and_landing_clearance_signs():
    st = SETTINGS
    geometry = SwingGeometry(st, 0.2)
    value = lambda p: float(geometry.point_clearance(ca.DM(p), 0.0, -1.0, 0.30, 0.03))
    assert value((0.10, 0.05)) > 0.0                # above the tread by more than 3 cm
    assert value((0.10, 0.01)) < 0.0                # too low over the tread
    assert value((0.40, -0.10)) > 0.0               # beyond its nose (by the edge margin)
    rows = lambda heel: [float(r) for r in geometry.landing_clearance(
        ca.DM(heel), ca.DM(heel) + ca.DM([0.2, 0.0]), -0.2, 0.30, 0.65)]
    assert min(rows((0.35, -0.2))) > 0.0            # on the tread, clear of both ends
    assert min(rows((0.29, -0.2))) < 0.0            # heel at the tread's start (the edge)
    assert min(rows((0.50, -0.2))) < 0.0            # toe past the tread's end


def test_swing_envelopes_12_13_signs():
    geometry = SwingGeometry(SETTINGS, 0.2)
    terrain = {"y_start": 0.0, "dest_z": 0.0, "h_apex": 0.06, "dest_lo": 0.0}
    rows = lambda ankle, velocity, vx: np.array(geometry.velocity_envelopes(
        ca.DM(ankle), ca.DM(velocity), vx, terrain)).ravel()
    # at the apex, behind the stance ankle, moving forward within [4, 15] v and rising
    assert rows((-0.2, 0.06), (2.0, 0.9), 0.3).min() > 0.0
    # too slow horizontally for beta_min = 4
    assert rows((-0.2, 0.06), (0.5, 0.9), 0.3)[0] < 0.0
    # behind the stance ankle the foot must rise (13): falling violates it
    assert rows((-0.2, 0.03), (2.0, -0.5), 0.3)[2] < 0.0
    # ahead of the stance ankle and over the destination, rising violates the landing bound
    assert rows((0.2, 0.03), (1.0, 0.5), 0.3)[3] < 0.0
    # far above the apex: the height cap is violated
    assert rows((0.0, 0.2), (1.0, 0.0), 0.3)[4] < 0.0


def test_touchdown_maps_match_the_model():
    rng = np.random.default_rng(3)
    theta = np.deg2rad([20.0, -15.0, 1.0, -25.0, 5.0])
    theta_dot = rng.normal(0.0, 0.5, 5)
    u = rng.normal(0.0, 50.0, 5)
    maps = touchdown_maps(MODEL, theta, theta_dot, theta, theta_dot)
    v_plus, impulse = MODEL.impact_map(theta, theta_dot)
    acceleration, front = MODEL.dsp_dynamics(theta, v_plus, u)
    rear = MODEL.stance_ground_force(theta, v_plus, acceleration, front)
    assert np.allclose(maps[:20].reshape(4, 5) @ u + maps[20:24], np.r_[front, rear])
    assert np.allclose(maps[48:58].reshape(2, 5) @ theta_dot, impulse)
    assert np.isclose(maps[58:63] @ theta_dot, v_plus[2])


def test_converged_solvers_agree_and_rti_stays_close(ssp):
    """sqpmethod and ipopt reach the same first torque; one real-time iteration from the
    shifted converged solution of the previous step stays close to the converged one."""
    P = flat_parameters()
    guess = ssp.initial_guess(MID_STANCE, MID_STANCE_RATE, P)
    sqp = SqpMethod(ssp, 100).solve(P, guess)
    ipopt = Ipopt(ssp).solve(P, guess)
    u_sqp = np.asarray(ssp.evaluate(sqp.w, P)[0])[:, 0]
    u_ipopt = np.asarray(ssp.evaluate(ipopt.w, P)[0])[:, 0]
    assert sqp.usable and ipopt.usable
    assert np.max(np.abs(u_sqp - u_ipopt)) < 1.0
    # next step: the state the prediction expected, the previous solution shifted
    values = dict(zip(ssp.evaluate.name_out(), ssp.evaluate(sqp.w, P)))
    theta1 = np.asarray(values["q"])[:, 1]
    theta_dot1 = np.asarray(values["v"])[:, 1]
    P1 = flat_parameters(theta1, theta_dot1)
    shifted = ssp.shifted(sqp.w)
    converged = SqpMethod(ssp, 100).solve(P1, shifted)
    rti = RealTimeIteration(ssp, 1).solve(P1, shifted)
    u_conv = np.asarray(ssp.evaluate(converged.w, P1)[0])[:, 0]
    u_rti = np.asarray(ssp.evaluate(rti.w, P1)[0])[:, 0]
    assert rti.usable
    assert np.max(np.abs(u_rti - u_conv)) < 10.0  # N m


def test_descending_terrain_parameters():
    """Aiming at a tread 0.2 m lower: the hip band stays above the single-support floor (never at
    the plant's 0.6 m fall height); (12)'s lower bound follows the setting beta_min (Table 2: 4)."""
    settings = NmpcSettings()
    view = TerrainView(settings)
    reading = StairReading(0.0, 0.6, 0.6, 0.3, 0.4, 0.3, 0.35)
    view.update(reading)
    down = view.parameters(reading, 0.6, 1.0, None, "ahead")
    assert down["dest_z"] == pytest.approx(-0.2)
    assert down["hip_low"] >= HIP_FLOOR_M - 1e-12
    assert settings.beta_min == 4.0
    terrain = {"y_start": 0.0, "dest_z": 0.0, "h_apex": 0.06, "dest_lo": 0.0}
    row = lambda beta: float(SwingGeometry(NmpcSettings(beta_min=beta), 0.2).velocity_envelopes(
        ca.DM((-0.2, 0.06)), ca.DM((0.5, 0.9)), 0.3, terrain)[0])
    assert row(4.0) < 0.0 < row(1.0)


def test_descending_velocity_reference():
    """v_ref is scaled by DESCENDING_SPEED_FACTOR while a lower tread is ahead, not on the
    level."""
    from biped_cosim.components.controller.nmpc import Nmpc
    nmpc = Nmpc(NmpcSettings(jit=False))
    level = StairReading(0.0, 0.0, 0.0, 50.0, 0.0, 50.0, 1000.0)
    down = StairReading(0.0, 0.2, 0.2, 0.3, 0.1, 0.3, 0.4)
    v_ref = LAYOUT.slices["v_ref"]
    for reading, factor in ((level, 1.0), (down, DESCENDING_SPEED_FACTOR)):
        nmpc.reset()
        P = nmpc.parameters(MID_STANCE, MID_STANCE_RATE, SINGLE_SUPPORT, reading)
        assert P[v_ref][0] == pytest.approx(factor * COM_VELOCITY_REFERENCE_MPS)
    # the swing foot leaving a higher tread (the step off the last tread) is a descending step too
    nmpc.reset()
    P = nmpc.parameters(MID_STANCE, MID_STANCE_RATE, SINGLE_SUPPORT, level, swing_start_z=0.1)
    assert P[v_ref][0] == pytest.approx(DESCENDING_SPEED_FACTOR
                                        * COM_VELOCITY_REFERENCE_MPS)
    assert DESCENDING_SPEED_FACTOR < 1.0


def test_descending_swing_rule():
    """Descending (docs/nmpc.md 4b): the halves of (12)-(13) switch at the nose, not at the stance
    ankle; (12) scales with max(v_COM, swing_v_floor) (the paper's (12) pins the foot at v_COM = 0);
    its lower bound fades out before the far end of the lower tread's window. The terrain view
    sets these only while the destination is lower, and not with stair_swing_rules off."""
    settings = NmpcSettings()
    view = TerrainView(settings)
    reading = StairReading(0.0, 0.6, 0.6, 0.3, 0.4, 0.3, 0.35)
    view.update(reading)
    down = view.parameters(reading, 0.6, 1.0, None, "ahead")
    level = view.parameters(reading, 0.6, 1.0, None, "here")
    assert down["x_switch"] == pytest.approx(0.3 + settings.edge_margin_m)
    assert down["swing_v_floor"] == DESCENDING_SWING_SPEED_MPS > 0.0
    assert down["swing_room"] == DESCENDING_SWING_ROOM_M > 0.0
    assert level["x_switch"] == level["swing_v_floor"] == level["swing_room"] == 0.0
    off = TerrainView(NmpcSettings(stair_swing_rules=False))
    off.update(reading)
    paper = off.parameters(reading, 0.6, 1.0, None, "ahead")
    assert paper["dest_z"] == pytest.approx(-0.2)
    assert paper["x_switch"] == paper["swing_v_floor"] == paper["swing_room"] == 0.0
    geometry = SwingGeometry(settings, 0.2)
    terrain = {"y_start": 0.0, "dest_z": -0.2, "h_apex": 0.06, "dest_lo": 0.3, "dest_hi": 0.65}
    rows = lambda ankle, velocity, vx, extra: np.array(geometry.velocity_envelopes(
        ca.DM(ankle), ca.DM(velocity), vx, {**terrain, **extra})).ravel()
    # over the stance tread, ahead of the stance ankle, rising: the paper's switch (at x_b) forbids
    # it (landing half), the switch at the nose allows it (the foot may still clear the nose)
    assert rows((0.15, 0.03), (1.0, 0.3), 0.2, {"x_switch": 0.0})[3] < 0.0
    assert rows((0.15, 0.03), (1.0, 0.3), 0.2, {"x_switch": 0.32})[3] > 0.0
    # COM at rest: the paper's (12) admits only a foot at rest; with the floor it must move on
    paper = rows((0.15, 0.03), (0.0, 0.0), 0.0, {"x_switch": 0.32})
    assert abs(paper[0]) < 1e-9 and abs(paper[1]) < 1e-9
    floor = {"x_switch": 0.32, "swing_v_floor": 0.1}
    assert rows((0.15, 0.03), (0.0, 0.0), 0.0, floor)[0] < 0.0
    assert rows((0.15, 0.03), (0.6, 0.0), 0.0, floor)[:2].min() > 0.0
    # near the far end of the window (heel 0.66 = 0.9 - 0.2 - 2 margins) the forward push fades
    room = {**floor, "swing_room": 0.1, "dest_hi": 0.9}
    far = {**floor, "dest_hi": 0.9}
    for heel, kept in ((0.40, 0.99), (0.65, 0.3)):
        pushed = rows((heel, -0.1), (0.0, -0.5), 0.3, far)[0]
        faded = rows((heel, -0.1), (0.0, -0.5), 0.3, room)[0]
        assert pushed < 0.0
        assert (faded > kept * pushed) if kept < 0.9 else (faded < kept * pushed)
    # ... and before the foothold target (to_target: how far it is ahead of the heel), so that a
    # foot high above a much lower tread is not pushed on past it while it comes down
    wide = {**floor, "swing_room": 0.1, "dest_hi": 50.0}
    pushed = rows((0.40, -0.1), (0.0, -0.5), 0.3, wide)[0]
    assert pushed < 0.0
    target_row = lambda to_target: float(np.array(geometry.velocity_envelopes(
        ca.DM((0.40, -0.1)), ca.DM((0.0, -0.5)), 0.3, {**terrain, **wide}, to_target))[0, 0])
    assert target_row(0.3) == pytest.approx(pushed, rel=1e-3)  # the target far ahead: pushed
    assert abs(target_row(-0.02)) < 0.05 * abs(pushed)  # past the target: no push


def test_descending_push_carries_the_heel_past_the_nose_gate():
    """Onto a tread barely longer than the foot (0.25 m: the heel may land in [0.32, 0.33]), (12)'s
    descending push fades between the nose gate x_switch (past it the heel may come down) and its
    stop, not over the whole 0.1 m room before it: 1 cm short of the gate the foot is still pushed
    at more than half the unfaded rate, and it is not pushed past the tread's middle."""
    geometry = SwingGeometry(NmpcSettings(), 0.2)
    terrain = {"y_start": 0.0, "dest_z": -0.25, "h_apex": 0.06, "dest_lo": 0.30,
               "dest_hi": 0.55, "x_switch": 0.32, "swing_v_floor": 0.15}
    push = lambda heel, extra, to_target=None: float(np.array(geometry.velocity_envelopes(
        ca.DM((heel, 0.03)), ca.DM((0.0, 0.0)), 0.3, {**terrain, **extra}, to_target))[0, 0])
    unfaded = push(0.31, {"dest_hi": 50.0})
    assert unfaded < 0.0
    for to_target in (None, 0.015):  # the target: the middle of the heel's landing range, 0.325
        assert push(0.31, {"swing_room": 0.1}, to_target) < 0.5 * unfaded
    assert abs(push(0.34, {"swing_room": 0.1}, -0.015)) < 0.05 * abs(unfaded)


def test_theta1_funnel():
    """Stepping up (the swing foot left a lower tread), or with the stance shank past Table 2's
    30 deg, theta1's upper limit is a funnel: the measured theta1 + THETA1_FUNNEL_MARGIN_DEG, never
    below 30 deg nor above stepping_theta1_max_deg; on the level, the shank inside, 30 deg."""
    from biped_cosim.components.controller.nmpc import Nmpc
    nmpc = Nmpc(NmpcSettings(jit=False))
    up = StairReading(0.0, 0.2, 0.2, 0.35, 0.4, 0.35, 0.3)
    high = LAYOUT.slices["theta_high"]
    leaning = np.array(MID_STANCE, dtype=float)
    leaning[0] = np.deg2rad(42.0)
    P = nmpc.parameters(leaning, MID_STANCE_RATE, SINGLE_SUPPORT, up, swing_start_z=0.0)
    assert np.rad2deg(P[high][0]) == pytest.approx(42.0 + THETA1_FUNNEL_MARGIN_DEG)
    nmpc.reset()
    P = nmpc.parameters(MID_STANCE, MID_STANCE_RATE, SINGLE_SUPPORT, up, swing_start_z=0.0)
    assert np.rad2deg(P[high][0]) == pytest.approx(max(30.0, np.rad2deg(MID_STANCE[0])
                                                       + THETA1_FUNNEL_MARGIN_DEG))
    nmpc.reset()
    level = StairReading(0.0, 0.0, 0.0, 50.0, 0.0, 50.0, 1000.0)
    P = nmpc.parameters(MID_STANCE, MID_STANCE_RATE, SINGLE_SUPPORT, level, swing_start_z=0.0)
    assert np.rad2deg(P[high][0]) == pytest.approx(30.0)
    for phase in (SINGLE_SUPPORT, DOUBLE_SUPPORT):  # past the limit on the level: the funnel
        nmpc.reset()
        P = nmpc.parameters(leaning, MID_STANCE_RATE, phase, level, swing_start_z=0.0)
        assert np.rad2deg(P[high][0]) == pytest.approx(42.0 + THETA1_FUNNEL_MARGIN_DEG)


def test_narrow_tread_landing_window():
    """A tread ahead shorter than the foot plus both edge margins gets a one-point window at its
    centre; one shorter than the foot plus one margin gets none."""
    reading = StairReading(0.0, 0.0, 0.0, 0.3, 0.2, 0.3, 0.25)
    window = TerrainView(NmpcSettings()).landing_windows(reading)["ahead"]
    assert window[0] == pytest.approx(window[1]) == pytest.approx(0.3 + 0.025)
    too_short = StairReading(0.0, 0.0, 0.0, 0.3, 0.2, 0.3, 0.21)
    low, high = TerrainView(NmpcSettings()).landing_windows(too_short)["ahead"]
    assert high < low


def swing_terrain_off_a_landing(destination: str) -> dict:
    """The swing terrain parameters (corner1_z, y_start, h_apex, dest_z) of a swing that left a
    flight's top tread (0.2 m above the landing) for `destination` ("ahead": the lower tread
    beyond the landing; "here": the landing itself), with and without stair_swing_rules."""
    from biped_cosim.components.controller.nmpc import Nmpc
    below = StairReading(-1.0, 0.0, 0.0, -0.5, 0.2, -0.5, 1.0)  # a flight up to a landing
    landing = StairReading(0.0, 0.2, 0.2, 0.5, 0.0, 0.5, 0.4)  # on the landing, a lower tread ahead
    values = {}
    for flags in (True, False):
        nmpc = Nmpc(NmpcSettings(jit=False, stair_swing_rules=flags))
        nmpc.terrain.update(below)
        nmpc.memory.update(destination=destination, destination_stance=0.0)
        P = nmpc.parameters(MID_STANCE, MID_STANCE_RATE, SINGLE_SUPPORT, landing,
                            swing_start_z=0.4)
        values[flags] = {n: float(P[LAYOUT.slices[n]][0])
                         for n in ("corner1_z", "y_start", "h_apex", "dest_z")}
    return values


def test_descending_rear_corner_release_and_y0():
    """Descending (docs/nmpc.md 4b): once the swing leg is past the stance tread's rear up-step
    corner, (14) for it is dropped (it kept the swing ankle above the stance tread), only while
    the destination is lower; after leaving a higher tread, y0 and H_m of (12)-(13) come from the
    stance tread once the heel is past its rear edge. stair_swing_rules = false keeps (14) and the
    higher tread's y0."""
    from biped_cosim.components.controller.terrain_view import NO_CORNER_Z
    values = swing_terrain_off_a_landing("ahead")
    assert values[True]["dest_z"] == pytest.approx(-0.2)
    assert values[False]["corner1_z"] == pytest.approx(0.0)
    assert values[True]["corner1_z"] == NO_CORNER_Z
    assert values[False]["y_start"] == pytest.approx(0.2)
    assert values[True]["y_start"] == 0.0
    assert values[True]["h_apex"] == pytest.approx(NmpcSettings().swing_apex_m)


def test_y0_from_the_stance_tread_for_a_step_onto_it_from_a_higher_tread():
    """A step that leaves a higher tread and lands on the stance tread (a short tread, the foot
    next to the stance foot): y0 and H_m come from the stance tread once the heel is past its rear
    edge (with the higher tread's y0 the heel, below it, was held still by (12)); its rear corner
    stays in (14), the destination not being lower."""
    values = swing_terrain_off_a_landing("here")
    assert values[True]["dest_z"] == 0.0
    assert values[False]["y_start"] == pytest.approx(0.2)
    assert values[True]["y_start"] == 0.0
    assert values[True]["h_apex"] == pytest.approx(NmpcSettings().swing_apex_m)
    assert values[True]["corner1_z"] == pytest.approx(0.0)


@pytest.mark.parametrize("phase", [SINGLE_SUPPORT, DOUBLE_SUPPORT])
def test_the_torso_bound_has_its_own_slack(phase):
    """(10)'s torso rows are softened by their own L1 slack tau_k, the other joints' by the node's
    sigma_k: a joint that starts outside its limit (sigma_k > 0) leaves the torso's bound intact."""
    ocp = PhaseOcp(SETTINGS, phase)
    sigma, tau = ocp.index["sigma"], ocp.index["tau"]
    for name in ("joint_low", "joint_high"):
        for k in range(1, SETTINGS.Np + 1):
            rows = ocp.block_rows(name, k)
            sparsity = ca.jacobian(ocp.g[rows.tolist()], ocp.w).sparsity()
            torso_only = [sparsity.has_nz(i, tau[0] + k - 1) for i in range(5)]
            assert torso_only == [False, False, True, False, False]
            others = [sparsity.has_nz(i, sigma[0] + k - 1) for i in range(5)]
            assert others == [True, True, False, True, True]


def test_a_solution_outside_the_variable_bounds_is_solved_again():
    """A recorded lift-off problem (everyday stairs from 0.6 m, t = 0.45 s, cold start) on which
    qpOASES with the "mpc" options runs off along the slacks (-1e4 per SQP iteration, the cost to
    -1e11): the sqp solver detects the iterate outside the variable bounds and solves the problem
    again with qpOASES' library defaults. Its answer is inside the bounds, with a cost >= 0 (every
    term of the objective is), and it converges."""
    data = np.load(Path(__file__).parent / "data" / "lift_off_qp_runaway.npz")
    ocp = PhaseOcp(SETTINGS, int(data["phase"]))
    result = SqpMethod(ocp, SETTINGS.sqp_max_iter).solve(data["P"], data["guess"])
    assert bound_violation(ocp, result.w) <= BOUND_TOLERANCE
    assert result.status in (STATUS_OK, STATUS_NOT_CONVERGED)
    cost = float(ocp.evaluate(result.w, data["P"])[7])
    assert 0.0 <= cost < 1e4


def test_bound_violation_measures_the_distance_outside():
    ocp = PhaseOcp(SETTINGS, SINGLE_SUPPORT)
    w = np.zeros(ocp.nw)
    assert bound_violation(ocp, w) == 0.0
    lo = ocp.index["sigma"][0]
    w[lo] = -0.25
    assert bound_violation(ocp, w) == pytest.approx(0.25)
    w[0] = np.nan
    assert bound_violation(ocp, w) == np.inf


def test_a_reset_solver_repeats_a_fresh_solve_and_builds_are_not_solve_time(ssp):
    """`reset_memory` forgets qpOASES' hot start: the same problem from the same guess gives the
    fresh solver's result again (get_state/set_state rely on it); building a solver is counted in
    `build_ms`, not in a solve's time (controller.deadline_ms)."""
    import time
    P = flat_parameters()
    guess = ssp.initial_guess(MID_STANCE, MID_STANCE_RATE, P)
    solver = SqpMethod(ssp, 15)
    fresh = solver.solve(P, guess)
    solver.solve(P, ssp.shifted(fresh.w))  # a different problem: the hot start moves on
    built = solver.build_ms
    solver.reset_memory()
    assert solver.build_ms > built
    again = solver.solve(P, guess)
    np.testing.assert_array_equal(again.w, fresh.w)
    start, at_start = time.perf_counter(), solver.build_ms
    solver._built(time.sleep, 0.05)
    assert solver._elapsed_ms(start, at_start) < 20.0


def test_sqp_can_use_another_qp_solver_and_names_an_unknown_one():
    """benchmarks/nmpc_solve.py --qp-solvers: sqpmethod with daqp instead of qpOASES solves the
    recorded lift-off problem to the same cost (within 1 %); an unknown QP solver is refused."""
    data = np.load(Path(__file__).parent / "data" / "lift_off_qp_runaway.npz")
    ocp = PhaseOcp(SETTINGS, int(data["phase"]))
    with pytest.raises(ValueError, match="qpsol must be qpoases or one of daqp"):
        SqpMethod(ocp, qpsol="quadprog")
    costs = {}
    for qpsol in ("qpoases", "daqp"):
        result = SqpMethod(ocp, SETTINGS.sqp_max_iter, qpsol=qpsol).solve(data["P"],
                                                                           data["guess"])
        assert result.usable, qpsol
        costs[qpsol] = float(ocp.evaluate(result.w, data["P"])[7])
    assert costs["daqp"] == pytest.approx(costs["qpoases"], rel=0.01)
