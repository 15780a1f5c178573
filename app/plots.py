"""Figures of a run, drawn from DIR/results.csv (and DIR/run.json) into DIR/plots/.

For each instance of the biped Plant component (found by its type in run.json, whatever its name;
a second one's files get its name as a prefix) the paper's figures, each drawn only when its
columns were recorded:

    stick_diagram.png   the walk on the terrain (Figs. 10, 14)
    cop.png             each loaded foot's centre of pressure in its heel..toe band (Figs. 11, 15)
    tips_x.png          horizontal position of the feet: legs 0/1 and stance/swing (Figs. 13, 16)
    tips_z.png          vertical position of the feet (Figs. 12, 17)
    torques.png         joint torques u1..u5 with the +-350 N m limits (Fig. 18)
    com_velocity.png    horizontal velocity of the COM (Fig. 19)
    phase_plane.png     theta2 vs theta_dot2 and theta4 vs theta_dot4 (Fig. 9)
    joint_angles.png    theta1..theta5 with Table 2's limits
    walk.gif            an animation of the walk

Every other instance (and every instance of a system without a biped) gets generic time-series
figures of its recorded ports, timeseries_<instance>.png. Matplotlib is used through its
object-oriented API on the Agg canvas (no pyplot, no global state, no display needed): one Figure
per file, dropped once saved.

Speed (docs/benchmarks.md, "Start-up and plots"): no Python loop per sample (the double-support
bands are one patch per axes, the stick diagram's figures one LineCollection); a time series with
more samples than twice the figure's pixel columns is drawn from each column's extremes (what the
raster shows is the same); and walk.gif, the slowest file, is drawn by a second Python process
while this one draws the PNGs, when this process may use two or more CPUs and half of one is
idle (`plot_run(processes=)`, $BIPED_COSIM_PLOT_PROCESSES; a worker that fails or cannot start
leaves the GIF to this process; the files are the same either way).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.path import Path as DrawnPath

from biped_cosim.app.biped_geometry import (FOOT_LENGTH_M, LINK_LENGTHS_M, THETA_LIMITS_DEG,
                                            TORQUE_LIMIT_NM,
                                  link_points, terrain_profile)
from biped_cosim.cosim.results import find_instances, read_results

PLANT = "plant"
LEG_COLOURS = ("tab:blue", "tab:red")
TORSO_COLOUR = "0.15"
TERRAIN_FACE, TERRAIN_EDGE = "0.85", "0.35"
DSP_SHADE = dict(color="0.6", alpha=0.15, lw=0)
DPI = 120
#: walk.gif's frame rate; a second process draws it when it has at least this many frames
GIF_FPS = 20.0
GIF_WORKER_MIN_FRAMES = 40
#: plot_run's `processes` when not given: 1 (one process) or 2 (walk.gif in a second one)
PROCESSES_VARIABLE = "BIPED_COSIM_PLOT_PROCESSES"


class Run:
    """results.csv as numpy arrays, with the run.json metadata (units, parameters) when present."""

    def __init__(self, directory: Path, notes: list | None = None, rows: int | None = None):
        """rows: read only the first `rows` rows (what another process drawing the same run saw)."""
        self.directory = Path(directory)
        raw = read_results(self.directory / "results.csv", notes)
        if rows is not None:
            raw = {k: v[:rows] for k, v in raw.items()}
        self.columns: dict[str, np.ndarray | list] = {
            k: (np.asarray(v, dtype=float) if v and isinstance(v[0], float) else v)
            for k, v in raw.items()}
        self.time = np.asarray(self.columns.get("time", []), dtype=float)
        meta_path = self.directory / "run.json"
        self.meta: dict[str, Any] = {}
        if meta_path.is_file():
            try:
                self.meta = json.loads(meta_path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                self.meta = {}
        self.units = {c["name"]: c.get("unit", "") for c in self.meta.get("columns", [])}
        self.types = {c["name"]: c.get("type", "Real") for c in self.meta.get("columns", [])}
        #: each column's port description (run.json): the meaning of an Integer's codes
        self.descriptions = {c["name"]: c.get("description") or ""
                             for c in self.meta.get("columns", [])}

    def has(self, *names: str) -> bool:
        return all(isinstance(self.columns.get(n), np.ndarray) for n in names)

    def get(self, name: str) -> np.ndarray:
        return self.columns[name]

    def vector(self, prefix: str, size: int) -> np.ndarray:
        return np.column_stack([self.columns[f"{prefix}[{i + 1}]"] for i in range(size)])

    def parameters(self, instance: str) -> dict:
        return dict(self.meta.get("instances", {}).get(instance, {}).get("parameters", {}))

    def instances(self) -> list[str]:
        names = []
        for column in self.columns:
            if column != "time" and "." in column:
                name = column.split(".", 1)[0]
                if name not in names:
                    names.append(name)
        return names


def _figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _save(figure: Figure, path: Path) -> Path:
    """Write the figure to `path`; a write that fails (a full disk) leaves no partial file and
    raises OSError naming it."""
    try:
        figure.savefig(path, dpi=DPI)
    except OSError as error:
        Path(path).unlink(missing_ok=True)
        raise OSError(error.errno, f"cannot write {path}: {error.strerror or error}") from None
    return path


def _double_support_spans(run: Run, p: str) -> np.ndarray:
    """(start, end) times of each double-support interval, shape (k, 2): from its first sample
    to the first sample after it (the last sample for one that lasts to the end)."""
    phase = run.get(f"{p}.phase") > 0.5
    if not phase.any():
        return np.empty((0, 2))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], phase.astype(np.int8), [0]])))
    starts, stops = edges[0::2], np.minimum(edges[1::2], len(phase) - 1)
    return np.column_stack([run.time[starts], run.time[stops]])


def _shade_double_support(axes, run: Run, p: str) -> None:
    """Grey bands over the double-support intervals: one patch of rectangles spanning the axes'
    height (as axvspan draws each, without a patch per interval)."""
    if not run.has(f"{p}.phase"):
        return
    spans = _double_support_spans(run, p)
    if len(spans) == 0:
        return
    from matplotlib.patches import PathPatch
    x0, x1 = spans[:, 0], spans[:, 1]
    corners = np.stack([np.column_stack([x0, np.zeros_like(x0)]),
                        np.column_stack([x1, np.zeros_like(x0)]),
                        np.column_stack([x1, np.ones_like(x0)]),
                        np.column_stack([x0, np.ones_like(x0)]),
                        np.column_stack([x0, np.zeros_like(x0)])], axis=1)
    codes = np.tile([DrawnPath.MOVETO, DrawnPath.LINETO, DrawnPath.LINETO, DrawnPath.LINETO,
                     DrawnPath.CLOSEPOLY], len(spans))
    axes.add_patch(PathPatch(DrawnPath(corners.reshape(-1, 2), codes),
                             transform=axes.get_xaxis_transform(), **DSP_SHADE))


def _decimated(t: np.ndarray, y: np.ndarray, pixels: int) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) cut to each of about `pixels` runs of samples' lowest and highest point, in time
    order, when there are more than two samples per pixel column (else as given, and also when y
    has gaps, NaN): the line then covers the same pixels, drawn from far fewer points."""
    n = len(t)
    per = -(-n // max(pixels, 1))  # samples per run
    if n <= 2 * pixels or per < 3 or not np.all(np.isfinite(y)):
        return t, y
    whole = (n // per) * per
    blocks = y[:whole].reshape(-1, per)
    offsets = np.arange(0, whole, per)
    keep = np.concatenate([offsets + blocks.argmin(axis=1), offsets + blocks.argmax(axis=1),
                           np.arange(whole, n), [0, n - 1]])
    keep = np.unique(keep)
    return t[keep], y[keep]


def _series(axes, t: np.ndarray, y: np.ndarray, **style):
    """axes.plot(t, y, **style) of a time series, decimated to the figure's pixel columns."""
    pixels = int(axes.figure.get_figwidth() * axes.figure.dpi)
    return axes.plot(*_decimated(t, np.asarray(y, dtype=float), pixels), **style)


def _time_axis(axes, t: np.ndarray) -> None:
    """Time limits of a figure's axes (left automatic for a run of a single row)."""
    if len(t) > 1 and t[-1] > t[0]:
        axes.set_xlim(t[0], t[-1])


def _dsp_legend_handle():
    """The legend entry of the grey bands that `_shade_double_support` draws."""
    from matplotlib.patches import Patch
    return Patch(facecolor=DSP_SHADE["color"], alpha=DSP_SHADE["alpha"], lw=0,
                 label="double support")


# --------------------------------------------------------------------------------------------
# the biped's figures


def _biped_points(run: Run, p: str) -> dict[str, np.ndarray]:
    lengths = LINK_LENGTHS_M
    return link_points(run.vector(f"{p}.theta", 5), run.get(f"{p}.stance_tip_x"),
                       run.get(f"{p}.stance_tip_z"), lengths)


def _terrain(run: Run, p: str, x_min: float, x_max: float) -> np.ndarray:
    return terrain_profile(run.parameters(p), x_min, x_max)


def _draw_terrain(axes, profile: np.ndarray, bottom: float) -> None:
    xs, zs = profile[:, 0], profile[:, 1]
    polygon = np.vstack([profile, [[xs[-1], bottom], [xs[0], bottom]]])
    axes.fill(polygon[:, 0], polygon[:, 1], facecolor=TERRAIN_FACE, edgecolor="none", zorder=0)
    axes.plot(xs, zs, color=TERRAIN_EDGE, lw=1.2, zorder=1)


def _legs(run: Run, p: str) -> np.ndarray:
    """Which physical leg (0/1) is the stance leg at each sample (0 if not recorded)."""
    if run.has(f"{p}.stance_leg"):
        return (run.get(f"{p}.stance_leg") > 0.5).astype(int)
    return np.zeros(len(run.time), dtype=int)


def _stick_segments(points: dict[str, np.ndarray], i: int):
    """(segment points, role) of sample i: stance leg, torso, swing leg, stance foot."""
    ankle, knee, hip = points["ankle"][i], points["knee"][i], points["hip"][i]
    return [
        (np.array([ankle, knee, hip]), "stance"),
        (np.array([hip, points["head"][i]]), "torso"),
        (np.array([hip, points["knee2"][i], points["ankle2"][i]]), "swing"),
        (np.array([ankle, ankle + (FOOT_LENGTH_M, 0.0)]), "stance"),
    ]


def _stick_samples(hip_x: np.ndarray, spacing: float, max_count: int = 80) -> list[int]:
    """Samples at least `spacing` metres of hip travel apart (and the first and last): each the
    first sample after the one before that is that far from it."""
    chosen = [0]
    while True:
        later = np.flatnonzero(np.abs(hip_x[chosen[-1] + 1:] - hip_x[chosen[-1]]) >= spacing)
        if len(later) == 0:
            break
        chosen.append(chosen[-1] + 1 + int(later[0]))
    if chosen[-1] != len(hip_x) - 1:
        chosen.append(len(hip_x) - 1)
    if len(chosen) > max_count:
        chosen = [chosen[int(round(k))] for k in np.linspace(0, len(chosen) - 1, max_count)]
    return chosen


def _extent(points: dict[str, np.ndarray]) -> tuple[float, float, float, float]:
    xs = np.concatenate([v[:, 0] for v in points.values()])
    zs = np.concatenate([v[:, 1] for v in points.values()])
    return float(xs.min()), float(xs.max()), float(zs.min()), float(zs.max())


def figure_stick_diagram(run: Run, p: str, path: Path) -> Path | None:
    needed = [f"{p}.theta[{i}]" for i in range(1, 6)] + [f"{p}.stance_tip_x", f"{p}.stance_tip_z"]
    if not run.has(*needed):
        return None
    points = _biped_points(run, p)
    legs = _legs(run, p)
    x0, x1, z0, z1 = _extent(points)
    x0, x1 = x0 - 0.3, x1 + FOOT_LENGTH_M + 0.8  # and some of the terrain ahead
    profile = _terrain(run, p, x0, x1)
    ground_low = min(z0, float(profile[:, 1].min())) - 0.15
    width = float(np.clip((x1 - x0) * 2.2 + 1.0, 6.0, 16.0))
    height = float(np.clip(width * (z1 - ground_low + 0.2) / (x1 - x0) + 0.9, 3.0, 8.0))
    figure = _figure(width, height)
    axes = figure.add_subplot()
    _draw_terrain(axes, profile, ground_low)
    samples = _stick_samples(points["hip"][:, 0], spacing=0.09)
    from matplotlib.collections import LineCollection
    from matplotlib.colors import to_rgba
    segments, colours = [], []
    for rank, i in enumerate(samples):  # one sample per drawn figure, in drawing order
        stance = legs[i]
        alpha = 0.35 + 0.65 * (rank + 1) / len(samples)
        for segment, role in _stick_segments(points, i):
            colour = (TORSO_COLOUR if role == "torso"
                      else LEG_COLOURS[stance] if role == "stance" else LEG_COLOURS[1 - stance])
            segments.append(segment)
            colours.append(to_rgba(colour, alpha))
    axes.add_collection(LineCollection(segments, colors=colours, linewidths=1.0,
                                       capstyle="round", joinstyle="round", zorder=2),
                        autolim=False)  # the limits are set below
    axes.plot(points["hip"][:, 0], points["hip"][:, 1], color="0.4", lw=0.8, ls=":", zorder=1,
              label="hip path")
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], color=LEG_COLOURS[0], label="leg 0"),
               Line2D([], [], color=LEG_COLOURS[1], label="leg 1"),
               Line2D([], [], color=TORSO_COLOUR, label="torso"),
               Line2D([], [], color="0.4", ls=":", label="hip path")]
    axes.legend(handles=handles, loc="upper left", fontsize=8, ncols=4, frameon=False)
    axes.set_aspect("equal")
    axes.set_xlim(x0, x1)
    axes.set_ylim(ground_low, z1 + 0.25)
    axes.set_xlabel("x (m)")
    axes.set_ylabel("z (m)")
    title = "Stick diagram of the walk"
    stairs = run.parameters(p).get("stairs", "")
    if stairs:
        title += "\n" + _fit_lines(figure, "stairs (rise:run, m): ", _stairs_items(stairs), 9)
    figure.suptitle(title, fontsize=9)  # centred on the figure, whose width the lines fit
    return _save(figure, path)


