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
    held_out = family_scenarios("random", count=2, skip=20)       # seeds 20, 21 x 2 positions
    assert [s.name for s in held_out] == ["seed20@0.8", "seed20@1", "seed21@0.8", "seed21@1"]
    assert len(family_scenarios("random", skip=99)) == 2
    assert family_scenarios("everyday", skip=5) == []
    with pytest.raises(ValueError, match="skip"):
        family_scenarios("random", skip=-1)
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


#: fall reasons of tests/data/campaign_before_random_full.json and the bins it gave them
CAMPAIGN_REASONS = {
    "touchdown impulse outside the friction cone: |P_x| = 2.152 N.s > mu P_z = 1.378 N.s (the "
    "foot would slip at impact) at x=2.0343 m, t=5.1476 s": "touchdown impulse slips",
    "swing foot landed with its heel short of the tread at z=0.5798 m (heel x=0.9907 m, tread "
    "starts at x=1.1523 m): the sole rests on the stair edge at t=2.5453 s": "heel short of tread",
    "swing foot's toe hit the riser at x=2.2144 m (the tread beyond it at z=0.6223 m is above "
    "the sole at z=0.5176 m) at t=5.0339 s": "toe hit riser",
    "rear (stance) foot would slip: |F_x| = 139.8 N > mu F_z = 138.8 N at x=4.1934 m at "
    "t=16.4002 s": "slip",
    "front foot would slip: |F_x| = 27.3 N > mu F_z = 26.3 N at x=2.6205 m at t=8.3650 s": "slip",
    "front foot would lift in double support: normal force -19.06 N <= 0 at x=3.8723 m at "
    "t=12.4489 s (also violated: front_friction)": "front foot lift (DS)",
    "swing leg collision: the swing shank (from (2.3720, 1.2722) to (2.1126, 0.7986) m) hit the "
    "tread at z=0.7987 m (x in [2.0824, 3.3551] m) at t=6.9993 s": "link collision",
    "hip too low: 0.6000 m above the stance tread < min_hip_height 0.6000 m at t=5.8665 s":
        "hip too low",
}


def test_the_campaign_bins_falls_by_the_plants_classes():
    from biped_cosim.components.plant import fall_class, fall_code
    for reason, category in CAMPAIGN_REASONS.items():
        assert fall_category(reason) == fall_class(reason)[1] == category, reason
    relanded = ("released rear foot came back down: swing foot landed with its heel short of the "
                "tread at z=0.2 m at t=1 s")
    assert fall_category(relanded) == "released rear foot came down"
    assert fall_code(True, relanded) == 9          # the code is the landing's
    assert fall_category("numerical failure: the state is not finite at t=1 s") == (
        "numerical failure")
    assert fall_category(None) == "other"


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
    monkeypatch.setattr(campaign, "family_scenarios", lambda family, count, quick, skip: broken)
    parallel = campaign.run_campaign(tmp_path / "parallel", ("random",), jobs=2)
    serial = campaign.run_campaign(tmp_path / "serial", ("random",), jobs=1)
    assert [r["name"] for r in parallel["runs"]] == ["broken0", "broken1", "broken2"]
    reasons = serial["tables"][0]["fall_reasons"]
    assert parallel["tables"][0]["fall_reasons"] == reasons == {"error": 3}


def test_fall_timing_reads_the_plant_event_log_and_the_treads():
    log = ["t=1.3200 s lift_off_request: stance foot now at x=0.5641 m",
           "t=1.8990 s touchdown: swing foot at x=0.5853 m on the tread at z=0.0000 m",
           "t=1.9200 s lift_off_request: stance foot now at x=0.5853 m",
           "t=1.9213 s fall: front foot would slip"]
    assert campaign.touchdown_to_fall_s(log) == pytest.approx(0.0223)
    assert campaign.touchdown_to_fall_s(log[:3]) is None          # no fall
    assert campaign.touchdown_to_fall_s([log[0], log[3]]) is None  # no touchdown before it
    stairs = family_scenarios("random", count=1)[0]                # 5 up, 5 down
    assert campaign.fall_stage(stairs, summary(stairs_ascended=4, stairs_descended=0)) == "up"
    assert campaign.fall_stage(stairs, summary(stairs_ascended=5, stairs_descended=2)) == "down"
    assert campaign.fall_stage(stairs, summary()) == "after"
    assert campaign.fall_stage(family_scenarios("push", count=1)[0], summary()) == "flat"
    fell = [{"scenario": stairs.__dict__, "summary": summary(stairs_ascended=2), "fell": True,
             "touchdown_to_fall_s": delay} for delay in (0.01, 0.5, None)]
    timing = campaign._fall_timing(fell)
    assert timing["fall_stages"] == {"up": 3} and timing["falls_in_a_touchdown_step"] == 1


def test_the_backends_table_tells_a_step_count_apart_from_another_result():
    """Each pair's outcome on the hand and Drake plants: the same in every field, the same but for
    the step count (chaos moves a step's timing), or different (here: one falls)."""
    scenarios = family_scenarios("backends")[:6]     # 3 staircases x (hand, drake)
    assert [s.overrides["plant.backend"] for s in scenarios[:2]] == ["hand", "drake"]
    steps = {0: (20, 20), 1: (20, 21), 2: (20, 20)}
    records = []
    for i, scenario in enumerate(scenarios):
        pair, drake = divmod(i, 2)
        fell = pair == 2 and drake == 1
        result = {"status": "stopped" if fell else "completed",
                  "summary": summary(steps=steps[pair][drake], fell=fell,
                                     fall_reason="hip too low: 0.5 m" if fell else None)}
        records.append({**judge(scenario, result), "scenario": scenario.__dict__,
                        "summary": result["summary"], "solve_ms": [4.0], "wall_s": 1.0})
    table = campaign.family_table("backends", records)
    assert table["pairs"] == 3
    assert table["same_outcome"] == 1 and table["same_result_but_steps"] == 2
