"""The rigid model's assumptions, as margins that a hybrid simulation checks while it integrates.

Shared by every plant backend (the hand-derived `biped_cosim.core.hybrid_plant` and, later, the
Drake-backed one): a backend builds a `ContactSample` (world-frame positions, the feet's ground
forces, the stance ankle torque) at each integrator output point and asks `assumption_margins` for
the margins. Every margin is >= 0 while its assumption holds and changes sign where it breaks, so a
backend can also use them as witness (event) functions to locate the instant of a violation.
`describe_violation` turns the first violated margin into the fall reason (what, where, when).

What is checked (docs/plant.md has the table):
- each ankle-actuated foot (the stance foot; the rear foot in double support): its centre of
  pressure inside [heel, toe] (else it would tip), written as moments so that it stays continuous
  when the load vanishes: heel `-u1 >= 0`, toe `w F_z + u1 >= 0`;
- its normal force > 0 in single support (else it would lift; in double support the rear foot's
  normal force reaching zero is the lift-off event, not a fall);
- |F_x| <= mu F_z (else it would slip); the same for the passive front foot in double support
  (whose centre of pressure is its heel by construction, so it has no tipping check);
- the hip at least `min_hip_height` above the stance tread;
- every link (stance shank, stance thigh, torso up to the head, swing thigh, swing shank) and the
  swing foot's sole [ankle, ankle + w] clear of the solid (risers, stair edges, treads below);
- at touchdown: the impact impulse pushing into the ground and inside the friction cone, and the
  landing sole supported by one tread (`classify_landing`: the heel on it and at least
  `min_sole_on_tread` of the sole; the stance foot's support polygon is then `sole_support`);
- the unilateral contacts (`impact_model = "unilateral"`, docs/plant.md): `resolve_impact`
  decides whether an impact keeps the rear foot down or releases it; a front normal force
  reaching zero in double support is then a lift-off event (the backends' witness), not a margin.

Tolerances (`CheckSettings`): a foot may carry up to `force_tolerance` N outside its friction cone
(and `force_tolerance * w` N m of ankle moment outside its foot), so that a load vanishing at
lift-off is not reported as a slip of the last newton; geometry may penetrate by
`penetration_tolerance` m; a landing counts as on a tread within `contact_tolerance` m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from biped_cosim.core.terrain import Terrain

SINGLE_SUPPORT = 0
DOUBLE_SUPPORT = 1
IMPACT_MODELS = ("unilateral", "paper")
#: s: the longest impact duration accepted (a touchdown is over within a few tens of ms)
MAX_IMPACT_DURATION_S = 0.05
#: s: the controller's default impact duration (components/controller/settings.py): the median of
#: Drake's compliant touchdowns of the README demo at DRAKE_DEFAULT_STIFFNESS_NPM (docs/plant.md)
DEFAULT_IMPACT_DURATION_S = 0.007
#: impact_duration_s: this value (the default) means "from the sole's stiffness" (`impact_duration`)
FROM_STIFFNESS = -1.0
#: N/m: the sole's contact stiffness that Drake's MultibodyPlant gives this robot by default (its
#: weight over the default penetration allowance, MultibodyPlantConfig.penetration_allowance 1 mm)
DRAKE_DEFAULT_STIFFNESS_NPM = 4.86e5

#: Link segments as (name, lower point, upper point) over the point names of `ContactSample.points`.
LINK_SEGMENTS = (
    ("stance shank", "stance_ankle", "knee_stance"),
    ("stance thigh", "knee_stance", "hip"),
    ("torso (hip to head)", "hip", "head"),
    ("swing thigh", "hip", "knee_swing"),
    ("swing shank", "knee_swing", "swing_ankle"),
)


@dataclass(frozen=True)
class CheckSettings:
    """Limits and tolerances of the checks (SI units)."""

    friction_coefficient: float = 0.8
    min_hip_height: float = 0.6
    foot_length: float = 0.2
    force_tolerance: float = 1.0
    penetration_tolerance: float = 1e-4
    contact_tolerance: float = 1e-6
    impulse_tolerance: float = 1e-9
    #: "unilateral": the ground pushes, never pulls (rear foot released at an impact where it
    #: would be pulled, a foot leaves in double support where its normal force reaches zero);
    #: "paper": both feet pinned at an impact (map (4)), a front normal force reaching zero is a
    #: fall
    impact_model: str = "unilateral"
    #: s, "unilateral" only: how long a touchdown's impact lasts on the contact. Over it the load
    #: that the stance foot carried just before the touchdown acts with the impact's impulse, so
    #: the rear foot stays down where P_rear + duration F_rear- pushes (docs/plant.md, "The
    #: impact's duration"). FROM_STIFFNESS (-1, the default): the quarter period of the sole's
    #: spring `contact_stiffness_npm` under the landing ankle's effective mass (`impact_duration`);
    #: 0: an instant, the rigid limit of map (4); > 0: this fixed duration
    impact_duration_s: float = FROM_STIFFNESS
    #: N/m, "unilateral" with impact_duration_s = FROM_STIFFNESS: the sole's contact stiffness
    contact_stiffness_npm: float = DRAKE_DEFAULT_STIFFNESS_NPM
    #: least fraction of the sole that must rest on the tread at a landing (1.0: the whole sole);
    #: the heel (the ankle) must always be on it, so only the toe may overhang a tread's end
    min_sole_on_tread: float = 1.0

    def __post_init__(self):
        if self.impact_model not in IMPACT_MODELS:
            raise ValueError(f'impact_model must be one of {IMPACT_MODELS}, got '
                             f'{self.impact_model!r}')
        if not (self.impact_duration_s == FROM_STIFFNESS or (
                math.isfinite(self.impact_duration_s)
                and 0.0 <= self.impact_duration_s <= MAX_IMPACT_DURATION_S)):
            raise ValueError(f"impact_duration_s must be in [0, {MAX_IMPACT_DURATION_S:g}] s or "
                             f"{FROM_STIFFNESS:g} (from contact_stiffness_npm), got "
                             f"{self.impact_duration_s!r}")
        if not (math.isfinite(self.contact_stiffness_npm) and self.contact_stiffness_npm > 0.0):
            raise ValueError(f"contact_stiffness_npm must be > 0 N/m, got "
                             f"{self.contact_stiffness_npm!r}")
        if not 0.0 < self.min_sole_on_tread <= 1.0:
            raise ValueError(f"min_sole_on_tread must be in (0, 1], got {self.min_sole_on_tread!r}")

    @property
    def unilateral(self) -> bool:
        return self.impact_model == "unilateral"

    def impact_duration(self, effective_mass_kg: float) -> float:
        """How long a touchdown's impact lasts (s): 0 for "paper" (map (4), instant); a fixed
        `impact_duration_s` >= 0; else (FROM_STIFFNESS) the quarter period (pi / 2) sqrt(m / k) of
        the sole's spring k = `contact_stiffness_npm` under the landing ankle's vertical effective
        mass m (kg, `effective_mass_z`), at most MAX_IMPACT_DURATION_S."""
        if not self.unilateral:
            return 0.0
        if self.impact_duration_s != FROM_STIFFNESS:
            return self.impact_duration_s
        quarter = 0.5 * math.pi * math.sqrt(max(float(effective_mass_kg), 0.0)
                                            / self.contact_stiffness_npm)
        return min(quarter, MAX_IMPACT_DURATION_S)


@dataclass(frozen=True)
class ContactSample:
    """What the checks need at one instant (world frame, m, N, N m).

    `points` maps stance_ankle, knee_stance, hip, head, knee_swing, swing_ankle to (x, z).
    `stance_force` is the ground's force (F_x, F_z) on the stance foot (the rear one in double
    support), `front_force` the one on the front foot (zeros in single support),
    `stance_ankle_torque` the stance ankle's joint torque u1 (the foot receives -u1).
    `stance_tread_z` is the height of the tread under the stance foot.
    """

    t: float
    phase: int
    points: dict
    stance_force: tuple[float, float]
    front_force: tuple[float, float]
    stance_ankle_torque: float
    stance_tread_z: float
    #: the stance foot's support (the part of its sole on its tread) as offsets from its ankle
    #: (m); None: the whole sole [0, foot_length]
    stance_support: tuple[float, float] | None = None


def sole_support(terrain: Terrain, ankle_x: float, foot_length: float) -> tuple[float, float]:
    """The part of a sole [ankle_x, ankle_x + w] resting on the tread under its heel, as offsets
    from the ankle (m): (0, w) when the whole sole is on it, (0, tread end - ankle_x) when the toe
    overhangs the tread's end (a landing with min_sole_on_tread < 1)."""
    end = terrain.tread_at(ankle_x).x_end - float(ankle_x)
    return (0.0, foot_length if end >= foot_length else float(end))


