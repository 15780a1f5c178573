"""Drive a Plant with the Controller without the co-simulation master (campaigns and tests).

One macro step of the same Gauss-Seidel loop as `configs/biped_base.toml`: the controller reads
the plant's outputs at t and its torques drive the plant over [t, t + step_s]. `macro_step_time`
gives t_k exactly as the master computes it (integer nanoseconds, cosim/clock.py), so a campaign
and `biped-cosim run` of the same scenario produce the same numbers bit for bit.
"""

from __future__ import annotations

from components.controller.nmpc import Controller

CONTROLLER_INPUTS = tuple(p.name for p in Controller.input_ports())
MACRO_STEP_NS = 30_000_000  # the scenario configs' macro step, 0.030 s


def macro_step_time(k: int, step_ns: int = MACRO_STEP_NS) -> float:
    """t_k = k h in seconds, the correctly rounded k * step_ns / 1e9 (the master's clock)."""
    return k * step_ns / 1_000_000_000


def closed_loop_step(plant, controller, time_s: float, step_s: float = 0.03) -> tuple[dict, dict]:
    """Advance both by one macro step; return (the controller's outputs, the plant's outputs)."""
    measured = plant.get_outputs()
    controller.set_inputs({name: measured[name] for name in CONTROLLER_INPUTS})
    controller.do_step(time_s, step_s)
    command = controller.get_outputs()
    plant.set_inputs({**{f"u[{i}]": command[f"u[{i}]"] for i in range(1, 6)},
                      "lift_off_request": command["lift_off_request"]})
    plant.do_step(time_s, step_s)
    return command, plant.get_outputs()
