"""When double support ends (the paper has no rule: docs/deviations.md).

The controller asks the plant to lift the rear foot (`lift_off_request`) when the rule holds. The
plant lifts it at the end of the step, so the torque of that step is still a double-support
torque; with the default rule the rear foot is (nearly) unloaded then, so the single-support
motion that follows starts with a continuous ground force.

Rules (`NmpcSettings.lift_off_rule`):
* ``rear_force``: the rear foot's normal force under this step's double-support solution is below
  `LIFT_OFF_FORCE_FRACTION` of the weight, or the COM is already ahead of the front ankle by
  `LIFT_OFF_COM_OFFSET_M` (a short step can leave the rear foot loaded while the COM leaves the
  support);
* ``capture_point``: the ``rear_force`` rule, and the capture point (divergent component of
  motion, x + xdot / omega with omega = sqrt(g / z) of the COM above the front ankle) at least
  `LIFT_OFF_CAPTURE_MARGIN_M` ahead of the front ankle: on the front foot alone the ankle torque
  can only hold a capture point inside that foot (Pratt et al. 2006, Englsberger et al. 2015);
  lifting off with it behind the front ankle stalls the robot there and it falls back (default).
  Stepping up (the front ankle `STEP_UP_FRONT_M` above the rear one, or the swing after the
  lift-off going up: `DoubleSupportState.step_up_next`) the capture point alone decides: the rear
  leg carries the COM up and stays loaded, and waiting for it to unload left the front shank
  leaning into the next riser, or the COM past the front ankle before a step up began
  (docs/nmpc.md 2);
* ``at_impact``: for the plant's unilateral contacts, where a touchdown whose map (4) would pull
  the rear foot releases it: double support ends at that impact (a leg exchange, as in hybrid
  zero dynamics walking); the controller then places the foothold behind the capture point and
  sends the new stance leg's torque for after the release (nmpc.py). A double support that does
  happen (the start) ends by the ``capture_point`` rule;
* ``never``: the paper's (missing) rule: the robot stays in double support.
"""

from __future__ import annotations

from dataclasses import dataclass

from biped_cosim.components.controller.settings import NmpcSettings

LIFT_OFF_FORCE_FRACTION = 0.03  # rear normal force / weight below which the rear foot may lift
LIFT_OFF_COM_OFFSET_M = 0.02  # m: the COM this far ahead of the front ankle also lifts off
LIFT_OFF_CAPTURE_MARGIN_M = 0.03  # m: the capture point at least this far ahead of the front ankle
STEP_UP_FRONT_M = 1e-3  # m: the front ankle this much above the rear one is a step up


@dataclass(frozen=True)
class DoubleSupportState:
    rear_normal_force_n: float  # under this step's double-support solution
    weight_n: float
    com_x_m: float  # relative to the rear ankle
    front_ankle_x_m: float  # relative to the rear ankle
    com_vx_mps: float = 0.0  # the COM's horizontal velocity
    com_height_m: float = 1.0  # the COM's height above the front ankle
    gravity_mps2: float = 9.81
    front_ankle_z_m: float = 0.0  # relative to the rear ankle
    step_up_next: bool = False  # the swing after this lift-off goes up (to the tread ahead)

    @property
    def capture_point_x_m(self) -> float:
        """x + xdot / omega (relative to the rear ankle), omega = sqrt(g / z)."""
        omega = (self.gravity_mps2 / max(self.com_height_m, 0.3)) ** 0.5
        return self.com_x_m + self.com_vx_mps / omega


def lift_off_requested(settings: NmpcSettings, state: DoubleSupportState) -> bool:
    rule = settings.lift_off_rule
    rear_force = (state.rear_normal_force_n <= LIFT_OFF_FORCE_FRACTION * state.weight_n
                  or state.com_x_m >= state.front_ankle_x_m + LIFT_OFF_COM_OFFSET_M)
    if rule == "rear_force":
        return rear_force
    if rule in ("capture_point", "at_impact"):
        # stepping up, the rear leg carries the COM up and stays loaded: the capture point decides
        stepping_up = state.front_ankle_z_m > STEP_UP_FRONT_M or state.step_up_next
        return (rear_force or stepping_up) and (state.capture_point_x_m
                                                >= state.front_ankle_x_m
                                                + LIFT_OFF_CAPTURE_MARGIN_M)
    if rule == "never":
        return False
    raise ValueError(f"unknown lift_off_rule {rule!r}")
