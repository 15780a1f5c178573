"""The Plant component: its port table, parameters, errors, sensor outputs, state and summary."""

import math
import pickle

import numpy as np
import pytest

from biped_cosim.interface.component import ComponentError
from biped_cosim.components.plant import DEFAULT_INITIAL_THETA, Plant, standing_posture
from biped_cosim.components.reference_gait import walk
from biped_cosim.core.robot import table2_limits_rad
from biped_cosim.core.terrain import ENDLESS_TREAD_DEPTH_M, random_stairs
from plant_situations import make_plant, set_torques

OUTPUTS = (
    [f"theta[{i}]" for i in range(1, 6)] + [f"theta_dot[{i}]" for i in range(1, 6)]
    + ["phase", "stance_leg", "stance_tip_x", "stance_tip_z", "swing_tip_x", "swing_tip_z",
       "swing_tip_vx", "swing_tip_vz", "hip_x", "hip_z", "com_x", "com_z", "com_vx", "com_vz",
       "stance_cop_x", "stance_fx", "stance_fz", "front_cop_x", "front_fx", "front_fz",
       "zmp_margin", "tread_here_z", "tread_here_end_x", "tread_ahead_z", "tread_ahead_x",
       "tread_ahead_depth"] + [f"u_held[{i}]" for i in range(1, 6)] + [
       "step_count", "stairs_ascended", "stairs_descended", "fallen",
       "fall_reason", "fall_code"])
SUMMARY_KEYS = {"fell", "fall_reason", "steps", "stairs_ascended", "stairs_descended", "distance_m",
                "zmp_inside_fraction", "min_zmp_margin_m", "max_abs_torque_nm", "min_com_vx",
                "max_abs_torso_deg", "plant_events", "plant_event_log"}


def test_port_table_has_the_contracted_names_types_and_units():
    assert [p.name for p in Plant.output_ports()] == OUTPUTS
    inputs = {p.name: p for p in Plant.input_ports()}
    assert list(inputs) == ([f"u[{i}]" for i in range(1, 6)] + ["torso_torque_ext",
                                                                "lift_off_request"]
                            + [f"u_touchdown[{i}]" for i in range(1, 6)] + ["u_touchdown_valid"])
    assert inputs["u[1]"].unit == "N.m" and inputs["u[1]"].start == 0.0
    assert inputs["torso_torque_ext"].start == 0.0 and inputs["lift_off_request"].start is False
    assert inputs["u_touchdown[1]"].unit == "N.m" and inputs["u_touchdown_valid"].start is False
    outputs = {p.name: p for p in Plant.output_ports()}
    assert outputs["phase"].type == "Integer" and outputs["fallen"].type == "Boolean"
    assert outputs["fall_reason"].type == "String" and outputs["theta[3]"].unit == "rad"
    assert outputs["fall_code"].type == "Integer" and outputs["fall_code"].terminal
    parameters = {p.name for p in Plant.ports() if p.causality == "parameter"}
    for name in ("backend", "stairs", "stairs_start_x", "random_stairs_seed", "torso_mass_scale",
                 "torso_inertia_scale", "push_torque", "push_start", "push_duration",
                 "initial_theta[5]", "initial_theta_dot[1]", "initial_phase", "initial_stance_x",
                 "friction_coefficient", "rtol", "atol", "max_step", "min_hip_height"):
        assert name in parameters


def test_default_start_is_double_support_at_rest_inside_table_2():
    lo, hi = table2_limits_rad()
    theta = np.array(DEFAULT_INITIAL_THETA)
    assert np.all(theta >= lo) and np.all(theta <= hi)
    out = make_plant().get_outputs()
    assert out["phase"] == 1 and out["stance_tip_x"] == 0.0 and out["stance_tip_z"] == 0.0
    assert out["swing_tip_x"] == pytest.approx(0.28)
    assert out["swing_tip_z"] == pytest.approx(0.0, abs=1e-12)
    assert out["hip_x"] == pytest.approx(0.14) and out["hip_z"] == pytest.approx(0.97)
    assert all(out[f"theta_dot[{i}]"] == 0.0 for i in range(1, 6))
    assert not out["fallen"] and out["fall_reason"] == ""


