"""What the figures say about themselves (issue 31, item 7): the stick diagram's subtitle fits
its figure, the grey double-support bands have a legend entry, the controller's solver-status
codes are explained where they are drawn."""

from __future__ import annotations

import json

import pytest

import biped_cosim.app.plots as plots
from test_plots import fake_walk

EVERYDAY = ",".join(["0.17:0.3"] * 6 + ["0:1.0"] + ["-0.17:0.3"] * 6)


@pytest.fixture
def figures(monkeypatch):
    """The Figure objects the plots save, in order (each drawn once, so that its texts have
    their final layout)."""
    saved = []
    original = plots._save

    def keep(figure, path):
        saved.append(figure)
        return original(figure, path)

    monkeypatch.setattr(plots, "_save", keep)
    return saved


def with_stairs(directory, stairs: str, rows: int | None = None) -> plots.Run:
    """The fake walk of test_plots on `stairs` (run.json's plant parameter), cut to `rows`."""
    fake_walk(directory)
    run = json.loads((directory / "run.json").read_text())
    run["instances"]["plant"]["parameters"]["stairs"] = stairs
    (directory / "run.json").write_text(json.dumps(run))
    if rows is not None:
        lines = (directory / "results.csv").read_text().splitlines(keepends=True)
        (directory / "results.csv").write_text("".join(lines[:rows + 1]))
    return plots.Run(directory)


def inside_figure(figure, text) -> bool:
    box = text.get_window_extent(figure.canvas.get_renderer())
    return figure.bbox.x0 <= box.x0 and box.x1 <= figure.bbox.x1 and \
        figure.bbox.y0 <= box.y0 and box.y1 <= figure.bbox.y1


@pytest.mark.parametrize("stairs, rows", [
    (EVERYDAY, 30),                             # a short walk (a fall): the narrowest figure
    (EVERYDAY, None),
    (",".join(f"0.{k % 9 + 1}:0.3{k % 7}" for k in range(400)), 30),   # 400 distinct steps
])
def test_the_stick_diagram_subtitle_fits_inside_the_figure(tmp_path, figures, stairs, rows):
    run = with_stairs(tmp_path, stairs, rows)
    plots.figure_stick_diagram(run, "plant", tmp_path / "stick.png")
    (figure,) = figures
    (title,) = [text for text in figure.texts if text.get_text() == figure.get_suptitle()]
    # before: one line of 13 "rise:run" pairs, 11 inches wide on a 6-8 inch figure, cut at
    # both edges
    assert inside_figure(figure, title), (title.get_window_extent(), figure.bbox)
    assert title.get_text().count("\n") <= 3  # the title and at most 3 lines of stairs


def test_the_stick_diagram_subtitle_writes_a_flight_of_equal_steps_once(tmp_path, figures):
    run = with_stairs(tmp_path, EVERYDAY)
    plots.figure_stick_diagram(run, "plant", tmp_path / "stick.png")
    assert ("stairs (rise:run, m): 6 x 0.17:0.3, 0:1.0, 6 x -0.17:0.3"
            in figures[0].get_suptitle())


def test_the_grey_bands_of_the_cop_figure_are_in_its_legend(tmp_path, figures):
    plots.figure_cop(with_stairs(tmp_path, EVERYDAY), "plant", tmp_path / "cop.png")
    (figure,) = figures
    shaded = [axes for axes in figure.axes if any(
        patch.get_facecolor()[:3] == pytest.approx((0.6, 0.6, 0.6)) for patch in axes.patches)]
    assert len(shaded) == 2  # the CoP from the heel and the CoP margin
    for axes in shaded:
        legend = axes.get_legend()
        assert legend is not None and "double support" in [t.get_text() for t in legend.texts]


def test_the_controller_figure_says_what_its_solver_status_codes_are(tmp_path, figures):
    fake_walk(tmp_path)
    run = json.loads((tmp_path / "run.json").read_text())
    lines = (tmp_path / "results.csv").read_text().splitlines()
    header = lines[0] + ",controller.solver_status"
    rows = [f"{line},{n % 4}" for n, line in enumerate(lines[1:])]
    (tmp_path / "results.csv").write_text("\n".join([header, *rows]) + "\n")
    from biped_cosim.components.controller.nmpc import Controller
    port = Controller.port_map()["solver_status"]
    run["columns"].append({"name": "controller.solver_status", "unit": "", "type": "Integer",
                           "causality": "output", "description": port.description})
    (tmp_path / "run.json").write_text(json.dumps(run))
    plots.figure_timeseries(plots.Run(tmp_path), "controller", tmp_path)
    (figure,) = figures
    titles = [axes.get_title(loc="left") for axes in figure.axes]
    # before: the axes said "solver_status" and nothing of what 0..3 mean
    assert "solver_status: 0 ok, 1 not converged, 2 failed (fallback), 3 late (fallback)" in titles