def _stairs_items(stairs: str) -> list[str]:
    """The plant's `stairs` string as items, a run of equal steps written once: "6 x 0.17:0.3"."""
    groups: list[list] = []
    for item in (item.strip() for item in str(stairs).split(",")):
        if not item:
            continue
        if groups and groups[-1][0] == item:
            groups[-1][1] += 1
        else:
            groups.append([item, 1])
    return [item if count == 1 else f"{count} x {item}" for item, count in groups]


def _fit_lines(figure: Figure, prefix: str, items: list[str], fontsize: float,
               margin_px: float = 24.0, max_lines: int = 3) -> str:
    """`prefix` and the `items` joined by ", " into at most `max_lines` lines that each fit the
    figure's width (measured with the figure's renderer at `fontsize` points, `margin_px` pixels
    kept free on each side); the items that do not fit are counted ("... 12 more"), an item
    wider than the figure alone stays on a line of its own."""
    from matplotlib.font_manager import FontProperties
    renderer = figure.canvas.get_renderer()
    font = FontProperties(size=fontsize)
    room = figure.bbox.width - 2 * margin_px

    def width(line: str) -> float:
        return renderer.get_text_width_height_descent(line, font, ismath=False)[0]

    lines = [prefix.rstrip()]
    for number, item in enumerate(items):
        joined = f"{lines[-1]}{' ' if number == 0 else ', '}{item}"
        after = len(items) - number - 1  # items still to place after this one
        last = len(lines) == max_lines
        if width(joined + (f", ... {after} more" if last and after else "")) <= room:
            lines[-1] = joined
        elif last:
            lines[-1] += f", ... {after + 1} more"
            break
        else:
            if number:
                lines[-1] += ","
            lines.append(item)
    return "\n".join(lines)


