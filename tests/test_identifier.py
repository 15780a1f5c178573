"""The RBF network (core/rbf.py) and the identifier component (components/identifier.py)."""

import casadi as ca
import numpy as np
import pytest

from biped_cosim.core import rbf
from biped_cosim.interface.component import ComponentError
from biped_cosim.components.identifier import SHIPPED_OFFLINE_DATA, Identifier, offline_network
from biped_cosim.benchmarks.identifier import walk_with_identifier


def test_casadi_expression_equals_the_numpy_network():
    vector = np.array(offline_network(str(SHIPPED_OFFLINE_DATA), 400, 0))
    rng = np.random.default_rng(1)
    q, v, a = ca.SX.sym("q", 5), ca.SX.sym("v", 5), ca.SX.sym("a", 5)
    net = ca.SX.sym("net", rbf.NETWORK_SIZE)
    f = ca.Function("r", [q, v, a, net], [rbf.residual_expression(q, v, a, net)])
    mean = vector[rbf.LAYOUT.mean]
    for _ in range(5):
        x = mean + rng.normal(0.0, 0.5, 15)
        symbolic = np.asarray(f(x[:5], x[5:10], x[10:], vector)).ravel()
        assert np.allclose(symbolic, rbf.predict(x, vector), rtol=1e-12, atol=1e-12)


def test_the_zero_network_predicts_zero():
    assert np.all(rbf.predict(np.ones(15), np.zeros(rbf.NETWORK_SIZE)) == 0.0)


def test_nlms_learns_a_representable_target():
    """Targets that the output layer can represent exactly are learnt to a small error."""
    vector = np.array(offline_network(str(SHIPPED_OFFLINE_DATA), 400, 0))
    truth = np.random.default_rng(2).normal(0.0, 1.0, (rbf.N_OUTPUTS, rbf.N_OUTPUT_WEIGHTS))
    mean = vector[rbf.LAYOUT.mean]
    rng = np.random.default_rng(3)
    errors = []
    for _ in range(3000):
        x = mean + rng.normal(0.0, 0.3, 15) / np.maximum(vector[rbf.LAYOUT.inv_scale], 1e-9)
        vector, error = rbf.nlms_update(vector, x, truth @ rbf.features(x, vector), rate=0.5)
        errors.append(np.abs(error).max())
    assert np.median(errors[-100:]) < 0.05 * np.median(errors[:100])


def test_offline_network_is_deterministic_and_beats_the_nominal_model():
    first = offline_network.__wrapped__(str(SHIPPED_OFFLINE_DATA), 400, 0)
    assert first == offline_network.__wrapped__(str(SHIPPED_OFFLINE_DATA), 400, 0)
    # on the nominal robot (no on-line training) the network predicts the discretisation error
    _, errors = walk_with_identifier({}, 6.0, {"learning_rate": 0.0})
    assert len(errors) > 50
    prediction, model = np.median(errors, axis=0)
    assert prediction < 0.3 * model, (prediction, model)


def test_online_training_follows_a_heavier_torso():
    """+30 % torso mass and inertia: the a-priori error of the network falls well below the
    nominal model's error within the first 2 s of walking."""
    _, errors = walk_with_identifier({"torso_mass_scale": 1.3, "torso_inertia_scale": 1.3}, 2.5)
    assert len(errors) >= 40
    prediction, model = np.median(errors[20:], axis=0)
    assert model > 3.0  # the nominal model is clearly wrong here (N m, RMS over the joints)
    assert prediction < 0.5 * model, (prediction, model)


def test_only_whole_single_support_steps_are_samples():
    identifier, errors = walk_with_identifier({}, 1.2)
    # the walk starts with a 0.6 s double support: at most (1.2 - 0.6) / 0.03 samples
    assert 0 < identifier.get_output("samples") <= 20
    assert identifier.get_output("samples") == len(errors)


def test_a_paused_identifier_continues_identically():
    identifier, _ = walk_with_identifier({"torso_mass_scale": 1.3}, 1.5)
    saved = identifier.get_state()
    rng = np.random.default_rng(4)
    sample = {**{name: value for name, value in identifier.inputs.items()}}
    sample.update({f"theta_dot[{i}]": identifier.inputs[f"theta_dot[{i}]"] + rng.normal(0, 0.01)
                   for i in range(1, 6)})
    identifier.set_inputs(sample)
    identifier.do_step(1.5, 0.03)
    straight = identifier.get_outputs()
    identifier.set_state(saved)
    identifier.set_inputs(sample)
    identifier.do_step(1.5, 0.03)
    assert identifier.get_outputs() == straight


def test_bad_use_names_the_problem():
    identifier = Identifier("identifier")
    with pytest.raises(ComponentError, match='no parameter named "learning_rat".*"learning_rate"'):
        identifier.set_parameters({"learning_rat": 0.1})
    with pytest.raises(ComponentError, match="learning_rate"):
        identifier.set_parameters({"learning_rate": 3.0})
    identifier.initialize(0.0)
    with pytest.raises(ComponentError, match="step_s"):
        identifier.do_step(0.0, 0.01)


def test_port_table():
    ports = Identifier.port_map()
    assert sum(1 for n in ports if n.startswith("rbf[")) == rbf.NETWORK_SIZE
    assert ports["u[1]"].causality == "input" and ports["u[1]"].unit == "N.m"
    assert ports["prediction_error_nm"].causality == "output"


def test_the_shipped_offline_data_is_what_its_command_makes(tmp_path):
    """components/data/identifier_offline.npz equals a fresh run of the documented command, to
    the rounding of the machine: the same command differs by at most 2e-11 (inputs up to 83,
    targets up to 12) on a CPU with AVX-512 against the one that made the file; any change of
    the command's data (seed, noise, walker) moves the samples by far more."""
    from biped_cosim.app.identifier_data import main

    assert main(["--out", str(tmp_path / "data.npz")]) == 0
    with np.load(tmp_path / "data.npz") as fresh, np.load(SHIPPED_OFFLINE_DATA) as shipped:
        for name in ("inputs", "targets"):
            assert fresh[name].shape == shipped[name].shape
            np.testing.assert_allclose(fresh[name], shipped[name], rtol=1e-9, atol=1e-9)


def test_a_bad_offline_data_file_is_named(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    identifier = Identifier("identifier")
    identifier.set_parameters({"offline_data": str(bad)})
    with pytest.raises(ComponentError, match="identifier: off-line data .*bad.npz"):
        identifier.initialize(0.0)
    short = tmp_path / "short.npz"
    np.savez(short, inputs=np.zeros((30, 15)), targets=np.zeros((30, 5)))
    identifier = Identifier("identifier")
    identifier.set_parameters({"offline_data": str(short)})
    with pytest.raises(ComponentError, match="holds 30 samples, fewer than offline_samples = 400"):
        identifier.initialize(0.0)
