"""The external disturbance estimate for the torque projection (an observer in the sense of
offset-free MPC, Maeder, Borrelli and Morari 2009, used here for safety only).

After each macro step the controller compares the measured velocities with what its own model
predicts for that step (the hybrid simulation of `delay.OneStepPredictor` from the previous
measured state under the torque it sent): the difference is what an external generalised force
did, d = D(q) (v_measured - v_predicted) / dt (N m, absolute angles; a torque on the torso enters
as d_3). The torque projection (safety.py) then judges the torque with D a + h = B u + d: the
stance CoP, the friction and the normal forces stay inside their bounds under the push. The OCP
still predicts without d: with d in its dynamics too, held over the horizon, the pushes fell more
(docs/nmpc.md 4h). In double support only the part of d that moves the robot is seen (a force
along the constraint does not move it).

The estimate is zero after a phase change, a lift-off or a touchdown within the step (the model's
own hybrid prediction then carries the event), and below `DEADBAND_NM` (with the exact model and
no push the prediction agrees with the plant to 1e-13, and the walk is the same to the bit; a
larger model error, such as +30 % torso mass, is estimated too).
"""

from __future__ import annotations

import numpy as np

from biped_cosim.components.controller.delay import OneStepPredictor
from biped_cosim.core.biped_model import BipedModel

#: N m: a largest component below this is taken as no disturbance
DEADBAND_NM = 10.0


class DisturbanceEstimator:
    """d from the last step: `record(...)` what was sent, `estimate(...)` at the next step."""

    def __init__(self, model: BipedModel, dt: float):
        self.model = model
        self.dt = dt
        self.predictor = OneStepPredictor(model.parameters)
        self.sent = None

    def record(self, theta, theta_dot, phase: int, reading, u, lift_off_request: bool,
               touchdown_torque: bool) -> None:
        """The state and torque of the step about to run (None: nothing to compare)."""
        if lift_off_request or touchdown_torque:
            self.sent = None
            return
        self.sent = (np.array(theta, float), np.array(theta_dot, float), int(phase), reading,
                     np.array(u, float))

    def estimate(self, theta, theta_dot, phase: int, reading, view) -> np.ndarray:
        """d (N m) at the present measured state, from the step that led to it."""
        sent, self.sent = self.sent, None
        if sent is None or sent[2] != phase or abs(sent[3].stance_x - reading.stance_x) > 1e-9:
            return np.zeros(5)
        theta0, theta_dot0, phase0, reading0, u = sent
        _, predicted, new_phase, lifted = self.predictor.predict(
            theta0, theta_dot0, phase0, reading0, view, u, False, self.dt)
        if new_phase != phase or lifted:
            return np.zeros(5)
        mass_matrix = self.model._terms(np.asarray(theta, float), np.asarray(theta_dot, float))[0]
        d = mass_matrix @ (np.asarray(theta_dot, float) - predicted) / self.dt
        return d if np.max(np.abs(d)) >= DEADBAND_NM else np.zeros(5)

    def get_state(self):
        return self.sent

    def set_state(self, state) -> None:
        self.sent = state
