"""`biped-cosim check` refuses controller parameters that would fail or mislead the run, naming
the key (issue 31, item 9): a torque limit of 0 N m (the OCP divides by it) and a sampling time
that is not the macro step the controller is stepped by."""

from __future__ import annotations

from pathlib import Path

import pytest

from biped_cosim.app.cli import main
from biped_cosim.cosim import load_system
from biped_cosim.cosim.issues import ConfigError

CONFIG = str(Path(__file__).resolve().parents[1] / "configs" / "everyday_stairs.toml")


def check(capsys, *overrides: str) -> tuple[int, str]:
    status = main(["check", CONFIG, *(a for o in overrides for a in ("--set", o))])
    out, err = capsys.readouterr()
    return status, out + err


@pytest.mark.parametrize("value", ["0", "0.0", "-5"])
def test_a_torque_limit_of_zero_or_less_is_refused_by_check_naming_it(capsys, value):
    status, text = check(capsys, f"controller.torque_limit_nm={value}")
    # before: 0 was "valid" and the run failed with an unnamed ZeroDivisionError
    assert status == 2, text
    assert '"torque_limit_nm"' in text and "below its minimum" in text
    assert f"--set controller.torque_limit_nm={value}" in text


def test_the_smallest_torque_limit_is_accepted():
    load_system(CONFIG, ["controller.torque_limit_nm=1"])


def test_a_controller_dt_other_than_the_macro_step_is_refused_naming_both(capsys):
    status, text = check(capsys, "controller.dt=0.025")
    # before: "valid"; the controller then predicted 25 ms nodes for torques held 30 ms
    assert status == 2, text
    assert 'instance "controller"' in text and "dt = 0.025" in text
    assert "macro_step = 0.03 s" in text


def test_a_controller_dt_equal_to_the_macro_step_is_accepted():
    load_system(CONFIG, ["controller.dt=0.03"])
    with pytest.raises(ConfigError, match="macro_step"):
        load_system(CONFIG, ["controller.dt=0.0300001"])


@pytest.mark.integration
def test_an_fmu_built_by_biped_cosim_carries_its_macro_step_rule(tmp_path_factory):
    """The rule travels with the FMU (resources/biped_fmu.json): a system of FMUs, e.g. from an
    .ssp, is checked as its TOML config is."""
    from fmu_builds import fmu
    path = fmu(tmp_path_factory, "Identifier")
    config = {"macro_step": 0.025, "stop_time": 0.1,
              "instances": {"identifier": {"component": str(path)}}}
    with pytest.raises(ConfigError) as caught:
        load_system(config)
    # before: the FMU's metadata did not say it, and an FMU instance was never checked
    assert 'instance "identifier"' in str(caught.value)
    assert "steps only by its step_s = 0.03 s" in str(caught.value)
