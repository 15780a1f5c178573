"""What the controller knows of the terrain: only what its stair sensor has reported.

The plant's stair-sensor inputs describe the tread under the stance foot (height, front edge) and
the next tread (height, start = its riser, depth), in world coordinates. `TerrainView` keeps the
treads it has been told about (so the tread the swing foot leaves is still known after the legs
swap) and turns them into the OCP's terrain parameters, relative to the stance ankle.

Nothing here reads the scenario's config: a tread is known once the sensor has reported it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from biped_cosim.components.controller.settings import NmpcSettings

FAR = 10.0  # m: "no edge within reach"
NO_CORNER_Z = -10.0  # m: a corner below everything never constrains
LANDING_ROOM_M = 0.30  # m: the stance tread is the destination if the heel can land this far ahead
HIP_FLOOR_M = 0.70  # m: single support, the hip above the stance ankle (plant's fall height 0.6)
DESCENDING_SWING_SPEED_MPS = 0.15  # m/s: stepping down, (12) scales with max(v_COM, this)
DESCENDING_SWING_ROOM_M = 0.1  # m: stepping down, (12)'s push fades over this before the window end


@dataclass
class Tread:
    z: float
    x_start: float  # -inf when its start was never sensed
    x_end: float


@dataclass
class StairReading:
    """The stair-sensor inputs of one step (world frame, m)."""

    stance_x: float
    stance_z: float
    here_z: float
    here_end_x: float
    ahead_z: float
    ahead_x: float
    ahead_depth: float

    @classmethod
    def from_inputs(cls, inputs: dict) -> "StairReading":
        return cls(inputs["stance_tip_x"], inputs["stance_tip_z"], inputs["tread_here_z"],
                   inputs["tread_here_end_x"], inputs["tread_ahead_z"], inputs["tread_ahead_x"],
                   inputs["tread_ahead_depth"])


@dataclass
class TerrainView:
    """The sensed treads (world frame) and the OCP parameters derived from them."""

    settings: NmpcSettings
    foot_length: float = 0.2
    treads: list[Tread] = field(default_factory=list)

    def update(self, reading: StairReading) -> None:
        """Record the treads of this reading (merging with those already known)."""
        self._merge(Tread(reading.ahead_z, reading.ahead_x, reading.ahead_x + reading.ahead_depth))
        here_start = -np.inf
        for tread in self.treads:  # the here tread's start is known if it was once "ahead"
            if (abs(tread.x_end - reading.here_end_x) < 1e-6
                    and abs(tread.z - reading.here_z) < 1e-6):
                here_start = tread.x_start
        self._merge(Tread(reading.here_z, here_start, reading.here_end_x))
        self.treads.sort(key=lambda t: t.x_end)

    def _merge(self, new: Tread) -> None:
        for tread in self.treads:
            if abs(tread.x_end - new.x_end) < 1e-6 and abs(tread.z - new.z) < 1e-6:
                if np.isfinite(new.x_start):
                    tread.x_start = new.x_start
                return
        self.treads.append(new)

    def tread_below(self, x: float) -> Tread | None:
        """The known tread whose span contains x (the first one, from behind)."""
        for tread in self.treads:
            if tread.x_start - 1e-9 <= x <= tread.x_end + 1e-9:
                return tread
        return None

    def landing_windows(self, reading: StairReading) -> dict[str, tuple[float, float]]:
        """Heel positions (relative to the stance ankle) that put the whole foot on the stance
        tread ("here") or on the next one ("ahead"), kept `edge_margin_m` (twice, ahead of a riser)
        from their edges."""
        st = self.settings
        x0 = reading.stance_x
        w, m = self.foot_length, st.edge_margin_m
        here_end = float(np.clip(reading.here_end_x - x0, -FAR, FAR))
        x_ahead = float(np.clip(reading.ahead_x - x0, -FAR, FAR))
        x_ahead_end = float(np.clip(reading.ahead_x + reading.ahead_depth - x0, -FAR, FAR))
        ahead = (x_ahead + 2 * m, x_ahead_end - w - 2 * m)
        if ahead[1] < ahead[0] and x_ahead_end - x_ahead >= w + m:
            # shorter than the foot plus both margins: its centre (what the OCP's target does)
            mid = 0.5 * (x_ahead + x_ahead_end - w)
            ahead = (mid, mid)
        return {"here": (m, here_end - w - m), "ahead": ahead}

    def step_back_window(self, reading: StairReading) -> tuple[float, float]:
        """Heel positions (relative to the stance ankle) of a step back onto the stance tread: the
        whole foot on it, `edge_margin_m` from its rear edge (-FAR when never sensed), and the heel
        at least twice the margin behind the stance heel; empty (high < low) without room."""
        m = self.settings.edge_margin_m
        here = self.tread_below_end(reading.here_end_x, reading.here_z)
        start = here.x_start if here is not None else -np.inf
        low = float(np.clip(start - reading.stance_x, -FAR, FAR)) + 2 * m
        return low, -2 * m

    def has_room_for_a_step(self, reading: StairReading) -> bool:
        """The stance tread has room for a step: a heel landing `LANDING_ROOM_M` ahead of the
        stance ankle keeps the whole foot on it (the default destination "here")."""
        return reading.here_end_x - reading.stance_x - self.foot_length >= LANDING_ROOM_M

    def steps_up_next(self, reading: StairReading) -> bool:
        """The next swing from the stance foot goes up: the stance tread has no room for a step
        and the tread ahead is higher."""
        return (not self.has_room_for_a_step(reading)
                and reading.ahead_z > reading.stance_z + 1e-3)

    def choose_destination(self, reading: StairReading, target_x: float) -> str:
        """The tread whose landing window contains the foothold target (relative x), else the one
        whose window comes nearest to it ("here" or "ahead")."""
        distances = {}
        for name, (low, high) in self.landing_windows(reading).items():
            if high < low:  # no room for a foot
                distances[name] = np.inf
            else:
                distances[name] = max(low - target_x, 0.0, target_x - high)
        return min(distances, key=lambda name: (distances[name], name != "here"))

    def parameters(self, reading: StairReading, swing_start_z: float | None,
                   hip_height: float, front_ankle_z: float | None,
                   destination: str | None = None) -> dict[str, float]:
        """The OCP's terrain dict (TERRAIN_NAMES without v_ref / w_v), relative to the stance ankle.

        `swing_start_z` is the (world) height of the tread the swing foot left, `hip_height` the
        present hip height above the stance ankle, `front_ankle_z` (double support) the front
        ankle's height above the stance ankle, `destination` the tread the swing foot aims at
        ("here" or "ahead"; "behind": a step back onto the stance tread, behind the stance foot;
        None: by `LANDING_ROOM_M`).
        """
        st = self.settings
        x0, z0 = reading.stance_x, reading.stance_z
        rel_x = lambda x: float(np.clip(x - x0, -FAR, FAR))
        here_end = rel_x(reading.here_end_x)
        here = self.tread_below_end(reading.here_end_x, reading.here_z)
        here_start = rel_x(here.x_start) if here is not None and np.isfinite(here.x_start) else -FAR
        previous = self._tread_before(here.x_start if here is not None else -np.inf)
        z_prev = (previous.z - z0) if previous is not None else 0.0
        if here_start <= -FAR + 1e-9:
            z_prev = 0.0
        z_ahead = reading.ahead_z - z0
        x_ahead = rel_x(reading.ahead_x)
        x_ahead_end = rel_x(reading.ahead_x + reading.ahead_depth)
        # destination of the swing foot: the stance tread if it has room for a step, else the next
        if destination is None:
            destination = "here" if self.has_room_for_a_step(reading) else "ahead"
        same_tread = destination in ("here", "behind")
        backward = destination == "behind"
        if backward:  # the heel window (heel_window) is then step_back_window's
            dest = (0.0, here_start, self.foot_length)
        elif same_tread:
            dest = (0.0, 0.0, here_end)
        else:
            dest = (z_ahead, x_ahead, x_ahead_end)
        none = (NO_CORNER_Z, -FAR, -FAR)
        obstacles = [(z_prev, -FAR, here_start) if here_start > -FAR + 1e-9 else none,
                     none if same_tread else (0.0, here_start, here_end),
                     (z_ahead, x_ahead, x_ahead_end) if same_tread else none]
        # y0 of the lift half of (12)-(13): the higher of the tread the swing foot left and the
        # stance tread (ascending, the foot must be above the stance tread before it moves on)
        y_start = max((swing_start_z - z0) if swing_start_z is not None else 0.0, 0.0)
        # (14) keeps a swing shank behind a corner: a step back meets no corner on its way
        corner1_z = 0.0 if z_prev < -1e-6 and not backward else NO_CORNER_Z
        corner2_z = z_ahead if z_ahead > 1e-6 else NO_CORNER_Z
        if front_ankle_z is not None:  # (11) is a double-support constraint in the paper
            low = st.hip_height_min_m + min(0.0, front_ankle_z)
            high = st.hip_height_max_m + max(0.0, front_ankle_z)
        elif st.single_support_hip_band:  # (11) in single support too, widened towards the
            # destination tread (the hip follows the foot up or down the stairs)
            low = st.hip_height_min_m + min(0.0, dest[0])
            high = st.hip_height_max_m + max(0.0, dest[0])
        else:  # single support: only a safety floor above the plant's fall height
            low, high = HIP_FLOOR_M, 10.0
        # widened towards a lower tread the band must not reach the plant's fall height (0.6 m):
        # it stays above the single-support safety floor
        low = max(low, HIP_FLOOR_M)
        # a funnel: if the hip is outside the band now, the band starts where it is
        low = min(low, hip_height - 0.005)
        high = max(high, hip_height + 0.005)
        descending = dest[0] < -1e-3 and st.stair_swing_rules
        values = {
            "dest_z": dest[0], "dest_lo": dest[1], "dest_hi": dest[2],
            "y_start": y_start, "h_apex": max(y_start, dest[0], 0.0) + st.swing_apex_m,
            "corner1_x": here_start, "corner1_z": corner1_z,
            "corner2_x": x_ahead, "corner2_z": corner2_z,
            "hip_low": low, "hip_high": high,
            # descending: the halves of (12)-(13) switch once the heel is past the nose, (12) scales
            # with max(v_COM, a floor) and its push fades before the window's end (docs/nmpc.md 4b)
            "x_switch": (dest[1] + st.edge_margin_m
                         if descending else 0.0),
            "swing_v_floor": DESCENDING_SWING_SPEED_MPS if descending else 0.0,
            "swing_room": DESCENDING_SWING_ROOM_M if descending else 0.0,
            "direction": -1.0 if backward else 1.0, "front_relief": 0.0,
        }
        for i, (z, lo, hi) in enumerate(obstacles, start=1):
            values.update({f"obs{i}_z": z, f"obs{i}_lo": lo, f"obs{i}_hi": hi})
        return values

    def tread_below_end(self, x_end: float, z: float) -> Tread | None:
        for tread in self.treads:
            if abs(tread.x_end - x_end) < 1e-6 and abs(tread.z - z) < 1e-6:
                return tread
        return None

    def _tread_before(self, x_start: float) -> Tread | None:
        if not np.isfinite(x_start):
            return None
        for tread in self.treads:
            if abs(tread.x_end - x_start) < 1e-6:
                return tread
        return None

    def get_state(self) -> list[tuple[float, float, float]]:
        return [(t.z, t.x_start, t.x_end) for t in self.treads]

    def set_state(self, state) -> None:
        self.treads = [Tread(*item) for item in state]