def _support(sample: ContactSample, foot_length: float) -> tuple[float, float]:
    return sample.stance_support if sample.stance_support is not None else (0.0, foot_length)


def _tipping_moments(sample: ContactSample, foot_length: float) -> tuple[float, float]:
    """The stance foot's moment margins (N m) about its heel and its toe (the support's ends):
    >= 0 while the centre of pressure is on that side of the edge."""
    fz, u1 = sample.stance_force[1], sample.stance_ankle_torque
    back, front = _support(sample, foot_length)
    return -u1 - back * fz, front * fz + u1


def stance_cop_x(sample: ContactSample, min_load_n: float = 0.0) -> float:
    """x of the stance foot's centre of pressure (m); nan while the foot carries at most
    `min_load_n` (N; the checks' force_tolerance): -u1 / F_z of a nearly unloaded foot is no
    centre of pressure (at a fall's event it reached -4.7e12 m)."""
    fz = sample.stance_force[1]
    if not fz > max(min_load_n, 0.0):
        return math.nan
    return sample.points["stance_ankle"][0] - sample.stance_ankle_torque / fz


def zmp_margin(sample: ContactSample, foot_length: float, min_load_n: float = 1.0) -> float:
    """Smallest distance of the stance foot's centre of pressure to its heel or toe (m).

    Negative when outside the foot; -1.0 (a flag value) when the foot carries no load. It is the
    smaller moment margin about the heel and the toe (N m) over F_z; below `min_load_n` (N; the
    checks' force_tolerance) over min_load_n instead: the CoP -u1/F_z of a nearly unloaded foot is
    not defined (at a fall's event it reached -4.7e12 m), so the distance shrinks with the load
    and keeps its sign (inside or outside).
    """
    fz = sample.stance_force[1]
    if not fz > 0.0:
        return -1.0
    return min(_tipping_moments(sample, foot_length)) / max(fz, min_load_n) + 0.0  # no -0.0


