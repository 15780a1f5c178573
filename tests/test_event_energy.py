"""No hybrid event adds energy (issue 29): over whole walks, every touchdown, release, re-landing,
lift-off and contact restore of the hand-derived plant leaves the robot's mechanical energy
(kinetic + potential, world frame) no higher than before it.

The events are the backend's own state transitions (HybridState in, HybridState out), observed
by wrapping them; the energy is the hand-derived model's, with the stance ankle's height."""

from pathlib import Path

import numpy as np
import pytest

from biped_cosim.components.reference_gait import walk
from biped_cosim.core.hybrid_plant import HandDerivedBackend
from biped_cosim.cosim import run_system
from plant_situations import MODEL, make_plant

ROOT = Path(__file__).resolve().parents[1]
#: J: round-off of the energies compared (the energies are about 500 J)
ROUND_OFF_J = 1e-9
TRANSITIONS = ("_touchdown", "_relanding", "_lift_off", "_lift_front", "_on_treads")
GRAVITY = 9.81


def energy(s) -> float:
    """Kinetic plus potential energy (J) of the hybrid state, the potential from z = 0."""
    theta, theta_dot = np.asarray(s.theta), np.asarray(s.theta_dot)
    return (MODEL.kinetic_energy(theta, theta_dot) + MODEL.potential_energy(theta)
            + MODEL.total_mass * GRAVITY * float(s.stance_ankle[1]))


@pytest.fixture
def energy_changes(monkeypatch):
    """[(transition, time (s), energy after - before (J)), ...] of every transition from now."""
    changes, depth = [], [0]
    for name in TRANSITIONS:
        original = getattr(HandDerivedBackend, name)

        def spy(self, s, *args, _original=original, _name=name, **kwargs):
            depth[0] += 1  # a transition inside another (a release's relabel) is part of it
            try:
                after = _original(self, s, *args, **kwargs)
            finally:
                depth[0] -= 1
            if not after.fallen and depth[0] == 0:
                changes.append((_name, float(s.time), energy(after) - energy(s)))
            return after
        monkeypatch.setattr(HandDerivedBackend, name, spy)
    return changes


#: the known gain (issue 29): a foot that left the ground at zero clearance is caught coming back
#: by a touchdown guard offset 0.05 mm into the tread (plant_checks.touchdown_witness); the
#: relabel then puts it on its tread, lifting the robot by 0.05 mm (+0.022 J here)
GUARD_OFFSET = pytest.mark.xfail(strict=True, reason="issue 29: the touchdown guard's 0.05 mm "
                                 "offset after a release lifts the robot at the re-landing")


@pytest.mark.parametrize("situation", [
    pytest.param(dict(impact_duration_s=0.0), marks=GUARD_OFFSET),  # released at every touchdown
    dict(impact_model="paper"),                                      # pinned touchdowns
    dict(push_torque=15.0, push_start=0.715, push_duration=0.1,
         impact_duration_s=0.0),                                     # a release, a re-landing
    dict(push_torque=15.0, push_start=0.715, push_duration=0.1),     # the default contact
], ids=["instant", "paper", "pushed_instant", "pushed_default"])
def test_no_event_of_a_walk_adds_energy(energy_changes, situation):
    plant = make_plant(**situation)
    walk(plant, duration=4.0)
    kinds = {name for name, _, _ in energy_changes}
    assert {"_touchdown", "_lift_off"} <= kinds, kinds
    gains = [(name, t, change) for name, t, change in energy_changes if change > ROUND_OFF_J]
    assert not gains, gains


def test_no_event_of_the_nmpc_walking_up_stairs_adds_energy(energy_changes, tmp_path):
    """The README demo's first 4 s (over the first two risers) on the plant's default contact."""
    result = run_system(ROOT / "configs" / "everyday_stairs.toml", tmp_path, stop_time=4.0,
                        overrides=['plant.impact_model="unilateral"'], progress=False)
    assert result.status == "completed", result.stop_reason
    kinds = {name for name, _, _ in energy_changes}
    assert {"_touchdown", "_lift_off"} <= kinds, kinds
    gains = [(name, t, change) for name, t, change in energy_changes if change > ROUND_OFF_J]
    assert not gains, gains
