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


#: the phase-path parameters: 5 vertices (x, z), then hip_start, hip_end (m)
PHASE_PATH_SIZE = 12


def phase_parameters(path: SwingPath, hip_start_m: float, hip_end_m: float) -> np.ndarray:
    """The NLP parameters of a path followed by phase: its 5 vertices and the hip x (relative to
    the stance ankle) at which the heel leaves (hip_start) and reaches the foothold (hip_end)."""
    vertices = path.vertices
    if vertices.shape[1] != 5:
        raise ValueError(f"a phase path has 5 vertices, got {vertices.shape[1]}")
    return np.concatenate([vertices.T.ravel(), [hip_start_m, hip_end_m]])


def phase_point(parameters, hip_x):
    """The heel's place on the path (CasADi, 2 x 1) when the hip is at `hip_x`: the phase
    tau = (hip_x - hip_start)/(hip_end - hip_start) clipped to [0, 1] (a virtual constraint of
    the hybrid zero dynamics, Westervelt, Grizzle & Koditschek 2003: the swing foot's place is a
    function of the body's progress, not of time), minimum-jerk shaped, then along the path by
    its length."""
    import casadi as ca

    points = [ca.vertcat(parameters[2 * i], parameters[2 * i + 1]) for i in range(5)]
    hip_start, hip_end = parameters[10], parameters[11]
    tau = ca.fmin(ca.fmax((hip_x - hip_start) / ca.fmax(hip_end - hip_start, 1e-3), 0.0), 1.0)
    progress = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)
    lengths = [ca.sqrt(ca.sumsqr(points[i + 1] - points[i]) + 1e-12) for i in range(4)]
    arc = progress * sum(lengths)
    point, covered = points[0], 0.0
    for i in range(4):
        share = ca.fmin(ca.fmax((arc - covered) / lengths[i], 0.0), 1.0)
        point = point + share * (points[i + 1] - points[i])
        covered = covered + lengths[i]
    return point
