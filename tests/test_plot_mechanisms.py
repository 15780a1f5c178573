"""The plots' speed mechanisms (issue 30, "Start-up and plots") draw the same figures: walk.gif
from a second process is the same file as from this one, the vectorised double-support bands
and stick-figure samples are the loops' own, a decimated series keeps each pixel column's
extremes; and the progress is a line per file where stderr is not a terminal. (Their speed is
measured by benchmarks/startup.py, never asserted.)"""

from __future__ import annotations

import io
import sys

import numpy as np
import pytest

import biped_cosim.app.plots as plots
from biped_cosim.app.cli import main
from biped_cosim.cosim.progress import ProgressBar
from test_plots import fake_walk


def files_of(directory):
    return {path.name: path.read_bytes() for path in sorted(directory.iterdir())}


def test_walk_gif_from_a_second_process_is_the_same_file(tmp_path):
    fake_walk(tmp_path)
    alone = plots.plot_run(tmp_path, tmp_path / "alone", max_frames=plots.GIF_WORKER_MIN_FRAMES,
                           processes=1)
    said: list[str] = []
    paired = plots.plot_run(tmp_path, tmp_path / "paired", max_frames=plots.GIF_WORKER_MIN_FRAMES,
                            processes=2, progress=said.append)
    assert "drawing plots: 9/10 walk.gif (in a second process)" in said
    assert [p.name for p in paired] == [p.name for p in alone]  # the files in the same order
    assert files_of(tmp_path / "paired") == files_of(tmp_path / "alone")  # byte for byte


def test_a_second_process_that_fails_leaves_the_gif_to_this_one(tmp_path, monkeypatch):
    fake_walk(tmp_path)
    monkeypatch.setattr(plots, "_GIF_WORKER", "import sys; sys.exit(1)")
    files = plots.plot_run(tmp_path, tmp_path / "a", max_frames=plots.GIF_WORKER_MIN_FRAMES,
                           processes=2, animation=True)
    assert "walk.gif" in [p.name for p in files]
    assert not [p for p in (tmp_path / "a").iterdir() if p.name.startswith(".")]  # no leftovers
    monkeypatch.setattr(sys, "executable", str(tmp_path / "no-such-python"))  # cannot start
    files = plots.plot_run(tmp_path, tmp_path / "b", max_frames=plots.GIF_WORKER_MIN_FRAMES,
                           processes=2)
    assert files_of(tmp_path / "b")["walk.gif"] == files_of(tmp_path / "a")["walk.gif"]


def old_spans(phase, t):
    """The double-support bands as the former per-sample loop found them."""
    spans, start = [], None
    for i, flag in enumerate(phase):
        if flag and start is None:
            start = i
        if start is not None and (not flag or i == len(phase) - 1):
            spans.append((t[start], t[i]))
            start = None
    return spans


def old_samples(hip_x, spacing):
    chosen = [0]
    for i in range(1, len(hip_x)):
        if abs(hip_x[i] - hip_x[chosen[-1]]) >= spacing:
            chosen.append(i)
    return chosen


@pytest.mark.parametrize("seed", range(5))
def test_the_vectorised_bands_and_stick_samples_are_the_loops_own(tmp_path, seed):
    rng = np.random.default_rng(seed)
    phase = (rng.random(300) < 0.3).astype(float)
    phase[-1] = float(seed % 2)  # a band that lasts to the end, or not
    run = plots.Run.__new__(plots.Run)
    run.time = np.arange(300) * 0.03
    run.columns = {"plant.phase": phase}
    assert plots._double_support_spans(run, "plant").tolist() == [
        list(span) for span in old_spans(phase > 0.5, run.time)]
    hip_x = np.cumsum(rng.normal(0.01, 0.03, 500))  # forward, with steps back
    expected = old_samples(hip_x, 0.09)
    if expected[-1] != len(hip_x) - 1:
        expected.append(len(hip_x) - 1)
    assert plots._stick_samples(hip_x, 0.09, max_count=10 ** 6) == expected


def test_a_decimated_series_keeps_each_columns_extremes():
    t = np.linspace(0.0, 100.0, 10_001)
    y = np.sin(t * 7.0) + 0.01 * t
    td, yd = plots._decimated(t, y, 500)
    assert len(td) <= 2 * 500 + 3 and td[0] == t[0] and td[-1] == t[-1]
    assert np.all(np.diff(td) > 0)  # in time order
    per = -(-len(t) // 500)
    for start in range(0, len(t) - per, per):  # each run of samples: its lowest and highest
        inside = (td >= t[start]) & (td <= t[start + per - 1])
        assert yd[inside].min() == y[start:start + per].min()
        assert yd[inside].max() == y[start:start + per].max()
    short = np.arange(800.0)
    assert plots._decimated(short, short, 500)[0] is short  # two per column or fewer: as given
    gaps = y.copy()
    gaps[5] = np.nan
    assert len(plots._decimated(t, gaps, 500)[0]) == len(t)  # a line with gaps: as given


def test_the_plots_progress_is_a_line_per_file_off_a_terminal(tmp_path, capsys):
    stream = io.StringIO()
    bar = ProgressBar(0.0, 0.0, 0, stream=stream, lines=True)
    bar.activity("drawing plots: 1/2 a.png")
    bar.activity("drawing plots: 2/2 b.png")
    bar.close()
    lines = stream.getvalue().splitlines()
    assert [line.split(" (wall")[0] for line in lines] == ["drawing plots: 1/2 a.png",
                                                           "drawing plots: 2/2 b.png"]
    fake_walk(tmp_path)
    assert main(["plot", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "drawing plots: 1/10 stick_diagram.png" in err and "\r" not in err
    assert main(["plot", str(tmp_path), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
