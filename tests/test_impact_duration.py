"""The impact's duration (plant.impact_duration_s, docs/plant.md): over a touchdown that lasts a
finite time the rear foot's load acts with the impact, and on Drake's compliant contact the rear
foot stays down where the instant (rigid) impact releases it."""

import numpy as np
import pytest

from biped_cosim.components.reference_gait import walk
from biped_cosim.core.plant_checks import (DRAKE_DEFAULT_STIFFNESS_NPM, FROM_STIFFNESS,
                                           CheckSettings, resolve_impact)
from biped_cosim.drake_ref.compliant_touchdown import compliant_touchdown
from biped_cosim.drake_ref.contact_impact import WALKER_RELEASE_THETA, WALKER_RELEASE_THETA_DOT
from biped_cosim.drake_ref.floating import DrakeFloatingBiped
from plant_situations import make_plant, recording

PUSHED_WALK = dict(push_torque=15.0, push_start=0.715, push_duration=0.1)
#: the touchdown at 1.0707 s of the pushed walk: pinned, it pulls the rear foot (-0.80 N s)
TOUCHDOWN_S = 1.08


# -- the rule -----------------------------------------------------------------------------------
def test_the_rear_load_over_the_impact_duration_decides_the_release():
    release = lambda: ((9.0,) * 5, (0.1, 2.0), (0.0, 0.05))   # noqa: E731
    pulled = ((1.0,) * 5, (0.1, 2.0), (0.1, -1.0))
    load = (-10.0, 300.0)  # N, the rear foot's ground force before the touchdown
    instant = resolve_impact(pulled, release, CheckSettings(impact_duration_s=0.0),
                             rear_load=load)
    assert instant.released
    lasting = resolve_impact(pulled, release, CheckSettings(impact_duration_s=0.005),
                             rear_load=load)
    assert not lasting.released and lasting.violation is None
    assert lasting.rear_impulse == pytest.approx((0.1 - 0.05, -1.0 + 1.5))
    short = resolve_impact(pulled, release, CheckSettings(impact_duration_s=0.003),
                           rear_load=load)
    assert short.released  # 0.003 s x 300 N = 0.9 N s < 1 N s
    # |0.1 - 1.0| > 0.8 x 0.5: the ground cannot hold the rear foot still; it leaves where
    # leaving is consistent (it moves up), else it slips (a fall)
    sliding = resolve_impact(pulled, release, CheckSettings(impact_duration_s=0.005),
                             rear_load=(-200.0, 300.0))
    assert sliding.released and sliding.violation is None
    sinking = lambda: ((9.0,) * 5, (0.1, 2.0), (0.0, -0.05))   # noqa: E731
    stuck = resolve_impact(pulled, sinking, CheckSettings(impact_duration_s=0.005),
                           rear_load=(-200.0, 300.0))
    assert not stuck.released and "rear foot would slip" in stuck.violation
    paper = resolve_impact(pulled, release, CheckSettings(impact_model="paper",
                                                          impact_duration_s=0.005),
                           rear_load=load)
    assert not paper.released and paper.rear_impulse == (0.1, -1.0)  # map (4) as written


def test_the_default_contact_is_drakes_default_sole_stiffness():
    assert CheckSettings().impact_duration_s == FROM_STIFFNESS
    assert CheckSettings().contact_stiffness_npm == DRAKE_DEFAULT_STIFFNESS_NPM == 4.86e5
    checks = make_plant().checks
    assert (checks.impact_duration_s, checks.contact_stiffness_npm) == (FROM_STIFFNESS, 4.86e5)


@pytest.mark.parametrize("value", [-1e-3, -0.5, 0.06, float("nan")])
def test_an_impact_duration_outside_its_range_is_refused_naming_it(value):
    with pytest.raises(ValueError, match="impact_duration_s"):
        CheckSettings(impact_duration_s=value)
    with pytest.raises(Exception, match="impact_duration_s"):
        make_plant(impact_duration_s=value)


# -- the plants ---------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["hand", "drake"])
def test_a_lasting_impact_keeps_the_loaded_rear_foot_down_on_both_backends(backend):
    """The pushed walk's touchdown releases the rear foot when instant (test_plant_contacts.py);
    lasting 5 ms, the rear foot's load (about 480 N) outweighs the pull and double support
    follows."""
    plant = make_plant(backend=backend, impact_duration_s=0.005, **PUSHED_WALK)
    events = recording(plant)
    walk(plant, duration=TOUCHDOWN_S)
    kinds = [e.kind for e in events]
    assert "touchdown" in kinds and "release_rear" not in kinds, kinds
    assert plant.get_outputs()["phase"] == 1
    hybrid = plant.backend.system if backend == "drake" else plant.backend
    outcome = hybrid.last_impact_outcome
    assert not outcome.released and outcome.violation is None
    assert outcome.rear_impulse[1] > 0.0


def test_both_backends_give_the_same_rear_impulse_over_the_impact():
    impulses = {}
    for backend in ("hand", "drake"):
        plant = make_plant(backend=backend, impact_duration_s=0.005, **PUSHED_WALK)
        walk(plant, duration=TOUCHDOWN_S)
        hybrid = plant.backend.system if backend == "drake" else plant.backend
        impulses[backend] = hybrid.last_impact_outcome.rear_impulse
    np.testing.assert_allclose(impulses["hand"], impulses["drake"], atol=1e-8)


