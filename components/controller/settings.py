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
from typing import ClassVar

from biped_cosim.interface.component import parameter_field
from biped_cosim.core.plant_checks import DEFAULT_IMPACT_DURATION_S
from biped_cosim.core.robot import TABLE2_THETA_MAX_DEG, TABLE2_THETA_MIN_DEG, TORQUE_LIMIT_NM

SOLVERS = ("sqp-rti", "sqp", "ipopt")
QP_OPTIONS = ("library", "mpc")
MODELS = ("exact", "rbf")
IMPACT_MODELS = ("paper", "unilateral")  # as the plant's (core/plant_checks.py)
LIFT_OFF_RULES = ("rear_force", "capture_point", "at_impact", "never")

# Fixed values used by both the OCP (ocp.py, ocp_build.py, swing_geometry.py) and the torque
# projection (safety.py). They are not settings: docs/nmpc.md ("Settings") lists them with the
# other modules' fixed values and their evidence.
SMOOTHING_M = 0.005  # m: width of the smooth max / min that replace the IFs of (13)-(15)
SWITCH_WIDTH_M = 0.02  # m: width of the logistic switches of (12)-(13) and the touchdown term
STANCE_MIN_FORCE_FRACTION = 0.4  # single support: stance normal force / weight (CoP defined)
FRONT_MIN_FORCE_FRACTION = 0.25  # double support: front normal force / weight (no lift, no slip)
REAR_MIN_FORCE_FRACTION = 0.015  # double support: rear normal force / weight until the lift-off
#: m/s^2: the lifted foot's least upward acceleration at the lift-off (the plant holds the torque
#: over the step while the configuration moves; with 0 a foot may leave and come straight back)
LIFT_START_ACCELERATION_MPS2 = 2.0
FRONT_FRICTION_COEFFICIENT = 0.5  # double support, front foot: its load is small after touchdown
TOUCHDOWN_FRICTION_COEFFICIENT = 0.7  # touchdown-compatibility rows (the plant's is 0.8)
TOUCHDOWN_FORCE_FRACTION = 0.05  # touchdown-compatibility rows: front normal force / weight


