"""Stairs terrain: treads, risers, the profile, clearances and the robot's stair sensor.

The terrain is a staircase in the x-z plane (x forward, z up; docs/conventions.md). Flat ground at
z = 0 runs from x = -inf to the first riser at `start_x`; then each `rise:run` pair adds a riser of
height `rise` (positive up, negative down, 0 for none) followed by a tread of length `run`; flat
ground continues after the last pair for ever. Consecutive treads at the same height are merged
(a `0:L` pair lengthens the tread before it, it adds no riser).

The solid is everything below the profile; at a riser's x the solid reaches the higher of the two
treads (the stair edge belongs to the solid), so `height(x)` at a riser is the higher tread.

Ranges (checked, every error names the pair and the value):
  rise magnitude 0 .. 0.35 m (`STAIR_RISE_MAX_M`),
  run of a stair (rise != 0): 0.2 .. 2.0 m (`STAIR_RUN_MIN_M` .. `STAIR_RUN_MAX_M`),
  run of a flat pair (rise == 0): any length >= the foot, 0.2 m.

The stair sensor (`Terrain.sensor`) reports what a robot-mounted sensor sees one tread ahead of
the stance foot: the tread under the stance foot and the next tread beyond it. The endless flat
ground after the last pair (and the ground when there are no stairs) is reported as a tread of
finite depth `ENDLESS_TREAD_DEPTH_M` = 1000 m, followed by another one at the same height.
"""

from __future__ import annotations

import bisect
import math
import re
from dataclasses import dataclass

import numpy as np

STAIR_RISE_MAX_M = 0.35
STAIR_RUN_MIN_M = 0.2
STAIR_RUN_MAX_M = 2.0
FOOT_LENGTH_M = 0.2
#: The depth reported for the endless flat ground after the last pair (m).
ENDLESS_TREAD_DEPTH_M = 1000.0
_SAME_HEIGHT_M = 1e-12


class TerrainError(ValueError):
    """A stairs description is unparsable or out of range; the message names the pair and value."""


@dataclass(frozen=True)
class Tread:
    """One horizontal tread: height z (m) over x in [x_start, x_end) (m); ends may be infinite."""

    z: float
    x_start: float
    x_end: float

    @property
    def depth(self) -> float:
        return self.x_end - self.x_start


@dataclass(frozen=True)
class StairSensorReading:
    """What the stair sensor reports (m). See the module docstring for the endless ground."""

    tread_here_z: float
    tread_here_end_x: float
    tread_ahead_z: float
    tread_ahead_x: float
    tread_ahead_depth: float

    def as_dict(self) -> dict[str, float]:
        return {"tread_here_z": self.tread_here_z, "tread_here_end_x": self.tread_here_end_x,
                "tread_ahead_z": self.tread_ahead_z, "tread_ahead_x": self.tread_ahead_x,
                "tread_ahead_depth": self.tread_ahead_depth}


#: a decimal number in ASCII digits (float() also takes other scripts' digits, "1_0", "inf")
_DECIMAL = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)


def parse_stairs(text: str) -> tuple[tuple[float, float], ...]:
    """`"0.15:0.35,0:1.0,-0.15:0.35"` -> ((0.15, 0.35), (0.0, 1.0), (-0.15, 0.35)), checked."""
    if not isinstance(text, str):
        raise TerrainError(f"stairs must be a string of rise:run pairs, got {text!r}")
    stripped = text.strip()
    if not stripped:
        return ()
    pairs = []
    for number, item in enumerate(stripped.split(","), start=1):
        parts = item.strip().split(":")
        if len(parts) != 2:
            raise TerrainError(f'stairs pair {number} "{item.strip()}" is not "rise:run" (metres)')
        if not all(_DECIMAL.fullmatch(part.strip()) for part in parts):
            raise TerrainError(f'stairs pair {number} "{item.strip()}": rise and run must be '
                               "finite decimal numbers in metres, in ASCII digits (as 0.15 or "
                               "-1.5e-1)")
        rise, run = float(parts[0]), float(parts[1])
        check_pair(number, rise, run, item.strip())
        pairs.append((rise, run))
    return tuple(pairs)