def figure_cop(run: Run, p: str, path: Path) -> Path | None:
    if not run.has(f"{p}.stance_cop_x", f"{p}.stance_tip_x"):
        return None
    t = run.time
    heel = run.get(f"{p}.stance_tip_x")
    cop = run.get(f"{p}.stance_cop_x")
    front = run.has(f"{p}.front_cop_x", f"{p}.swing_tip_x", f"{p}.phase")
    dsp = run.get(f"{p}.phase") > 0.5 if front else np.zeros(len(t), dtype=bool)
    margin = run.get(f"{p}.zmp_margin") if run.has(f"{p}.zmp_margin") else None
    rows = 3 if margin is not None else 2
    figure = _figure(9.0, 2.5 * rows + 0.3)
    axes = figure.subplots(rows, 1, sharex=True)
    # 1: world x, as the paper draws it
    top = axes[0]
    top.fill_between(t, heel, heel + FOOT_LENGTH_M, color=LEG_COLOURS[0], alpha=0.18, lw=0,
                     label="stance foot (heel..toe)")
    _series(top, t, cop, color=LEG_COLOURS[0], lw=1.3, label="stance foot CoP")
    if front:
        front_heel = np.where(dsp, run.get(f"{p}.swing_tip_x"), np.nan)
        top.fill_between(t, front_heel, front_heel + FOOT_LENGTH_M, color=LEG_COLOURS[1],
                         alpha=0.25, lw=0, label="front foot (double support)")
        top.plot(t, np.where(dsp, run.get(f"{p}.front_cop_x"), np.nan), color=LEG_COLOURS[1],
                 lw=1.3, marker=".", ms=3, label="front foot CoP")
    top.set_ylabel("x (m)")
    top.set_title("Centre of pressure within the support polygon", fontsize=10)
    top.legend(fontsize=8, loc="upper left", ncols=2, frameon=False)
    # 2: the same, measured from each foot's heel
    middle = axes[1]
    _shade_double_support(middle, run, p)
    middle.axhspan(0.0, FOOT_LENGTH_M * 100, color="tab:green", alpha=0.08, lw=0)
    for bound in (0.0, FOOT_LENGTH_M * 100):
        middle.axhline(bound, color="tab:green", lw=0.9, ls="--")
    _series(middle, t, (cop - heel) * 100, color=LEG_COLOURS[0], lw=1.3, label="stance foot")
    if front:
        middle.plot(t, np.where(dsp, run.get(f"{p}.front_cop_x") - run.get(f"{p}.swing_tip_x"),
                                np.nan) * 100, color=LEG_COLOURS[1], lw=1.3, marker=".", ms=3,
                    label="front foot")
    middle.set_ylabel("CoP - heel (cm)")
    middle.set_title("measured from the foot's heel (dashed: heel and toe; grey bands: double "
                     "support)", fontsize=9)
    handles, _ = middle.get_legend_handles_labels()
    if run.has(f"{p}.phase"):
        handles.append(_dsp_legend_handle())
    middle.legend(handles=handles, fontsize=8, loc="upper left", ncols=3, frameon=False)
    relative = (cop - heel) * 100
    middle.set_ylim(min(-2.0, float(np.nanmin(relative)) - 1), max(FOOT_LENGTH_M * 100 + 5,
                                                                   float(np.nanmax(relative)) + 1))
    # 3: the plant's own margin
    if margin is not None:
        lower = axes[2]
        _shade_double_support(lower, run, p)
        _series(lower, t, margin * 100.0, color="0.2", lw=1.1)
        lower.axhline(0.0, color="tab:red", lw=0.9, ls="--")
        inside = float(np.mean(margin >= 0.0)) * 100.0
        lower.set_ylabel("CoP margin (cm)")
        lower.set_title(f"smallest distance of a loaded foot's CoP to its foot's edge "
                        f"(>= 0 at {inside:.1f} % of the samples)", fontsize=9)
        if run.has(f"{p}.phase"):
            lower.legend(handles=[_dsp_legend_handle()], fontsize=8, loc="upper left",
                         frameon=False)
        lower.set_ylim(min(-1.0, float(margin.min()) * 100 - 0.5),
                       max(FOOT_LENGTH_M * 50.0 + 1.0, float(margin.max()) * 100 + 1))
    _time_axis(axes[0], t)
    axes[-1].set_xlabel("time (s)")
    return _save(figure, path)


