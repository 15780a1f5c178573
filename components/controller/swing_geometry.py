"""The smooth swing-leg constraints (12)-(15) and the terrain clearances, as CasADi expressions.

Kept apart from the OCP so that tests can evaluate each constraint at known states. Positions are
relative to the stance ankle (x forward, z up, m); every IF of the paper is written smooth.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from biped_cosim.components.controller.settings import SMOOTHING_M, SWITCH_WIDTH_M, NmpcSettings

# the landing funnel (landing_funnel) and the landing clearance (landing_clearance)
LANDING_FREE_SPEED_MPS = 3.0  # bound on the heel's horizontal speed at the funnel's top
LANDING_VELOCITY_RATIO = 0.3  # at touchdown |heel xdot| <= this times its descent speed
LANDING_HEIGHT_M = 0.01  # the foot comes this close to its destination only over its window
STEP_UP_M = 0.01  # m: a destination this much above y0 of the lift half is a step up


def smooth_max(a, b, eps):
    """A smooth lower bound of max(a, b): exact at |a - b| >> eps, never above max."""
    return 0.5 * (a + b + ca.sqrt((a - b) ** 2 + eps ** 2)) - 0.5 * eps


def smooth_min(a, b, eps):
    """A smooth upper bound of min(a, b) (mirror of smooth_max)."""
    return -smooth_max(-a, -b, eps)


def logistic(x, width):
    return 0.5 * (1.0 + ca.tanh(x / (2.0 * width)))


class SwingGeometry:
    """The SMOOTH swing-leg constraints (12)-(15) and the terrain clearance, as CasADi expressions.

    Kept separate so that tests can evaluate each constraint at known states.
    """

    def __init__(self, settings: NmpcSettings, foot_length: float):
        self.settings = settings
        self.foot_length = foot_length

    @staticmethod
    def _sine_factor(y_e, y0, h_apex):
        """(r clipped below at 0, sin(pi/2 r) with r clipped to [0, 1]), r = (y_e - y0)/(H_m - y0):
        the height factor of (12)-(13), smooth."""
        low = smooth_max((y_e - y0) / ca.fmax(h_apex - y0, 1e-3), 0.0, 0.05)
        return low, ca.sin(0.5 * np.pi * smooth_min(low, 1.0, 0.05))

    def envelope_height(self, y_e, x_e, terrain):
        """The sin(pi (y_e - y0) / (2 (H_m - y0))) factors of (12), (13)-lift and (13)-landing, and
        the switch between the halves.

        y0 switches smoothly from the tread left to the destination tread at x_e = x_b. The ratio
        r = (y_e - y0)/(H_m - y0) is clipped smoothly to [0, 1] (the horizontal envelope stays
        fully open above H_m instead of closing again); below y0 all are 0. With
        `stair_swing_rules`, (12)'s factor uses y0 = the destination's height in both halves when
        the destination is `STEP_UP_M` above the lift half's y0 (a step up: the foot rises above
        the higher tread before it moves on).
        """
        d = terrain.get("direction", 1.0)
        switch = logistic(d * (x_e - terrain.get("x_switch", 0.0)), SWITCH_WIDTH_M)
        y0 = terrain["y_start"] + (terrain["dest_z"] - terrain["y_start"]) * switch
        low, s12 = self._sine_factor(y_e, y0, terrain["h_apex"])
        s12_horizontal = s12
        if self.settings.stair_swing_rules:  # stepping up, (12) opens above the destination
            y0_up = ca.if_else(terrain["dest_z"] > terrain["y_start"] + STEP_UP_M,
                               terrain["dest_z"], y0)
            s12_horizontal = self._sine_factor(y_e, y0_up, terrain["h_apex"])[1]
        # (13): the landing half uses the paper's sin (clipped at H_m); in the lift half the rise
        # requirement fades out just above H_m (zero at 1.25 H_m), so H_m is the swing's maximum
        # height instead of the foot being driven up to twice it
        fade = smooth_max(1.0 - smooth_max(low - 1.0, 0.0, 0.05) / 0.25, 0.0, 0.05)
        cap = y0 + 1.4 * (terrain["h_apex"] - y0) - y_e  # H_m is the swing's maximum height
        return s12_horizontal, s12 * fade, s12, switch, cap

    def heel_window(self, terrain):
        """(low, high): the x range of the swing heel's landing on the destination tread, the
        whole foot on it by two edge margins at each end; on a tread shorter than the foot plus
        four margins both are its middle."""
        margin, w = self.settings.edge_margin_m, self.foot_length
        mid = 0.5 * (terrain["dest_lo"] + terrain["dest_hi"] - w)
        return (ca.fmin(terrain["dest_lo"] + 2 * margin, mid),
                ca.fmax(terrain["dest_hi"] - w - 2 * margin, mid))

    def over_destination(self, x_e, terrain):
        """~1 once the heel x_e is over the destination tread from the side it comes from: past
        dest_lo stepping forward; behind the heel window's high end stepping back (direction -1),
        smooth (logistic)."""
        if "direction" not in terrain:  # forward only
            return logistic(x_e - terrain["dest_lo"], SWITCH_WIDTH_M)
        d = terrain["direction"]
        near = 0.5 * (1.0 + d) * terrain["dest_lo"] + 0.5 * (1.0 - d) * self.heel_window(
            terrain)[1]
        return logistic(d * (x_e - near), SWITCH_WIDTH_M)

    def velocity_envelopes(self, swing_ankle, swing_velocity, com_vx, terrain, to_target=None):
        """(12) and (13) as rows >= 0: [xdot - b_min v s, b_max v s - xdot, lift, landing, and the
        height cap y_e <= y0 + 1.4 (H_m - y0)]. `to_target` (m): how far the foothold target is
        ahead of the heel (descending, (12)'s push fades before it).

        (13) is read with the landing bound NEGATIVE (the paper's text: "during landing it should be
        negative"): behind the stance ankle ydot >= delta sin(pi|x_e - x_b|) s, ahead of it
        ydot <= -delta sin(pi|x_e - x_b|) s, with x in metres as printed. The two halves switch by
        an additive relaxation weighted by a logistic of x_e - x_b; the landing bound itself is
        switched in (logistic) once the heel is over the destination tread.

        A step back (`direction` = -1) mirrors x: the foot moves back within the envelope (12)
        scaled by -v_COM, rises ahead of the stance ankle and comes down behind it.
        """
        st = self.settings
        x_e, y_e = swing_ankle[0], swing_ankle[1]
        xdot, ydot = swing_velocity[0], swing_velocity[1]
        s12, s_lift, s_land, switch, cap = self.envelope_height(y_e, x_e, terrain)
        beta_min = st.beta_min
        # descending: (12) may scale with max(v_COM, a speed floor) instead of v_COM, so that a COM
        # held back does not freeze the foot (swing_v_floor = 0: the paper's (12))
        floor = terrain.get("swing_v_floor", 0.0)
        speed = com_vx + ca.sign(floor) * smooth_max(floor - com_vx, 0.0, 0.01)
        room = terrain.get("swing_room", 0.0)
        if "swing_room" in terrain:  # descending: no forward push past the lower tread's window
            # nor past the foothold target (a foot still high above a much lower tread would be
            # pushed on past it while it comes down, and land far ahead of the COM)
            ahead = self.heel_window(terrain)[1] - x_e
            if to_target is not None:  # or before the foothold target, whichever comes first
                ahead = smooth_min(ahead, to_target, SMOOTHING_M)
            # the push fades between the nose gate (x_switch: the heel may come down past it) and
            # that stop, over at most `room`: it carries the heel past the gate
            span = smooth_max(smooth_min(room, ahead + x_e - terrain["x_switch"], SMOOTHING_M),
                              0.005, SMOOTHING_M)  # >= 2.5 mm
            fade = smooth_min(smooth_max(ahead / span, 0.0, 0.05), 1.0, 0.05)
            beta_min = beta_min * ca.if_else(room > 0.0, fade, 1.0)
        d = terrain.get("direction", 1.0)
        horizontal_low = d * xdot - beta_min * d * speed * s12
        horizontal_high = st.beta_max * d * speed * s12 - d * xdot
        # sin(pi |dx|) * sign as sin(pi dx): behind (dx < 0) the bound is +delta |sin|,
        # ahead -delta |sin|
        bound = -st.delta * ca.sin(np.pi * d * x_e) * s_land
        relax = 3.0  # m/s: switches a half off
        lift = ydot + st.delta * ca.sin(np.pi * d * x_e) * s_lift + relax * switch
        # the landing bound applies once the heel is over the destination tread (before, e.g. over
        # the stance tread when descending, the foot must first clear that tread's nose)
        over_destination = self.over_destination(x_e, terrain)
        landing = bound * over_destination - ydot + relax * (1.0 - switch)
        return ca.vertcat(horizontal_low, horizontal_high, lift, landing, cap)

    def landing_funnel(self, swing_ankle, swing_velocity, terrain):
        """Two rows >= 0 that make the foot come down steeply onto its destination tread: over it
        (heel past dest_lo) and within `landing_funnel_height_m` of its surface, the heel's
        horizontal speed is bounded by `LANDING_FREE_SPEED_MPS` times its height fraction plus
        `LANDING_VELOCITY_RATIO` times its descent speed, so at touchdown |xdot| <= ratio (-zdot).
        A foot landing while sliding forward gives an impact impulse outside the friction cone
        (the pinned map (4) stops the foot in one instant; docs/nmpc.md 4e)."""
        st = self.settings
        eps = SMOOTHING_M
        x_e, y_e = swing_ankle[0], swing_ankle[1]
        xdot, ydot = swing_velocity[0], swing_velocity[1]
        fraction = smooth_min(smooth_max((y_e - terrain["dest_z"]) / st.landing_funnel_height_m,
                                         0.0, 0.05), 1.0, 0.05)
        over = self.over_destination(x_e, terrain)
        bound = (LANDING_FREE_SPEED_MPS * (1.0 - over * (1.0 - fraction))
                 + LANDING_VELOCITY_RATIO * smooth_max(-ydot, 0.0, eps))
        return ca.vertcat(bound - xdot, bound + xdot)

    def point_clearance(self, point, z_tread, x_low, x_high, height=0.0):
        """>= 0 when `point` is `height` above the tread [x_low, x_high] x {z_tread} or beside it
        (by the edge margin): smax(z - z_t - height, x_low - m - x, x - x_high - m)."""
        st = self.settings
        eps = SMOOTHING_M
        value = point[1] - z_tread - height
        if x_low is not None:
            value = smooth_max(value, x_low - st.edge_margin_m - point[0], eps)
        if x_high is not None:
            value = smooth_max(value, point[0] - x_high - st.edge_margin_m, eps)
        return value

    def shank_corner_clearance(self, ankle, knee, corner_x, corner_z):
        """(14) for a shank: where the shank line crosses the corner's height it must be behind the
        corner by the margin, unless the ankle is above the corner. >= 0 means clear.

        x_at = x_ankle + (x_knee - x_ankle) (z_c - z_ankle) / (z_knee - z_ankle) is the shank's x at
        the corner height (conservative when the knee is below the corner)."""
        st = self.settings
        rise = ca.fmax(knee[1] - ankle[1], 0.05)
        x_at = ankle[0] + (knee[0] - ankle[0]) * (corner_z - ankle[1]) / rise
        return smooth_max(corner_x - st.edge_margin_m - x_at, ankle[1] - corner_z, SMOOTHING_M)

    def landing_clearance(self, heel, toe, z_tread, x_low, x_high, sweep=0.0):
        """Rows >= 0 that keep the landing on the destination tread: within `edge_margin_m` of its
        near edge (riser or nose, at x_low) the heel, and the toe until the heel is past that zone,
        must be `LANDING_HEIGHT_M` above its surface (so the foot neither lands on the edge nor
        short of it, whole sole on the tread), and the toe may come
        that low only behind its far end (x_high) by the margin. Away from these zones the
        destination tread does not constrain the foot (the predicted foot may pass below its
        surface: that is the touchdown).

        `sweep` (m, >= 0) widens the zone past the edge: the distance the foot moves forward in one
        interval, so that two nodes on either side of the zone cannot hide a path through the
        edge (the rows hold at the nodes only)."""
        st = self.settings
        eps, m, h = SMOOTHING_M, st.edge_margin_m, LANDING_HEIGHT_M
        rows = []
        for point in (heel, toe):
            # the zone ends once the HEEL is past it: a toe over the tread with the heel still
            # short of the edge would set the sole down on the edge
            outside_edge = smooth_max(x_low - m - point[0], heel[0] - x_low - m - sweep, eps)
            rows.append(smooth_max(point[1] - z_tread - h, outside_edge, eps))
        rows.append(smooth_max(toe[1] - z_tread - h, x_high - m - toe[0], eps))
        return rows

    def swing_clearances(self, swing_ankle, swing_knee, terrain, swing_velocity=None):
        """Rows >= 0: the swing heel and toe above (or beside) the three obstacle treads, above or
        inside the destination tread (so the whole foot lands on it), and the swing shank behind
        the up-step corners (14); (15), the nose of a down step, is the obstacle row of the tread
        being left."""
        w = self.foot_length
        heel = swing_ankle
        toe = swing_ankle + ca.vertcat(w, 0)
        rows = []
        for i in (1, 2, 3):
            z, lo, hi = terrain[f"obs{i}_z"], terrain[f"obs{i}_lo"], terrain[f"obs{i}_hi"]
            # touching a tread that is not the destination AHEAD of the stance ankle would be a
            # touchdown on the wrong tread (the plant's touchdown guard is armed there): a
            # vertical clearance there; behind the stance ankle only no penetration (the foot may
            # start on that tread)
            for point in (heel, toe):
                height = 0.0 if i == 1 else self.settings.obstacle_clearance_m * logistic(
                    point[0], SWITCH_WIDTH_M)
                rows.append(self.point_clearance(point, z, lo, hi, height))
        # the edge zone is swept over one interval's forward travel: the rows hold at the nodes
        # only, and two nodes on either side of a narrow zone would hide a path through the edge
        sweep = 0.0
        if swing_velocity is not None:
            sweep = smooth_max(swing_velocity[0], 0.0, SMOOTHING_M) * self.settings.dt
        rows += self.landing_clearance(heel, toe, terrain["dest_z"], terrain["dest_lo"],
                                       terrain["dest_hi"], sweep)
        for cx, cz in (("corner1_x", "corner1_z"), ("corner2_x", "corner2_z")):
            rows.append(self.shank_corner_clearance(swing_ankle, swing_knee, terrain[cx],
                                                    terrain[cz]))
        return ca.vertcat(*rows)
