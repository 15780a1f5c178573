"""Parameters of the NMPC controller (one frozen dataclass, every field with its unit).

The paper's values (Section 6, Table 2) are the defaults wherever they work. Where the paper is
silent or its setting does not walk, the field says so and `docs/nmpc.md` gives the evidence;
each such mechanism can be switched back to the paper's setting (usually by a zero weight or the
value named in its description).

Angles follow docs/conventions.md (absolute, from the upward vertical, lean forward positive);
Table 2 is given here already converted to that convention.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from biped_cosim.interface.component import parameter_field
from biped_cosim.core.robot import TABLE2_THETA_MAX_DEG, TABLE2_THETA_MIN_DEG, TORQUE_LIMIT_NM

SOLVERS = ("sqp-rti", "sqp", "ipopt")
QP_OPTIONS = ("library", "mpc")
MODELS = ("exact", "rbf")
LIFT_OFF_RULES = ("rear_force", "capture_point", "never")


@dataclass(frozen=True)
class NmpcSettings:
    """Every tunable of the NMPC. Units are in the field names' metadata and descriptions."""

    # -- horizon (paper, Section 6) ------------------------------------------------------
    Np: int = parameter_field(5, "1", "prediction horizon (nodes); paper: 5", 1, 60)
    Nc: int = parameter_field(4, "1", "control horizon: torques after node Nc-1 are held (move "
                              "blocking); paper: 4", 1, 60)
    dt: float = parameter_field(0.030, "s", "sampling time of the prediction and of the "
                                "controller; paper: 30 ms", 1e-3, 0.2)
    # -- cost (5)-(6) --------------------------------------------------------------------
    Q: float = parameter_field(100.0, "1", "weight of the normalised ZMP/CoP term (5); paper: 100",
                               0.0)
    R: tuple = parameter_field((0.01,) * 5, "1/(N.m)^2", "diagonal of the torque weight R of (5); "
                               "paper: 0.01 I")
    # -- constraints (7)-(15) ------------------------------------------------------------
    theta_min_deg: tuple = parameter_field(TABLE2_THETA_MIN_DEG, "deg",
                                           "lower joint-angle limits (Table 2, our convention)")
    theta_max_deg: tuple = parameter_field(TABLE2_THETA_MAX_DEG, "deg",
                                           "upper joint-angle limits (Table 2, our convention)")
    stepping_theta1_max_deg: float = parameter_field(
        60.0, "deg", "upper limit of theta1 (stance shank) while stepping to another tread: "
        "stepping down (the destination lower) Table 2's 30 deg cannot reach a 0.2 m lower tread "
        "(the paper's own descending fixed point (59) has 57.6 deg); stepping up it caps the "
        "theta1 funnel (ascending_theta1_margin_deg): the shank lands on a higher tread leaning "
        "past 30 deg (~42 at lift-off after a 0.25 m rise) and a violated limit was corrected "
        "violently by its L1 penalty (docs/nmpc.md); 30 is Table 2", 0.0, 90.0)
    torque_limit_nm: float = parameter_field(TORQUE_LIMIT_NM, "N.m", "|u_i| limit (8); paper 350",
                                             0.0)
    torso_margin_deg: float = parameter_field(
        1.0, "deg", "the torso bound (10) is tightened by this much in the prediction and in the "
        "touchdown rows (the torso's angle plus torso_lookahead_s times its post-impact velocity): "
        "the plant's torso moves between the 30 ms nodes and at impacts, so a plan at the bound "
        "overshoots it (swept on the random family: docs/campaign.md; paper: 0)", 0.0, 3.0)
    hip_height_min_m: float = parameter_field(
        0.80, "m", "lower bound of the hip band (11) in double support (the paper's (11) is a "
        "double-support constraint), above the lower of the two ankles", 0.0, 1.04)
    hip_height_max_m: float = parameter_field(
        1.00, "m", "upper bound of the hip band (11) in double support, above the higher of the "
        "two ankles", 0.0, 1.1)
    single_support_hip_band: bool = parameter_field(
        True, "", "apply the hip band (11) in single support too (the paper lists it for double "
        "support only; false: only single_support_hip_floor_m)")
    single_support_hip_floor_m: float = parameter_field(
        0.70, "m", "single support: the hip stays this high above the stance ankle (a safety floor "
        "above the plant's 0.6 m fall height; the paper has no hip bound in single support)",
        0.0, 1.04)
    com_velocity_min_mps: float = parameter_field(0.0, "m/s", "lower bound of the COM's "
                                                  "horizontal velocity (9); paper: 0")
    delta: float = parameter_field(1.5, "m/s",
                                   "delta of the vertical swing envelope (13); paper 1.5",
                                   0.0)
    beta_min: float = parameter_field(4.0, "1", "beta_min of the horizontal swing envelope (12); "
                                      "Table 2: 4", 0.0)
    beta_max: float = parameter_field(15.0, "1", "beta_max of (12); Table 2: 15", 0.0)
    swing_apex_m: float = parameter_field(
        0.16, "m", "H_m of (12)-(13) is this much above the higher of the two treads the swing "
        "foot leaves and reaches (the paper does not give H_m; docs/nmpc.md, (12)-(13) as read)",
        0.005, 0.5)
    cop_margin_m: float = parameter_field(0.02, "m", "the CoP is kept this far inside each foot "
                                          "with an actuated ankle", 0.0, 0.09)
    min_normal_force_fraction: float = parameter_field(
        0.4, "1", "single support: the stance normal force stays above this fraction of the "
        "weight (keeps the CoP defined)", 0.0, 1.0)
    front_min_force_fraction: float = parameter_field(
        0.10, "1", "double support: the front foot's normal force stays above this fraction of the "
        "weight (the plant counts a front foot lifting as a fall)", 0.0, 1.0)
    front_friction_coefficient: float = parameter_field(
        0.5, "1", "friction coefficient used for the front foot in double support (just after a "
        "touchdown its load is small and its friction the most likely check to fail)", 0.0)
    friction_coefficient: float = parameter_field(0.6, "1", "Coulomb friction of the feet; the "
                                                  "ground force stays in this cone", 0.0)
    touchdown_force_margin: float = parameter_field(
        0.05, "1", "when a touchdown may happen within the step, the front normal force of the "
        "double support that follows under the held torque stays above this fraction of the weight",
        0.0, 1.0)
    touchdown_friction_coefficient: float = parameter_field(
        0.7, "1", "friction coefficient of the touchdown-compatibility rows (the plant's is 0.8)",
        0.0)
    torso_lookahead_s: float = parameter_field(
        0.05, "s", "a touchdown may not send the torso out of its bounds within this time (its "
        "angle plus this times its post-impact velocity)", 0.0, 1.0)
    edge_margin_m: float = parameter_field(0.02, "m", "clearance of the swing foot and shank to a "
                                           "stair edge, horizontally (14) and vertically (15)", 0.0)
    landing_height_m: float = parameter_field(
        0.01, "m", "the swing foot comes this close to its destination tread only over its "
        "landing window", 0.0, 0.1)
    landing_funnel_height_m: float = parameter_field(
        0.03, "m", "the landing funnel (swing_geometry.landing_funnel): within this height above "
        "its destination tread the swing heel's horizontal speed shrinks with its height, so the "
        "foot comes down steeply (docs/nmpc.md); 0: off (the paper has no such row)", 0.0, 0.3)
    landing_free_speed_mps: float = parameter_field(
        3.0, "m/s", "the landing funnel's bound on the heel's horizontal speed at its top", 0.0)
    landing_velocity_ratio: float = parameter_field(
        0.3, "1", "at touchdown the heel's horizontal speed is at most this times its descent "
        "speed (landing funnel)", 0.0)
    swept_edge_zone: bool = parameter_field(
        True, "", "the zone past the destination's near edge where the swing foot must be above "
        "the tread (swing_geometry.landing_clearance) is widened by the foot's forward travel in "
        "one interval, so no path through the edge hides between two nodes; false: the zone is "
        "edge_margin_m wide (the paper's rows hold at the nodes only)")
    obstacle_clearance_m: float = parameter_field(
        0.03, "m", "r of (15): the swing heel and toe stay this high above a tread ahead that is "
        "not their destination while over it (its span widened by edge_margin_m)", 0.0, 0.2)
    smoothing_m: float = parameter_field(0.005, "m", "width of the smooth max / smooth switches "
                                         "used instead of the IF of (13)-(15)", 1e-5, 0.1)
    landing_room_m: float = parameter_field(
        0.30, "m", "the swing foot aims at the stance tread itself when the heel can land at least "
        "this far ahead of the stance heel with the whole foot on it; otherwise at the next tread",
        0.0)
    switch_width_m: float = parameter_field(
        0.02, "m", "width of the logistic switches between the lift and landing halves of "
        "(12)-(13) (at x_e = x_b) and of the touchdown term (at the foothold target)", 1e-4, 0.2)
    # -- progress (the paper has none: docs/deviations.md; paper: off) ---------------------
    com_velocity_weight: float = parameter_field(
        1.0e4, "s^2/m^2", "weight of (v_COM,x - v_ref)^2 at every node (Herdt et al. 2010); 0 is "
        "the paper's cost (docs/nmpc.md: without it the robot does not walk)", 0.0)
    com_velocity_reference_mps: float = parameter_field(0.35, "m/s", "v_ref of the COM velocity "
                                                        "term", 0.0, 2.0)
    descending_velocity_factor: float = parameter_field(
        0.7, "1", "v_ref is multiplied by this while a lower tread is ahead or aimed at, or the "
        "swing foot leaves a higher tread (descending, the COM must not pass the stance toe before "
        "the foot is down; 1: the same v_ref everywhere)", 0.0, 2.0)
    descending_switch_at_nose: bool = parameter_field(
        True, "", "while the destination tread is lower, the lift and landing halves of (12)-(13) "
        "(and y0) switch where the heel passes the destination's near edge (the nose) by "
        "edge_margin_m, instead of at the stance ankle x_b (the paper's; false): over the stance "
        "tread the foot may still rise to clear the nose")
    descending_swing_speed_mps: float = parameter_field(
        0.15, "m/s", "while the destination tread is lower, (12) scales with max(v_COM, this) "
        "instead of v_COM, so holding the COM back does not freeze the swing foot at the nose "
        "(both bounds of (12) are 0 at v_COM = 0); 0 is the paper's (12)", 0.0, 2.0)
    descending_swing_room_m: float = parameter_field(
        0.1, "m", "while the destination tread is lower, (12)'s lower bound on the foot's forward "
        "speed fades out linearly over the last this-many metres before the far end of the "
        "destination's landing window (the foot must not be driven past the lower tread); 0: the "
        "paper's (12)", 0.0, 1.0)
    descending_rear_corner_release: bool = parameter_field(
        True, "", "while the destination tread is lower, the up-step corner at the back of the "
        "stance tread (a landing reached by a step up) no longer constrains the swing shank (14) "
        "once the measured swing ankle and knee are ahead of it by edge_margin_m: past the corner "
        "the row 'shank behind the corner or ankle above it' forbade the foot to go below the "
        "stance tread, so it hovered over the nose of the first step down (docs/nmpc.md 4b); "
        "false: (14) for that corner throughout (the previous reading)")
    descending_y0_stance: bool = parameter_field(
        True, "", "while the destination tread is lower and the swing foot left a higher tread "
        "(the step off the landing onto the first lower tread, then the flight), y0 and H_m of the "
        "lift half of (12)-(13) are taken from the stance tread once the measured swing heel is "
        "past the stance tread's rear edge by edge_margin_m, instead of from the higher tread left "
        "(below that y0 both bounds of (12) are 0: the foot, come down over the stance tread, was "
        "frozen there, docs/nmpc.md 4b); false: the higher of the two treads throughout")
    foothold_weight: float = parameter_field(
        1.0e4, "1/m^2", "weight of the swing heel's distance to its foothold target at the last "
        "node (target: the COM's capture point + foothold_offset_m, on the sensed destination "
        "tread); 0 is the paper's cost", 0.0)
    foothold_offset_m: float = parameter_field(0.10, "m", "foothold target = capture point + this",
                                               -0.5, 0.5)
    touchdown_weight: float = parameter_field(
        1.0e4, "1/m", "weight of the LINEAR pull of the swing heel down to the destination tread "
        "at every node, once the heel is past its foothold target; 0 is the paper's cost", 0.0)
    # -- ascending ---------------------------------------------------------------------------
    ascending_theta1_margin_deg: float = parameter_field(
        1.0, "deg", "while stepping up (single support after the swing foot left a lower tread; "
        "double support with the front foot higher) the theta1 limit is a funnel: the measured "
        "theta1 plus this, never below Table 2's limit nor above stepping_theta1_max_deg", 0.0,
        90.0)
    ascending_destination_rechoice: bool = parameter_field(
        True, "", "while the tread ahead is higher, the swing foot's destination (stance tread or "
        "the next) is chosen afresh at every step while the swing heel is behind the stance ankle "
        "(the capture point grows as the COM speeds up after lift-off, so a short step onto the "
        "same tread chosen at lift-off becomes a step up; commit a16d1be's rule); false: chosen "
        "once at the start of the swing")
    narrow_tread_centering: bool = parameter_field(
        True, "", "a destination tread shorter than the foot plus four edge margins (random "
        "stairs: runs of 0.25-0.28 m) has an empty landing window: aim at its centre (false: such "
        "a tread is never chosen by the destination rule, and the OCP's target is its riser plus "
        "two margins, the toe past its far end)")
    # -- double support end (the paper has no rule: docs/deviations.md) -------------------
    lift_off_rule: str = parameter_field(
        "capture_point", "", "when lift_off_request becomes true: capture_point (the rear_force "
        "rule and the capture point ahead of the front ankle by lift_off_capture_margin_m), "
        "rear_force (the rear foot's normal force below lift_off_force_fraction of the weight, or "
        "the COM ahead of the front ankle by lift_off_com_offset_m), never (the paper: no rule)")
    lift_off_capture_margin_m: float = parameter_field(
        0.03, "m", "capture_point rule: the capture point must be this far ahead of the front "
        "ankle (lift_off.py)", -0.5, 0.5)
    lift_off_force_fraction: float = parameter_field(0.03, "1", "rear_force rule threshold",
                                                     0.0, 1.0)
    lift_off_com_offset_m: float = parameter_field(
        0.02, "m", "rear_force rule: the COM ahead of the front ankle by this also lifts off",
        -0.5, 0.5)
    # -- numerics --------------------------------------------------------------------------
    solver: str = parameter_field("sqp", "", "sqp-rti (one Gauss-Newton SQP iteration per "
                                  "step, qpOASES), sqp (CasADi sqpmethod + qpOASES, Gauss-Newton "
                                  "Hessian), ipopt")
    rti_iterations: int = parameter_field(1, "1", "at most this many SQP iterations per control "
                                          "step of sqp-rti (1 is the real-time iteration)", 1, 100)
    rti_step_tolerance: float = parameter_field(
        0.0, "1", "sqp-rti stops iterating when the largest step component (accelerations in "
        "rad/s^2, forces in N) is below this", 0.0)
    sqp_tol_du: float = parameter_field(1e-2, "1", "sqp: stopping tolerance on the dual "
                                        "infeasibility", 0.0)
    sqp_max_iter: int = parameter_field(15, "1", "iterations of the sqp solver", 1, 1000)
    ipopt_hessian: str = parameter_field("gauss-newton", "", "ipopt's Hessian: gauss-newton or "
                                         "exact")
    qp_options: str = parameter_field(
        "library", "", "qpOASES's options for the SQP's QPs: library (its defaults) or mpc (close "
        "to its MPC preset, solver.FAST_QPOASES: half the solve time, the same torque errors; "
        "docs/nmpc.md)")
    torque_projection: bool = parameter_field(
        True, "", "project the applied torque onto the OCP's own constraints at the measured state "
        "(linear in it; safety.py) when the SQP stopped short of them")
    jit: bool = parameter_field(True, "", "compile the NLP's derivative functions to C (gcc -O1) "
                                "once and cache them on disk (codegen.py); without a compiler they "
                                "stay interpreted")
    regularization: float = parameter_field(1e-6, "1", "Levenberg-Marquardt term added to the "
                                            "Gauss-Newton Hessian", 0.0)
    max_solve_ms: float = parameter_field(1000.0, "ms", "a solve slower than this counts as late: "
                                          "the shifted previous plan is applied and counted as a "
                                          "failure", 0.0)
    model: str = parameter_field("exact", "", "predictor: exact (hand-derived dynamics with the "
                                 "model parameters as NLP parameters) or rbf")
    input_delay_steps: int = parameter_field(
        0, "1", "macro steps between the measured state and the interval the torque will drive: 0 "
        "under the Gauss-Seidel master (plant before controller), 1 under a Jacobi master such as "
        "libcosim (the state is then predicted one step ahead with the nominal model and the "
        "torque already sent: components/controller/delay.py); `biped-cosim run` sets 1 for Jacobi "
        "runs unless the config sets it", 0, 1)

    def __post_init__(self):
        problems = []
        if self.Nc > self.Np:
            problems.append(f"Nc ({self.Nc}) must not exceed Np ({self.Np})")
        if len(self.R) != 5 or min(self.R) < 0.0:
            problems.append(f"R needs 5 non-negative weights, got {self.R!r}")
        for name in ("theta_min_deg", "theta_max_deg"):
            if len(getattr(self, name)) != 5:
                problems.append(f"{name} needs 5 values, got {getattr(self, name)!r}")
        if not problems and any(lo >= hi for lo, hi in zip(self.theta_min_deg, self.theta_max_deg)):
            problems.append("every theta_min_deg must be below its theta_max_deg")
        if self.hip_height_min_m >= self.hip_height_max_m:
            problems.append(f"hip_height_min_m ({self.hip_height_min_m}) must be below "
                            f"hip_height_max_m ({self.hip_height_max_m})")
        if self.beta_min > self.beta_max:
            problems.append(f"beta_min ({self.beta_min}) must not exceed beta_max "
                            f"({self.beta_max})")
        if (len(self.theta_min_deg) == 5 and len(self.theta_max_deg) == 5 and self.torso_margin_deg
                >= 0.5 * (self.theta_max_deg[2] - self.theta_min_deg[2])):
            problems.append("torso_margin_deg leaves no room inside the torso limits")
        choices = dict(solver=SOLVERS, model=MODELS, lift_off_rule=LIFT_OFF_RULES,
                       ipopt_hessian=("gauss-newton", "exact"), qp_options=QP_OPTIONS)
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                problems.append(f"{name} must be one of {', '.join(allowed)}; got "
                                f"{getattr(self, name)!r}")
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            values = value if isinstance(value, tuple) else (value,)
            for item in values:
                if isinstance(item, float) and not math.isfinite(item):
                    problems.append(f"{field.name} must be finite, got {value!r}")
            low, high = field.metadata.get("minimum"), field.metadata.get("maximum")
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                if low is not None and value < low:
                    problems.append(f"{field.name} = {value!r} is below its minimum {low}")
                if high is not None and value > high:
                    problems.append(f"{field.name} = {value!r} is above its maximum {high}")
        if problems:
            raise ValueError("bad NMPC settings: " + "; ".join(problems))

    def with_(self, **changes) -> "NmpcSettings":
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    @property
    def horizon_s(self) -> float:
        return self.Np * self.dt
