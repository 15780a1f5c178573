"""Named layouts of the NMPC's NLP: its parameter vector P and its groups of constraint rows."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from biped_cosim.components.controller.touchdown import IMPACT_AHEAD_MAP_SIZE, TOUCHDOWN_MAP_SIZE
from biped_cosim.core import rbf
from biped_cosim.core.robot import PARAMETER_VECTOR_SIZE, table2_limits_rad

#: Terrain and swing data of the NLP, relative to the stance ankle (m). See `TerrainView`.
TERRAIN_NAMES = (
    # three obstacle treads the swing foot must stay above (or beside): height, span
    "obs1_z", "obs1_lo", "obs1_hi", "obs2_z", "obs2_lo", "obs2_hi", "obs3_z", "obs3_lo", "obs3_hi",
    # the destination tread: the predicted foot may pass below its surface only inside its span
    "dest_z", "dest_lo", "dest_hi",
    "y_start", "h_apex",  # (12)-(13): y0 of the lift half (y0 of the landing half is dest_z), H_m
    "corner1_x", "corner1_z", "corner2_x", "corner2_z",  # up-step corners (z = -10 when none)
    "hip_low", "hip_high",  # the band (11) for this step
    "v_ref", "w_v",  # the COM-velocity progress term
    "w_f", "xi_offset",  # the foothold term: swing heel -> capture point + offset on the tread
    "w_td",  # the touchdown term: linear in the swing heel's height above the destination
    "lift_flag",  # 1: the swing foot rests on its tread now (it may not be pressed into it)
    "td_enable",  # 1: the touchdown-compatibility rows are on (smoothly, as the heel nears it)
    "x_switch",  # where the lift and landing halves of (12)-(13) switch (0: the stance ankle x_b)
    "swing_v_floor",  # (12) uses max(v_COM, this) (descending; 0: the paper's (12))
    "swing_room",  # descending: (12)'s lower bound fades over this distance before the window's end
    "direction",  # +1: the swing steps forward; -1: a step back, (12)-(13) and the landing mirrored
    "front_relief",  # double support: the front foot's least load is lowered by this (/ weight)
)


class ParameterLayout:
    """Where each named quantity sits in the NLP's parameter vector."""

    def __init__(self):
        self.slices: dict[str, slice] = {}
        offset = 0
        for name, size in (("theta", 5), ("theta_dot", 5), ("model", PARAMETER_VECTOR_SIZE),
                           *((n, 1) for n in TERRAIN_NAMES), ("touchdown", TOUCHDOWN_MAP_SIZE),
                           ("theta_low", 5), ("theta_high", 5), ("network", rbf.NETWORK_SIZE),
                           ("impact_ahead", IMPACT_AHEAD_MAP_SIZE)):
            self.slices[name] = slice(offset, offset + size)
            offset += size
        self.size = offset

    def pack(self, theta, theta_dot, model, terrain: dict[str, float],
             touchdown: np.ndarray | None = None, limits=None, network=None) -> np.ndarray:
        """`limits`: (low, high) joint-angle limits (rad) of the prediction (default: Table 2);
        `network`: the identifier's RBF network (rbf.LAYOUT; used by the "rbf" predictor only)."""
        vector = np.zeros(self.size)
        if network is not None:
            vector[self.slices["network"]] = network
        if touchdown is not None:
            vector[self.slices["touchdown"]] = touchdown
        if limits is None:
            limits = table2_limits_rad()
        vector[self.slices["theta_low"]], vector[self.slices["theta_high"]] = limits
        vector[self.slices["theta"]] = theta
        vector[self.slices["theta_dot"]] = theta_dot
        vector[self.slices["model"]] = model
        missing = [n for n in TERRAIN_NAMES if n not in terrain]
        if missing:
            raise KeyError(f"terrain parameters missing: {missing}")
        for name in TERRAIN_NAMES:
            vector[self.slices[name]] = terrain[name]
        return vector

    def symbol(self, P, name):
        return P[self.slices[name]]


LAYOUT = ParameterLayout()


@dataclass(frozen=True)
class ConstraintBlock:
    """A named group of rows of g: rows [start, stop), at node or stage `index`."""

    name: str
    start: int
    stop: int
    index: int
    soft: bool
