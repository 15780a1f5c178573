"""Double support starts with both ankles on their treads.

A touchdown's guard places the landing foot on its tread to the integrator's event tolerance, but a
foot that left the ground in place, or comes down behind the stance foot, lands half the
penetration tolerance in the ground (`plant_checks.touchdown_witness` offsets its guard so that it
neither triggers at the lift-off nor escapes by round-off). Left in the state, that half tolerance
moves the robot as a whole at the next lift-off, when the new stance ankle is placed on its tread:
the foot that lifts then starts half a tolerance in the ground, on its guard, and comes straight
back down.

`restore_front_contact` moves the double support's front ankle vertically onto its tread by the
least change of the angles in the kinetic metric D (the position analogue of map (4)):

    dtheta = D^-1 J^T (J D^-1 J^T)^-1 e,   e = (0, z_tread - z_ankle) relative to the stance ankle,

iterated to 1e-12 m; the caller then projects the velocities on the contact again with map (4)
(an impulse of the size of J's change, about 1e-4 of the landing's).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

#: |e| (m) below which the front ankle is on its tread.
CONTACT_RESTORE_TOLERANCE_M = 1e-12
MAX_ITERATIONS = 5


def restore_front_contact(theta, target_z_m: float,
                          offset: Callable[[np.ndarray], np.ndarray],
                          mass_and_jacobian: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
                          ) -> np.ndarray:
    """theta (rad) with the front (swing) ankle at height `target_z_m` relative to the stance
    ankle, its x unchanged. `offset(theta)`: the swing ankle's (x, z) relative to the stance ankle
    (m); `mass_and_jacobian(theta)`: (D (5x5), J (2x5)) of the swing ankle."""
    theta = np.array(theta, dtype=float)
    position = np.asarray(offset(theta), dtype=float)
    target = np.array([position[0], target_z_m])
    for _ in range(MAX_ITERATIONS):
        error = target - position
        if np.max(np.abs(error)) < CONTACT_RESTORE_TOLERANCE_M:
            break
        mass, jacobian = mass_and_jacobian(theta)
        mass_inv_jt = np.linalg.solve(mass, jacobian.T)
        theta = theta + mass_inv_jt @ np.linalg.solve(jacobian @ mass_inv_jt, error)
        position = np.asarray(offset(theta), dtype=float)
    return theta
