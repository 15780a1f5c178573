"""Unilateral contacts (issue 10): the ground pushes, never pulls; and landings with the toe over
a tread's end (min_sole_on_tread)."""

import math

import numpy as np
import pytest

from biped_cosim.components.reference_gait import walk
from biped_cosim.core.plant_checks import (CheckSettings, ContactSample, assumption_margins,
                                           classify_landing, resolve_impact, sole_support,
                                           stance_cop_x, zmp_margin)
from biped_cosim.core.terrain import Terrain
from biped_cosim.validation.checks import sample_states
from plant_situations import MODEL, dsp_torques, make_plant, recording, set_torques

PUSHED_WALK = dict(push_torque=15.0, push_start=0.715, push_duration=0.1)
#: the instant impact (the rigid limit): its touchdown at 1.0707 s releases the rear foot (with
#: the default impact duration the rear foot's load keeps it down: test_impact_duration.py)
INSTANT = dict(impact_duration_s=0.0)


# -- the impact maps ----------------------------------------------------------------------------
def test_the_released_impact_stops_the_front_foot_frees_the_rear_one_and_loses_energy():
    for _, theta, theta_dot, _ in sample_states(20)[:20]:
        plus, impulse, rear_velocity = MODEL.released_impact_map(theta, theta_dot)
        np.testing.assert_allclose(MODEL.swing_ankle_jacobian(theta) @ plus + rear_velocity, 0.0,
                                   atol=1e-12)      # the front ankle is at rest after it
        # momentum: the front impulse is the whole robot's momentum change
        after = MODEL.total_mass * (MODEL.com_velocity(theta, plus) + rear_velocity)
        before = MODEL.total_mass * MODEL.com_velocity(theta, theta_dot)
        np.testing.assert_allclose(after - before, impulse, atol=1e-9)
        extended_after = (MODEL.kinetic_energy(theta, plus) + 0.5 * MODEL.total_mass
                          * rear_velocity @ rear_velocity
                          + MODEL.total_mass * rear_velocity @ MODEL.com_velocity(theta, plus))
        assert extended_after <= MODEL.kinetic_energy(theta, theta_dot) + 1e-9


def test_the_hand_maps_equal_the_free_ankle_drake_plants():
    from biped_cosim.drake_ref.floating import DrakeFloatingBiped
    drake = DrakeFloatingBiped()
    for _, theta, theta_dot, _ in sample_states(10):
        plus, front, velocity = MODEL.released_impact_map(theta, theta_dot)
        d_plus, d_front, _, d_velocity = drake.impact(theta, theta_dot, rear_pinned=False)
        np.testing.assert_allclose(plus, d_plus, atol=1e-9)
        np.testing.assert_allclose(front, d_front, atol=1e-9)
        np.testing.assert_allclose(velocity, d_velocity, atol=1e-9)
        pinned, impulse = MODEL.impact_map(theta, theta_dot)
        rear = MODEL.rear_impact_impulse(theta, theta_dot, pinned, impulse)
        np.testing.assert_allclose(rear, drake.impact(theta, theta_dot, rear_pinned=True)[2],
                                   atol=1e-9)


def test_resolve_impact_pins_a_pushed_rear_foot_and_releases_a_pulled_one():
    unilateral, paper = CheckSettings(), CheckSettings(impact_model="paper")
    release = lambda: ((9.0,) * 5, (0.1, 2.0), (0.0, 0.05))   # noqa: E731
    pushed = ((1.0,) * 5, (0.1, 2.0), (0.1, 1.0))
    pulled = ((1.0,) * 5, (0.1, 2.0), (0.1, -1.0))
    assert not resolve_impact(pushed, release, unilateral).released
    outcome = resolve_impact(pulled, release, unilateral)
    assert outcome.released and outcome.theta_dot_plus == (9.0,) * 5 and outcome.violation is None
    assert not resolve_impact(pulled, release, paper).released          # map (4), as written
    sinking = lambda: ((9.0,) * 5, (0.1, 2.0), (0.0, -0.05))  # noqa: E731
    assert "neither pinned nor released" in resolve_impact(pulled, sinking, unilateral).violation
    slipping = ((1.0,) * 5, (0.1, 2.0), (2.0, 1.0))  # pushed, outside the friction cone
    assert resolve_impact(slipping, release, unilateral).released  # it may leave: it does
    assert "rear foot would slip" in resolve_impact(slipping, sinking, unilateral).violation