def check_pair(number: int, rise: float, run: float, text: str | None = None) -> None:
    """Raise TerrainError naming pair `number` when (rise, run) is outside the documented ranges."""
    label = f'stairs pair {number} "{text if text is not None else f"{rise:g}:{run:g}"}"'
    if not (math.isfinite(rise) and math.isfinite(run)):
        raise TerrainError(f"{label}: rise and run must be finite, got rise {rise!r}, run {run!r}")
    if abs(rise) > STAIR_RISE_MAX_M:
        raise TerrainError(f"{label}: rise {rise!r} m is outside [-{STAIR_RISE_MAX_M:g}, "
                           f"{STAIR_RISE_MAX_M:g}] m")
    if rise == 0.0:
        if run < FOOT_LENGTH_M:
            raise TerrainError(f"{label}: a flat run of {run!r} m is shorter than the foot "
                               f"({FOOT_LENGTH_M:g} m)")
    elif not STAIR_RUN_MIN_M <= run <= STAIR_RUN_MAX_M:
        raise TerrainError(f"{label}: run {run!r} m is outside [{STAIR_RUN_MIN_M:g}, "
                           f"{STAIR_RUN_MAX_M:g}] m (a tread must hold the {FOOT_LENGTH_M:g} m "
                           f"foot)")


def format_stairs(pairs) -> str:
    """The inverse of `parse_stairs` (repr-exact floats)."""
    return ",".join(f"{rise!r}:{run!r}" for rise, run in pairs)


def random_stairs(seed: int, up: int = 5, down: int = 5, rise_min: float = 0.1,
                  rise_max: float = 0.2, run_min: float = 0.3, run_max: float = 0.5,
                  landing: float = 1.0, approach: float = 0.0) -> tuple[tuple[float, float], ...]:
    """A seeded random staircase: `up` steps up, a flat landing, `down` steps down.

    Each rise magnitude is uniform in [rise_min, rise_max], each run uniform in [run_min, run_max]
    (numpy's PCG64 generator seeded with `seed`, so the same seed gives the same stairs on every
    machine). `approach` > 0 puts a flat pair of that length first. Every value is range-checked.
    """
    if seed < 0:
        raise TerrainError(f"random stairs seed must be >= 0, got {seed!r}")
    if up < 0 or down < 0:
        raise TerrainError(f"random stairs need up >= 0 and down >= 0, got up {up!r}, down "
                           f"{down!r}")
    if not 0.0 <= rise_min <= rise_max <= STAIR_RISE_MAX_M:
        raise TerrainError(f"random stairs need 0 <= rise_min <= rise_max <= {STAIR_RISE_MAX_M:g} "
                           f"m, got rise_min {rise_min!r}, rise_max {rise_max!r}")
    if not STAIR_RUN_MIN_M <= run_min <= run_max <= STAIR_RUN_MAX_M:
        raise TerrainError(f"random stairs need {STAIR_RUN_MIN_M:g} <= run_min <= run_max <= "
                           f"{STAIR_RUN_MAX_M:g} m, got run_min {run_min!r}, run_max {run_max!r}")
    generator = np.random.Generator(np.random.PCG64(seed))
    pairs: list[tuple[float, float]] = []
    if approach > 0.0:
        pairs.append((0.0, float(approach)))
    for sign, count in ((1.0, up), (-1.0, down)):
        for _ in range(count):
            rise = sign * float(generator.uniform(rise_min, rise_max))
            run = float(generator.uniform(run_min, run_max))
            pairs.append((rise, run))
        if sign > 0 and landing > 0.0 and up > 0 and down > 0:
            pairs.append((0.0, float(landing)))
    for number, (rise, run) in enumerate(pairs, start=1):
        check_pair(number, rise, run)
    return tuple(pairs)