# -- Drake's compliant contact -----------------------------------------------------------------
def _touchdown(stiffness_npm: float, time_step_s: float) -> dict:
    dissipation = 2.0 * np.sqrt(10.0 / stiffness_npm)  # about critical for a 10 kg mass
    return compliant_touchdown(WALKER_RELEASE_THETA, WALKER_RELEASE_THETA_DOT, stiffness_npm,
                               dissipation, time_step_s)


def test_on_a_compliant_contact_the_loaded_rear_foot_stays_down_and_near_rigid_it_leaves():
    rigid = DrakeFloatingBiped().impact(WALKER_RELEASE_THETA, WALKER_RELEASE_THETA_DOT,
                                        rear_pinned=True)
    pull, front = rigid[2][1], rigid[1][1]
    assert pull < -0.5  # the instant impact would pull the rear foot by 0.8 N s
    soft = _touchdown(1e6, 1e-4)
    assert not soft["rear_left"] and soft["min_rear_force_n"] > 100.0
    assert 0.003 < soft["impact_duration_s"] < 0.008
    assert soft["front_impulse_ns"] == pytest.approx(front, rel=0.03)
    stiff = _touchdown(1e8, 2e-5)
    assert stiff["rear_left"] and stiff["impact_duration_s"] < 0.001
    assert stiff["front_impulse_ns"] == pytest.approx(front, rel=0.02)
    # the plant's rule, at SAP's own impact duration, predicts both outcomes
    for case in (soft, stiff):
        stays = pull + case["impact_duration_s"] * case["rear_load_n"][1] >= 0.0
        assert stays == (not case["rear_left"])


def test_the_compliant_touchdown_converges_with_the_time_step():
    coarse, fine = _touchdown(1e6, 1e-4), _touchdown(1e6, 2e-5)
    assert fine["min_rear_force_n"] == pytest.approx(coarse["min_rear_force_n"], rel=0.03)
    assert fine["front_impulse_ns"] == pytest.approx(coarse["front_impulse_ns"], rel=0.01)


# -- the duration from the sole's stiffness (plant.contact_stiffness_npm) -------------------------
def test_a_stiffness_gives_the_quarter_period_under_the_landing_mass():
    settings = CheckSettings()  # impact_duration_s = FROM_STIFFNESS, Drake's default stiffness
    assert settings.impact_duration(10.0) == pytest.approx(0.5 * np.pi * np.sqrt(10.0 / 4.86e5))
    assert settings.impact_duration(40.0) == pytest.approx(2.0 * settings.impact_duration(10.0))
    assert CheckSettings(contact_stiffness_npm=1.0).impact_duration(10.0) == 0.05  # capped
    assert CheckSettings(impact_duration_s=0.004).impact_duration(10.0) == 0.004  # fixed
    assert CheckSettings(impact_duration_s=0.0).impact_duration(10.0) == 0.0  # instant
    assert CheckSettings(impact_model="paper").impact_duration(10.0) == 0.0
    for value in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="contact_stiffness_npm"):
            CheckSettings(contact_stiffness_npm=value)
    with pytest.raises(Exception, match="contact_stiffness_npm"):
        make_plant(contact_stiffness_npm=0.0)


def test_the_landing_mass_is_the_same_from_drakes_terms_and_the_hand_derived_ones():
    from biped_cosim.core.biped_model import BipedModel
    from biped_cosim.core.plant_checks import effective_mass_z
    from biped_cosim.drake_ref.hybrid_plant import DrakeHybridBiped
    hand, drake = BipedModel(), DrakeHybridBiped()
    theta = np.asarray(WALKER_RELEASE_THETA, float)
    drake._load(theta, np.zeros(5))
    m_hand = effective_mass_z(hand.mass_matrix(theta), hand.swing_ankle_jacobian(theta))
    m_drake = effective_mass_z(drake._mass_and_bias()[0], drake._swing_jacobian_and_bias()[0])
    assert 2.0 < m_hand < 40.0
    assert m_drake == pytest.approx(m_hand, rel=1e-10)


def test_the_quarter_period_tracks_saps_impact_duration():
    """The walker's touchdown on SAP at two stiffnesses: the quarter period of the landing mass
    is within 25 % of SAP's duration (to the front ankle's lowest point), and scales as
    1 / sqrt(k) as SAP's does."""
    from biped_cosim.core.biped_model import BipedModel
    from biped_cosim.core.plant_checks import effective_mass_z
    model = BipedModel()
    theta = np.asarray(WALKER_RELEASE_THETA, float)
    mass = effective_mass_z(model.mass_matrix(theta), model.swing_ankle_jacobian(theta))
    for stiffness in (4.86e5, 1e6):
        sap = _touchdown(stiffness, 1e-4)["impact_duration_s"]
        quarter = CheckSettings(contact_stiffness_npm=stiffness).impact_duration(mass)
        assert 0.8 < quarter / sap < 1.25, (stiffness, quarter, sap)
