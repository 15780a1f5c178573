"""The seam between the Plant component and a hybrid simulation of the biped (a "backend").

The Plant component (`biped_cosim.components.plant`) owns the port table, the parameters, the
terrain, the summary and the conversion of a backend's snapshot into output ports. A backend owns
the hybrid dynamics: single support, touchdown, impact, double support, lift-off and relabelling,
and the assumption checks of `biped_cosim.core.plant_checks` at every integrator output point. Two
backends:

- `"hand"`: `biped_cosim.core.hybrid_plant.HandDerivedBackend` (the hand-derived model, scipy
events);
- `"drake"`: the Drake LeafSystem plant (drake_ref/, to come), behind the same protocol.

This module holds only plain data and the protocol, so that a backend built on Drake alone imports
it without importing the hand-derived model.

Labelling of torques. `u` is in the stance/swing labelling in force at the macro step's start,
after a requested lift-off has been applied (so a controller that requests lift-off sends the
single-support torques of the new stance leg). Within a step the physical actuator torques are
held: a touchdown keeps the labels (the front ankle is passive); a lift-off caused by the rear
normal force reaching zero relabels the legs and the backend maps the held torques to the new
labels with `relabel_torques` (the new stance ankle was passive: 0 until the next macro step).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol, runtime_checkable

from biped_cosim.core.plant_checks import ContactSample

SINGLE_SUPPORT = 0
DOUBLE_SUPPORT = 1


def relabel_torques(u) -> tuple[float, ...]:
    """Held physical torques in the labels after a relabelling: [0, -u5, -u4, -u3, -u2].

    Each joint torque is defined on (child, parent) = (the link further from the stance ankle,
    the nearer one); relabelling swaps child and parent of every joint, hence the sign, and the old
    stance ankle's torque vanishes with its foot's load (a massless foot in the air holds none).
    """
    return (0.0, -float(u[4]), -float(u[3]), -float(u[2]), -float(u[1]))


@dataclass(frozen=True)
class IntegrationSettings:
    """Settings of a backend's integrator (s for times)."""

    rtol: float = 1e-10
    atol: float = 1e-10
    max_step: float = 0.005
    method: str = "DOP853"


@dataclass(frozen=True)
class HybridState:
    """Everything a backend needs to continue (plain, picklable data; SI units).

    `theta`, `theta_dot` are in the present labelling (docs/conventions.md); `stance_ankle` is the
    stance ankle's world (x, z); `torques` the joint torques in force (present labelling).
    """

    time: float
    theta: tuple[float, ...]
    theta_dot: tuple[float, ...]
    phase: int
    stance_leg: int
    stance_ankle: tuple[float, float]
    torques: tuple[float, ...] = (0.0,) * 5
    step_count: int = 0
    stairs_ascended: int = 0
    stairs_descended: int = 0
    fallen: bool = False
    fall_reason: str = ""
    #: x (m) where the swing foot left the ground while the other foot stayed (a front-foot
    #: lift-off in double support, or a front foot released at a re-landing), None otherwise; a
    #: touchdown less than a foot length from it is that foot coming back
    #: (`plant_checks.is_new_step`)
    front_lift_x: float | None = None
    #: time (s) of the last rear-foot lift-off, None after a touchdown: shortly after it the
    #: touchdown witness behind the stance ankle is offset (`plant_checks.touchdown_witness`)
    rear_lift_time: float | None = None

    def evolve(self, **changes) -> "HybridState":
        return replace(self, **changes)


@dataclass(frozen=True)
class HybridEvent:
    """A discrete event inside a step: kind in {"touchdown", "release_rear" (the rear foot left
    the ground at the impact), "lift_off_request", "lift_off_force" (the rear normal force reached
    zero), "lift_off_front" (the front normal force reached zero), "fall"}; `detail` a short
    human-readable note."""

    time: float
    kind: str
    detail: str = ""


@dataclass
class StepReport:
    """What happened during one `advance` (for the summary and the logs)."""

    events: list[HybridEvent] = field(default_factory=list)
    #: smallest zmp margin of the stance foot over the output points of the step (m)
    min_zmp_margin: float = float("inf")
    #: smallest horizontal COM velocity over the output points of the step (m/s)
    min_com_vx: float = float("inf")
    #: number of integrator output points checked
    points_checked: int = 0


@dataclass(frozen=True)
class PlantSnapshot:
    """World-frame quantities at the present state, from which the Plant makes its outputs.

    `sample` carries the positions, the ground forces and the stance ankle torque; the velocities
    are (vx, vz) in m/s.
    """

    state: HybridState
    sample: ContactSample
    swing_ankle_velocity: tuple[float, float]
    com: tuple[float, float]
    com_velocity: tuple[float, float]


@runtime_checkable
class HybridBackend(Protocol):
    """A hybrid simulation of the biped behind the Plant component.

    Constructed as `Backend(robot, terrain, checks, integration)` with the TRUE plant's robot
    parameters (torso scaling already applied), the terrain, the check settings and the
    integrator settings; then `reset(initial_state)`.
    """

    name: str

    def reset(self, state: HybridState) -> None:
        """Start from `state` (also used by set_state)."""

    @property
    def state(self) -> HybridState:
        """The present hybrid state (a frozen copy)."""

    def advance(self, t0: float, h: float, u, external_torso_torque: float,
                lift_off_request: bool, touchdown_torques=None) -> StepReport:
        """Integrate from t0 to t0 + h with the joint torques u (N m, held) and a torque on the
        torso (N m, a generalized force on theta3), handling every event inside, checking every
        assumption at every output point, and stopping at a fall (state held, `fallen` set).
        `lift_off_request` ends a double support at t0 (ignored in single support).
        `touchdown_torques` (N m, or None): held from a touchdown in this step to its end, in
        the labels after it (relabelled at a release), instead of u (relabelled at a release)."""

    def snapshot(self) -> PlantSnapshot:
        """World-frame quantities at the present state with the torques in force."""