def _physical_tips(run: Run, p: str, axis: str) -> tuple[np.ndarray, np.ndarray]:
    stance = run.get(f"{p}.stance_tip_{axis}")
    swing = run.get(f"{p}.swing_tip_{axis}")
    legs = _legs(run, p)
    leg0 = np.where(legs == 0, stance, swing)
    leg1 = np.where(legs == 1, stance, swing)
    return leg0, leg1


def figure_tips(run: Run, p: str, axis: str, path: Path) -> Path | None:
    if not run.has(f"{p}.stance_tip_{axis}", f"{p}.swing_tip_{axis}"):
        return None
    t = run.time
    word = "Horizontal" if axis == "x" else "Vertical"
    figure = _figure(9.0, 5.5)
    top = figure.add_subplot(2, 1, 1)
    bottom = figure.add_subplot(2, 1, 2, sharex=top)
    leg0, leg1 = _physical_tips(run, p, axis)
    for axes in (top, bottom):
        _shade_double_support(axes, run, p)
    _series(top, t, leg0, color=LEG_COLOURS[0], lw=1.3, label="leg 0")
    _series(top, t, leg1, color=LEG_COLOURS[1], lw=1.3, label="leg 1")
    top.set_title(f"{word} position of the feet (ankle = heel), world frame", fontsize=10)
    _series(bottom, t, run.get(f"{p}.stance_tip_{axis}"), color="0.2", lw=1.3, label="stance tip")
    _series(bottom, t, run.get(f"{p}.swing_tip_{axis}"), color="tab:green", lw=1.3,
            label="swing tip")
    for axes in (top, bottom):
        axes.set_ylabel(f"{axis} (m)")
        handles, _ = axes.get_legend_handles_labels()
        if run.has(f"{p}.phase"):
            handles.append(_dsp_legend_handle())
        axes.legend(handles=handles, fontsize=8, loc="upper left", frameon=False, ncols=3)
        _time_axis(axes, t)
    top.tick_params(labelbottom=False)
    bottom.set_xlabel("time (s)")
    return _save(figure, path)


