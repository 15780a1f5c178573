"""`biped-cosim campaign` (app/campaign.py): families, judging, recording, the table."""

import json

import pytest

from biped_cosim.app import campaign
from biped_cosim.app.campaign import Scenario, fall_category, family_scenarios, judge


def test_the_families_have_the_issues_sizes_and_whole_macro_steps():
    sizes = {f: len(family_scenarios(f)) for f in campaign.FAMILIES}
    assert sizes == {"random": 200, "everyday": 5, "swapped": 5, "down": 20, "push": 40,
                     "push_sweep": 30, "torso": 6, "backends": 20}
    assert len(family_scenarios("random", count=3)) == 6          # 3 staircases x 2 positions
    assert len(family_scenarios("random", quick=True)) == 10
    for family in campaign.FAMILIES:
        for scenario in family_scenarios(family):
            steps = scenario.stop_time / campaign.MACRO_STEP_S
            assert abs(steps - round(steps)) < 1e-6, scenario
    pushes = family_scenarios("push")
    assert {s.overrides["plant.push_torque"] for s in pushes} == {100.0, -100.0}
    starts = sorted({s.push_start for s in pushes})
    assert len(starts) == 20 and starts[0] == 2.0 and starts[-1] == 6.0


def summary(**changes):
    base = {"status": "completed", "fell": False, "fall_reason": None, "steps": 20,
            "stairs_ascended": 5, "stairs_descended": 5, "zmp_inside_fraction": 1.0,
            "max_abs_torque_nm": 200.0, "max_abs_torso_deg": 2.0, "min_com_vx": 0.0,
            "min_zmp_margin_m": 0.01}
    return {**base, **changes}


def test_strict_success_needs_every_criterion():
    scenario = family_scenarios("random", count=1)[0]
    assert judge(scenario, {"status": "completed", "summary": summary()})["success"]
    for change, criterion in ((dict(max_abs_torso_deg=3.2), "torso"),
                              (dict(zmp_inside_fraction=0.99), "cop_inside"),
                              (dict(max_abs_torque_nm=351.0), "torque"),
                              (dict(min_com_vx=-0.01), "com_vx"),
                              (dict(stairs_descended=4), "treads")):
        verdict = judge(scenario, {"status": "completed", "summary": summary(**change)})
        assert not verdict["success"] and not verdict["criteria"][criterion]
    fell = judge(scenario, {"status": "stopped", "summary": summary(
        fell=True, fall_reason="hip too low: 0.5 m above the stance tread")})
    assert not fell["success"] and fell["fall_category"] == "hip too low"


def test_fall_reasons_fall_into_named_bins():
    assert (fall_category("stance foot would tip: its centre of pressure x=1 m is past its toe")
            == "tip over toe")
    assert (fall_category("front foot would lift in double support: normal force")
            == "front foot lift (DS)")
    assert fall_category("released rear foot came back down: touchdown impulse outside the "
                         "friction cone") == "released rear foot came down"
    assert fall_category("something new") == "other"


def test_a_failing_run_is_recorded_not_raised(tmp_path):
    scenario = Scenario("random", "broken", "no_such_config.toml", {}, 0.3)
    record = campaign.run_scenario((scenario, str(tmp_path), {}, False))
    assert record["status"] == "error" and not record["success"]
    assert record["fall_category"] == "error" and "no_such_config" in record["error"]


def test_a_campaign_run_draws_no_plots_and_records_no_plotting_error(tmp_path):
    scenario = Scenario("random", "oscillator", "examples/oscillator_pd.toml", {}, 0.3)
    record = campaign.run_scenario((scenario, str(tmp_path), {}, False))
    assert record["status"] == "completed" and record["error"] is None
    assert "plots" not in record["summary"]     # before: {"error": "TypeError: False is not ..."}
    summary_json = tmp_path / "runs" / "random" / "oscillator" / "summary.json"
    assert "plots" not in json.loads(summary_json.read_text())


def test_the_campaign_writes_every_run_as_it_comes_and_the_table(tmp_path, monkeypatch):
    def fake(task):
        scenario = task[0]
        record = {"family": scenario.family, "name": scenario.name, "scenario": scenario.__dict__,
                  "status": "completed", "summary": summary(), "solve_ms": [1.0, 2.0, 30.0],
                  "phase_at_push": None, "wall_s": 1.0}
        if scenario.name.startswith("seed1"):     # a run that failed (run_scenario records it)
            record.update(status="error", error="boom", summary={}, solve_ms=[])
        record.update(judge(scenario, record))
        return record

    monkeypatch.setattr(campaign, "run_scenario", fake)
    document = campaign.run_campaign(tmp_path, ("random",), count=2, jobs=1)
    lines = (tmp_path / "runs.jsonl").read_text().splitlines()
    assert len(lines) == 4 and all(json.loads(line)["family"] == "random" for line in lines)
    table = document["tables"][0]
    assert table["runs"] == 4 and table["strict_successes"] == 2
    assert table["fall_reasons"] == {"error": 2}
    assert table["solve_ms_median"] == pytest.approx(2.0)
    text = (tmp_path / "campaign.md").read_text()
    assert "| random | 4 | 2/4 (50 %)" in text


def test_local_processes_record_failing_runs_and_give_the_same_table_as_one_process(tmp_path,
                                                                                  monkeypatch):
    broken = [Scenario("random", f"broken{i}", "no_such_config.toml", {}, 0.3) for i in range(3)]
    monkeypatch.setattr(campaign, "family_scenarios", lambda family, count, quick: broken)
    parallel = campaign.run_campaign(tmp_path / "parallel", ("random",), jobs=2)
    serial = campaign.run_campaign(tmp_path / "serial", ("random",), jobs=1)
    assert [r["name"] for r in parallel["runs"]] == ["broken0", "broken1", "broken2"]
    reasons = serial["tables"][0]["fall_reasons"]
    assert parallel["tables"][0]["fall_reasons"] == reasons == {"error": 3}