# -- the transitions in the plant ---------------------------------------------------------------
@pytest.mark.parametrize("backend", ["hand", "drake"])
def test_a_touchdown_that_would_pull_the_rear_foot_releases_it_and_it_relands(backend):
    plant = make_plant(backend=backend, **INSTANT, **PUSHED_WALK)
    events = recording(plant)
    walk(plant, duration=1.08)
    kinds = [e.kind for e in events]
    assert kinds[:4] == ["lift_off_request", "touchdown", "release_rear", "relanding_rear"], kinds
    touchdown, release = events[1], events[2]
    assert release.time == touchdown.time
    hybrid = plant.backend.system if backend == "drake" else plant.backend
    outcome = hybrid.last_impact_outcome
    assert outcome is not None and outcome.violation is None
    # in the paper's model the same touchdown starts a double support, the rear pulled down
    paper = make_plant(backend=backend, impact_model="paper", **PUSHED_WALK)
    paper_events = recording(paper)
    walk(paper, duration=1.08)
    assert [e.kind for e in paper_events][:2] == ["lift_off_request", "touchdown"]
    assert paper.get_outputs()["phase"] == 1


@pytest.mark.parametrize("backend", ["hand", "drake"])
def test_a_release_holds_the_controllers_torque_for_after_it(backend):
    """u_touchdown (valid) replaces the relabelled held torque at a release, on both backends."""
    from biped_cosim.core.plant_backend import relabel_torques
    plant = make_plant(backend=backend, **INSTANT, **PUSHED_WALK)
    release_u = (0.0, 11.0, -12.0, 13.0, -14.0)
    plant.set_inputs({**{f"u_touchdown[{i + 1}]": v for i, v in enumerate(release_u)},
                      "u_touchdown_valid": True})
    events = recording(plant)
    walk(plant, duration=1.08)      # the touchdown at 1.0707 s releases the rear foot
    kinds = [e.kind for e in events]
    after = kinds[kinds.index("release_rear") + 1:]
    expected = relabel_torques(release_u) if "relanding_rear" in after else release_u
    np.testing.assert_allclose(plant.backend.state.torques, expected, atol=1e-12)


@pytest.mark.parametrize("backend", ["hand", "drake"])
def test_a_pinned_touchdown_holds_the_controllers_torque_for_the_double_support(backend):
    """Under the paper's map (4) u_touchdown (valid) is held from the touchdown in double support.
    Without it the single-support torque goes on into the double support, and here it lifts the
    front foot 4 ms after the touchdown; both backends."""
    for valid in (True, False):
        plant = make_plant(backend=backend, impact_model="paper", **PUSHED_WALK)
        record = walk(plant, duration=1.05)  # the touchdown comes at 1.0707 s
        state = plant.backend.state
        v_plus, _ = MODEL.impact_map(np.array(state.theta), np.array(state.theta_dot))
        # a double-support torque near the touchdown state: the rear foot carries half the weight
        touchdown_u = dsp_torques(np.array(state.theta), v_plus,
                                  rear_force=(0.0, 0.5 * MODEL.total_mass * 9.81))
        set_torques(plant, record["u"][-1])
        plant.set_inputs({**{f"u_touchdown[{i + 1}]": v for i, v in enumerate(touchdown_u)},
                          "u_touchdown_valid": valid})
        events = recording(plant)
        plant.do_step(1.05, 0.03)
        if valid:
            assert [e.kind for e in events] == ["touchdown"]
            assert plant.get_outputs()["phase"] == 1
            np.testing.assert_allclose(plant.backend.state.torques, touchdown_u, atol=1e-12)
        else:
            assert [e.kind for e in events] == ["touchdown", "fall"]
            assert "front foot would lift" in plant.summary()["fall_reason"]


def test_the_released_rear_foot_leaves_upward_and_single_support_follows_on_the_new_foot():
    plant = make_plant(**INSTANT, **PUSHED_WALK)
    events = recording(plant)
    walk(plant, duration=1.08)      # the touchdown at 1.0707 s
    release = next(e for e in events if e.kind == "release_rear")
    assert "released at" in release.detail
    vz = float(release.detail.split("released at (")[1].split(",")[1].split(")")[0])
    assert vz > 0.0