@pytest.mark.parametrize("parameters, words", [
    ({"stairs": "0.15:0.35,0.5:0.3"}, ['"stairs"', "pair 2", "rise 0.5 m"]),
    ({"stairs": "0.15-0.35"}, ['"stairs"', '"0.15-0.35"']),
    ({"backend": "bullet"}, ['"backend"', "bullet"]),
    ({"initial_phase": "flying"}, ['"initial_phase"', "flying"]),
])
def test_bad_parameters_are_errors_naming_them(parameters, words):
    plant = Plant("plant")
    with pytest.raises(ComponentError) as error:
        plant.set_parameters(parameters)
    for word in words:
        assert word in str(error.value)


def test_a_double_support_start_needs_the_front_ankle_on_a_tread():
    plant = Plant("plant")
    plant.set_parameters({"initial_theta": standing_posture(0.28, 0.14, 0.97, front_z=0.01)})
    with pytest.raises(ComponentError, match=r"front ankle on a tread .* within 1e-6 m"):
        plant.initialize(0.0)


def test_a_stance_foot_that_does_not_fit_on_its_tread_is_an_error():
    plant = Plant("plant")
    plant.set_parameters({"initial_stance_x": 0.9, "stairs": "0.1:0.4", "stairs_start_x": 1.0})
    with pytest.raises(ComponentError, match="initial_stance_x"):
        plant.initialize(0.0)


def test_non_finite_torques_are_errors_naming_the_port_and_value():
    plant = make_plant()
    with pytest.raises(ComponentError, match=r'"u\[3\]".*nan'):
        plant.set_inputs({"u[3]": math.nan})
    plant.inputs["u[2]"] = math.inf           # a master writing the dict directly
    with pytest.raises(ComponentError, match=r'"u\[2\]".*inf'):
        plant.do_step(0.0, 0.03)
    plant.inputs["u[2]"] = 0.0
    plant.inputs["torso_torque_ext"] = math.nan
    with pytest.raises(ComponentError, match="torso_torque_ext"):
        plant.do_step(0.0, 0.03)


def test_sensor_outputs_on_stairs_ahead():
    out = make_plant(stairs="0.15:0.35,-0.15:0.5", stairs_start_x=1.0).get_outputs()
    assert out["tread_here_z"] == 0.0 and out["tread_here_end_x"] == pytest.approx(1.0)
    assert out["tread_ahead_z"] == pytest.approx(0.15)
    assert out["tread_ahead_x"] == pytest.approx(1.0)
    assert out["tread_ahead_depth"] == pytest.approx(0.35)
    flat = make_plant().get_outputs()
    assert flat["tread_here_end_x"] == pytest.approx(1.0 + ENDLESS_TREAD_DEPTH_M)
    assert flat["tread_ahead_depth"] == ENDLESS_TREAD_DEPTH_M


def test_random_stairs_parameters_build_the_seeded_staircase():
    plant = make_plant(random_stairs_seed=7, random_stairs_up=3, random_stairs_down=2,
                       random_rise_min=0.1, random_rise_max=0.15, random_run_min=0.3,
                       random_run_max=0.4, random_landing_run=0.8, stairs_start_x=1.2)
    assert plant.terrain.pairs == random_stairs(7, 3, 2, 0.1, 0.15, 0.3, 0.4, 0.8)
    assert plant.terrain.start_x == 1.2
    out = plant.get_outputs()
    assert 0.1 <= out["tread_ahead_z"] <= 0.15 and 0.3 <= out["tread_ahead_depth"] <= 0.4


def test_torso_scaling_changes_the_true_plant_only():
    nominal, heavy = make_plant(), make_plant(torso_mass_scale=1.3, torso_inertia_scale=1.3)
    assert heavy.robot.masses_kg[2] == pytest.approx(32.5)
    assert heavy.robot.inertias_kgm2[2] == pytest.approx(0.65)
    assert nominal.robot.masses_kg[2] == 25.0
    for plant in (nominal, heavy):
        set_torques(plant, [-30.0, 40.0, 5.0, 0.0, 0.0])
        plant.do_step(0.0, 0.03)
    assert nominal.get_output("hip_z") != heavy.get_output("hip_z")
    assert heavy.get_output("stance_fz") + heavy.get_output("front_fz") > \
        nominal.get_output("stance_fz") + nominal.get_output("front_fz") + 5.0