def assumption_margins(sample: ContactSample, terrain: Terrain,
                       settings: CheckSettings) -> dict[str, float]:
    """Every assumption's margin at `sample` (>= 0 while it holds), by check name."""
    w = settings.foot_length
    mu = settings.friction_coefficient
    eps_f = settings.force_tolerance
    eps_m = settings.force_tolerance * w
    eps_x = settings.penetration_tolerance
    fx, fz = sample.stance_force
    heel, toe = _tipping_moments(sample, w)
    margins = {
        "stance_heel": heel + eps_m,
        "stance_toe": toe + eps_m,
        "stance_friction": mu * fz - abs(fx) + eps_f,
    }
    if sample.phase == SINGLE_SUPPORT:
        margins["stance_normal"] = fz
    else:
        lx, lz = sample.front_force
        if not settings.unilateral:  # unilateral: the front foot's lift-off is an event, not a fall
            margins["front_normal"] = lz
        margins["front_friction"] = mu * lz - abs(lx) + eps_f
    p = sample.points
    margins["hip_height"] = p["hip"][1] - sample.stance_tread_z - settings.min_hip_height
    for name, lower, upper in LINK_SEGMENTS:
        margins[name] = terrain.segment_clearance(p[lower], p[upper]) + eps_x
    if sample.phase == SINGLE_SUPPORT:
        ankle = p["swing_ankle"]
        margins["swing foot"] = terrain.segment_clearance(ankle, (ankle[0] + w, ankle[1])) + eps_x
    return margins


#: When several assumptions fail at the same instant, the reason names them in this order (the
#: loss of a contact explains its slip and tipping, a slip explains a tipping, and so on).
PRIORITY = ("stance_normal", "front_normal", "stance_friction", "front_friction", "stance_heel",
            "stance_toe", "swing foot", "swing shank", "swing thigh", "stance shank",
            "stance thigh",
            "torso (hip to head)", "hip_height")