def test_a_front_foot_unloading_in_double_support_leaves_the_ground():
    plant = make_plant()
    before = plant.get_outputs()
    state = plant.hybrid_state
    # the rear foot takes more than the weight: the front foot would have to pull
    u = dsp_torques(np.array(state.theta), np.array(state.theta_dot), rear_force=(0.0, 700.0),
                    ankle_torque=-40.0)
    events = recording(plant)
    set_torques(plant, u)
    plant.do_step(0.0, 0.002)
    out = plant.get_outputs()
    assert [e.kind for e in events][:1] == ["lift_off_front"]
    assert out["phase"] == 0 and out["stance_leg"] == before["stance_leg"]
    assert out["stance_tip_x"] == before["stance_tip_x"]      # single support on the rear foot
    assert out["swing_tip_vz"] >= -1e-9


def test_paper_model_keeps_the_front_lift_a_fall():
    plant = make_plant(impact_model="paper")
    state = plant.hybrid_state
    u = dsp_torques(np.array(state.theta), np.array(state.theta_dot), rear_force=(0.0, 700.0),
                    ankle_torque=-40.0)
    set_torques(plant, u)
    plant.do_step(0.0, 0.03)
    assert "front foot would lift" in plant.get_outputs()["fall_reason"]


def test_impact_model_is_checked():
    with pytest.raises(Exception, match="impact_model"):
        make_plant(impact_model="bouncy")


# -- the sole on the tread ----------------------------------------------------------------------
def test_a_landing_may_overhang_the_treads_end_by_the_allowed_fraction_only():
    terrain = Terrain.from_string("0.1:0.35,-0.1:0.35", start_x=1.0)   # tread z=0.1 on [1.0, 1.35)
    heel = (1.19, 0.1)                                                # 0.16 of the 0.2 m sole on it
    assert "toe past the tread's end" in classify_landing(terrain, heel, 0.2, 1e-6)
    assert classify_landing(terrain, heel, 0.2, 1e-6, min_sole_on_tread=0.75) is None
    assert "too little of the sole" in classify_landing(terrain, heel, 0.2, 1e-6, 0.85)
    short = (0.98, 0.1)                                               # heel short of the tread
    assert "heel short" in classify_landing(terrain, short, 0.2, 1e-6, min_sole_on_tread=0.5)
    assert sole_support(terrain, 1.19, 0.2) == pytest.approx((0.0, 0.16))
    assert sole_support(terrain, 1.05, 0.2) == (0.0, 0.2)


def test_the_support_polygon_is_the_sole_on_the_tread():
    terrain = Terrain.flat()
    points = {name: (0.0, 1.0) for name in ("knee_stance", "hip", "head", "knee_swing")}
    points.update(stance_ankle=(0.0, 0.0), swing_ankle=(0.3, 0.2))
    # centre of pressure 0.17 m ahead of the ankle: inside the whole sole, past a 0.16 m support
    sample = ContactSample(0.0, 0, points, (0.0, 500.0), (0.0, 0.0), -0.17 * 500.0, 0.0)
    settings = CheckSettings(force_tolerance=0.0)
    assert zmp_margin(sample, 0.2) == pytest.approx(0.03)
    assert assumption_margins(sample, terrain, settings)["stance_toe"] > 0.0
    partial = ContactSample(0.0, 0, points, (0.0, 500.0), (0.0, 0.0), -0.17 * 500.0, 0.0,
                            stance_support=(0.0, 0.16))
    assert zmp_margin(partial, 0.2) == pytest.approx(-0.01)
    assert assumption_margins(partial, terrain, settings)["stance_toe"] < 0.0


def test_the_cop_of_a_nearly_unloaded_foot_is_bounded_and_keeps_its_sign():
    """At a fall's event F_z is barely positive: -u1 / F_z is no centre of pressure."""
    points = {name: (0.0, 1.0) for name in ("knee_stance", "hip", "head", "knee_swing")}
    points.update(stance_ankle=(0.0, 0.0), swing_ankle=(0.3, 0.2))
    def sample(fz, u1):
        return ContactSample(0.0, 0, points, (0.0, fz), (0.0, 0.0), u1, 0.0)
    assert zmp_margin(sample(1e-12, 4.7), 0.2) == pytest.approx(-4.7)   # -u1 / 1 N
    assert zmp_margin(sample(1e-12, 4.7), 0.2, min_load_n=0.0) < -1e12
    assert zmp_margin(sample(1e-12, -1e-13), 0.2) == pytest.approx(1e-13)  # unloading, inside
    assert zmp_margin(sample(0.5, -0.15), 0.2) == pytest.approx(-0.1 * 0.5)  # 0.1 m past the toe
    assert zmp_margin(sample(2.0, -0.1), 0.2) == pytest.approx(0.05)
    assert zmp_margin(sample(0.0, 0.0), 0.2) == -1.0
    assert math.isnan(stance_cop_x(sample(1e-12, 4.7), min_load_n=1.0))  # no centre of pressure
    assert stance_cop_x(sample(1e-12, 4.7)) < -1e12                      # what -u1 / F_z gives
    assert stance_cop_x(sample(2.0, -0.1), min_load_n=1.0) == pytest.approx(0.05)


