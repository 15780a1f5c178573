"""A Meshcat replay of a biped run: `biped-cosim replay DIR` writes DIR/replay.html.

Reads DIR/results.csv (the plant's angles and stance ankle per macro step) and DIR/run.json (the
plant's parameters, for the terrain; the plant is the run's instance of the Plant component,
whatever its name), draws the five links, both feet and the stairs with Drake's
Meshcat and records one frame per macro step; the page is Meshcat's static HTML (open it in a
browser: play, pause, scrub, rotate). The sagittal plane is Meshcat's x-z plane (y = 0).

Drake's Meshcat cannot record without its websocket server, so one runs while the replay is
written; nothing ever connects to it (the page carries the whole recording). It listens on the
loopback interface only, on a free port, and is not announced (`static_meshcat`).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np

LINKS = (("stance_shank", "stance_ankle", "knee_stance"), ("stance_thigh", "knee_stance", "hip"),
         ("torso", "hip", "head"), ("swing_thigh", "hip", "knee_swing"),
         ("swing_shank", "knee_swing", "ankle_swing"))
PORTS = tuple(f"theta[{i}]" for i in range(1, 6)) + ("stance_tip_x", "stance_tip_z")
PLANT_CLASS = "biped_cosim.components.plant:Plant"


class ReplayError(ValueError):
    """The run directory cannot be replayed (the message names the file and what is missing)."""


def _read(run_dir: Path, notes: list | None = None):
    """(rows, the plant's parameters, its instance name): the run's Plant instance, by type."""
    from biped_cosim.components.plant import Plant
    from biped_cosim.cosim.results import ResultsError, find_instances, read_results
    results, run = run_dir / "results.csv", run_dir / "run.json"
    for path in (results, run):
        if not path.is_file():
            raise ReplayError(f"{path}: no such file (a run directory of `biped-cosim run`)")
    try:
        description = json.loads(run.read_text())
    except ValueError as error:
        raise ReplayError(f"{run}: not valid JSON ({error})") from None
    plants = find_instances(description, Plant)
    if not plants:
        raise ReplayError(f"{run}: no instance of {PLANT_CLASS} to replay")
    name = plants[0]
    try:
        table = read_results(results, notes)
    except ResultsError as error:
        raise ReplayError(str(error)) from None
    columns = [f"{name}.{port}" for port in PORTS]
    missing = [c for c in columns if c not in table]
    if missing:
        raise ReplayError(f"{results}: column(s) {', '.join(missing)} not recorded")
    rows = [(time, [table[c][k] for c in columns]) for k, time in enumerate(table.get("time", []))]
    if not rows:
        raise ReplayError(f"{results}: no rows")
    return rows, description["instances"][name]["parameters"], name


def static_meshcat():
    """A Drake Meshcat to record a static page with: its server (which Drake always starts) on
    localhost only, without the stats plot, and without Drake's "Meshcat listening for
    connections at ..." line (Drake logs it through Python's "drake" logger, held at WARNING
    while the server starts): no one is meant to connect to it."""
    from pydrake.geometry import Meshcat, MeshcatParams

    logger = logging.getLogger("drake")
    level = logger.level
    logger.setLevel(logging.WARNING)
    try:
        return Meshcat(MeshcatParams(host="localhost", show_stats_plot=False))
    finally:
        logger.setLevel(level)


def _segment_pose(a, b):
    """The pose of a cylinder (axis z) from point a to point b of the x-z plane."""
    from pydrake.math import RigidTransform, RotationMatrix

    rotation = RotationMatrix.MakeYRotation(math.atan2(b[0] - a[0], b[1] - a[1]))
    return RigidTransform(rotation, [(a[0] + b[0]) / 2.0, 0.0, (a[1] + b[1]) / 2.0])


def write_replay(run_dir: str | Path, html: str | Path | None = None, meshcat=None,
                 notes: list | None = None) -> Path:
    """Record a run directory into a Meshcat animation and write its static HTML; returns the path.
    What the results reader skipped (a torn last row) is appended to `notes` when given."""
    from biped_cosim.components.plant import Plant

    run_dir = Path(run_dir)
    rows, parameters, name = _read(run_dir, notes)
    plant = Plant(name)
    plant.set_parameters(dict(parameters))
    path = Path(html) if html else run_dir / "replay.html"
    return write_replay_rows(rows, plant.parameters.terrain(), plant.parameters.true_robot(), path,
                             meshcat)


def write_replay_rows(rows, terrain, robot, html: str | Path, meshcat=None) -> Path:
    """rows: [(time s, [theta1..theta5, stance_ankle_x, stance_ankle_z])]; writes `html`."""
    from pydrake.geometry import Box, Cylinder, Rgba
    from pydrake.math import RigidTransform

    from biped_cosim.core.biped_model import BipedModel

    model = BipedModel(robot)
    foot = robot.foot_length_m
    meshcat = meshcat or static_meshcat()
    meshcat.Delete()
    meshcat.SetProperty("/Background", "visible", False)
    colours = {"stance": Rgba(0.15, 0.35, 0.8, 1.0), "swing": Rgba(0.85, 0.35, 0.15, 1.0),
               "torso": Rgba(0.3, 0.3, 0.3, 1.0), "ground": Rgba(0.75, 0.72, 0.65, 1.0)}
    # stairs: a box under every tread, from below the lowest tread
    xs = [x for _, values in rows for x in (values[5] - 1.0, values[5] + 2.0)]
    lo, hi = min(xs), max(xs)
    bottom = min(t.z for t in terrain.treads) - 0.1
    for i, tread in enumerate(terrain.treads):
        a, b = max(tread.x_start, lo), min(tread.x_end, hi)
        if b <= a:
            continue
        meshcat.SetObject(f"/terrain/tread{i}", Box(b - a, 0.6, tread.z - bottom),
                          colours["ground"])
        meshcat.SetTransform(f"/terrain/tread{i}",
                             RigidTransform([(a + b) / 2.0, 0.0, (tread.z + bottom) / 2.0]))
    first = {n: np.asarray(p) for n, p in model.points(np.array(rows[0][1][:5])).items()}
    first["stance_ankle"] = np.zeros(2)
    for name, start, end in LINKS:  # rigid links: each cylinder has its link's length
        colour = colours["torso"] if name == "torso" else colours[name.split("_")[0]]
        length = float(np.linalg.norm(first[end] - first[start]))
        meshcat.SetObject(f"/biped/{name}", Cylinder(0.02, length), colour)
    meshcat.SetObject("/biped/stance_foot", Box(foot, 0.08, 0.02), colours["stance"])
    meshcat.SetObject("/biped/swing_foot", Box(foot, 0.08, 0.02), colours["swing"])
    step = rows[1][0] - rows[0][0] if len(rows) > 1 else 0.03
    meshcat.StartRecording(frames_per_second=1.0 / step, set_visualizations_while_recording=False)
    for time, values in rows:
        theta = np.array(values[:5])
        origin = np.array(values[5:7])
        points = {name: origin + np.asarray(p) for name, p in model.points(theta).items()}
        points["stance_ankle"] = origin
        for name, start, end in LINKS:
            meshcat.SetTransform(f"/biped/{name}", _segment_pose(points[start], points[end]), time)
        for name, ankle in (("stance_foot", points["stance_ankle"]),
                            ("swing_foot", points["ankle_swing"])):
            meshcat.SetTransform(f"/biped/{name}",
                                 RigidTransform([ankle[0] + foot / 2.0, 0.0, ankle[1] + 0.01]),
                                 time)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    path = Path(html)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(meshcat.StaticHtml())
    return path
