"""A planned swing-foot path and its timing, for the NMPC to track (the ALIP / DCM controllers'
swing trajectories, in place of the paper's velocity envelopes (12)-(13)).

Coordinates are relative to the stance ankle (x forward, z up, m), time in s. The path is fixed by
where the heel left the ground (`origin`), the foothold target and the sensed treads: up to a
clearance height, across the obstacle, down onto the destination tread,

    origin -> A = (x_a, z_c) -> B = (x_b, z_c) -> C = (x_f, z_f + h) -> F = (x_f, z_f),

where z_c is `apex_m` above the highest tread the foot leaves, passes or reaches; ascending, A
keeps the toe behind the first riser it must climb (the stance tread's, when the foot leaves a
lower tread) and B puts the heel past the destination's riser (by `margin_m`); descending, B puts
the heel past the stance tread's nose. The heel moves along it with a minimum-jerk progress in time,
from 0 at lift-off to the whole path at `duration_s` (the touchdown time), then stays at F.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SwingPath:
    """The polyline of the heel's path (2 x m vertices) and its cumulative lengths (m)."""

    vertices: np.ndarray
    lengths: np.ndarray

    @classmethod
    def through(cls, points) -> "SwingPath":
        vertices = np.asarray(points, dtype=float).T
        steps = np.linalg.norm(np.diff(vertices, axis=1), axis=0)
        return cls(vertices, np.concatenate([[0.0], np.cumsum(steps)]))

    def at(self, fraction: float) -> np.ndarray:
        """The point a `fraction` (0..1) of the path's length along it."""
        total = self.lengths[-1]
        if total <= 1e-9:
            return self.vertices[:, -1].copy()
        s = float(np.clip(fraction, 0.0, 1.0)) * total
        i = int(np.clip(np.searchsorted(self.lengths, s, side="right") - 1, 0,
                        self.lengths.size - 2))
        span = self.lengths[i + 1] - self.lengths[i]
        t = 0.0 if span <= 1e-12 else (s - self.lengths[i]) / span
        return self.vertices[:, i] + t * (self.vertices[:, i + 1] - self.vertices[:, i])


def minimum_jerk(tau: float) -> float:
    """10 t^3 - 15 t^4 + 6 t^5 on [0, 1] (0 and 1 outside)."""
    t = float(np.clip(tau, 0.0, 1.0))
    return t ** 3 * (10.0 - 15.0 * t + 6.0 * t * t)


def swing_path(origin, target_x: float, terrain: dict, foot_length: float, apex_m: float,
               margin_m: float, touchdown_depth_m: float, landing_height_m: float) -> SwingPath:
    """The heel's path from `origin` (where it lifted off) to the foothold `target_x` on the
    destination tread of `terrain` (the OCP's terrain dict); its last `landing_height_m` is
    vertical (a foot sliding onto the tread sends map (4)'s impulse out of the friction cone)."""
    x0, z0 = float(origin[0]), float(origin[1])
    dest_z, dest_lo = float(terrain["dest_z"]), float(terrain["dest_lo"])
    x_f = max(float(target_x), x0)
    z_c = max(z0, float(terrain["y_start"]), 0.0, dest_z) + apex_m
    span = x_f - x0
    x_a, x_b = x0 + 0.25 * span, x0 + 0.75 * span
    if dest_z > 1e-3:  # up a riser at dest_lo: the toe stays behind it, the heel gets past it
        x_a, x_b = dest_lo - margin_m - foot_length, dest_lo + margin_m
    elif dest_z < -1e-3:  # down past the stance tread's nose at dest_lo
        x_b = dest_lo + margin_m
    corner_x, corner_z = float(terrain["corner1_x"]), float(terrain["corner1_z"])
    if z0 < corner_z - 1e-3 and corner_x > x0:  # from a lower tread: the stance tread's riser
        x_a = min(x_a, corner_x - margin_m - foot_length)
    x_a = float(np.clip(x_a, x0, x_f))
    x_b = float(np.clip(x_b, x_a, x_f))
    return SwingPath.through([(x0, z0), (x_a, z_c), (x_b, z_c), (x_f, dest_z + landing_height_m),
                              (x_f, dest_z - touchdown_depth_m)])


def swing_reference(path: SwingPath, elapsed_s: float, duration_s: float, dt: float,
                    nodes: int) -> np.ndarray:
    """The heel's reference at nodes 1..`nodes` (2 x nodes): the path's point at the minimum-jerk
    progress of elapsed_s + k dt over duration_s."""
    return np.column_stack([path.at(minimum_jerk((elapsed_s + k * dt) / duration_s))
                            for k in range(1, nodes + 1)])