def test_the_push_acts_only_inside_its_window():
    def run(**parameters):
        plant = make_plant(**parameters)
        set_torques(plant, [-30.0, 40.0, 5.0, 0.0, 0.0])
        rows = []
        for n in range(4):
            plant.do_step(n * 0.03, 0.03)
            rows.append(plant.get_outputs())
        return rows
    calm, pushed = run(), run(push_torque=50.0, push_start=0.045, push_duration=0.03)
    assert calm[0] == pushed[0]
    assert pushed[1]["theta_dot[3]"] > calm[1]["theta_dot[3]"] + 0.01


def test_a_paused_and_continued_run_equals_an_uninterrupted_one_bit_for_bit():
    parameters = dict(push_torque=15.0, push_start=0.715, push_duration=0.1, impact_model="paper")
    record = walk(make_plant(**parameters), duration=2.4)
    inputs = list(zip(record["time"], record["u"], record["lift_off_request"]))
    assert len(inputs) == 80

    def replay(plant, rows):
        outputs = []
        for t, u, request in rows:
            set_torques(plant, u, request)
            plant.do_step(t, 0.03)
            outputs.append(plant.get_outputs())
        return outputs

    uninterrupted = replay(make_plant(**parameters), inputs)
    first = make_plant(**parameters)
    before = replay(first, inputs[:40])
    saved = first.get_state()
    first.do_step(inputs[40][0], 0.03)            # the original instance goes on elsewhere
    second = make_plant(**parameters)
    second.set_state(saved)
    after = replay(second, inputs[40:])
    assert before + after == uninterrupted
    assert second.summary() == replay_summary(parameters, inputs)
    assert uninterrupted[-1]["step_count"] >= 2


def replay_summary(parameters, inputs):
    plant = make_plant(**parameters)
    for t, u, request in inputs:
        set_torques(plant, u, request)
        plant.do_step(t, 0.03)
    return plant.summary()


def test_summary_has_the_interface_keys_and_the_walk_figures():
    plant = make_plant(impact_model="paper")
    record = walk(plant, duration=3.0)
    summary = plant.summary()
    assert set(summary) == SUMMARY_KEYS
    assert summary["fell"] is False and summary["fall_reason"] is None
    assert summary["steps"] == record["outputs"][-1]["step_count"] >= 3
    assert summary["distance_m"] == pytest.approx(record["outputs"][-1]["stance_tip_x"])
    assert 0.0 < summary["min_zmp_margin_m"] <= 0.1
    assert summary["max_abs_torque_nm"] == pytest.approx(max(max(abs(v) for v in u)
                                                             for u in record["u"]))
    assert summary["zmp_inside_fraction"] == 1.0
    touchdowns = [line for line in summary["plant_event_log"] if " touchdown: " in line]
    assert len(touchdowns) == summary["steps"]
    assert summary["plant_events"] == len(summary["plant_event_log"]) > summary["steps"]
    pickle.dumps(summary)


def test_the_event_log_keeps_the_last_events_and_survives_a_state_round_trip(monkeypatch):
    monkeypatch.setattr("biped_cosim.components.plant.EVENT_LOG_LENGTH", 2)
    plant = make_plant(impact_model="paper")
    walk(plant, duration=3.0)
    state = plant.get_state()
    summary = plant.summary()
    assert summary["plant_events"] > 2 and len(summary["plant_event_log"]) == 2
    assert all(line.startswith("t=") for line in summary["plant_event_log"])
    walk(plant, duration=1.5, start_time=3.0)
    assert plant.summary()["plant_event_log"] != summary["plant_event_log"]
    plant.set_state(state)
    assert plant.summary()["plant_event_log"] == summary["plant_event_log"]


def test_u_held_is_the_torque_of_the_last_step():
    plant = make_plant()
    assert all(plant.get_output(f"u_held[{i}]") == 0.0 for i in range(1, 6))
    torque = {f"u[{i}]": float(i) for i in range(1, 6)}
    plant.set_inputs(torque)
    plant.do_step(0.0, 0.03)
    assert [plant.get_output(f"u_held[{i}]") for i in range(1, 6)] == [1.0, 2.0, 3.0, 4.0, 5.0]
