"""configs/everyday_stairs.toml walks strictly from each first riser of the campaign's `everyday`
family, as its comment and the README say (a slow test: five 30 s walks, about 20 s each)."""

from __future__ import annotations

from pathlib import Path

import pytest

from biped_cosim.app.campaign import family_scenarios, judge
from biped_cosim.cosim import run_system

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "everyday_stairs.toml"


@pytest.mark.slow
@pytest.mark.parametrize("scenario", family_scenarios("everyday"), ids=lambda s: s.name)
def test_everyday_stairs_are_walked_strictly_from_each_first_riser(tmp_path, scenario):
    result = run_system(CONFIG, tmp_path, scenario.overrides, stop_time=scenario.stop_time)
    verdict = judge(scenario, {"status": result.status, "summary": result.summary})
    assert verdict["success"], (scenario.overrides, verdict)