def violated(margins: dict[str, float]) -> list[str]:
    """Names of the violated margins (< 0 or nan), most fundamental first (`PRIORITY`)."""
    bad = [name for name, value in margins.items() if not value >= 0.0]
    order = {name: i for i, name in enumerate(PRIORITY)}
    return sorted(bad, key=lambda name: order.get(name, len(order)))


def first_violation(margins: dict[str, float]) -> str | None:
    """The most fundamental violated margin (see `PRIORITY`), or None when all hold."""
    bad = violated(margins)
    return bad[0] if bad else None


#: s: how far past an assumption event its state is advanced to find a margin that jumps there
EVENT_PROBE_S = 1e-6


def violated_at_event(sample: ContactSample, margins: dict[str, float], probe: ContactSample,
                      probe_margins: dict[str, float]) -> tuple[list[str], ContactSample]:
    """The margins an assumption event broke, and the sample that shows it: those violated at the
    event, else those violated in `probe` (the state `EVENT_PROBE_S` after it), else the smallest.
    A margin that jumps (a sole whose toe crosses a riser below the tread above it) is located by
    the event finder on its positive side; without the probe the fall would be named after
    whichever other margin is smallest."""
    for names, shown in ((violated(margins), sample), (violated(probe_margins), probe)):
        if names:
            return names, shown
    return [min(margins, key=margins.get)], sample


def min_margin(margins: dict[str, float]) -> float:
    value = min(margins.values())
    return value if not any(math.isnan(v) for v in margins.values()) else -math.inf


def fall_reason(names: list[str], sample: ContactSample, terrain: Terrain,
                settings: CheckSettings) -> str:
    """The fall reason for the violated margins `names` (most fundamental first): the first one
    described, the others listed. Both backends word their falls with it."""
    reason = describe_violation(names[0], sample, terrain, settings)
    if len(names) > 1:
        reason += f" (also violated: {', '.join(names[1:])})"
    return reason


def describe_violation(name: str, sample: ContactSample, terrain: Terrain,
                       settings: CheckSettings) -> str:
    """A fall reason naming what failed, where and when."""
    w = settings.foot_length
    p = sample.points
    heel = p["stance_ankle"][0]
    fx, fz = sample.stance_force
    when = f"at t={sample.t:.4f} s"
    foot = "rear (stance) foot" if sample.phase == DOUBLE_SUPPORT else "stance foot"
    if name in ("stance_heel", "stance_toe"):
        cop = stance_cop_x(sample, settings.force_tolerance)
        where = (f"x={cop:.4f} m" if math.isfinite(cop) else
                 f"(ankle torque {sample.stance_ankle_torque:.3g} N.m with normal force "
                 f"{fz:.3g} N)")
        edge = "heel" if name == "stance_heel" else "toe"
        back, front = _support(sample, w)
        span = (f"foot spans [{heel:.4f}, {heel + w:.4f}] m" if (back, front) == (0.0, w) else
                f"its support (the sole on the tread) spans [{heel + back:.4f}, "
                f"{heel + front:.4f}] m")
        return (f"{foot} would tip: its centre of pressure {where} is past its {edge}, {span}, "
                f"{when}")
    if name == "stance_normal":
        return f"{foot} would lift off the ground: normal force {fz:.4g} N <= 0 {when} (flight)"
    if name == "stance_friction":
        return (f"{foot} would slip: |F_x| = {abs(fx):.4g} N > mu F_z = "
                f"{settings.friction_coefficient * fz:.4g} N at x={heel:.4f} m {when}")
    if name == "front_normal":
        return (f"front foot would lift in double support: normal force "
                f"{sample.front_force[1]:.4g} N <= 0 at x={p['swing_ankle'][0]:.4f} m {when}")
    if name == "front_friction":
        lx, lz = sample.front_force
        return (f"front foot would slip: |F_x| = {abs(lx):.4g} N > mu F_z = "
                f"{settings.friction_coefficient * lz:.4g} N at x={p['swing_ankle'][0]:.4f} m "
                f"{when}")
    if name == "hip_height":
        return (f"hip too low: {p['hip'][1] - sample.stance_tread_z:.4f} m above the stance tread "
                f"< min_hip_height {settings.min_hip_height:.4f} m {when}")
    if name == "swing foot":
        ankle = p["swing_ankle"]
        return (f"swing foot (sole from x={ankle[0]:.4f} to {ankle[0] + w:.4f} m at "
                f"z={ankle[1]:.4f} m) hit {_what_is_hit(terrain, ankle, (ankle[0] + w, ankle[1]))} "
                f"before a touchdown ahead of the stance foot {when}")
    for link, lower, upper in LINK_SEGMENTS:
        if name == link:
            a, b = p[lower], p[upper]
            kind = "swing leg" if "swing" in link else "body"
            return (f"{kind} collision: the {link} (from ({a[0]:.4f}, {a[1]:.4f}) to "
                    f"({b[0]:.4f}, {b[1]:.4f}) m) hit {_what_is_hit(terrain, a, b)} {when}")
    return f"assumption {name!r} violated {when}"


