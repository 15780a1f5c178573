"""The Poincare map on the pre-impact section (analysis/pre_impact.py, pre_impact_protocols.py)."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from biped_cosim.analysis.poincare import ClosedLoop, PoincareSettings
from biped_cosim.analysis.pre_impact import (capture_context, counted_records, evaluate, plateau,
                                             project_onto_section, record_state)
from biped_cosim.analysis.pre_impact_protocols import Evaluator, newton

FLAT = Path(__file__).resolve().parents[1] / "configs" / "flat_ground.toml"


def _first_touchdown(loop: ClosedLoop) -> dict:
    """Step the loop to its first counted touchdown; (the record, the plant's outputs)."""
    for _ in range(60):
        measured = loop.advance()
        records = counted_records(loop.plant, measured)
        if records:
            return records[0]
    pytest.fail("no touchdown in 1.8 s")


@pytest.fixture(scope="module")
def first_context():
    """The loop on flat ground and the context of its first touchdown (t = 0.90 s)."""
    loop = ClosedLoop(FLAT)
    context = None
    for _ in range(60):  # a snapshot costs 0.4 s: only where the controller expects a touchdown
        if loop.master.outputs["controller"]["u_touchdown_valid"]:
            context = capture_context(loop, touchdown=1)
            if context is not None:
                break
        else:
            loop.advance()
    assert context is not None
    yield loop, context
    loop.close()


@pytest.mark.parametrize("backend", ["hand", "drake"])
def test_the_section_point_is_the_pre_impact_state_the_plant_logged(backend):
    loop = ClosedLoop(FLAT, [f"plant.backend={backend}"])
    try:
        record = _first_touchdown(loop)
        log = loop.plant.summary()["plant_event_log"]
        event = [line for line in log if "touchdown" in line][-1]
        assert float(re.match(r"t=([0-9.]+) s", event).group(1)) == pytest.approx(
            record["time_s"], abs=1e-4)
        state = record_state(record)
        # on the section: the swing sole on the ground (flat: z = 0), in single support before it
        ax, az = record["stance_ankle"]
        from biped_cosim.core.biped_model import BipedModel
        ankle = BipedModel(loop.plant.robot).points(np.array(record["theta"]))["ankle_swing"]
        assert abs(az + float(ankle[1])) < 1e-9 and float(ankle[0]) > 0.0
        if backend == "hand":  # the impact the plant applied started from this state
            _, theta, theta_dot_minus, _, _ = loop.plant.backend.last_impact
            assert np.array_equal(np.r_[theta, theta_dot_minus], state)
            assert record["step_count"] == 0 and loop.plant.get_output("step_count") == 1
        else:  # the Drake backend logs the same state as the hand-derived one
            expected = np.array([0.472693, -0.333784, -0.034943, -0.593362, 0.070505,
                                 0.59562, 0.038566, 0.101857, 0.666875, -0.257311])
            assert np.abs(state - expected).max() < 1e-5
        # carried by the plant's state, as the master's snapshots need
        snapshot = loop.plant.get_state()
        loop.advance()
        assert loop.plant.pre_impact_records == []
        loop.plant.set_state(snapshot)
        assert loop.plant.last_pre_impact == record
    finally:
        loop.close()


def test_an_evaluation_starts_on_the_recorded_section_point_and_reaches_the_next(first_context):
    loop, context = first_context
    x = np.array(context.state)
    assert np.abs(project_onto_section(loop.plant, x) - x).max() < 1e-9  # already on S
    result = evaluate(loop, context, x, steps=1)
    assert result.failure is None, result.failure
    assert result.section_error < 1e-8  # the plant reached the asked pre-impact state again
    words = result.signature.split()
    assert words[0] == "T0" and words[1].startswith("L") and words[2].startswith("T")
    assert np.all(np.isfinite(result.image)) and np.abs(result.image - x).max() > 1e-3
    again = evaluate(loop, context, x, steps=1)  # restored, the loop repeats itself exactly
    assert np.array_equal(again.image, result.image) and again.signature == result.signature


def test_newton_reduces_the_residual(first_context):
    loop, context = first_context
    settings = PoincareSettings(newton_iterations=1, newton_tolerance=1e-9)
    evaluate_many = Evaluator(FLAT, (), settings, loop, context)
    solution = newton(evaluate_many, np.array(context.state), 1, settings, lambda text: None)
    history = solution["history"]
    assert len(history) == 2, solution["why"]
    assert history[1] < history[0]


def test_a_plateau_is_two_neighbouring_deltas_within_ten_percent():
    rows = [{"delta": d, "max_abs_eigenvalue": v}
            for d, v in [(0.05, 0.9), (0.02, 0.7), (0.01, 0.74), (0.005, 1.3), (0.002, 0.8)]]
    assert plateau(rows) == {"accepted_delta": 0.01, "two_smallest_agree": False}
    rows[-1]["max_abs_eigenvalue"] = 1.25
    assert plateau(rows) == {"accepted_delta": 0.002, "two_smallest_agree": True}


def _linear_map(monkeypatch, matrix: np.ndarray, centre: np.ndarray) -> None:
    """Replace the closed loop's evaluations by P(x) = centre + A^steps (x - centre)."""
    import biped_cosim.analysis.pre_impact_protocols as protocols
    from biped_cosim.analysis.pre_impact import Evaluation

    def fake(loop, context, x, steps=1, step_s=0.03):
        x = np.asarray(x, dtype=float)
        image = centre + np.linalg.matrix_power(matrix, steps) @ (x - centre)
        return Evaluation(start=x, image=image, points=[x, image], signature="T0 L13 T27",
                          section_error=0.0)
    monkeypatch.setattr(protocols, "evaluate", fake)


def test_the_json_has_the_keys_and_newton_finds_a_known_fixed_point(tmp_path, monkeypatch,
                                                                     capsys):
    from biped_cosim.app.cli import main

    rng = np.random.default_rng(3)
    matrix = rng.uniform(-0.25, 0.25, (10, 10))
    matrix[0, 0] = -1.2  # one eigenvalue outside the unit circle
    centre = np.linspace(-0.5, 0.5, 10)
    _linear_map(monkeypatch, matrix, centre)
    path = tmp_path / "p.json"
    status = main(["analyze", "poincare", "--config", str(FLAT), "--walks", "1", "--json",
                   str(path), "--walk-time", "1.2", "--skip-steps", "0", "--section",
                   "pre_impact", "--deltas", "0.01,0.002", "--maps", "1,2"])
    assert status == 0
    err = capsys.readouterr().err
    assert "1 walks are too few" in err
    result = json.loads(path.read_text())
    assert result["section"].startswith("pre_impact")
    for key in ("fixed_point", "fixed_point_residual", "eigenvalues", "max_abs_eigenvalue",
                "stable", "delta_sweep", "branches", "warnings", "paper_protocol", "maps"):
        assert key in result, key
    assert [row["delta"] for row in result["delta_sweep"]] == [0.01, 0.002]
    for row in result["delta_sweep"]:
        assert set(row) >= {"delta", "eigenvalues", "max_abs_eigenvalue"}
    expected = np.abs(np.linalg.eigvals(matrix)).max()
    step = result["maps"]["step"]
    assert step["newton_converged"] and step["fixed_point_residual"] < 1e-9
    assert np.allclose(step["fixed_point"], centre, atol=1e-9)
    assert step["max_abs_eigenvalue"] == pytest.approx(expected, rel=1e-6)
    assert result["accepted_map"] == "stride"  # its eigenvalues: the squares
    assert result["max_abs_eigenvalue"] == pytest.approx(expected ** 2, rel=1e-6)
    assert result["stable"] is False and result["fixed_point_residual"] < 1e-9
    assert result["paper_protocol"]["max_abs_eigenvalue"] == pytest.approx(expected, rel=1e-6)
    assert result["context"]["rerun_error"] == 0.0
    assert result["branches"]["base"] == "T0 L13 T27" and result["branches"]["off_base"] == []