class Terrain:
    """A staircase built from rise:run pairs starting at `start_x` (the first riser's x, m)."""

    def __init__(self, pairs=(), start_x: float = 1.0):
        if not math.isfinite(start_x):
            raise TerrainError(f"stairs_start_x must be finite, got {start_x!r}")
        self.pairs = tuple((float(r), float(l)) for r, l in pairs)
        for number, (rise, run) in enumerate(self.pairs, start=1):
            check_pair(number, rise, run)
        self.start_x = float(start_x)
        treads = [[0.0, -math.inf, self.start_x]]
        x, z = self.start_x, 0.0
        for rise, run in self.pairs:
            z += rise
            if abs(z - treads[-1][0]) <= _SAME_HEIGHT_M:
                treads[-1][2] = x + run          # no riser: lengthen the previous tread
            else:
                treads.append([z, x, x + run])
            x += run
        treads[-1][2] = math.inf
        self.treads = tuple(Tread(z, a, b) for z, a, b in treads)
        self._starts = [t.x_start for t in self.treads]
        self._risers = np.array([t.x_start for t in self.treads[1:]])
        self._z = np.array([t.z for t in self.treads])

    @classmethod
    def from_string(cls, text: str, start_x: float = 1.0) -> "Terrain":
        return cls(parse_stairs(text), start_x)

    @classmethod
    def flat(cls) -> "Terrain":
        return cls((), 0.0)

    def __repr__(self) -> str:
        return f"Terrain.from_string({format_stairs(self.pairs)!r}, start_x={self.start_x!r})"

    # -- queries -----------------------------------------------------------------------
    def tread_index(self, x: float) -> int:
        """Index of the tread with x_start <= x < x_end."""
        return bisect.bisect_right(self._starts, float(x)) - 1

    def tread_at(self, x: float) -> Tread:
        """The tread under x (its z, x_start, x_end); at a riser's x, the one that starts there."""
        return self.treads[self.tread_index(x)]

    def height(self, x: float) -> float:
        """Height of the solid's top at x (m); at a riser's x the higher of its two treads."""
        i = self.tread_index(x)
        z = self.treads[i].z
        if i > 0 and x == self.treads[i].x_start:
            z = max(z, self.treads[i - 1].z)
        return z

    def max_height(self, x_a: float, x_b: float) -> float:
        """The highest solid top over [min(x_a, x_b), max(x_a, x_b)] (m)."""
        lo, hi = (x_a, x_b) if x_a <= x_b else (x_b, x_a)
        i, j = self.tread_index(lo), self.tread_index(hi)
        return float(self._z[i:j + 1].max())

    def riser_xs(self) -> tuple[float, ...]:
        return tuple(self._risers.tolist())

    def profile(self, x_min: float | None = None, x_max: float | None = None) -> np.ndarray:
        """The surface as a polyline, an (n, 2) array of (x, z) points from x_min to x_max (m).

        Defaults: 1 m before the first riser to 1 m after the last one.
        """
        risers = self._risers
        if x_min is None:
            x_min = (risers[0] if risers.size else self.start_x) - 1.0
        if x_max is None:
            x_max = (risers[-1] if risers.size else self.start_x) + 1.0
        points = [(x_min, self.treads[self.tread_index(x_min)].z)]
        for k in range(1, len(self.treads)):
            x = self.treads[k].x_start
            if x_min < x < x_max:
                points.append((x, self.treads[k - 1].z))
                points.append((x, self.treads[k].z))
        points.append((x_max, self.treads[self.tread_index(x_max)].z))
        return np.array(points, dtype=float)

    def point_clearance(self, x: float, z: float) -> float:
        """Vertical clearance z - height(x) (m): negative inside the solid."""
        return float(z) - self.height(x)

    def segment_clearance(self, a, b) -> float:
        """The smallest vertical clearance z - height(x) along the segment a-b (m).

        Negative when part of the segment is inside the solid (it crosses a riser, passes through
        a stair edge, or dips below a tread). Exact for the piecewise-constant terrain: the minimum
        is at an end of the segment or at a riser (the stair edge) between its ends.
        """
        ax, az = float(a[0]), float(a[1])
        bx, bz = float(b[0]), float(b[1])
        clearance = min(az - self.height(ax), bz - self.height(bx))
        lo, hi = (ax, bx) if ax <= bx else (bx, ax)
        i = bisect.bisect_right(self._starts, lo)
        j = bisect.bisect_left(self._starts, hi)
        dx = bx - ax
        for k in range(max(i, 1), j):
            x = self._starts[k]
            z = az + (bz - az) * (x - ax) / dx if dx != 0.0 else min(az, bz)
            clearance = min(clearance, z - max(self._z[k], self._z[k - 1]))
        return clearance

    def point_distance(self, point) -> float:
        """Signed Euclidean distance from a point to the surface (m): negative inside the solid."""
        x, z = float(point[0]), float(point[1])
        distance = min(_point_segment_distance(x, z, p, q) for p, q in self._nearby_pieces(x, x))
        return -distance if z < self.height(x) else distance

    def segment_distance(self, a, b) -> float:
        """Distance from the segment a-b to the surface (m).

        The Euclidean distance when the segment is clear of the solid; when part of it is inside,
        minus its deepest vertical penetration (`segment_clearance`). Zero when it touches.
        """
        clearance = self.segment_clearance(a, b)
        if clearance < 0.0:
            return clearance
        ax, az, bx, bz = float(a[0]), float(a[1]), float(b[0]), float(b[1])
        return min(_segment_segment_distance(ax, az, bx, bz, p, q)
                   for p, q in self._nearby_pieces(min(ax, bx), max(ax, bx)))

    def _nearby_pieces(self, lo: float, hi: float, reach: float = 3.0):
        """Surface pieces (treads and risers, as point pairs) within `reach` m of [lo, hi] in x."""
        pieces = []
        for k, tread in enumerate(self.treads):
            a = max(tread.x_start, lo - reach)
            b = min(tread.x_end, hi + reach)
            if a <= b:
                pieces.append(((a, tread.z), (b, tread.z)))
                if k > 0 and lo - reach <= tread.x_start <= hi + reach:
                    pieces.append(((tread.x_start, self.treads[k - 1].z), (tread.x_start, tread.z)))
        return pieces

    # -- the stair sensor -------------------------------------------------------------------
    def sensor(self, stance_ankle_x: float) -> StairSensorReading:
        """The stair sensor's reading for a stance foot whose ankle (heel) is at stance_ankle_x."""
        i = self.tread_index(stance_ankle_x)
        here = self.treads[i]
        here_end = here.x_end
        if math.isinf(here_end):
            here_end = (here.x_start if math.isfinite(here.x_start) else self.start_x) \
                + ENDLESS_TREAD_DEPTH_M
        if i + 1 < len(self.treads):
            ahead = self.treads[i + 1]
            ahead_depth = ahead.depth if math.isfinite(ahead.x_end) else ENDLESS_TREAD_DEPTH_M
            return StairSensorReading(here.z, here_end, ahead.z, ahead.x_start, ahead_depth)
        return StairSensorReading(here.z, here_end, here.z, here_end, ENDLESS_TREAD_DEPTH_M)