def _what_is_hit(terrain: Terrain, a, b) -> str:
    """'the riser at x=...', 'the stair edge at (...)' or 'the tread at z=...' for a penetrating
    segment."""
    lo, hi = sorted((float(a[0]), float(b[0])))
    for x in terrain.riser_xs():
        if lo < x < hi or (lo == hi == x):
            k = terrain.tread_index(x)
            top = max(terrain.treads[k].z, terrain.treads[k - 1].z)
            za = (a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0]) if b[0] != a[0]
                  else min(a[1], b[1]))
            if za < top:
                return f"the riser / stair edge at x={x:.4f} m (edge z={top:.4f} m)"
    for point in (a, b):
        tread = terrain.tread_at(point[0])
        if point[1] < terrain.height(point[0]):
            return (f"the tread at z={tread.z:.4f} m (x in [{tread.x_start:.4f}, "
                    f"{tread.x_end:.4f}] m)")
    return "the terrain"


# -- touchdown ---------------------------------------------------------------------------------
def classify_landing(terrain: Terrain, ankle, foot_length: float, tolerance: float,
                     min_sole_on_tread: float = 1.0) -> str | None:
    """None when a sole landing with its heel (ankle) at `ankle` rests on one tread, with at least
    `min_sole_on_tread` of its length on it (1.0: fully); otherwise why not: the toe ran into a
    riser, the heel is short of the tread (the sole rests on the stair edge; the passive ankle
    puts the foot's centre of pressure at its heel, so the heel must be supported whatever the
    fraction), the toe is past the tread's end by more than the fraction allows, or the sole is
    not on a tread at all."""
    x, z = float(ankle[0]), float(ankle[1])
    toe = x + foot_length
    heel_tread = terrain.tread_at(x)
    top = terrain.max_height(x, toe + tolerance)
    if top > z + tolerance:
        for riser in terrain.riser_xs():
            if x < riser <= toe + tolerance and terrain.height(riser) > z + tolerance:
                return (f"swing foot's toe hit the riser at x={riser:.4f} m (the tread beyond it "
                        f"at z={terrain.tread_at(riser).z:.4f} m is above the sole at z={z:.4f} m)")
        return f"swing foot (sole at z={z:.4f} m, heel x={x:.4f} m) hit the terrain"
    if abs(z - heel_tread.z) > tolerance:
        if abs(top - z) <= tolerance:
            higher = next(t for t in terrain.treads if abs(t.z - top) <= tolerance
                          and t.x_start <= toe and t.x_end > x)
            return (f"swing foot landed with its heel short of the tread at z={higher.z:.4f} m "
                    f"(heel x={x:.4f} m, tread starts at x={higher.x_start:.4f} m): the sole rests "
                    f"on the stair edge")
        return (f"swing foot touched down at z={z:.6f} m, not on the tread under it "
                f"(z={heel_tread.z:.4f} m)")
    if toe > heel_tread.x_end + tolerance:
        if min_sole_on_tread >= 1.0:
            return (f"swing foot landed with its toe past the tread's end (toe x={toe:.4f} m > "
                    f"tread end x={heel_tread.x_end:.4f} m): the sole is not fully supported")
        fraction = (heel_tread.x_end - x) / foot_length
        if fraction < min_sole_on_tread - tolerance / foot_length:
            return (f"swing foot landed with too little of the sole on the tread: its toe is past "
                    f"the tread's end (toe x={toe:.4f} m > tread end x={heel_tread.x_end:.4f} m), "
                    f"{fraction:.3f} of the sole on it < min_sole_on_tread {min_sole_on_tread:g}")
    return None


