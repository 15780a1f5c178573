"""The NMPC Controller component on the plant (biped_cosim.components.plant.Plant): ports,
parameters, the
plant's own checks on its torques, a short closed loop, pause/continue, and (slow) long walks."""

import math

import numpy as np
import pytest

from biped_cosim.interface.component import ComponentError
from biped_cosim.components.controller.nmpc import FOOTHOLD_OFFSET_M, Controller
from biped_cosim.components.controller.solver import STATUS_LATE, STATUS_OK
from biped_cosim.core.plant_checks import assumption_margins

from biped_loop import BipedLoop



def make_loop(plant_parameters=None, controller_parameters=None):
    loop = BipedLoop(plant_parameters, controller_parameters)
    return loop.plant, loop.controller, loop


def test_port_table_is_the_contract():
    names = {p.name: p for p in Controller.ports()}
    for name in ("phase", "stance_tip_x", "stance_tip_z", "tread_here_z", "tread_here_end_x",
                 "tread_ahead_z", "tread_ahead_x", "tread_ahead_depth"):
        assert names[name].causality == "input"
    assert all(names[f"theta[{i}]"].unit == "rad" for i in range(1, 6))
    assert all(names[f"u[{i}]"].unit == "N.m" and names[f"u[{i}]"].causality == "output"
               for i in range(1, 6))
    for name, kind in (("lift_off_request", "Boolean"), ("solver_status", "Integer"),
                       ("solver_failures", "Integer"), ("solve_time_ms", "Real"),
                       ("cost", "Real"), ("lyapunov_value", "Real")):
        assert names[name].causality == "output" and names[name].type == kind
    assert names["Np"].start == 5 and names["Nc"].start == 4 and names["dt"].start == 0.03
    assert names["Q"].start == 100.0 and names["R[1]"].start == 0.01


def test_bad_parameters_give_errors_naming_them():
    controller = Controller("controller")
    with pytest.raises(ComponentError, match='no parameter named "Npp".*"Np"'):
        controller.set_parameters({"Npp": 5})
    with pytest.raises(ComponentError, match="Nc .* must not exceed Np"):
        controller.set_parameters({"Np": 3, "Nc": 4})
    with pytest.raises(ComponentError, match="solver must be one of"):
        controller.set_parameters({"solver": "fmincon"})
    controller.set_parameters({"model": "rbf"})
    with pytest.raises(ComponentError, match=r'model = "rbf" needs the identifier.*rbf\[1\.\.'):
        controller.initialize(0.0)


def test_first_torque_passes_the_plants_own_checks():
    """From the plant's double-support start: the controller's first torque, applied to the plant's
    state, satisfies every assumption the plant checks (CoP in the rear foot, forces, limits)."""
    plant, controller, loop = make_loop()
    command = controller.get_outputs()  # computed at initialisation, from the plant's state
    u = [command[f"u[{i}]"] for i in range(1, 6)]
    assert command["solver_status"] == STATUS_OK
    assert max(abs(v) for v in u) <= 350.0
    state = plant.hybrid_state.evolve(torques=tuple(u))
    sample, _ = plant.backend.sample_at(state)
    margins = assumption_margins(sample, plant.terrain, plant.checks)
    assert min(margins.values()) >= 0.0, margins
    cop = -u[0] / sample.stance_force[1]
    assert 0.0 <= cop <= 0.2


def test_only_an_explicit_deadline_lets_the_wall_clock_reject_a_solve():
    """In simulation (deadline_ms = 0, the default) no solve is late however long it takes; with a
    real-time deadline shorter than any solve, every solve is rejected (status 3) and counted."""
    _, controller, _ = make_loop()
    assert controller.parameters.deadline_ms == 0.0
    assert controller.get_outputs()["solver_status"] == STATUS_OK
    _, late, _ = make_loop(controller_parameters={"deadline_ms": 1e-6})
    command = late.get_outputs()
    assert command["solver_status"] == STATUS_LATE and command["solver_failures"] == 1


