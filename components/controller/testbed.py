"""A minimal hybrid loop on BipedModel, for developing the controller before/besides the real plant.

NOT the product's plant (that is components/plant.py with its own checks): single support
integrated with scipy under the held torque, touchdown of the swing heel or toe on a tread,
plastic impact (impact_map), double support (both ankles pinned) until the controller requests
lift-off, then relabelling. It records the checks the controller must pass (CoP in each foot,
normal forces, friction, torque, torso, COM velocity, swing contact with a riser or edge).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from components.biped_model import BipedModel, relabel
from components.controller.terrain_view import StairReading


@dataclass
class Stairs:
    """Treads in world coordinates: tread i spans [x_i, x_{i+1}) at height z_i; the last is endless."""

    starts: list[float]
    heights: list[float]

    @classmethod
    def from_pairs(cls, pairs: list[tuple[float, float]], first_length: float = 1.0,
                   start_x: float = 0.0) -> "Stairs":
        """`pairs` of (rise, run) after a first flat tread of `first_length` starting at start_x - 0.5."""
        starts, heights = [start_x - 0.5], [0.0]
        x, z = start_x - 0.5 + first_length, 0.0
        for rise, run in pairs:
            z += rise
            starts.append(x)
            heights.append(z)
            x += run
        return cls(starts, heights)

    def index(self, x: float) -> int:
        i = int(np.searchsorted(self.starts, x, side="right")) - 1
        return max(i, 0)

    def height(self, x: float) -> float:
        return self.heights[self.index(x)]

    def end(self, i: int) -> float:
        return self.starts[i + 1] if i + 1 < len(self.starts) else self.starts[i] + 100.0

    def reading(self, stance_x: float, stance_z: float) -> StairReading:
        i = self.index(stance_x + 1e-6)
        here_end = self.end(i)
        j = min(i + 1, len(self.starts) - 1)
        if j == i:  # endless last tread: the "next" tread is its continuation
            return StairReading(stance_x, stance_z, self.heights[i], here_end, self.heights[i],
                                here_end, 100.0)
        return StairReading(stance_x, stance_z, self.heights[i], here_end, self.heights[j],
                            self.starts[j], self.end(j) - self.starts[j])


@dataclass
class Record:
    t: float
    phase: int
    u: np.ndarray
    cop_margin: float
    torso_deg: float
    com_vx: float
    stance_x: float


@dataclass
class Testbed:
    stairs: Stairs
    theta: np.ndarray
    theta_dot: np.ndarray
    phase: int = 0
    stance_x: float = 0.0
    stance_z: float = 0.0
    model: BipedModel = field(default_factory=BipedModel)
    fallen: bool = False
    fall_reason: str | None = None
    steps: int = 0
    time: float = 0.0
    records: list[Record] = field(default_factory=list)

    def reading(self) -> StairReading:
        return self.stairs.reading(self.stance_x, self.stance_z)

    # -- checks -----------------------------------------------------------------------------------
    def _fall(self, reason: str):
        if not self.fallen:
            self.fallen, self.fall_reason = True, f"t={self.time:.3f}: {reason}"

    def _foot_points_world(self, theta):
        pts = self.model.points(theta)
        heel = pts["ankle_swing"] + [self.stance_x, self.stance_z]
        return heel, heel + [self.model.foot_length, 0.0], pts

    def _terrain_gap(self, theta) -> float:
        """Smallest height of the swing heel/toe above the terrain under it (negative: inside)."""
        heel, toe, pts = self._foot_points_world(theta)
        gaps = [p[1] - self.stairs.height(p[0]) for p in (heel, toe)]
        # the shank must not cross a riser: sample it
        knee = pts["knee_swing"] + [self.stance_x, self.stance_z]
        for s in np.linspace(0.0, 1.0, 6)[1:-1]:
            p = heel + s * (knee - heel)
            gaps.append(p[1] - self.stairs.height(p[0]) + 1e-3)
        return min(gaps)

    def _check_forces(self, u, force, front=None):
        fz = force[1]
        if fz <= 0:
            self._fall(f"stance normal force {fz:.1f} N <= 0")
            return -1.0
        cop = -u[0] / fz
        margin = min(cop, self.model.foot_length - cop)
        if margin < -1e-9:
            self._fall(f"stance CoP {cop:.4f} m outside the foot")
        if front is not None and front[1] < -1e-6:
            self._fall(f"front normal force {front[1]:.1f} N < 0")
        return margin

    # -- one macro step ------------------------------------------------------------------------
    def step(self, u, lift_off_request: bool, h: float = 0.03) -> None:
        u = np.asarray(u, dtype=float)
        if self.fallen:
            return
        if np.any(np.abs(u) > 350.0 + 1e-9):
            self._fall(f"torque {np.abs(u).max():.1f} N m over the limit")
        if self.phase == 0:
            self._single_support(u, h)
        else:
            self._double_support(u, h)
            if lift_off_request and not self.fallen:
                ankle = self.model.points(self.theta)["ankle_swing"]
                self.stance_x += ankle[0]
                self.stance_z += ankle[1]
                self.theta, self.theta_dot = relabel(self.theta, self.theta_dot)
                self.phase = 0
        self.time += h
        torso = np.rad2deg(self.theta[2])
        if abs(torso) > 3.0 + 1e-6:
            self._fall(f"torso {torso:.2f} deg")
        pts = self.model.points(self.theta)
        if pts["hip"][1] < 0.5:
            self._fall("hip below 0.5 m")

    def _single_support(self, u, h):
        model = self.model

        def rhs(t, y):
            return np.concatenate([y[5:], model.ssp_acceleration(y[:5], y[5:], u)])

        def touchdown(t, y):
            return self._terrain_gap(y[:5])
        touchdown.terminal = True
        touchdown.direction = -1
        y0 = np.concatenate([self.theta, self.theta_dot])
        # skip the event at the very start (foot on the ground at lift-off)
        start_gap = self._terrain_gap(self.theta)
        events = [touchdown] if start_gap > 1e-7 else []
        sol = solve_ivp(rhs, (0.0, h), y0, rtol=1e-9, atol=1e-10, events=events or None,
                        dense_output=True, max_step=h / 6)
        ts = np.linspace(0.0, sol.t[-1], 7)
        margins = []
        for t in ts:
            y = sol.sol(t)
            a = model.ssp_acceleration(y[:5], y[5:], u)
            force = model.stance_ground_force(y[:5], y[5:], a)
            margins.append(self._check_forces(u, force))
            if abs(force[0]) > 1.0 * force[1]:
                self._fall("friction")
            if not events and t > 0 and self._terrain_gap(y[:5]) < -1e-4:
                self._fall("swing foot below the terrain")
        y = sol.y[:, -1]
        self.theta, self.theta_dot = y[:5].copy(), y[5:].copy()
        self._record(u, min(margins))
        if sol.status == 1:  # touchdown
            heel, toe, pts = self._foot_points_world(self.theta)
            i_heel, i_toe = self.stairs.index(heel[0]), self.stairs.index(toe[0])
            if i_heel != i_toe or abs(heel[1] - self.stairs.height(heel[0])) > 1e-5:
                self._fall(f"swing foot hit an edge/riser at x={heel[0]:.3f} z={heel[1]:.3f}")
                return
            if heel[0] <= self.stance_x + 0.05:
                self._fall("touchdown behind the stance foot")
                return
            self.theta_dot, _ = model.impact_map(self.theta, self.theta_dot)
            self.phase = 1
            self.steps += 1
            remaining = h - sol.t[-1]
            if remaining > 1e-9:
                self._double_support(u, remaining, record=False)

    def _double_support(self, u, h, record=True):
        model = self.model

        def rhs(t, y):
            a, _ = model.dsp_dynamics(y[:5], y[5:], u)
            return np.concatenate([y[5:], a])
        y0 = np.concatenate([self.theta, self.theta_dot])
        sol = solve_ivp(rhs, (0.0, h), y0, rtol=1e-9, atol=1e-10, dense_output=True)
        margins = []
        for t in np.linspace(0.0, h, 7):
            y = sol.sol(t)
            a, lam = model.dsp_dynamics(y[:5], y[5:], u)
            force = model.stance_ground_force(y[:5], y[5:], a, lam)
            margins.append(self._check_forces(u, force, lam))
        y = sol.y[:, -1]
        self.theta, self.theta_dot = y[:5].copy(), y[5:].copy()
        if record:
            self._record(u, min(margins))

    def _record(self, u, margin):
        vx = self.model.com_velocity(self.theta, self.theta_dot)[0]
        self.records.append(Record(self.time, self.phase, u.copy(), margin,
                                   float(np.rad2deg(self.theta[2])), float(vx), self.stance_x))