def test_min_sole_on_tread_reaches_the_plants_checks():
    plant = make_plant(min_sole_on_tread=0.6)
    assert plant.checks.min_sole_on_tread == 0.6
    assert plant.checks.impact_model == "unilateral"


def test_drakes_contact_solver_releases_the_rear_foot_like_the_released_map():
    """SAP with the rear foot free in point contact (drake_ref/contact_impact.py) at a touchdown
    that map (4) would make pull: the rear foot leaves the ground, at the released map's speed."""
    from biped_cosim.drake_ref.contact_impact import unilateral_contact_impact_convergence
    study = unilateral_contact_impact_convergence(time_steps=(1e-3, 1e-4))
    assert study["released"] and study["rear_impulse_pinned"][1] < 0.0
    coarse, fine = study["cases"]
    assert fine["relative_error"] < 0.01 and fine["relative_error"] < coarse["relative_error"]
    assert fine["rear_velocity_contact"][1] > 0.0 and fine["rear_velocity_error_mps"] < 2e-3


# -- double support starts with both ankles on their treads (core/contact_restore.py) -----------
def test_restore_front_contact_moves_the_front_ankle_vertically_onto_its_tread():
    from biped_cosim.core.contact_restore import restore_front_contact
    for _, theta, _, _ in sample_states(10):
        before = MODEL.points(theta)["ankle_swing"]
        target = float(before[1]) + 5e-5          # half the penetration tolerance
        restored = restore_front_contact(
            theta, target, lambda th: MODEL.points(th)["ankle_swing"],
            lambda th: (MODEL.mass_matrix(th), MODEL.swing_ankle_jacobian(th)))
        after = MODEL.points(restored)["ankle_swing"]
        assert abs(after[1] - target) < 1e-12 and abs(after[0] - before[0]) < 1e-12
        assert np.max(np.abs(restored - theta)) < 1e-3   # a change of the error's size


def test_both_backends_put_a_front_ankle_above_its_tread_onto_it_alike():
    """The double support's front ankle 0.05 mm above its tread (a foot that came down behind,
    placed on its tread, lifts the robot by its guard's offset), moving: both backends move it
    onto its tread and stop it, with the same angles and velocities."""
    from biped_cosim.core.contact_restore import restore_front_contact
    from biped_cosim.drake_ref.hybrid_plant import _Working
    hand = make_plant()
    s = hand.backend.state
    assert s.phase == 1
    offset = lambda th: MODEL.points(th)["ankle_swing"]  # noqa: E731
    metric = lambda th: (MODEL.mass_matrix(th), MODEL.swing_ankle_jacobian(th))  # noqa: E731
    theta = restore_front_contact(s.theta, float(offset(np.array(s.theta))[1]) + 5e-5, offset,
                                  metric)
    theta_dot = np.array([0.3, -0.2, 0.1, 0.4, -0.5])
    after = hand.backend._on_treads(s.evolve(theta=tuple(theta), theta_dot=tuple(theta_dot)))
    assert abs(offset(np.array(after.theta))[1] + s.stance_ankle[1]) < 1e-12
    np.testing.assert_allclose(MODEL.swing_ankle_jacobian(np.array(after.theta))
                               @ np.array(after.theta_dot), 0.0, atol=1e-12)
    drake = make_plant(backend="drake").backend
    working = _Working(0.0, theta.copy(), theta_dot.copy(), np.array(s.stance_ankle),
                       drake.system.get_mode(drake.context))
    drake.system._on_treads(working)
    np.testing.assert_allclose(working.theta, after.theta, atol=1e-12)
    np.testing.assert_allclose(working.theta_dot, after.theta_dot, atol=1e-9)