def test_short_closed_loop_keeps_every_cop_in_its_foot():
    """From standing in double support through the lift-off into the first swing and touchdown.
    On the paper's map (4), which the controller was built for: with unilateral contacts (the
    plant's default) its first touchdown releases the rear foot, whose re-landing slips
    (docs/plant.md, "Campaign before"); that is the controller's next step."""
    plant, controller, loop = make_loop({"impact_model": "paper"})
    commands = loop.run(1.5)
    summary = plant.summary()
    assert not summary["fell"], summary["fall_reason"]
    assert summary["steps"] >= 1
    assert summary["zmp_inside_fraction"] == 1.0
    assert summary["min_zmp_margin_m"] >= 0.0
    assert summary["max_abs_torque_nm"] <= 350.0
    assert any(c["lift_off_request"] for c in commands)
    stats = controller.summary()
    assert set(stats) == {"nmpc_solve_ms", "solver_failures"}
    assert set(stats["nmpc_solve_ms"]) == {"median", "p95", "max"}
    assert all(math.isfinite(c["lyapunov_value"]) and c["lyapunov_value"] >= 0.0 for c in commands)


def test_the_double_support_torque_is_held_from_each_touchdown():
    """touchdown_torque (the default): near a touchdown the controller also sends the torque of
    the double support after it, and the plant holds that torque from the touchdown to the step's
    end (on the paper's map (4)); with touchdown_torque = false nothing is sent."""
    plant, controller, loop = make_loop({"impact_model": "paper"})
    held = []
    for _ in range(60):  # 1.8 s: the first two touchdowns
        sent = dict(controller.get_outputs())
        phase = plant.get_outputs()["phase"]
        _, out = loop.step()
        assert not out["fallen"], out["fall_reason"]
        if phase == 0 and out["phase"] == 1:  # a touchdown in this step
            assert sent["u_touchdown_valid"]
            held.append(np.array(plant.backend.state.torques))
            np.testing.assert_allclose(held[-1], [sent[f"u_touchdown[{i}]"] for i in range(1, 6)],
                                       atol=1e-12)
    assert len(held) >= 2
    plant, controller, loop = make_loop({"impact_model": "paper"},
                                        {"touchdown_torque": False})
    assert not any(c["u_touchdown_valid"] for c in loop.run(1.8))


def test_the_leg_exchange_rule_walks_through_released_touchdowns_on_unilateral_contacts():
    """lift_off_rule = "at_impact" on the plant's unilateral contacts: each touchdown pulls the rear
    foot and releases it, the controller sends the new stance leg's torque for after it
    (u_touchdown), and the released foot does not come back down; the foothold is behind the
    capture point. With the default rule the same touchdown chatters. The instant impact (the
    rigid limit, impact_duration_s = 0): on the default contact the rear foot stays down."""
    plant, controller, loop = make_loop({"impact_model": "unilateral", "impact_duration_s": 0.0},
                                        {"lift_off_rule": "at_impact"})
    assert controller.nmpc.foothold_offset_m == -FOOTHOLD_OFFSET_M < 0.0
    commands = loop.run(2.1)
    summary = plant.summary()
    assert not summary["fell"], summary["fall_reason"]
    log = summary["plant_event_log"]
    releases = [line for line in log if " release_rear: " in line]
    assert summary["steps"] >= 3 and len(releases) == summary["steps"]
    assert not any(" relanding_rear: " in line for line in log)
    assert any(c["u_touchdown_valid"] for c in commands)
    assert summary["zmp_inside_fraction"] == 1.0


def test_a_paused_run_continues_identically():
    """The master's get_state/set_state of the whole loop (the controller's warm start included):
    continuing after a restore gives the same torques as continuing straight on."""
    plant, controller, loop = make_loop()
    loop.run(0.9)  # into single support
    saved = loop.master.get_state()
    straight = [c["u[2]"] for c in loop.run(0.3)]
    loop.master.set_state(saved)
    again = [c["u[2]"] for c in loop.run(0.3)]
    assert np.allclose(straight, again, rtol=0.0, atol=1e-9)


@pytest.mark.slow
def test_walks_twenty_steps_on_flat_ground():
    plant, controller, loop = make_loop()
    loop.run(24.0)
    summary = plant.summary()
    assert not summary["fell"], summary["fall_reason"]
    assert summary["steps"] >= 20
    assert summary["zmp_inside_fraction"] == 1.0
    assert summary["max_abs_torque_nm"] <= 350.0
    assert summary["min_com_vx"] >= 0.0


@pytest.mark.slow
def test_climbs_one_step():
    plant, controller, loop = make_loop({"stairs": "0.1:0.35"})
    loop.run(8.0)
    summary = plant.summary()
    assert not summary["fell"], summary["fall_reason"]
    assert summary["stairs_ascended"] == 1
