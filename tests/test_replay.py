"""`biped-cosim replay`: a Meshcat replay of a run (app/replay.py)."""

import pytest

from biped_cosim.app.cli import main
from biped_cosim.app.replay import ReplayError, write_replay
from biped_cosim.cosim.run import run_system

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def test_a_short_walk_is_replayed_to_html(tmp_path):
    run_system("configs/examples/reference_walker.toml", tmp_path, stop_time=0.6)
    path = write_replay(tmp_path)
    text = path.read_text()
    assert path == tmp_path / "replay.html" and "set_animation" in text
    assert len(text) > 10_000


def test_a_run_without_the_plant_columns_is_refused(tmp_path, capsys):
    with pytest.raises(ReplayError, match="results.csv: no such file"):
        write_replay(tmp_path)
    run_system("configs/examples/oscillator_pd.toml", tmp_path, stop_time=0.3)
    with pytest.raises(ReplayError, match='no instance of biped_cosim.components.plant:Plant'):
        write_replay(tmp_path)
    assert main(["replay", str(tmp_path)]) != 0
    assert "replay:" in capsys.readouterr().err
