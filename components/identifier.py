"""The RBF identifier component: learns on-line what the controller's model gets wrong.

The paper (Section 4): RBF networks trained off-line on a few hundred samples, then on-line (only
the output weights), used by the NMPC as its prediction model, cascaded over the horizon. Here
the network predicts the torque residual of the hand-derived model under the NMPC's own
discretisation (core/rbf.py, docs/identifier.md):

    r = u_applied - ID_nominal(q_n, v_n, (v_{n+1} - v_n) / h)

Wiring (configs/biped_base.toml): the identifier reads the plant's state and the torque the
plant held over its last step (`plant.u_held`: both from the same plant step, so the pairing is
right under Gauss-Seidel and Jacobi alike), pairs them with the state it kept from the previous
communication point, and trains on that sample if the robot was in single support
over the whole step with the same stance leg (no impact, no lift-off, no relabelling inside it).
Its output `rbf[1..N]` is the whole network as one vector (rbf.LAYOUT), read by the controller
with `model = "rbf"`.

Off-line training (the paper's "mild off-line training", 400 samples): at initialisation, from a
data file of samples taken on a seeded walk of the computed-torque walker on the NOMINAL robot
(app/identifier_data.py; `python -m biped_cosim.app.identifier_data --out FILE` made the
shipped file components/data/identifier_offline.npz). The controller's nominal model is the truth
there, so the off-line network learns the discretisation error only; what the real robot differs in
(a heavier torso, a push) is learnt on-line.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from biped_cosim.core import rbf
from biped_cosim.core.biped_model import BipedModel
from biped_cosim.interface.component import (Component, ComponentError, ComponentStepError, Port,
                                             parameter_field, vector_ports)
from biped_cosim.core.robot import RobotParameters

#: the shipped off-line data (400 samples; python -m biped_cosim.app.identifier_data makes it)
SHIPPED_OFFLINE_DATA = Path(__file__).resolve().parent / "data" / "identifier_offline.npz"


@dataclass(frozen=True)
class IdentifierParameters:
    """Training settings (the network's size is fixed: rbf.N_CENTERS)."""

    learning_rate: float = parameter_field(
        0.2, "1", "eta of the on-line update of the output weights ((19), normalised LMS: stable "
        "in (0, 2)); 0 switches on-line training off", 0.0, 2.0)
    nlms_regularisation: float = parameter_field(
        1.0, "1", "added to |phi|^2 in the normalised step (damps the update when the regressors "
        "are small)", 1e-9)
    offline_data: str = parameter_field(
        "", "", "the off-line training data file (.npz with inputs (N, 15) and targets (N, 5), "
        "made by the project's identifier_data tool, not carried by the FMU); empty: the shipped "
        "400 samples")
    offline_samples: int = parameter_field(400, "1", "off-line training samples, the first ones "
                                           "of the data file (paper: 400)",
                                           rbf.N_OUTPUT_WEIGHTS, 5000)
    offline_seed: int = parameter_field(0, "1", "seed of the k-means of the off-line fit", 0)
    step_s: float = parameter_field(0.03, "s", "the macro step the samples are taken over (the "
                                    "controller's dt); a step of another size is an error",
                                    1e-3, 0.2)


def sample_of_step(model: BipedModel, theta0, theta_dot0, theta_dot1, u, step_s):
    """(input x (15,), target r (5,)) of one single-support step."""
    acceleration = (np.asarray(theta_dot1) - np.asarray(theta_dot0)) / step_s
    x = np.concatenate([theta0, theta_dot0, acceleration])
    target = np.asarray(u, dtype=float) - model.inverse_dynamics(theta0, theta_dot0, acceleration)
    return x, target


def read_offline_data(path: str | Path, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """The first `samples` (inputs, targets) of a data file; ValueError naming what is wrong."""
    path = Path(path)
    try:
        with np.load(path) as data:
            inputs, targets = np.asarray(data["inputs"]), np.asarray(data["targets"])
    except (OSError, KeyError, ValueError) as error:
        raise ValueError(f"off-line data {path}: {type(error).__name__}: {error} (make one with "
                         f"`python -m biped_cosim.app.identifier_data --out FILE`)") from error
    if inputs.ndim != 2 or inputs.shape[1:] != (15,) or targets.shape != (len(inputs), 5):
        raise ValueError(f"off-line data {path}: inputs {inputs.shape} and targets "
                         f"{targets.shape}, expected (N, 15) and (N, 5)")
    if len(inputs) < samples:
        raise ValueError(f"off-line data {path} holds {len(inputs)} samples, fewer than "
                         f"offline_samples = {samples}")
    return inputs[:samples], targets[:samples]


@functools.lru_cache(maxsize=8)
def offline_network(path: str, samples: int, seed: int) -> tuple:
    """The network fitted off-line to the first `samples` of the data file (a tuple, cached per
    process: deterministic)."""
    inputs, targets = read_offline_data(path, samples)
    return tuple(rbf.fit_offline(inputs, targets, seed=seed))


def state_vector(values, name) -> np.ndarray:
    return np.array([values[f"{name}[{i}]"] for i in range(1, 6)], dtype=float)


def single_support_step(before, after) -> bool:
    """Both ends of a step in single support on the same stance leg, no touchdown in between."""
    return (before["phase"] == 0 and after["phase"] == 0
            and before["stance_leg"] == after["stance_leg"]
            and before["step_count"] == after["step_count"])


class Identifier(Component):
    """The RBF identifier (see the module docstring). Outputs the network every step."""

    Parameters = IdentifierParameters
    macro_step_parameter = "step_s"
    signal_ports = (
        *vector_ports("theta", 5, "input", "rad", "measured absolute link angle"),
        *vector_ports("theta_dot", 5, "input", "rad/s", "measured link angular velocity"),
        Port("phase", "input", "Integer", "", 1, "0 single, 1 double support", 0, 1),
        Port("stance_leg", "input", "Integer", "", 0, "physical leg in stance", 0, 1),
        Port("step_count", "input", "Integer", "", 0, "touchdowns so far", 0),
        *vector_ports("u", 5, "input", "N.m", "the torque the plant held over its last step "
                      "(plant.u_held)"),
        *vector_ports("rbf", rbf.NETWORK_SIZE, "output", "",
                      "the network (core/rbf.py LAYOUT: normalisation, centres, widths, "
                      "output layer)"),
        Port("prediction_error_nm", "output", "Real", "N.m", 0.0,
             "RMS over the joints of the network's a-priori error on the last sample"),
        Port("model_error_nm", "output", "Real", "N.m", 0.0,
             "RMS over the joints of the nominal model's error on the last sample (the target)"),
        Port("samples", "output", "Integer", "", 0,
             "single-support steps seen on-line so far (each "
             "a training sample when learning_rate > 0)"),
    )

    def _initialize(self, start_time: float) -> None:
        p = self.parameters
        self.model = BipedModel(RobotParameters())
        data = p.offline_data or str(SHIPPED_OFFLINE_DATA)
        try:
            self.network = np.array(offline_network(data, p.offline_samples, p.offline_seed))
        except ValueError as error:
            raise ComponentError(f"{self.name}: {error}") from error
        self.previous = dict(self.inputs)
        self.samples = 0
        self._publish(0.0, 0.0)

    def _do_step(self, current_time: float, step_size: float) -> None:
        p = self.parameters
        if not math.isclose(step_size, p.step_s, rel_tol=1e-9):
            raise ComponentStepError(f"{self.name}: step_size {step_size} s differs from the "
                                     f"parameter step_s = {p.step_s} s")
        now = dict(self.inputs)
        before = self.previous
        prediction_error = model_error = float("nan")
        if single_support_step(before, now):
            x, target = sample_of_step(self.model, state_vector(before, "theta"),
                                       state_vector(before, "theta_dot"),
                                       state_vector(now, "theta_dot"), state_vector(now, "u"),
                                       step_size)
            if not np.all(np.isfinite(x)) or not np.all(np.isfinite(target)):
                raise ComponentStepError(f"{self.name}: a non-finite training sample at "
                                         f"t = {current_time:.3f} s (inputs theta, theta_dot, u)")
            model_error = float(np.sqrt(np.mean(target ** 2)))
            self.samples += 1
            if p.learning_rate > 0.0:
                self.network, error = rbf.nlms_update(self.network, x, target, p.learning_rate,
                                                      p.nlms_regularisation)
            else:
                error = target - rbf.predict(x, self.network)
            prediction_error = float(np.sqrt(np.mean(error ** 2)))
        self.previous = now
        self._publish(prediction_error, model_error)

    def _publish(self, prediction_error: float, model_error: float) -> None:
        for i, value in enumerate(self.network):
            self.outputs[f"rbf[{i + 1}]"] = float(value)
        if math.isfinite(prediction_error):
            self.outputs["prediction_error_nm"] = prediction_error
            self.outputs["model_error_nm"] = model_error
        self.outputs["samples"] = self.samples

    def _get_state(self):
        return {"network": self.network.copy(), "previous": dict(self.previous),
                "samples": self.samples}

    def _set_state(self, internal) -> None:
        self.network = np.array(internal["network"])
        self.previous = dict(internal["previous"])
        self.samples = int(internal["samples"])
