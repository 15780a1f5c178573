"""The Poincare-map analysis (analysis/poincare.py, `biped-cosim analyze poincare`)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from biped_cosim.analysis.poincare import (AnalysisError, ClosedLoop, PoincareSettings,
                                           instance_parameters, run_poincare)
from biped_cosim.interface.component import ComponentError
from biped_cosim.app.cli import main

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_quadratic_lyapunov_of_a_stable_and_an_unstable_map():
    from biped_cosim.analysis.poincare import step_to_step_lyapunov
    stable = np.array([[0.5, 0.3], [-0.2, 0.8]])
    result = step_to_step_lyapunov(stable)
    P = np.array(result["matrix"])
    assert result["exists"] and result["min_eigenvalue"] > 0.0
    assert np.allclose(stable.T @ P @ stable - P, -np.eye(2), atol=1e-10)
    assert step_to_step_lyapunov(np.array([[1.1, 0.0], [0.0, 0.2]]))["exists"] is False


def test_bad_settings_name_the_setting():
    with pytest.raises(AnalysisError, match="walks must be >= 1"):
        PoincareSettings(walks=0)
    with pytest.raises(AnalysisError, match="delta must be a positive number"):
        PoincareSettings(delta=0.0)
    with pytest.raises(AnalysisError, match="section_offset_steps must be >= 1"):
        PoincareSettings(section_offset_steps=0)


def test_a_config_without_the_closed_loop_instances_is_refused(tmp_path, capsys):
    config = CONFIGS / "examples" / "delay_chain.toml"
    with pytest.raises(AnalysisError, match="needs the instances plant, controller.*missing"):
        instance_parameters(config)
    status = main(["analyze", "poincare", "--config", str(config), "--walks", "2", "--json",
                   str(tmp_path / "p.json")])
    assert status != 0
    assert "missing: plant, controller" in capsys.readouterr().err
    # instances of those names that are not the biped's components
    with pytest.raises(AnalysisError,
                       match='instance "plant" is .*Oscillator.*components.plant:Plant'):
        instance_parameters(CONFIGS / "examples" / "oscillator_pd.toml")


def test_an_override_naming_an_unknown_parameter_is_an_error():
    with pytest.raises(Exception, match="stairz"):
        instance_parameters(CONFIGS / "flat_ground.toml", ["plant.stairz=1"])


def test_replace_state_keeps_the_stance_foot_and_refuses_the_ground():
    loop = ClosedLoop(CONFIGS / "flat_ground.toml")
    with pytest.raises(ComponentError, match="single support"):  # the walk starts in double support
        loop.set_plant_state(np.zeros(10))
    for _ in range(60):
        loop.advance()
        if loop.plant.get_output("phase") == 0 and loop.steps_since_lift_off == 3:
            break
    out = loop.plant.get_outputs()
    state = np.array([out[f"theta[{i}]"] for i in range(1, 6)]
                     + [out[f"theta_dot[{i}]"] for i in range(1, 6)])
    stance = (out["stance_tip_x"], out["stance_tip_z"])
    changed = state.copy()
    changed[5:] += 0.1
    loop.set_plant_state(changed)
    after = loop.plant.get_outputs()
    assert (after["stance_tip_x"], after["stance_tip_z"]) == stance
    assert after["theta_dot[1]"] == changed[5]
    sunk = state.copy()
    sunk[0] += 0.6  # the stance leg leans far forward: the hip, and the swing foot, go down
    sunk[1] += 0.6
    with pytest.raises(ComponentError, match="into the terrain"):
        loop.set_plant_state(sunk)


@pytest.mark.slow
def test_two_walks_give_a_fixed_point_and_finite_eigenvalues(tmp_path):
    result = run_poincare(CONFIGS / "flat_ground.toml", 2,
                          settings=PoincareSettings(walks=2, walk_time_s=5.0,
                                                    section="after_lift_off"))
    assert result["section_points"] >= 2
    assert len(result["fixed_point"]) == 10
    assert result["columns_failed"] == []
    assert all(math.isfinite(e["abs"]) for e in result["eigenvalues"])
    assert result["max_abs_eigenvalue"] == max(e["abs"] for e in result["eigenvalues"])
    json.dumps(result)  # JSON-able as written by the command


@pytest.mark.slow
def test_the_walks_on_a_dask_cluster_give_the_same_fixed_point():
    pytest.importorskip("dask.distributed")
    from biped_cosim.analysis.poincare import _map_walks

    settings = PoincareSettings(walks=2, walk_time_s=4.0)
    tasks = [(CONFIGS / "flat_ground.toml", (), settings, i) for i in range(2)]
    here = sorted(_map_walks(tasks, 1, None), key=lambda r: r["index"])
    cluster = sorted(_map_walks(tasks, 2, "local"), key=lambda r: r["index"])
    assert [r["points"] for r in here] == [r["points"] for r in cluster]
    assert all(r["points"] for r in here)