def _torque_columns(run: Run, p: str) -> tuple[str, list[str]] | None:
    for owner in [p] + [name for name in run.instances() if name != p]:
        names = [f"{owner}.u[{i}]" for i in range(1, 6)]
        if run.has(*names):
            return owner, names
    return None


def figure_torques(run: Run, p: str, path: Path) -> Path | None:
    found = _torque_columns(run, p)
    if found is None:
        return None
    owner, names = found
    t = run.time
    joints = ("stance ankle", "stance knee", "stance hip", "swing hip", "swing knee")
    figure = _figure(9.0, 8.0)
    axes_list = figure.subplots(5, 1, sharex=True)
    peak = max(float(np.max(np.abs(run.get(n)))) for n in names)
    limit = max(TORQUE_LIMIT_NM * 1.15, peak * 1.1)
    for i, (axes, name) in enumerate(zip(axes_list, names, strict=False)):
        _series(axes, t, run.get(name), color="tab:blue", lw=1.1, drawstyle="steps-post")
        for sign in (-1, 1):
            axes.axhline(sign * TORQUE_LIMIT_NM, color="tab:red", lw=0.9, ls="--")
        axes.set_ylim(-limit, limit)
        axes.set_ylabel(f"u{i + 1} (N m)")
        axes.text(0.005, 0.92, joints[i], transform=axes.transAxes, fontsize=8, va="top")
        _time_axis(axes, t)
    axes_list[0].set_title(f"Joint torques ({owner}.u; dashed: the +-{TORQUE_LIMIT_NM:.0f} N m "
                           "limits)", fontsize=10)
    axes_list[-1].set_xlabel("time (s)")
    return _save(figure, path)


def figure_com_velocity(run: Run, p: str, path: Path) -> Path | None:
    if not run.has(f"{p}.com_vx"):
        return None
    t = run.time
    figure = _figure(9.0, 3.6)
    axes = figure.add_subplot()
    _shade_double_support(axes, run, p)
    vx = run.get(f"{p}.com_vx")
    _series(axes, t, vx, color="tab:blue", lw=1.3, label="COM horizontal velocity")
    axes.axhline(0.0, color="0.3", lw=0.8)
    axes.axhline(float(np.mean(vx)), color="tab:orange", lw=0.9, ls="--",
                 label=f"mean {np.mean(vx):.3f} m/s")
    handles, _ = axes.get_legend_handles_labels()
    if run.has(f"{p}.phase"):
        handles.append(_dsp_legend_handle())
    axes.legend(handles=handles, fontsize=8, loc="upper left", frameon=False, ncols=3)
    _time_axis(axes, t)
    low, high = min(0.0, float(vx.min())), max(0.0, float(vx.max()))
    axes.set_ylim(low - 0.05 * (high - low + 1e-9), high + 0.3 * (high - low + 1e-9))
    axes.set_xlabel("time (s)")
    axes.set_ylabel("COM vx (m/s)")
    axes.set_title("Horizontal velocity of the centre of mass", fontsize=10)
    return _save(figure, path)


def _step_pieces(run: Run, p: str) -> list[slice]:
    """Index ranges between relabellings (a new stance leg), so lines do not jump across them."""
    legs = _legs(run, p)
    cuts = [0, *(np.flatnonzero(np.diff(legs)) + 1).tolist(), len(legs)]
    return [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=False) if b > a]


def figure_phase_plane(run: Run, p: str, path: Path) -> Path | None:
    names = [f"{p}.theta[2]", f"{p}.theta_dot[2]", f"{p}.theta[4]", f"{p}.theta_dot[4]"]
    if not run.has(*names):
        return None
    from matplotlib import colormaps
    figure = _figure(10.0, 4.6)
    pieces = _step_pieces(run, p)
    colours = colormaps["viridis"](np.linspace(0.0, 0.9, max(len(pieces), 1)))
    for column, (joint, label) in enumerate(((2, "stance thigh"), (4, "swing thigh"))):
        axes = figure.add_subplot(1, 2, column + 1)
        q, dq = run.get(f"{p}.theta[{joint}]"), run.get(f"{p}.theta_dot[{joint}]")
        for colour, piece in zip(colours, pieces, strict=False):
            axes.plot(q[piece], dq[piece], color=colour, lw=1.0)
        axes.plot(q[0], dq[0], "o", color="tab:red", ms=5, label="start")
        axes.set_xlabel(f"theta{joint} (rad)")
        axes.set_ylabel(f"theta_dot{joint} (rad/s)")
        axes.set_title(f"Phase plane of joint {joint} ({label})", fontsize=10)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8, frameon=False, loc="best")
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    mappable = ScalarMappable(Normalize(1, max(len(pieces), 2)), colormaps["viridis"])
    bar = figure.colorbar(mappable, ax=figure.axes, shrink=0.85, pad=0.01)
    bar.set_label("step (one curve per stance phase)", fontsize=8)
    return _save(figure, path)