def _point_segment_distance(x, z, p, q) -> float:
    px, pz = p
    qx, qz = q
    dx, dz = qx - px, qz - pz
    length2 = dx * dx + dz * dz
    s = 0.0 if length2 == 0.0 else min(1.0, max(0.0, ((x - px) * dx + (z - pz) * dz) / length2))
    return math.hypot(x - px - s * dx, z - pz - s * dz)


def _segment_segment_distance(ax, az, bx, bz, p, q) -> float:
    (px, pz), (qx, qz) = p, q
    if _segments_intersect(ax, az, bx, bz, px, pz, qx, qz):
        return 0.0
    return min(_point_segment_distance(ax, az, p, q), _point_segment_distance(bx, bz, p, q),
               _point_segment_distance(px, pz, (ax, az), (bx, bz)),
               _point_segment_distance(qx, qz, (ax, az), (bx, bz)))


def _segments_intersect(ax, az, bx, bz, px, pz, qx, qz) -> bool:
    def cross(ox, oz, ux, uz, vx, vz):
        return (ux - ox) * (vz - oz) - (uz - oz) * (vx - ox)
    d1 = cross(px, pz, qx, qz, ax, az)
    d2 = cross(px, pz, qx, qz, bx, bz)
    d3 = cross(ax, az, bx, bz, px, pz)
    d4 = cross(ax, az, bx, bz, qx, qz)
    return (d1 * d2 < 0.0) and (d3 * d4 < 0.0)

