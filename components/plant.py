"""The Plant component: the biped on its stairs, as a co-simulation component.

Port table (docs/plant.md has units, starts and descriptions of every port):

  inputs   u[1..5] (N.m, held over the macro step, labelling: see plant_backend),
           torso_torque_ext (N.m, external torque on the torso), lift_off_request (Boolean)
  outputs  theta[1..5], theta_dot[1..5], phase, stance_leg,
           stance_tip_x, stance_tip_z, swing_tip_x, swing_tip_z, swing_tip_vx, swing_tip_vz,
           hip_x, hip_z, com_x, com_z, com_vx, com_vz,
           stance_cop_x, stance_fx, stance_fz, front_cop_x, front_fx, front_fz, zmp_margin,
           tread_here_z, tread_here_end_x, tread_ahead_z, tread_ahead_x, tread_ahead_depth,
           step_count, stairs_ascended, stairs_descended, fallen, fall_reason, fall_code
  parameters  `Plant.Parameters` below.

The hybrid dynamics run in a backend (`biped_cosim.core.plant_backend.HybridBackend`): `"hand"`
(`biped_cosim.core.hybrid_plant`, the hand-derived model) or `"drake"` (to come). This module only
builds the terrain, the initial state and the settings, splits each macro step at the push's
window, and turns the backend's snapshot into outputs and the run's summary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from biped_cosim.interface.component import (Component, ComponentError, ComponentStepError, Port,
                                             parameter_field, vector_ports)
from biped_cosim.core.plant_backend import (DOUBLE_SUPPORT, SINGLE_SUPPORT, HybridBackend,
                                            HybridState, IntegrationSettings)
from biped_cosim.core.plant_checks import (DRAKE_DEFAULT_STIFFNESS_NPM, FROM_STIFFNESS,
                                           IMPACT_MODELS, MAX_IMPACT_DURATION_S, CheckSettings,
                                           classify_landing, stance_cop_x, zmp_margin)
from biped_cosim.core.robot import RobotParameters
from biped_cosim.core.terrain import (Terrain, TerrainError, format_stairs, parse_stairs,
                                      random_stairs)


def _knee_forward(ankle, hip, shank: float, thigh: float) -> np.ndarray:
    """The knee of a two-link leg from ankle to hip, bent with the knee ahead (+x)."""
    a, h = np.asarray(ankle, float), np.asarray(hip, float)
    d = float(np.linalg.norm(h - a))
    if not abs(shank - thigh) < d < shank + thigh:
        raise ValueError(f"hip {tuple(h)} is out of reach of the ankle {tuple(a)}")
    along = (shank ** 2 - thigh ** 2 + d ** 2) / (2.0 * d)
    across = math.sqrt(shank ** 2 - along ** 2)
    unit = (h - a) / d
    return a + along * unit + across * np.array([unit[1], -unit[0]])


def standing_posture(feet_apart: float = 0.28, hip_x: float = 0.14, hip_z: float = 0.97,
                     robot: RobotParameters | None = None, front_z: float = 0.0,
                     torso: float = 0.0) -> tuple[float, ...]:
    """Absolute angles (rad) of a posture with the stance ankle at (0, 0), the other ankle at
    (feet_apart, front_z), the hip at (hip_x, hip_z), both knees bent forward and the torso at
    `torso` rad (upright by default): with front_z = 0 a double-support posture."""
    robot = robot or RobotParameters()
    l1, l2, _, l4, l5 = robot.lengths_m
    hip = np.array([hip_x, hip_z])
    knee = _knee_forward((0.0, 0.0), hip, l1, l2)
    front = np.array([feet_apart, front_z])
    knee_front = _knee_forward(front, hip, l5, l4)
    return (float(math.atan2(knee[0], knee[1])),
            float(math.atan2(hip[0] - knee[0], hip[1] - knee[1])),
            float(torso),
            float(math.atan2(hip[0] - knee_front[0], hip[1] - knee_front[1])),
            float(math.atan2(knee_front[0] - front[0], knee_front[1] - front[1])))


#: most steps up (and down) of random stairs: about 400 m of stairs, far more than a run
#: walks; a bound so that a mistyped count cannot fill the memory at initialisation
MAX_RANDOM_STAIRS = 1000

#: The default initial posture: double support at rest, feet 0.28 m apart, hip at (0.14, 0.97) m
#: above the rear ankle; about (27.0, -12.1, 0, -28.6, 10.6) deg, inside Table 2
#: (docs/conventions.md).
DEFAULT_INITIAL_THETA = standing_posture()

#: summary.json's `plant_event_log` keeps the last this many hybrid events (touchdowns, releases,
#: re-landings, lift-offs, the fall), one line each; `plant_events` counts all of them
EVENT_LOG_LENGTH = 200


@dataclass(frozen=True)
class PlantParameters:
    """Parameters of the Plant (SI units; angles in rad)."""

    backend: str = parameter_field("hand", "", 'hybrid simulation: "hand" (hand-derived) or '
                                               '"drake"')
    stairs: str = parameter_field("", "", 'terrain ahead: "rise:run" pairs, e.g. '
                                  '"0.15:0.35,0:1.0,-0.15:0.35"; "" = flat ground')
    stairs_start_x: float = parameter_field(1.0, "m", "x of the first riser (the robot starts "
                                                      "near x=0)")
    random_stairs_seed: int = parameter_field(-1, "", "seed of random stairs replacing `stairs` "
                                                      "(-1 = off)",
                                              minimum=-1)
    random_stairs_up: int = parameter_field(5, "1", "random stairs: steps up", minimum=0,
                                            maximum=MAX_RANDOM_STAIRS)
    random_stairs_down: int = parameter_field(5, "1", "random stairs: steps down", minimum=0,
                                              maximum=MAX_RANDOM_STAIRS)
    random_rise_min: float = parameter_field(0.1, "m", "random stairs: smallest rise", 0.0, 0.35)
    random_rise_max: float = parameter_field(0.2, "m", "random stairs: largest rise", 0.0, 0.35)
    random_run_min: float = parameter_field(0.3, "m", "random stairs: shortest run", 0.2, 2.0)
    random_run_max: float = parameter_field(0.5, "m", "random stairs: longest run", 0.2, 2.0)
    random_landing_run: float = parameter_field(1.0, "m", "random stairs: flat landing between up "
                                                "and down (0 = none)", 0.0)
    torso_mass_scale: float = parameter_field(1.0, "1", "true torso mass / Table 1 (true plant "
                                                        "only)",
                                              0.1, 10.0)
    torso_inertia_scale: float = parameter_field(1.0, "1", "true torso inertia / Table 1 (true "
                                                           "plant only)",
                                                 0.1, 10.0)
    push_torque: float = parameter_field(0.0, "N.m", "external torque on the torso during the push")
    push_start: float = parameter_field(1.0, "s", "start of the push")
    push_duration: float = parameter_field(0.0, "s", "duration of the push (0 = no push)", 0.0)
    initial_theta: tuple = parameter_field(DEFAULT_INITIAL_THETA, "rad",
                                           "initial absolute link angles (docs/conventions.md)")
    initial_theta_dot: tuple = parameter_field((0.0,) * 5, "rad/s", "initial link angular "
                                                                    "velocities")
    initial_phase: str = parameter_field("double", "", '"single" or "double" support at the start')
    initial_stance_x: float = parameter_field(0.0, "m", "initial world x of the stance (rear) "
                                                        "ankle")
    initial_stance_leg: int = parameter_field(0, "",
                                              "physical leg (0 or 1) in stance at the start", 0, 1)
    friction_coefficient: float = parameter_field(0.8, "1", "Coulomb friction coefficient of the "
                                                            "feet",
                                                  0.0)
    min_hip_height: float = parameter_field(0.6, "m", "fall when the hip is lower above the "
                                                      "stance tread",
                                            0.0)
    rtol: float = parameter_field(1e-10, "1", "integrator relative tolerance", 1e-14, 1e-3)
    atol: float = parameter_field(1e-10, "1", "integrator absolute tolerance", 1e-14, 1e-3)
    max_step: float = parameter_field(0.005, "s", "integrator's largest step", 1e-5, 1.0)
    force_tolerance: float = parameter_field(1.0, "N", "friction / centre-of-pressure slack of a "
                                             "foot (plant_checks)", 0.0)
    penetration_tolerance: float = parameter_field(1e-4, "m", "geometric slack of the collision "
                                                              "checks",
                                                   0.0)
    impact_model: str = parameter_field("unilateral", "", '"unilateral": the ground only pushes '
                                        '(the rear foot is released at an impact where it would be '
                                        'pulled; a foot whose normal force reaches zero in double '
                                        'support leaves the ground) or "paper": both feet pinned '
                                        '(map (4)), a front foot unloading in double support is a '
                                        'fall')
    impact_duration_s: float = parameter_field(
        FROM_STIFFNESS, "s", 'impact_model "unilateral": how long a touchdown\'s impact lasts; the '
        "rear foot stays down where its impulse plus this duration times its load before the "
        "touchdown pushes (docs/plant.md). -1 (default): the quarter period (pi / 2) sqrt(m / k) "
        "of the sole's spring k = contact_stiffness_npm under the landing ankle's vertical "
        "effective mass m; 0: an instant, the rigid limit of map (4); > 0: this fixed duration",
        FROM_STIFFNESS, MAX_IMPACT_DURATION_S)
    contact_stiffness_npm: float = parameter_field(
        DRAKE_DEFAULT_STIFFNESS_NPM, "N/m", "the sole's contact stiffness behind impact_duration_s "
        "= -1 (default: Drake's default point contact for this robot, its weight over 1 mm)",
        1.0, 1e12)
    min_sole_on_tread: float = parameter_field(1.0, "1", "least fraction of the sole on the tread "
                                               "at a landing (the toe may overhang the tread's "
                                               "end; the support polygon is the part on the tread)",
                                               0.05, 1.0)

    def __post_init__(self):
        if self.backend not in ("hand", "drake"):
            raise ValueError(f'"backend" must be "hand" or "drake", got {self.backend!r}')
        if self.impact_model not in IMPACT_MODELS:
            raise ValueError(f'"impact_model" must be "unilateral" or "paper", got '
                             f'{self.impact_model!r}')
        if self.initial_phase not in ("single", "double"):
            raise ValueError(f'"initial_phase" must be "single" or "double", got '
                             f'{self.initial_phase!r}')
        try:
            parse_stairs(self.stairs)
        except TerrainError as error:
            raise ValueError(f'"stairs" = {self.stairs!r}: {error}') from None
        if self.random_rise_min > self.random_rise_max:
            raise ValueError(f'"random_rise_min" {self.random_rise_min} > "random_rise_max" '
                             f'{self.random_rise_max}')
        if self.random_run_min > self.random_run_max:
            raise ValueError(f'"random_run_min" {self.random_run_min} > "random_run_max" '
                             f'{self.random_run_max}')
        for name in ("initial_theta", "initial_theta_dot"):
            values = getattr(self, name)
            if len(values) != 5 or not all(math.isfinite(v) for v in values):
                raise ValueError(f'"{name}" needs 5 finite values, got {values!r}')

    def terrain(self) -> Terrain:
        if self.random_stairs_seed >= 0:
            pairs = random_stairs(self.random_stairs_seed, self.random_stairs_up,
                                  self.random_stairs_down, self.random_rise_min,
                                  self.random_rise_max, self.random_run_min, self.random_run_max,
                                  self.random_landing_run)
            return Terrain(pairs, self.stairs_start_x)
        return Terrain.from_string(self.stairs, self.stairs_start_x)

    def true_robot(self) -> RobotParameters:
        return RobotParameters().with_torso_scaled(self.torso_mass_scale, self.torso_inertia_scale)

    def check_settings(self) -> CheckSettings:
        return CheckSettings(friction_coefficient=self.friction_coefficient,
                             min_hip_height=self.min_hip_height,
                             foot_length=RobotParameters().foot_length_m,
                             force_tolerance=self.force_tolerance,
                             penetration_tolerance=self.penetration_tolerance,
                             impact_model=self.impact_model,
                             impact_duration_s=self.impact_duration_s,
                             contact_stiffness_npm=self.contact_stiffness_npm,
                             min_sole_on_tread=self.min_sole_on_tread)

    def integration_settings(self) -> IntegrationSettings:
        return IntegrationSettings(rtol=self.rtol, atol=self.atol, max_step=self.max_step)


def _real(name, unit, description, start=0.0) -> Port:
    return Port(name, "output", "Real", unit, start, description)


def _integer(name, description, start=0) -> Port:
    return Port(name, "output", "Integer", "", start, description)


INPUT_PORTS = (
    *vector_ports("u", 5, "input", "N.m", "joint torque, held over the macro step "
                                          "(docs/conventions.md)"),
    Port("torso_torque_ext", "input", "Real", "N.m", 0.0, "external torque on the torso (+theta3)"),
    Port("lift_off_request", "input", "Boolean", "", False,
         "true at a macro step's start ends double support at once"),
    *vector_ports("u_touchdown", 5, "input", "N.m", "joint torque held from a touchdown in the "
                  "macro step to its end (the phase and labels after it), if valid"),
    Port("u_touchdown_valid", "input", "Boolean", "", False,
         "true: u_touchdown replaces the held torque at a touchdown in this step"),
)

OUTPUT_PORTS = (
    *vector_ports("theta", 5, "output", "rad", "absolute link angle (present labelling)"),
    *vector_ports("theta_dot", 5, "output", "rad/s", "link angular velocity (present labelling)"),
    _integer("phase", "0 single support, 1 double support"),
    _integer("stance_leg", "physical leg (0 or 1) in stance"),
    _real("stance_tip_x", "m", "stance ankle (heel) x, world"),
    _real("stance_tip_z", "m", "stance ankle (heel) z, world"),
    _real("swing_tip_x", "m", "swing ankle (heel) x, world (the front ankle in double support)"),
    _real("swing_tip_z", "m", "swing ankle (heel) z, world"),
    _real("swing_tip_vx", "m/s", "swing ankle velocity x"),
    _real("swing_tip_vz", "m/s", "swing ankle velocity z"),
    _real("hip_x", "m", "hip x, world"),
    _real("hip_z", "m", "hip z, world"),
    _real("com_x", "m", "centre of mass x, world"),
    _real("com_z", "m", "centre of mass z, world"),
    _real("com_vx", "m/s", "centre of mass velocity x"),
    _real("com_vz", "m/s", "centre of mass velocity z"),
    _real("stance_cop_x", "m", "centre of pressure of the stance (ankle-actuated) foot, world x "
                               "(its ankle's x while it carries at most the checks' force "
                               "tolerance, 1 N)"),
    _real("stance_fx", "N", "ground force on the stance foot, x"),
    _real("stance_fz", "N", "ground force on the stance foot, z"),
    _real("front_cop_x", "m", "front foot's centre of pressure (its heel) in double support, "
                              "else 0"),
    _real("front_fx", "N", "ground force on the front foot in double support, else 0"),
    _real("front_fz", "N", "ground force on the front foot in double support, else 0"),
    _real("zmp_margin", "m", "stance foot's CoP distance to its nearest edge (negative outside)"),
    _real("tread_here_z", "m", "stair sensor: height of the tread under the stance foot"),
    _real("tread_here_end_x", "m", "stair sensor: front edge x of that tread"),
    _real("tread_ahead_z", "m", "stair sensor: height of the next tread"),
    _real("tread_ahead_x", "m", "stair sensor: start x (riser x) of the next tread"),
    _real("tread_ahead_depth", "m", "stair sensor: depth of the next tread (1000 m = endless "
                                    "flat)"),
    *vector_ports("u_held", 5, "output", "N.m", "the torque held over the last macro step, as "
                  "received (for the identifier: the same step as the state outputs, whatever the "
                  "master's algorithm)"),
    _integer("step_count", "completed steps (touchdowns)"),
    _integer("stairs_ascended", "touchdowns on a higher tread"),
    _integer("stairs_descended", "touchdowns on a lower tread"),
    Port("fallen", "output", "Boolean", "", False, "an assumption of the rigid model broke"),
    Port("fall_reason", "output", "String", "", "", 'why ("" when not fallen)'),
    Port("fall_code", "output", "Integer", "", 0, "why, as a stable number: 0 not fallen, "
         "see FALL_CODES", terminal=True),
)

#: The classes of fall reasons, (fall_code, label, words): the first row with one of its words in
#: fall_reason gives the label (the campaign's bins) and, if it has one, the code (the fall_code
#: output, docs/fmus.md); a row of code None leaves the code to the next matching row's.
FALL_CODES = (
    (20, "numerical failure", ("numerical failure",)),
    (None, "released rear foot came down", ("released rear foot",)),
    (None, "foot came down behind", ("came down behind the stance foot",)),
    (None, "impact: rear foot inconsistent", ("neither pinned nor released",)),
    (11, "lift-off request presses foot down", ("lift-off requested",)),
    (10, "touchdown impulse pulls", ("would have to pull",)),
    (10, "touchdown impulse slips", ("outside the friction cone",)),
    (9, "heel short of tread", ("heel short of the tread", "heel off the tread")),
    (9, "toe past tread end", ("toe past the tread", "too little of the sole")),
    (7, "toe hit riser", ("toe hit the riser",)),
    (9, "landing off tread", ("not on the tread",)),
    (7, "landing off tread", ("swing foot (sole at z=",)),
    (4, "front foot lift (DS)", ("front foot would lift",)),
    (2, "stance foot lift", ("would lift off the ground",)),
    (5, "slip", ("front foot would slip",)),
    (3, "slip", ("would slip",)),
    (1, "tip over heel", ("past its heel",)),
    (1, "tip over toe", ("past its toe",)),
    (6, "hip too low", ("hip too low",)),
    (7, "swing foot hit terrain", ("swing foot (sole",)),
    (8, "link collision", ("collision",)),
    # wider words: a reason worded in some other way than today's
    (1, "tip over", ("would tip",)),
    (2, "stance foot lift", ("would lift off",)),
    (9, "landing off tread", ("landed", "touched down")),
    (10, "touchdown impulse", ("touchdown impulse",)),
    (7, "swing foot hit terrain", ("swing foot",)),
)
FALL_CODE_OTHER = 99


def fall_class(reason: str) -> tuple[int, str]:
    """(fall_code, label) of a fall reason (FALL_CODES; FALL_CODE_OTHER, "other" if unknown)."""
    label = None
    for code, name, words in FALL_CODES:
        if any(word in reason for word in words):
            label = label or name
            if code is not None:
                return code, label
    return FALL_CODE_OTHER, label or "other"


def fall_code(fallen: bool, reason: str) -> int:
    """The number of a fall reason (FALL_CODES; 0 when not fallen, FALL_CODE_OTHER if unknown)."""
    return fall_class(reason)[0] if fallen else 0


def make_backend(name: str, robot: RobotParameters, terrain: Terrain, checks: CheckSettings,
                 integration: IntegrationSettings) -> HybridBackend:
    """The hybrid simulation called `name`: "hand" (the hand-derived model, core/hybrid_plant.py)
    or "drake" (the Drake LeafSystem plant, drake_ref/hybrid_backend.py)."""
    if name == "hand":
        from biped_cosim.core.hybrid_plant import HandDerivedBackend
        return HandDerivedBackend(robot, terrain, checks, integration)
    if name == "drake":
        from biped_cosim.drake_ref.hybrid_backend import DrakeBackend
        return DrakeBackend(robot, terrain, checks, integration)
    raise ValueError(f'unknown plant backend "{name}" (use "hand" or "drake")')


class Plant(Component):
    """The 5-link biped on stairs (see the module docstring and docs/plant.md)."""

    Parameters = PlantParameters
    recommended_inputs = {"u": "no torque drives the joints (the robot falls)",
                          "lift_off_request": "double support never ends at the controller's "
                                              "request"}
    signal_ports = INPUT_PORTS + OUTPUT_PORTS

    def _initialize(self, start_time: float) -> None:
        params = self.parameters
        try:
            self.terrain = params.terrain()
        except TerrainError as error:
            raise ComponentError(f"{self.name}: {error}") from error
        self.robot = params.true_robot()
        self.checks = params.check_settings()
        try:
            self.backend = make_backend(params.backend, self.robot, self.terrain, self.checks,
                                        params.integration_settings())
        except NotImplementedError as error:
            raise ComponentError(f'{self.name}: "backend" = "drake": {error}') from error
        state = self._initial_state(start_time)
        self.backend.reset(state)
        self._summary = {"macro_steps": 0, "inside_steps": 0, "min_zmp_margin_m": math.inf,
                         "max_abs_torque_nm": 0.0, "min_com_vx": math.inf,
                         "initial_stance_x": state.stance_ankle[0], "events": 0,
                         "event_log": [], "max_abs_torso_rad": 0.0, "pre_impact": [],
                         "last_pre_impact": None}
        self._update_outputs()

    # -- the initial state ---------------------------------------------------------------
    def _initial_state(self, start_time: float) -> HybridState:
        params = self.parameters
        from biped_cosim.core.biped_model import BipedModel
        model = BipedModel(self.robot)
        theta = np.array(params.initial_theta, float)
        theta_dot = np.array(params.initial_theta_dot, float)
        w = self.robot.foot_length_m
        x = float(params.initial_stance_x)
        tread = self.terrain.tread_at(x)
        if x + w > tread.x_end:
            raise ComponentError(
                f'{self.name}: "initial_stance_x" = {x!r}: the stance foot [{x:.4f}, {x + w:.4f}] '
                f'm does not fit on the tread [{tread.x_start:.4f}, {tread.x_end:.4f}] m at '
                f'z={tread.z}')
        stance = (x, tread.z)
        swing = model.points(theta)["ankle_swing"]
        swing_world = (x + float(swing[0]), tread.z + float(swing[1]))
        phase = DOUBLE_SUPPORT if params.initial_phase == "double" else SINGLE_SUPPORT
        if phase == DOUBLE_SUPPORT:
            front_tread = self.terrain.tread_at(swing_world[0])
            gap = swing_world[1] - front_tread.z
            if abs(gap) > 1e-6 or swing_world[0] <= x:
                raise ComponentError(
                    f'{self.name}: "initial_phase" = "double" needs the front ankle on a tread '
                    f'ahead of the stance ankle within 1e-6 m, but initial_theta puts it at '
                    f'({swing_world[0]:.6f}, {swing_world[1]:.6f}) m, {gap:+.3e} m from the tread '
                    f'at z={front_tread.z}')
            reason = classify_landing(self.terrain, swing_world, w, 1e-6)
            if reason is not None:
                raise ComponentError(f'{self.name}: "initial_phase" = "double": front foot: '
                                     f'{reason}')
            velocity = model.swing_ankle_jacobian(theta) @ theta_dot
            if np.max(np.abs(velocity)) > 1e-6:
                raise ComponentError(
                    f'{self.name}: "initial_phase" = "double" needs the front ankle at rest, but '
                    f'initial_theta_dot moves it at ({velocity[0]:.3e}, {velocity[1]:.3e}) m/s')
        else:
            clearance = self.terrain.segment_clearance(swing_world,
                                                       (swing_world[0] + w, swing_world[1]))
            if clearance < -self.checks.penetration_tolerance:
                raise ComponentError(
                    f'{self.name}: "initial_theta" puts the swing foot {-clearance:.4f} m into the '
                    f'terrain at x={swing_world[0]:.4f} m')
        return HybridState(time=float(start_time), theta=tuple(theta), theta_dot=tuple(theta_dot),
                           phase=phase, stance_leg=int(params.initial_stance_leg),
                           stance_ankle=stance)

    # -- stepping --------------------------------------------------------------------------
    def _push_torque(self, t: float) -> float:
        p = self.parameters
        if p.push_duration > 0.0 and p.push_start <= t < p.push_start + p.push_duration:
            return p.push_torque
        return 0.0

    def _do_step(self, current_time: float, step_size: float) -> None:
        touchdown_valid = bool(self.inputs["u_touchdown_valid"])
        names = [f"u[{i}]" for i in range(1, 6)] + ["torso_torque_ext"]
        if touchdown_valid:
            names += [f"u_touchdown[{i}]" for i in range(1, 6)]
        for name in names:
            value = self.inputs[name]
            if (isinstance(value, bool) or not isinstance(value, (int, float))
                    or not math.isfinite(value)):
                raise ComponentError(f'{self.name}: input "{name}" must be a finite number, got '
                                     f'{value!r}')
        u = [float(self.inputs[f"u[{i}]"]) for i in range(1, 6)]
        request = bool(self.inputs["lift_off_request"])
        touchdown = ([float(self.inputs[f"u_touchdown[{i}]"]) for i in range(1, 6)]
                     if touchdown_valid else None)
        external = float(self.inputs["torso_torque_ext"])
        t_end = current_time + step_size
        p = self.parameters
        push_edges = (p.push_start, p.push_start + p.push_duration)
        inside = [c for c in push_edges if p.push_duration > 0.0 and current_time < c < t_end]
        cuts = sorted({current_time, t_end, *inside})
        was_fallen = self.backend.state.fallen
        summary = self._summary
        if not was_fallen:
            summary["max_abs_torque_nm"] = max(summary["max_abs_torque_nm"], max(abs(v) for v in u))
        worst_margin = math.inf
        torques = u
        summary["pre_impact"] = []
        try:
            for k, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
                report = self.backend.advance(a, b - a, torques, external + self._push_torque(a),
                                              request and k == 0, touchdown)
                torques = list(self.backend.state.torques)  # u_touchdown from a touchdown
                if not self.backend.state.fallen:
                    summary["max_abs_torque_nm"] = max(summary["max_abs_torque_nm"],
                                                       max(abs(v) for v in torques))
                worst_margin = min(worst_margin, report.min_zmp_margin)
                self._record_pre_impact(summary)
                summary["min_com_vx"] = min(summary["min_com_vx"], report.min_com_vx)
                if report.events:
                    summary["events"] += len(report.events)
                    summary["event_log"] = (summary["event_log"] + [
                        f"t={e.time:.4f} s {e.kind}: {e.detail}" for e in report.events
                    ])[-EVENT_LOG_LENGTH:]
        except (ArithmeticError, np.linalg.LinAlgError) as error:
            raise ComponentStepError(f"{self.name}: step at t={current_time:.4f} s failed: "
                                     f"{error}") from error
        if not was_fallen:
            summary["macro_steps"] += 1
            summary["min_zmp_margin_m"] = min(summary["min_zmp_margin_m"], worst_margin)
            if worst_margin >= -1e-9:
                summary["inside_steps"] += 1
        self._update_outputs()
        if not was_fallen:
            summary["max_abs_torso_rad"] = max(summary.get("max_abs_torso_rad", 0.0),
                                               abs(float(self.outputs["theta[3]"])))
        for i in range(5):
            self.outputs[f"u_held[{i + 1}]"] = u[i]

    def _record_pre_impact(self, summary: dict) -> None:
        """The backend's pre-impact states of its last advance, as `pre_impact_records`."""
        for s in getattr(self.backend, "touchdown_states", ()):
            record = {"time_s": float(s.time), "theta": tuple(float(v) for v in s.theta),
                      "theta_dot": tuple(float(v) for v in s.theta_dot),
                      "stance_ankle": tuple(float(v) for v in s.stance_ankle),
                      "stance_leg": int(s.stance_leg), "step_count": int(s.step_count)}
            summary["pre_impact"] = summary["pre_impact"] + [record]
            summary["last_pre_impact"] = record

    @property
    def pre_impact_records(self) -> list[dict]:
        """The state just before each touchdown (a step ahead, not a step back) in the last macro
        step, in the labelling before it: dicts of time_s (s), theta (rad), theta_dot (rad/s),
        stance_ankle (world x, z in m), stance_leg, step_count (the steps before this one). Part of
        get_state/set_state, as is `last_pre_impact` (the last such record of the run so far)."""
        return list(self._summary.get("pre_impact", []))

    @property
    def last_pre_impact(self) -> dict | None:
        return self._summary.get("last_pre_impact")

    def _update_outputs(self) -> None:
        snapshot = self.backend.snapshot()
        s = snapshot.state
        sample = snapshot.sample
        out = self.outputs
        for i in range(5):
            out[f"theta[{i + 1}]"] = float(s.theta[i])
            out[f"theta_dot[{i + 1}]"] = float(s.theta_dot[i])
        out["phase"] = int(s.phase)
        out["stance_leg"] = int(s.stance_leg)
        points = sample.points
        out["stance_tip_x"], out["stance_tip_z"] = (float(v) for v in points["stance_ankle"])
        out["swing_tip_x"], out["swing_tip_z"] = (float(v) for v in points["swing_ankle"])
        out["swing_tip_vx"], out["swing_tip_vz"] = snapshot.swing_ankle_velocity
        out["hip_x"], out["hip_z"] = (float(v) for v in points["hip"])
        out["com_x"], out["com_z"] = snapshot.com
        out["com_vx"], out["com_vz"] = snapshot.com_velocity
        cop = stance_cop_x(sample, self.checks.force_tolerance)
        out["stance_cop_x"] = float(cop) if math.isfinite(cop) else float(points["stance_ankle"][0])
        out["stance_fx"], out["stance_fz"] = sample.stance_force
        if s.phase == DOUBLE_SUPPORT:
            out["front_cop_x"] = float(points["swing_ankle"][0])
            out["front_fx"], out["front_fz"] = sample.front_force
        else:
            out["front_cop_x"] = out["front_fx"] = out["front_fz"] = 0.0
        out["zmp_margin"] = float(zmp_margin(sample, self.checks.foot_length,
                                                self.checks.force_tolerance))
        out.update(self.terrain.sensor(points["stance_ankle"][0]).as_dict())
        out["step_count"] = int(s.step_count)
        out["stairs_ascended"] = int(s.stairs_ascended)
        out["stairs_descended"] = int(s.stairs_descended)
        out["fallen"] = bool(s.fallen)
        out["fall_reason"] = str(s.fall_reason)
        out["fall_code"] = fall_code(bool(s.fallen), str(s.fall_reason))

    # -- state and summary -------------------------------------------------------------------
    def _get_state(self):
        return {"hybrid": self.backend.state,
                "summary": dict(self._summary, event_log=list(self._summary["event_log"]),
                                pre_impact=list(self._summary.get("pre_impact", [])))}

    def _set_state(self, internal) -> None:
        self.backend.reset(internal["hybrid"])
        self._summary = dict(internal["summary"])
        self._summary["event_log"] = list(self._summary.get("event_log", []))

    def replace_state(self, theta, theta_dot) -> None:
        """Put the robot at these angles (rad) and rates (rad/s), present labelling, with the stance
        foot where it is; single support only (the analyses' perturbations). Raises ComponentError
        if that puts the swing foot into the ground or the robot is not in single support."""
        state = self.backend.state
        if state.phase != SINGLE_SUPPORT or state.fallen:
            raise ComponentError(f"{self.name}: replace_state needs a standing robot in single "
                                 f"support (phase is {state.phase}, fallen {state.fallen})")
        values = [float(v) for v in (*theta, *theta_dot)]
        if len(values) != 10 or not all(math.isfinite(v) for v in values):
            raise ComponentError(f"{self.name}: replace_state needs 5 finite angles and 5 finite "
                                 f"rates, got {theta!r}, {theta_dot!r}")
        candidate = state.evolve(theta=tuple(values[:5]), theta_dot=tuple(values[5:]))
        self.backend.reset(candidate)
        swing = self.backend.snapshot().sample.points["swing_ankle"]
        clearance = self.terrain.segment_clearance(
            (float(swing[0]), float(swing[1])), (float(swing[0]) + self.checks.foot_length,
                                                 float(swing[1])))
        if clearance < -self.checks.penetration_tolerance:
            self.backend.reset(state)
            raise ComponentError(f"{self.name}: replace_state puts the swing foot {-clearance:.4f} "
                                 f"m into the terrain at x={float(swing[0]):.4f} m")
        self._update_outputs()

    @property
    def hybrid_state(self) -> HybridState:
        return self.backend.state

    def terrain_description(self) -> str:
        """The terrain as a stairs string (useful with random stairs)."""
        return format_stairs(self.terrain.pairs)

    def summary(self) -> dict:
        """The run's figures under INTERFACE.md's summary.json keys (the master merges them)."""
        s = self.backend.state
        m = self._summary
        steps = m["macro_steps"]
        return {
            "fell": bool(s.fallen),
            "fall_reason": s.fall_reason if s.fallen else None,
            "steps": int(s.step_count),
            "stairs_ascended": int(s.stairs_ascended),
            "stairs_descended": int(s.stairs_descended),
            "distance_m": float(s.stance_ankle[0] - m["initial_stance_x"]),
            "zmp_inside_fraction": float(m["inside_steps"] / steps) if steps else 1.0,
            "min_zmp_margin_m": (float(m["min_zmp_margin_m"]) if steps
                                 else float(self.outputs["zmp_margin"])),
            "max_abs_torque_nm": float(m["max_abs_torque_nm"]),
            "min_com_vx": float(m["min_com_vx"]) if steps else float(self.outputs["com_vx"]),
            "max_abs_torso_deg": math.degrees(float(m.get("max_abs_torso_rad", 0.0)) if steps
                                              else abs(float(self.outputs["theta[3]"]))),
            "plant_events": int(m["events"]),
            "plant_event_log": list(m["event_log"]),
        }