def figure_joint_angles(run: Run, p: str, path: Path) -> Path | None:
    names = [f"{p}.theta[{i}]" for i in range(1, 6)]
    if not run.has(*names):
        return None
    t = run.time
    links = ("stance shank", "stance thigh", "torso", "swing thigh", "swing shank")
    figure = _figure(9.0, 8.0)
    axes_list = figure.subplots(5, 1, sharex=True)
    for i, (axes, name) in enumerate(zip(axes_list, names, strict=False)):
        _shade_double_support(axes, run, p)
        _series(axes, t, np.degrees(run.get(name)), color="tab:blue", lw=1.1)
        for bound in THETA_LIMITS_DEG[i]:
            axes.axhline(bound, color="tab:red", lw=0.8, ls="--")
        axes.set_ylabel(f"theta{i + 1} (deg)")
        axes.text(0.005, 0.92, links[i], transform=axes.transAxes, fontsize=8, va="top")
        _time_axis(axes, t)
    title = "Absolute link angles (dashed: Table 2's limits, this project's convention"
    if run.has(f"{p}.phase"):
        title += "; grey bands: double support"
    axes_list[0].set_title(title + ")", fontsize=10)
    axes_list[-1].set_xlabel("time (s)")
    return _save(figure, path)


def _gif_frames(run: Run, p: str, max_frames: int, fps: float = GIF_FPS) -> int:
    """How many frames walk.gif of `p` has (0: none is drawn, its columns are missing)."""
    needed = [f"{p}.theta[{i}]" for i in range(1, 6)] + [f"{p}.stance_tip_x", f"{p}.stance_tip_z"]
    if not run.has(*needed) or len(run.time) < 2:
        return 0
    duration = run.time[-1] - run.time[0]
    return int(min(max_frames, max(2, math.floor(duration * fps) + 1)))


def animate_walk(run: Run, p: str, path: Path, max_frames: int = 150, fps: float = GIF_FPS,
                 view_height: float = 2.3) -> Path | None:
    """walk.gif: the robot on the terrain, the camera following the hip (real time when the
    frames allow, else faster; the speed-up is printed in each frame)."""
    count = _gif_frames(run, p, max_frames, fps)
    if count == 0:
        return None
    from PIL import Image
    points = _biped_points(run, p)
    legs = _legs(run, p)
    t = run.time
    duration = t[-1] - t[0]
    indices = np.searchsorted(t, np.linspace(t[0], t[-1], count), side="left").clip(0, len(t) - 1)
    speed = duration / max((count - 1) / fps, 1e-9)

    figure = Figure(figsize=(7.2, 3.6), dpi=80)
    canvas = FigureCanvasAgg(figure)
    box = (0.08, 0.14, 0.9, 0.78)
    axes = figure.add_axes(box)
    view_width = view_height * (7.2 * box[2]) / (3.6 * box[3])
    x0, x1, z0, _ = _extent(points)
    profile = _terrain(run, p, x0 - view_width, x1 + view_width)
    _draw_terrain(axes, profile, min(z0, float(profile[:, 1].min())) - view_height)
    axes.set_aspect("equal", adjustable="box")
    axes.set_xlabel("x (m)")
    axes.set_ylabel("z (m)")
    lines = {name: axes.plot([], [], lw=width, solid_capstyle="round", zorder=3)[0]
             for name, width in (("stance", 2.5), ("swing", 2.5), ("torso", 3.0),
                                 ("stance_foot", 3.0), ("swing_foot", 3.0))}
    lines["torso"].set_color(TORSO_COLOUR)
    head, = axes.plot([], [], "o", color=TORSO_COLOUR, ms=6, zorder=4)
    trail, = axes.plot([], [], color="0.5", lw=0.8, ls=":", zorder=2)
    # y given: the title stays at the top of the axes (where matplotlib would put it) instead of
    # being placed again, from the bounding boxes of the axes' children, in every frame
    label = axes.set_title("", fontsize=9, y=1.0)
    hip = points["hip"]
    images = []
    for index in indices:
        segments = _stick_segments(points, index)
        stance = legs[index]
        ankle2 = points["ankle2"][index]
        data = {"stance": segments[0][0], "torso": segments[1][0], "swing": segments[2][0],
                "stance_foot": segments[3][0],
                "swing_foot": np.array([ankle2, ankle2 + (FOOT_LENGTH_M, 0.0)])}
        for name, xy in data.items():
            lines[name].set_data(xy[:, 0], xy[:, 1])
        for name in ("stance", "stance_foot"):
            lines[name].set_color(LEG_COLOURS[stance])
        for name in ("swing", "swing_foot"):
            lines[name].set_color(LEG_COLOURS[1 - stance])
        head.set_data([points["head"][index, 0]], [points["head"][index, 1]])
        trail.set_data(hip[:index + 1, 0], hip[:index + 1, 1])
        bottom = hip[index, 1] - 1.25
        axes.set_xlim(hip[index, 0] - 0.45 * view_width, hip[index, 0] + 0.55 * view_width)
        axes.set_ylim(bottom, bottom + view_height)
        phase = ""
        if run.has(f"{p}.phase"):
            phase = ", double support" if run.get(f"{p}.phase")[index] > 0.5 else ", single support"
        label.set_text(f"t = {t[index]:.2f} s{phase}   (playback x{speed:.1f} real time)")
        canvas.draw()
        images.append(Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(),
                                       "raw", "RGBA", 0, 1).convert("RGB"))
    palette = images[0].quantize(colors=64)
    frames = [image.quantize(palette=palette) for image in images]
    try:
        frames[0].save(path, format="GIF", save_all=True, append_images=frames[1:],
                       duration=int(1000 / fps), loop=0)
    except OSError as error:  # as _save: no partial file, the file named
        Path(path).unlink(missing_ok=True)
        raise OSError(error.errno, f"cannot write {path}: {error.strerror or error}") from None
    return path


