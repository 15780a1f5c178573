"""Small test components for the co-simulation master (no biped physics here).

- `Oscillator`: a mass-spring-damper plant, exact zero-order-hold discretisation over each step.
- `PDController`: a PD law on a measured position and velocity, with a force limit.
- `Counter`: an integer that counts the steps it took (its output at t_n is n).
- `Relay`: hands its input on one step later (output at the end of a step = the input it held
  during that step); a chain Counter -> Relay -> Relay shows each link's delay exactly.
- `Faulty`: passes a number through and fails on purpose at a given time (an exception, a
  KeyboardInterrupt, or a NaN output), to test what the master does then.

All of them follow interface/component.py: parameters in a frozen dataclass, class-level port
table, state in `self._state` (saved by get_state / set_state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from biped_cosim.interface.component import (Component, ComponentError, ComponentStepError, Port,
                                   parameter_field)

# --------------------------------------------------------------------------------------------
# Oscillator


@dataclass(frozen=True)
class OscillatorParameters:
    mass: float = parameter_field(1.0, "kg", "moving mass", minimum=1e-9)
    stiffness: float = parameter_field(40.0, "N/m", "spring constant", minimum=0.0)
    damping: float = parameter_field(0.5, "N.s/m", "viscous damping", minimum=0.0)
    initial_state: tuple[float, float] = parameter_field((0.1, 0.0), "",
                                                         "initial position (m) and velocity (m/s)")
    position_limit: float = parameter_field(10.0, "m", "|position| above this sets limit_exceeded",
                                            minimum=0.0)


class Oscillator(Component):
    """m x'' + c x' + k x = force; exact over a step for a force held constant (ZOH).

    Ports: input force (N); outputs position (m), velocity (m/s), energy (J, kinetic + spring),
    limit_exceeded (Boolean, |position| > position_limit).
    """

    Parameters = OscillatorParameters
    signal_ports = (
        Port("force", "input", "Real", "N", 0.0, "external force on the mass"),
        Port("position", "output", "Real", "m", 0.0, "position of the mass"),
        Port("velocity", "output", "Real", "m/s", 0.0, "velocity of the mass"),
        Port("energy", "output", "Real", "J", 0.0, "kinetic plus spring energy"),
        Port("limit_exceeded", "output", "Boolean", "", False, "|position| > position_limit"),
    )

    def _initialize(self, start_time: float) -> None:
        self._state = {"x": np.array(self.parameters.initial_state, dtype=float),
                       "max_abs_position": abs(self.parameters.initial_state[0])}
        self._discrete: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._publish()

    def _matrices(self, step_size: float) -> tuple[np.ndarray, np.ndarray]:
        if step_size not in self._discrete:
            from scipy.linalg import expm
            p = self.parameters
            augmented = np.zeros((3, 3))
            augmented[0, 1] = 1.0
            augmented[1, :] = (-p.stiffness / p.mass, -p.damping / p.mass, 1.0 / p.mass)
            exp = expm(augmented * step_size)
            self._discrete[step_size] = (exp[:2, :2], exp[:2, 2])
        return self._discrete[step_size]

    def _do_step(self, current_time: float, step_size: float) -> None:
        a, b = self._matrices(step_size)
        state = self._state
        state["x"] = a @ state["x"] + b * self.inputs["force"]
        state["max_abs_position"] = max(state["max_abs_position"], abs(float(state["x"][0])))
        self._publish()

    def _publish(self) -> None:
        x, v = (float(value) for value in self._state["x"])
        p = self.parameters
        self.outputs.update(position=x, velocity=v,
                            energy=0.5 * p.mass * v * v + 0.5 * p.stiffness * x * x,
                            limit_exceeded=abs(x) > p.position_limit)

    def summary(self) -> dict:
        return {"max_abs_position_m": self._state["max_abs_position"],
                "final_energy_j": self.outputs["energy"]}


# --------------------------------------------------------------------------------------------
# PD controller


@dataclass(frozen=True)
class PDControllerParameters:
    kp: float = parameter_field(30.0, "N/m", "proportional gain", minimum=0.0)
    kd: float = parameter_field(5.0, "N.s/m", "derivative gain", minimum=0.0)
    setpoint: float = parameter_field(0.0, "m", "target position")
    max_force: float = parameter_field(100.0, "N", "force limit (symmetric)", minimum=0.0)


class PDController(Component):
    """force = clip(kp (setpoint - position) - kd velocity, +-max_force), from the inputs it holds.

    The output at the end of a step is computed from the inputs the master gave for that step
    (under Gauss-Seidel after the plant: the plant's state at the end of the step).
    """

    Parameters = PDControllerParameters
    signal_ports = (
        Port("position", "input", "Real", "m", 0.0, "measured position"),
        Port("velocity", "input", "Real", "m/s", 0.0, "measured velocity"),
        Port("force", "output", "Real", "N", 0.0, "commanded force"),
    )

    def _initialize(self, start_time: float) -> None:
        self._state = {"max_abs_force": 0.0}
        self._compute()

    def _do_step(self, current_time: float, step_size: float) -> None:
        self._compute()

    def _compute(self) -> None:
        p = self.parameters
        force = p.kp * (p.setpoint - self.inputs["position"]) - p.kd * self.inputs["velocity"]
        force = min(max(force, -p.max_force), p.max_force)
        self.outputs["force"] = force
        self._state["max_abs_force"] = max(self._state["max_abs_force"], abs(force))

    def summary(self) -> dict:
        return {"max_abs_force_n": self._state["max_abs_force"]}


# --------------------------------------------------------------------------------------------
# Counter and Relay (make the algorithms' delays visible)


@dataclass(frozen=True)
class CounterParameters:
    start: int = parameter_field(0, "1", "the count at the start time")


class Counter(Component):
    """Outputs `count` = start + the number of steps taken, and the times the master gave it."""

    Parameters = CounterParameters
    signal_ports = (
        Port("count", "output", "Integer", "1", 0, "start + steps taken"),
        Port("value", "output", "Real", "1", 0.0, "the count as a real number"),
        Port("step_start", "output", "Real", "s", 0.0,
             "current_time of the last do_step (the start time at initialisation)"),
        Port("step_size", "output", "Real", "s", 0.0, "step_size of the last do_step (0 at first)"),
    )

    def _initialize(self, start_time: float) -> None:
        self._state = {"count": self.parameters.start}
        self.outputs.update(count=self._state["count"], value=float(self._state["count"]),
                            step_start=start_time, step_size=0.0)

    def _do_step(self, current_time: float, step_size: float) -> None:
        self._state["count"] += 1
        count = self._state["count"]
        self.outputs.update(count=count, value=float(count), step_start=current_time,
                            step_size=step_size)

    def summary(self) -> dict:
        return {"final_count": self._state["count"]}


class Relay(Component):
    """output `y` at the end of a step = the input `u` it held during the step (y(t0) = u(t0))."""

    signal_ports = (
        Port("u", "input", "Real", "", 0.0, "value to pass on (any unit)"),
        Port("y", "output", "Real", "", 0.0, "the input of the step just taken"),
    )

    def _initialize(self, start_time: float) -> None:
        self.outputs["y"] = self.inputs["u"]

    def _do_step(self, current_time: float, step_size: float) -> None:
        self.outputs["y"] = self.inputs["u"]


# --------------------------------------------------------------------------------------------
# Faulty


@dataclass(frozen=True)
class FaultyParameters:
    fail_at: float = parameter_field(1.0, "s",
                                     "fail in the step that starts at this time (or later)")
    failure: str = parameter_field("error", "",
                                   '"error", "step_error", "interrupt", "nan" or "none"')

    def __post_init__(self):
        if self.failure not in ("error", "step_error", "interrupt", "nan", "none"):
            raise ValueError(f'failure must be "error", "step_error", "interrupt", "nan" or '
                             f'"none", '
                             f"got {self.failure!r}")


class Faulty(Component):
    """Passes `u` to `y` and fails on purpose in the step that starts at `fail_at`."""

    Parameters = FaultyParameters
    signal_ports = (
        Port("u", "input", "Real", "", 0.0, "value to pass on (any unit)"),
        Port("y", "output", "Real", "", 0.0, "the input, until the failure"),
        Port("failed", "output", "Boolean", "", False, "true after a 'nan' failure"),
    )

    def _initialize(self, start_time: float) -> None:
        self.outputs["y"] = self.inputs["u"]
        self.terminate_calls = 0

    def _do_step(self, current_time: float, step_size: float) -> None:
        if current_time >= self.parameters.fail_at - 1e-12:
            failure = self.parameters.failure
            if failure == "error":
                raise RuntimeError(f"{self.name}: deliberate failure at t = {current_time:g} s")
            if failure == "step_error":
                raise ComponentStepError(f"{self.name}: state became NaN at t = {current_time:g} s")
            if failure == "interrupt":
                raise KeyboardInterrupt
            if failure == "nan":
                self.outputs.update(y=math.nan, failed=True)
                return
        self.outputs["y"] = self.inputs["u"]

    def _terminate(self) -> None:
        self.terminate_calls = getattr(self, "terminate_calls", 0) + 1

    def summary(self) -> dict:
        return {"failure_mode": self.parameters.failure}


__all__ = ["Oscillator", "PDController", "Counter", "Relay", "Faulty", "ComponentError"]