@dataclass(frozen=True)
class NmpcSettings:
    """Every tunable of the NMPC (36). Units are in the field names' metadata and descriptions.

    Four kinds: the paper's values; values the paper's rows need and the paper does not give;
    mechanisms that close a gap the paper leaves (one setting each, its "off" value the paper's;
    their fixed numbers are the module constants named in docs/nmpc.md, "Settings"); numerics.

    `dt` must equal the co-simulation's macro step (checked before a run: the Controller takes it
    as its `macro_step_parameter`): the controller solves once per macro step, the plant holds
    each torque over that step, and the OCP's first interval, the one-step predictor and the
    disturbance estimate (velocity error / dt) all take that interval to be dt.
    """

    #: the field the master's macro step must equal (interface.component.Component)
    macro_step_parameter: ClassVar[str] = "dt"

    # -- the paper's values: horizon (Section 6) ------------------------------------------
    Np: int = parameter_field(5, "1", "prediction horizon (nodes); paper: 5", 1, 60)
    Nc: int = parameter_field(4, "1", "control horizon: torques after node Nc-1 are held (move "
                              "blocking); paper: 4", 1, 60)
    dt: float = parameter_field(0.030, "s", "sampling time of the prediction and of the "
                                "controller, which must equal the master's macro step; paper: "
                                "30 ms", 1e-3, 0.2)
    # -- the paper's values: cost (5)-(6) -----------------------------------------------------
    Q: float = parameter_field(100.0, "1", "weight of the normalised ZMP/CoP term (5); paper: 100",
                               0.0)
    R: tuple = parameter_field((0.01,) * 5, "1/(N.m)^2", "diagonal of the torque weight R of (5); "
                               "paper: 0.01 I")
    # -- the paper's values: constraints (7)-(15) ---------------------------------------------
    theta_min_deg: tuple = parameter_field(TABLE2_THETA_MIN_DEG, "deg",
                                           "lower joint-angle limits (Table 2, our convention)")
    theta_max_deg: tuple = parameter_field(TABLE2_THETA_MAX_DEG, "deg",
                                           "upper joint-angle limits (Table 2, our convention)")
    torque_limit_nm: float = parameter_field(TORQUE_LIMIT_NM, "N.m", "|u_i| limit (8), at least 1 "
                                             "N.m (the OCP scales the torques by it); paper 350",
                                             1.0)
    com_velocity_min_mps: float = parameter_field(0.0, "m/s", "lower bound of the COM's "
                                                  "horizontal velocity (9); paper: 0")
    hip_height_min_m: float = parameter_field(
        0.80, "m", "lower bound of the hip band (11) in double support (the paper's (11) is a "
        "double-support constraint), above the lower of the two ankles", 0.0, 1.04)
    hip_height_max_m: float = parameter_field(
        1.00, "m", "upper bound of the hip band (11) in double support, above the higher of the "
        "two ankles", 0.0, 1.1)
    beta_min: float = parameter_field(4.0, "1", "beta_min of the horizontal swing envelope (12); "
                                      "Table 2: 4", 0.0)
    beta_max: float = parameter_field(15.0, "1", "beta_max of (12); Table 2: 15", 0.0)
    delta: float = parameter_field(1.5, "m/s",
                                   "delta of the vertical swing envelope (13); paper 1.5",
                                   0.0)
    edge_margin_m: float = parameter_field(0.02, "m", "clearance of the swing foot and shank to a "
                                           "stair edge, horizontally (14) and vertically (15)", 0.0)
    obstacle_clearance_m: float = parameter_field(
        0.03, "m", "r of (15): the swing heel and toe stay this high above a tread ahead that is "
        "not their destination while over it (its span widened by edge_margin_m)", 0.0, 0.2)
    # -- values the paper's rows need and the paper does not give -----------------------------
    swing_apex_m: float = parameter_field(
        0.16, "m", "H_m of (12)-(13) is this much above the higher of the two treads the swing "
        "foot leaves and reaches (the paper does not give H_m; docs/nmpc.md, (12)-(13) as read)",
        0.005, 0.5)
    cop_margin_m: float = parameter_field(0.02, "m", "the CoP is kept this far inside each foot "
                                          "with an actuated ankle (7)", 0.0, 0.09)
    friction_coefficient: float = parameter_field(0.6, "1", "Coulomb friction of the feet; the "
                                                  "ground force stays in this cone", 0.0)
    # -- mechanisms (docs/deviations.md, docs/nmpc.md) ----------------------------------------
    stepping_theta1_max_deg: float = parameter_field(
        75.0, "deg", "upper limit of theta1 (stance shank) while stepping to another tread: "
        "stepping down (the destination lower) Table 2's 30 deg cannot reach a 0.2 m lower tread "
        "(the paper's own descending fixed point (59) has 57.6 deg), and with 60 deg the stance "
        "knee cannot lower the hip far enough to reach a 0.3 m lower tread before the COM passes "
        "the stance toe (docs/nmpc.md 4); stepping up, or with the shank past its limit, it caps "
        "the theta1 funnel (the measured theta1 plus nmpc.THETA1_FUNNEL_MARGIN_DEG: the shank "
        "lands on a higher tread leaning past 30 deg, and a violated limit is corrected violently "
        "by its L1 penalty; docs/nmpc.md); 30 is Table 2", 0.0, 90.0)
    single_support_hip_band: bool = parameter_field(
        True, "", "apply the hip band (11) in single support too, widened towards the destination "
        "tread (the paper lists it for double support only; false: only the safety floor "
        "terrain_view.HIP_FLOOR_M above the stance ankle)")
    torso_margin_deg: float = parameter_field(
        1.0, "deg", "the torso bound (10) is tightened by this much in the prediction and in the "
        "touchdown rows: the plant's torso moves between the 30 ms nodes and at impacts, so a "
        "plan at the bound overshoots it (docs/campaign.md; paper: 0)", 0.0, 3.0)
    landing_funnel_height_m: float = parameter_field(
        0.03, "m", "the landing funnel (swing_geometry.landing_funnel): within this height above "
        "its destination tread the swing heel's horizontal speed shrinks with its height, so the "
        "foot comes down steeply (docs/nmpc.md); 0: off (the paper has no such row)", 0.0, 0.3)
    stair_swing_rules: bool = parameter_field(
        True, "", "the swing rules of a step to a tread of another height (docs/nmpc.md 4b): "
        "stepping down, the halves of (12)-(13) switch at the destination's nose, (12) scales with "
        "a speed floor and fades before the lower tread's end, the stance tread's rear corner and "
        "the higher tread left stop constraining the foot once it is past them; stepping up, (12) "
        "opens only above the destination tread (its y0 is the destination's height in both "
        "halves: the foot rises before it moves over the riser); false: (12)-(13) as read for "
        "every step")
    capture_point_cop: bool = parameter_field(
        True, "", "single support: the stance foot's CoP stays behind the COM's capture point "
        "x + xdot / omega (omega = sqrt(g / z_COM)), so the capture point moves forward and the "
        "COM cannot stall over the stance foot (Pratt et al. 2006, Englsberger et al. 2015); a "
        "shaping row, off during a step back (docs/nmpc.md 4f, 4g); false: no such row (the paper)")
    com_velocity_weight: float = parameter_field(
        1.0e4, "s^2/m^2", "progress term: weight of (v_COM,x - v_ref)^2 at every node, v_ref = "
        "nmpc.COM_VELOCITY_REFERENCE_MPS (Herdt et al. 2010); 0 is the paper's cost (docs/nmpc.md: "
        "without it the robot does not walk)", 0.0)
    foothold_weight: float = parameter_field(
        1.0e4, "1/m^2", "step placement: weight of the swing heel's distance to its foothold "
        "target at the last node (the COM's capture point + nmpc.FOOTHOLD_OFFSET_M, on the sensed "
        "destination tread) and, in 1/m, of the linear pull down to that tread once the heel is "
        "past the target; with a capture point behind the stance heel the step goes back, behind "
        "it (docs/nmpc.md 4g); 0 is the paper's cost", 0.0)
    lift_off_rule: str = parameter_field(
        "capture_point", "", "when double support ends (lift_off.py): capture_point (the "
        "rear_force rule and the capture point ahead of the front ankle; stepping up, the "
        "capture point alone), rear_force (the rear "
        "foot nearly unloaded, or the COM ahead of the front ankle), at_impact (for the plant's "
        "unilateral contacts: a touchdown that releases the rear foot ends it at once, a leg "
        "exchange; the foothold behind the capture point and, with touchdown_torque, the new "
        "stance leg's torque for after the release; a double support, as at the start, ends by "
        "capture_point), never (the paper: no rule)")
    impact_model: str = parameter_field(
        "unilateral", "", "the contact the touchdown rows plan for, as the plant's impact_model "
        "(the default: the plant's default): unilateral (the rear foot's impulse over the impact, "
        "with impact_duration_s times its load before it, must push inside the friction cone, so "
        "that the rear foot stays down and double support follows) or paper (map (4): the ground "
        "may pull the rear foot; no such rows)")
    impact_duration_s: float = parameter_field(
        DEFAULT_IMPACT_DURATION_S, "s", 'impact_model = "unilateral": the impact duration the '
        "touchdown rows assume (the plant's impact_duration_s, whose default this is)", 0.0, 0.05)
    touchdown_torque: bool = parameter_field(
        True, "", "near a touchdown (nmpc.TOUCHDOWN_TORQUE_HEIGHT_M) also solve the OCP of the "
        "phase after it, at the state where the plan lands the foot, and send its first torque as "
        "u_touchdown, which the plant holds from the touchdown to the step's end (the joint "
        "controller switches at the contact event instead of holding a single-support torque into "
        "the double support; docs/nmpc.md); false: the paper's zero-order hold over the 30 ms")
    # -- numerics -----------------------------------------------------------------------------
    solver: str = parameter_field("sqp", "", "sqp-rti (one Gauss-Newton SQP iteration per "
                                  "step, qpOASES), sqp (CasADi sqpmethod + qpOASES, Gauss-Newton "
                                  "Hessian), ipopt (Gauss-Newton Hessian)")
    sqp_max_iter: int = parameter_field(15, "1", "iterations of the sqp solver", 1, 1000)
    qp_options: str = parameter_field(
        "mpc", "", "qpOASES's options for the SQP's QPs: mpc (close to its MPC preset, "
        "solver.FAST_QPOASES) or library (its defaults: the same first torques to 3e-10 N m in "
        "twice the solve time; docs/nmpc.md)")
    jit: bool = parameter_field(True, "", "compile the NLP's derivative functions to C (gcc -O1) "
                                "once and cache them on disk (codegen.py); without a compiler they "
                                "stay interpreted")
    deadline_ms: float = parameter_field(
        0.0, "ms", "real-time use only: a solve slower than this (wall clock) is rejected and the "
        "shifted previous plan applied (status 3, late); 0 (the default): no deadline, so that a "
        "simulation's result never depends on the machine's load", 0.0)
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
                       qp_options=QP_OPTIONS, impact_model=IMPACT_MODELS)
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