def impulse_violation(impulse, friction_coefficient: float, tolerance: float) -> str | None:
    """None when the touchdown impulse (P_x, P_z) (N s) pushes into the ground inside the cone."""
    px, pz = float(impulse[0]), float(impulse[1])
    if not pz >= -tolerance:
        return (f"touchdown impulse would have to pull on the ground: P_z = {pz:.4g} N.s < 0 "
                f"(the foot would bounce off)")
    if not abs(px) <= friction_coefficient * pz + tolerance:
        return (f"touchdown impulse outside the friction cone: |P_x| = {abs(px):.4g} N.s > "
                f"mu P_z = {friction_coefficient * pz:.4g} N.s (the foot would slip at impact)")
    return None


#: Upward speed (m/s) a released rear foot may miss by (round-off) before the impact is
#: inconsistent.
RELEASE_VELOCITY_TOLERANCE = 1e-9


@dataclass(frozen=True)
class ImpactOutcome:
    """What a touchdown impact does (SI units; impulses are the ground's on the feet).

    `released`: the rear (stance) foot leaves the ground at the impact (unilateral model), so
    single support on the new (front) foot follows; else both feet stay down (double support).
    `rear_impulse` is the pinned rear ankle's impulse over the impact (with its load over
    `impact_duration_s`; zeros when released), `rear_velocity` the
    released rear ankle's velocity after the impact (zeros when pinned). `violation`: the fall
    reason when the impact is not consistent with a ground that only pushes (None when it is).
    """

    released: bool
    theta_dot_plus: tuple
    front_impulse: tuple[float, float]
    rear_impulse: tuple[float, float]
    rear_velocity: tuple[float, float]
    violation: str | None


def effective_mass_z(mass_matrix, ankle_jacobian) -> float:
    """The vertical effective mass (kg) of a point with Jacobian J (2 x n) on a system of mass
    matrix M: 1 / (J M^-1 J^T)_zz, what the ground feels when that point lands."""
    jacobian = np.asarray(ankle_jacobian, float)
    mobility = jacobian @ np.linalg.solve(np.asarray(mass_matrix, float), jacobian.T)
    return float(1.0 / mobility[1, 1])


def resolve_impact(pinned, release, settings: CheckSettings, released_foot: str = "rear foot",
                   rear_load=(0.0, 0.0), effective_mass_kg: float = 0.0) -> ImpactOutcome:
    """The impact's complementarity with a unilateral rear contact.

    `pinned` = (theta_dot_plus, front impulse, rear impulse) of the impact with both feet pinned
    (map (4) and the rear ankle's reaction impulse); `release()` -> (theta_dot_plus, front
    impulse, rear ankle velocity) of the impact with the rear foot free (the extended model),
    called only when needed. "paper": always pinned (map (4)); only the front impulse is checked.
    "unilateral": pinned if the rear foot's impulse over the impact pushes inside its friction
    cone, with P = the pinned rear impulse + settings.impact_duration(`effective_mass_kg`) *
    `rear_load` (the ground's force (F_x, F_z) (N) on that foot just before the touchdown;
    `effective_mass_kg` the landing ankle's vertical effective mass (kg); an instant impact: P =
    the pinned impulse). Else released, which needs the rear foot to move up (v_z >= 0) and the
    front impulse to push inside its cone. Where P pushes outside the cone and the release is not
    consistent, the rear foot slips at the impact (a violation).
    """
    theta_dot, front, rear = pinned
    front = (float(front[0]), float(front[1]))
    duration = settings.impact_duration(effective_mass_kg)
    rear = (float(rear[0]) + duration * float(rear_load[0]),
            float(rear[1]) + duration * float(rear_load[1]))
    tol = settings.impulse_tolerance
    mu = settings.friction_coefficient
    if not settings.unilateral or rear[1] >= -tol:
        violation = impulse_violation(front, mu, tol)
        slips = settings.unilateral and not abs(rear[0]) <= mu * rear[1] + tol
        if violation is None and slips:
            violation = (f"{released_foot} would slip at the impact: |P_x| = {abs(rear[0]):.4g} "
                         f"N.s > mu P_z = {mu * rear[1]:.4g} N.s")
            # the ground cannot hold the rear foot still: it leaves instead where that is
            # consistent (it moves up, the front impulse inside its cone)
            released = _released_outcome(release(), rear, released_foot, mu, tol)
            if released.violation is None:
                return released
        return ImpactOutcome(False, tuple(float(v) for v in theta_dot), front, rear, (0.0, 0.0),
                             violation)
    return _released_outcome(release(), rear, released_foot, mu, tol)


