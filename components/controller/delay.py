"""Delay compensation: the measured state predicted one macro step ahead.

Under a Jacobi master (`algorithm = "jacobi"`, and libcosim, whose fixed-step algorithm is Jacobi)
every link is one macro step late: at t_n the controller reads x(t_n), but its output reaches the
plant only at t_n+1, while over [t_n, t_n+1] the plant holds the torque the controller sent one
step earlier. With `input_delay_steps = 1` the controller first predicts x(t_n+1) from x(t_n) and
that torque (and its lift-off request) with its own model, then solves the OCP from the
prediction: the torque it sends is then computed for the interval it will drive.

The prediction is the hybrid simulation of the plant component (core/hybrid_plant.py:
single support, touchdown, impact, double support, lift-off, relabelling) run on the controller's
NOMINAL robot and on a terrain rebuilt from the treads the stair sensor has reported (the
controller's TerrainView), never from the scenario. Its checks are relaxed (friction, hip height):
it predicts, it does not judge.
"""

from __future__ import annotations

import math

import numpy as np

from biped_cosim.components.controller.terrain_view import StairReading, TerrainView
from biped_cosim.core.plant_backend import DOUBLE_SUPPORT, HybridState, IntegrationSettings
from biped_cosim.core.plant_checks import CheckSettings
from biped_cosim.core.robot import RobotParameters
from biped_cosim.core.terrain import STAIR_RUN_MAX_M, Terrain

PREDICTION_CHECKS = CheckSettings(friction_coefficient=1e3, min_hip_height=0.0, force_tolerance=1e3,
                                  penetration_tolerance=1e-3,
                                  impact_model="paper")  # as before the plant's unilateral contacts
PREDICTION_INTEGRATION = IntegrationSettings(rtol=1e-8, atol=1e-8, max_step=0.01)


def terrain_from_view(view: TerrainView) -> tuple[Terrain, float]:
    """(a Terrain with the sensed treads, the height it is shifted down by): Terrain starts at
    z = 0, so every height is taken relative to the first known tread."""
    treads = sorted(view.treads, key=lambda t: t.x_end)
    if not treads:
        return Terrain.flat(), 0.0
    base = treads[0].z
    pairs = []
    previous = treads[0]
    for tread in treads[1:]:
        start = previous.x_end
        run = tread.x_end - start
        if run <= 1e-6 or not math.isfinite(run):
            continue
        # the last tread continues flat anyway; Terrain bounds a stair's run
        pairs.append((tread.z - previous.z, min(run, STAIR_RUN_MAX_M)))
        previous = tread
    start_x = treads[0].x_end if math.isfinite(treads[0].x_end) else 0.0
    try:
        return Terrain(pairs, start_x), base
    except Exception:  # noqa: BLE001 - an odd memory (overlapping treads): predict on flat ground
        return Terrain.flat(), base


class OneStepPredictor:
    """x(t_n+1) from x(t_n) under the held torque, on the controller's nominal robot."""

    def __init__(self, robot: RobotParameters | None = None):
        self.robot = robot or RobotParameters()
        self._key = None
        self._backend = None

    def _backend_for(self, view: TerrainView):
        from biped_cosim.core.hybrid_plant import HandDerivedBackend

        key = tuple((round(t.z, 9), round(t.x_start, 9), round(t.x_end, 9)) for t in view.treads)
        if key != self._key:
            terrain, base = terrain_from_view(view)
            self._backend = (HandDerivedBackend(self.robot, terrain, PREDICTION_CHECKS,
                                                PREDICTION_INTEGRATION), base)
            self._key = key
        return self._backend

    def predict(self, theta, theta_dot, phase: int, reading: StairReading, view: TerrainView, u,
                lift_off_request: bool, step_s: float):
        """(theta, theta_dot, phase, lifted_off) at the end of the step, present labelling
        (relabelled if a lift-off happened), from the state at its start with the stance ankle
        where the reading says."""
        backend, base = self._backend_for(view)
        state = HybridState(time=0.0, theta=tuple(float(v) for v in theta),
                            theta_dot=tuple(float(v) for v in theta_dot), phase=int(phase),
                            stance_leg=0, stance_ankle=(float(reading.stance_x),
                                                        float(reading.stance_z) - base))
        backend.reset(state)
        request = bool(lift_off_request) and phase == DOUBLE_SUPPORT
        try:
            backend.advance(0.0, step_s, [float(v) for v in u], 0.0, request)
        except (ArithmeticError, np.linalg.LinAlgError, ValueError):
            return np.asarray(theta, float), np.asarray(theta_dot, float), int(phase), False
        end = backend.state
        lifted = end.stance_leg != 0
        return (np.asarray(end.theta, float), np.asarray(end.theta_dot, float), int(end.phase),
                lifted)