# --------------------------------------------------------------------------------------------
# generic time series

_VECTOR = re.compile(r"(.*)\[(\d+)\]\Z")


def _port_groups(run: Run, instance: str) -> list[tuple[str, list[str]]]:
    """(label, columns) per axes: a vector's elements share one axes; strings are left out."""
    groups: dict[str, list[str]] = {}
    for column, values in run.columns.items():
        if not column.startswith(instance + ".") or not isinstance(values, np.ndarray):
            continue
        port = column[len(instance) + 1:]
        match = _VECTOR.match(port)
        groups.setdefault(match.group(1) if match else port, []).append(column)
    return list(groups.items())


def figure_timeseries(run: Run, instance: str, directory: Path, per_figure: int = 8) -> list[Path]:
    groups = _port_groups(run, instance)
    files = []
    t = run.time
    for number, start in enumerate(range(0, len(groups), per_figure)):
        chunk = groups[start:start + per_figure]
        figure = _figure(9.0, 1.0 + 1.7 * len(chunk))
        axes_list = np.atleast_1d(figure.subplots(len(chunk), 1, sharex=True, squeeze=False)[:, 0])
        for axes, (label, columns) in zip(axes_list, chunk, strict=False):
            kind = run.types.get(columns[0], "Real")
            for column in columns:
                # Reals are samples of a signal: a line; Integers and Booleans hold: steps
                _series(axes, t, run.get(column), lw=1.2,
                        drawstyle="default" if kind == "Real" else "steps-post",
                        label=column.split(".", 1)[1] if len(columns) > 1 else None)
            if kind == "Boolean":
                axes.set_ylim(-0.15, 1.15)
                axes.set_yticks([0, 1], ["false", "true"])
            elif kind == "Integer":  # codes and counts: whole-number ticks
                from matplotlib.ticker import MaxNLocator
                axes.yaxis.set_major_locator(MaxNLocator(integer=True))
            unit = run.units.get(columns[0], "")
            axes.set_ylabel(f"{label} ({unit})" if unit and unit != "1" else label)
            description = run.descriptions.get(columns[0], "")
            if len(columns) > 1:  # a vector's: "joint torque (1 of 5)" -> "joint torque"
                description = re.sub(r" \(1 of \d+\)\Z", "", description)
            if description:  # e.g. what solver_status's codes mean
                axes.set_title(f"{label}: {description}", fontsize=7, loc="left")
            if len(columns) > 1:
                axes.legend(fontsize=7, frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
            axes.grid(alpha=0.3)
            _time_axis(axes, t)
        figure.suptitle(f"Recorded ports of {instance}", fontsize=10)
        axes_list[-1].set_xlabel("time (s)")
        suffix = f"_{number + 1}" if len(groups) > per_figure else ""
        files.append(_save(figure, directory / f"timeseries_{instance}{suffix}.png"))
    return files


# --------------------------------------------------------------------------------------------


def is_biped(run: Run, p: str = PLANT) -> bool:
    return run.has(*[f"{p}.theta[{i}]" for i in range(1, 6)])


def plant_instances(run: Run) -> list[str]:
    """The run's instances of the biped Plant component, found by type (run.json), not by name;
    without run.json, an instance named "plant" with the biped's columns."""
    from biped_cosim.components.plant import Plant
    # only the instances with the biped's columns are asked what they are: the others' classes
    # (the controller's: CasADi) need not be imported to be told apart from a Plant
    described = run.meta.get("instances")
    candidates = ({name: instance for name, instance in described.items() if is_biped(run, name)}
                  if isinstance(described, dict) else {})
    names = find_instances({"instances": candidates}, Plant) if run.meta else []
    if not run.meta and is_biped(run, PLANT):
        names = [PLANT]
    return [name for name in names if is_biped(run, name)]


class _Task:
    """One entry of plot_run's list: its label, draw() -> the file(s) or None, and for walk.gif
    the plant instance (it may be drawn by a second process)."""

    def __init__(self, label: str, draw: Callable[[], Any], gif_of: str | None = None):
        self.label, self.draw, self.gif_of = label, draw, gif_of


def _figures(run: Run, target: Path, animation: bool, max_frames: int) -> list[_Task]:
    """Every figure the recorded columns allow, in the order of plot_run's files."""
    tasks: list[_Task] = []
    instances = run.instances()
    for index, p in enumerate(plant_instances(run)):
        prefix = "" if index == 0 else f"{p}_"
        for label, draw in (
                ("stick_diagram", lambda path, p=p: figure_stick_diagram(run, p, path)),
                ("cop", lambda path, p=p: figure_cop(run, p, path)),
                ("tips_x", lambda path, p=p: figure_tips(run, p, "x", path)),
                ("tips_z", lambda path, p=p: figure_tips(run, p, "z", path)),
                ("torques", lambda path, p=p: figure_torques(run, p, path)),
                ("com_velocity", lambda path, p=p: figure_com_velocity(run, p, path)),
                ("phase_plane", lambda path, p=p: figure_phase_plane(run, p, path)),
                ("joint_angles", lambda path, p=p: figure_joint_angles(run, p, path))):
            tasks.append(_Task(f"{prefix}{label}.png",
                               lambda draw=draw, path=target / f"{prefix}{label}.png": draw(path)))
        if animation:
            path = target / f"{prefix}walk.gif"
            tasks.append(_Task(path.name, lambda p=p, path=path: animate_walk(
                run, p, path, max_frames=max_frames), gif_of=p))
        instances = [name for name in instances if name != p]
    for name in instances:
        tasks.append(_Task(f"timeseries_{name}",
                           lambda name=name: figure_timeseries(run, name, target)))
    return tasks


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _a_cpu_is_idle() -> bool:
    """Two or more CPUs for this process and, by the last minute's load average, half of one
    idle: a second process then runs beside this one instead of taking turns with it."""
    cpus = _usable_cpus()
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):
        load = 0.0
    return cpus >= 2 and cpus - load >= 0.5


