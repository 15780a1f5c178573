"""The closed loop as one Drake Diagram: the Drake hybrid plant, its stair sensor and the NMPC.

    plant = DrakeHybridBiped(terrain, ..., macro_step_s=0.03)     (drake_ref/hybrid_plant.py)
    sensor = StairSensor(terrain):  stance_ankle_position -> reading (7)
    nmpc = NmpcSystem(controller parameters):
        state, mode, reading -> joint_torques, lift_off_request, touchdown_torques

`build_closed_loop(...)` wires them with a DiagramBuilder; `simulate_closed_loop(...)` runs the
Diagram under a Drake Simulator and logs one row per macro step (what results.csv holds for the
plant), which `biped_cosim.app.replay` turns into a Meshcat replay.

Timing (the master's Gauss-Seidel loop): the NMPC is a periodic discrete update every 30 ms from
t = 0 (it reads x(t_n) and holds its torque and lift-off request in its discrete state); the plant
latches them with a periodic unrestricted update `latch_delay_s` (1 ns) later, because at one
instant Drake runs the unrestricted updates before the discrete ones: without the delay the plant
would latch the previous torque (a Jacobi loop). The plant so integrates 1 ns per step on the
previous torque. The NMPC's warm start and memory live in the wrapped Controller component (a
Python object), not in the Drake context: clone a context and the controller is shared.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, EventStatus, LeafSystem

from biped_cosim.core.terrain import Terrain
from biped_cosim.drake_ref.hybrid_plant import NUM_LINKS, DrakeHybridBiped, HybridMode

READING_NAMES = ("stance_tip_x", "stance_tip_z", "tread_here_z", "tread_here_end_x",
                 "tread_ahead_z", "tread_ahead_x", "tread_ahead_depth")
MACRO_STEP_S = 0.03


class StairSensor(LeafSystem):
    """The plant's stair sensor (core/terrain.py): the stance ankle -> the tread under it
    and the next one (the only terrain the controller learns)."""

    def __init__(self, terrain: Terrain):
        super().__init__()
        self.terrain = terrain
        self.DeclareVectorInputPort("stance_ankle_position", 2)
        self.DeclareVectorOutputPort("reading", len(READING_NAMES), self._calc)

    def _calc(self, context, output: BasicVector) -> None:
        ankle = self.get_input_port(0).Eval(context)
        reading = self.terrain.sensor(float(ankle[0])).as_dict()
        values = {"stance_tip_x": float(ankle[0]), "stance_tip_z": float(ankle[1]), **reading}
        output.SetFromVector(np.array([values[name] for name in READING_NAMES]))


class NmpcSystem(LeafSystem):
    """The NMPC Controller component (components/controller/nmpc.py) as a Drake system: a periodic
    discrete update every `step_s` holding [u1..u5, lift_off_request, u_touchdown_valid,
    u_touchdown1..5] in its discrete state (the last six: the plant's touchdown_torques port)."""

    def __init__(self, controller_parameters: dict | None = None, step_s: float = MACRO_STEP_S):
        super().__init__()
        from biped_cosim.components.controller.nmpc import Controller

        self.controller = Controller("controller")
        self.controller.set_parameters(dict(controller_parameters or {}))
        if self.controller.parameters.model != "exact":
            raise ValueError('NmpcSystem: only model = "exact" (the identifier is not in the '
                             'Diagram)')
        self.step_s = float(step_s)
        self.state_port = self.DeclareVectorInputPort("state", 2 * NUM_LINKS)
        self.mode_port = self.DeclareAbstractInputPort("mode", AbstractValue.Make(HybridMode()))
        self.reading_port = self.DeclareVectorInputPort("reading", len(READING_NAMES))
        self._command = self.DeclareDiscreteState(2 * NUM_LINKS + 2)
        self.DeclarePeriodicDiscreteUpdateEvent(self.step_s, 0.0, self._update)
        self.DeclareVectorOutputPort("joint_torques", NUM_LINKS, self._calc_torques,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("lift_off_request", 1, self._calc_request,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("touchdown_torques", NUM_LINKS + 1, self._calc_touchdown,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.solve_ms: list[float] = []

    def _inputs(self, context) -> dict:
        x = self.state_port.Eval(context)
        mode = self.mode_port.Eval(context)
        reading = self.reading_port.Eval(context)
        values = {f"theta[{i + 1}]": float(x[i]) for i in range(NUM_LINKS)}
        values.update({f"theta_dot[{i + 1}]": float(x[NUM_LINKS + i]) for i in range(NUM_LINKS)})
        values["phase"] = int(mode.phase)
        values.update({name: float(v) for name, v in zip(READING_NAMES, reading)})
        return values, mode

    def _update(self, context, discrete_state):
        values, mode = self._inputs(context)
        if mode.fallen:
            return EventStatus.DidNothing()
        time = float(context.get_time())
        self.controller.set_inputs(values)
        if not self.controller.initialized:
            self.controller.initialize(time)  # computes the first command from these inputs
        else:
            self.controller.do_step(time - self.step_s, self.step_s)
        out = self.controller.get_outputs()
        self.solve_ms.append(float(out["solve_time_ms"]))
        command = ([out[f"u[{i}]"] for i in range(1, NUM_LINKS + 1)]
                   + [float(out["lift_off_request"]), float(out["u_touchdown_valid"])]
                   + [out[f"u_touchdown[{i}]"] for i in range(1, NUM_LINKS + 1)])
        discrete_state.get_mutable_vector(self._command).SetFromVector(np.array(command))
        return EventStatus.Succeeded()

    def _calc_torques(self, context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._command).get_value()[:NUM_LINKS])

    def _calc_request(self, context, output: BasicVector) -> None:
        output.SetFromVector(
            context.get_discrete_state(self._command).get_value()[NUM_LINKS:NUM_LINKS + 1])

    def _calc_touchdown(self, context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._command).get_value()[NUM_LINKS + 1:])


@dataclass
class ClosedLoopDiagram:
    diagram: object
    plant: DrakeHybridBiped
    sensor: StairSensor
    nmpc: NmpcSystem
    terrain: Terrain
    rows: list = field(default_factory=list)


def build_closed_loop(plant_parameters: dict | None = None,
                      controller_parameters: dict | None = None,
                      step_s: float = MACRO_STEP_S,
                      latch_delay_s: float = 1e-9) -> ClosedLoopDiagram:
    """The Diagram of the Plant parameters' terrain and robot (components/plant.py's parameter
    names: stairs, stairs_start_x, torso scales, friction...) and the NMPC's parameters."""
    from pydrake.systems.primitives import ConstantVectorSource

    from biped_cosim.components.plant import Plant

    parameters = Plant("plant")
    parameters.set_parameters(dict(plant_parameters or {}))
    p = parameters.parameters
    terrain = p.terrain()
    robot = p.true_robot()
    builder = DiagramBuilder()
    plant = builder.AddSystem(DrakeHybridBiped(terrain, p.check_settings(), robot.masses_kg,
                                               robot.inertias_kgm2, robot.gravity_mps2,
                                               macro_step_s=step_s, latch_delay_s=latch_delay_s))
    plant.set_name("plant")
    sensor = builder.AddSystem(StairSensor(terrain))
    sensor.set_name("stair_sensor")
    nmpc = builder.AddSystem(NmpcSystem(controller_parameters, step_s))
    nmpc.set_name("nmpc")
    torso = builder.AddSystem(ConstantVectorSource(np.zeros(1)))
    builder.Connect(plant.GetOutputPort("stance_ankle_position"), sensor.get_input_port(0))
    builder.Connect(plant.GetOutputPort("state"), nmpc.state_port)
    builder.Connect(plant.GetOutputPort("mode"), nmpc.mode_port)
    builder.Connect(sensor.GetOutputPort("reading"), nmpc.reading_port)
    builder.Connect(nmpc.GetOutputPort("joint_torques"), plant.joint_torques_port)
    builder.Connect(nmpc.GetOutputPort("lift_off_request"), plant.lift_off_request_port)
    builder.Connect(nmpc.GetOutputPort("touchdown_torques"), plant.touchdown_torques_port)
    builder.Connect(torso.get_output_port(), plant.torso_torque_port)
    diagram = builder.Build()
    diagram.set_name("biped_closed_loop")
    return ClosedLoopDiagram(diagram, plant, sensor, nmpc, terrain)


def simulate_closed_loop(loop: ClosedLoopDiagram, duration_s: float, initial=None,
                         target_accuracy: float = 1e-12, max_step_s: float = 1e-3) -> dict:
    """Run the Diagram from the Plant component's initial state (or `initial`: (theta, theta_dot,
    stance_ankle, HybridMode)); logs a row per macro step into `loop.rows` (time, theta,
    theta_dot, stance ankle, phase, step_count); stops at a fall. Returns a summary."""
    from biped_cosim.components.plant import Plant

    simulator = Simulator(loop.diagram)
    context = simulator.get_mutable_context()
    context.SetAccuracy(target_accuracy)
    ResetIntegratorFromFlags(simulator, "runge_kutta5", max_step_s)
    plant_context = loop.plant.GetMyMutableContextFromRoot(context)
    if initial is None:
        reference = Plant("plant")
        reference.initialize(0.0)
        s = reference.hybrid_state
        initial = (s.theta, s.theta_dot, s.stance_ankle,
                   HybridMode(phase=s.phase, stance_leg=s.stance_leg))
    theta, theta_dot, stance, mode = initial
    loop.plant.set_hybrid_state(plant_context, 0.0, theta, theta_dot, stance, mode)
    simulator.Initialize()
    loop.rows.clear()
    steps = int(round(duration_s / loop.nmpc.step_s))
    for k in range(steps + 1):
        t = round(k * loop.nmpc.step_s, 9)  # the macro-step grid, without float drift
        if k > 0:
            simulator.AdvanceTo(t)
        x = plant_context.get_continuous_state_vector().CopyToVector()
        m = loop.plant.get_mode(plant_context)
        ankle = loop.plant.get_stance_ankle(plant_context)
        loop.rows.append({"time": t, "theta": x[:NUM_LINKS].tolist(),
                          "theta_dot": x[NUM_LINKS:].tolist(), "stance_ankle": ankle.tolist(),
                          "phase": int(m.phase), "step_count": int(m.step_count)})
        if m.fallen:
            break
    m = loop.plant.get_mode(plant_context)
    return {"fell": bool(m.fallen), "fall_reason": m.fall_reason or None,
            "sim_time_s": loop.rows[-1]["time"], "steps": int(m.step_count),
            "stairs_ascended": int(m.stairs_ascended),
            "stairs_descended": int(m.stairs_descended),
            "nmpc_solve_ms_median": (float(np.median(loop.nmpc.solve_ms)) if loop.nmpc.solve_ms
                                     else 0.0)}