def _released_outcome(released, pinned_rear, released_foot: str, mu: float,
                      tol: float) -> ImpactOutcome:
    """The impact with the rear foot free, from `released` = (theta_dot_plus, front impulse, rear
    ankle velocity); a violation where the rear foot would move into the ground or the front
    impulse leaves its cone (`pinned_rear`: the pinned rear impulse, for the message)."""
    theta_dot, front, velocity = released
    rear = pinned_rear
    front = (float(front[0]), float(front[1]))
    velocity = (float(velocity[0]), float(velocity[1]))
    violation = None
    if velocity[1] < -RELEASE_VELOCITY_TOLERANCE:
        violation = (f"impact with the {released_foot} neither pinned nor released: pinned, the "
                     f"ground would pull it (P_z = {rear[1]:.4g} N.s); released, it would move "
                     f"into the ground (v_z = {velocity[1]:.4g} m/s)")
    else:
        violation = impulse_violation(front, mu, tol)
    return ImpactOutcome(True, tuple(float(v) for v in theta_dot), front, (0.0, 0.0), velocity,
                         violation)


#: the words of a touchdown behind the stance ankle (events, fall reasons; plant.FALL_CODES)
BEHIND = "swing foot came down behind the stance foot"
#: s: after a rear-foot lift-off the touchdown witness behind the stance ankle is offset this long
LIFT_OFF_GRACE_S = 0.05


def touchdown_witness(terrain: Terrain, checks: CheckSettings, foot_length: float, stance_x: float,
                      ankle_x: float, ankle_z: float, front_lift_x: float | None = None,
                      just_lifted: bool = False) -> float:
    """The swing sole's clearance above the terrain under it (m). Ahead of the stance ankle: a
    step; behind it: a step back, or a released rear foot coming back down (unilateral contacts).
    Offset by half the penetration tolerance where a foot left the ground at zero clearance, so
    that it does not trigger the guard at once, nor escape it by round-off: behind the stance
    ankle with unilateral contacts, or for `LIFT_OFF_GRACE_S` after a rear-foot lift-off
    (`just_lifted`), and for a front foot that left the ground in place (`front_lift_x`,
    `is_new_step`). A step back lands at zero clearance."""
    height = terrain.max_height(ankle_x, ankle_x + foot_length)
    if ankle_x > stance_x:
        left_here = checks.unilateral and not is_new_step(front_lift_x, ankle_x, foot_length)
    else:
        left_here = checks.unilateral or just_lifted
    if left_here:
        return float(ankle_z - height + 0.5 * checks.penetration_tolerance)
    return float(ankle_z - height)


def just_lifted(rear_lift_time: float | None, t: float) -> bool:
    """Within `LIFT_OFF_GRACE_S` after the rear foot's lift-off at `rear_lift_time` (s)."""
    return rear_lift_time is not None and t - rear_lift_time < LIFT_OFF_GRACE_S


def is_new_step(front_lift_x: float | None, ankle_x: float, foot_length: float) -> bool:
    """Whether a touchdown at `ankle_x` is a step: not a foot that left the ground in place (a
    front-foot lift-off or a release at a re-landing, at `front_lift_x`) landing back within a
    foot length of where it left; such a touchdown counts neither as a step nor as a tread."""
    return front_lift_x is None or abs(float(ankle_x) - float(front_lift_x)) >= foot_length