_GIF_WORKER = ("import sys; from biped_cosim.app.plots import gif_worker; "
               "sys.exit(gif_worker(sys.argv[1:]))")


def gif_worker(argv: list[str]) -> int:
    """The second process of plot_run: `DIR PLANT FILE MAX_FRAMES ROWS` draws walk.gif of PLANT
    from the first ROWS rows of DIR/results.csv into FILE; exit status 0 when it did."""
    import signal
    # Ctrl-C reaches the whole process group: the first process decides, and ends this one
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    directory, p, path, max_frames, rows = argv
    run = Run(Path(directory), notes=[], rows=int(rows))
    return 0 if animate_walk(run, p, Path(path), max_frames=int(max_frames)) else 3


class _GifProcess:
    """walk.gif of plant `p` drawn by a second Python process (gif_worker) into a temporary file
    beside it, renamed to its place once whole. result() waits for it, and draws the GIF in this
    process when the worker failed or could not start; stop() ends it and removes its file."""

    def __init__(self, run: Run, p: str, path: Path, max_frames: int):
        self.run, self.p, self.path, self.max_frames = run, p, path, max_frames
        self.part = path.with_name(f".{path.stem}.{os.getpid()}.part.gif")
        try:
            self.process: subprocess.Popen | None = subprocess.Popen(
                [sys.executable, "-c", _GIF_WORKER, str(run.directory.resolve()), p,
                 str(self.part.resolve()), str(max_frames), str(len(run.time))],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        except (OSError, ValueError):  # no interpreter to start: this process draws it
            self.process = None

    def result(self) -> Path | None:
        if self.process is not None and self.process.wait() == 0 and self.part.is_file():
            os.replace(self.part, self.path)
            return self.path
        self.stop()
        return animate_walk(self.run, self.p, self.path, max_frames=self.max_frames)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self.part.unlink(missing_ok=True)


def plot_run(directory: str | Path, out: str | Path | None = None, *, animation: bool = True,
             max_frames: int = 150, drawn: list | None = None, progress=None,
             notes: list | None = None, processes: int | None = None) -> list[Path]:
    """Draw every figure the recorded columns allow into `out` (default DIR/plots); the files.

    drawn: a list the files are appended to as they are written (so an interrupted caller knows
    them); progress: called with "drawing plots: 3/11 cop.png" before each; notes: what the
    results reader skipped (a torn last row) is appended here instead of a warning.
    processes: 1 draws everything in this process; 2 lets a second process draw walk.gif
    meanwhile (when it has GIF_WORKER_MIN_FRAMES frames or more); None (default): the
    environment variable BIPED_COSIM_PLOT_PROCESSES when set, else 2 when this process may run
    on two CPUs or more and half of one is idle (the load average), else 1. The files are the
    same, byte for byte, either way.
    """
    directory = Path(directory)
    run = Run(directory, notes)
    target = Path(out) if out is not None else directory / "plots"
    target.mkdir(parents=True, exist_ok=True)
    files: list[Path] = [] if drawn is None else drawn
    if len(run.time) == 0:
        return []
    tasks = _figures(run, target, animation, max_frames)
    if processes is None and os.environ.get(PROCESSES_VARIABLE, "").strip().isdigit():
        processes = int(os.environ[PROCESSES_VARIABLE])
    parallel = processes >= 2 if processes is not None else _a_cpu_is_idle()
    worker: tuple[int, _GifProcess] | None = None
    made_by_task: list[list[Path]] = [[] for _ in tasks]
    try:
        for index, task in enumerate(tasks):  # started first: its start-up overlaps the PNGs
            if (parallel and task.gif_of is not None
                    and _gif_frames(run, task.gif_of, max_frames) >= GIF_WORKER_MIN_FRAMES):
                worker = (index, _GifProcess(run, task.gif_of, target / task.label, max_frames))
                break
        for index, task in enumerate(tasks):
            if worker is not None and index == worker[0]:
                if progress is not None:
                    progress(f"drawing plots: {index + 1}/{len(tasks)} {task.label} (in a second "
                             "process)")
                continue
            if progress is not None:
                progress(f"drawing plots: {index + 1}/{len(tasks)} {task.label}")
            made = task.draw()
            for path in made if isinstance(made, list) else [made]:
                if path is not None:
                    files.append(path)
                    made_by_task[index].append(path)
        if worker is not None:
            index, process = worker
            if progress is not None:
                progress(f"drawing plots: waiting for {tasks[index].label}")
            path = process.result()
            if path is not None:
                files.append(path)
                made_by_task[index].append(path)
    finally:
        if worker is not None:
            worker[1].stop()
    return [path for made in made_by_task for path in made]


__all__ = ["plot_run", "Run", "is_biped", "plant_instances"]
