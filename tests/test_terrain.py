"""The stairs terrain: parsing, ranges, the random generator, geometry queries and the sensor."""

import math

import numpy as np
import pytest

from biped_cosim.core.terrain import (ENDLESS_TREAD_DEPTH_M, STAIR_RISE_MAX_M, STAIR_RUN_MAX_M,
                                STAIR_RUN_MIN_M, Terrain, TerrainError, format_stairs,
                                parse_stairs, random_stairs)

PAPER_LIKE = "0.15:0.35,0.15:0.35,0:1.0,-0.15:0.35"


def test_pairs_build_treads_up_flat_and_down_with_flat_ground_after_the_last_pair():
    terrain = Terrain.from_string(PAPER_LIKE, start_x=1.0)
    zs = [t.z for t in terrain.treads]
    assert zs == pytest.approx([0.0, 0.15, 0.30, 0.15])
    # the 0:1.0 pair lengthens the second tread (no riser between equal heights)
    assert terrain.treads[2].x_start == pytest.approx(1.35)
    assert terrain.treads[2].x_end == pytest.approx(1.35 + 0.35 + 1.0)
    assert math.isinf(terrain.treads[-1].x_end) and math.isinf(terrain.treads[0].x_start)
    assert terrain.height(-50.0) == 0.0
    assert terrain.height(1.2) == pytest.approx(0.15)
    assert terrain.height(100.0) == pytest.approx(0.15)


def test_height_at_a_riser_is_the_higher_tread_so_the_stair_edge_is_solid():
    terrain = Terrain.from_string("0.2:0.4,-0.2:0.4", start_x=1.0)
    assert terrain.height(1.0) == pytest.approx(0.2)   # up riser
    assert terrain.height(1.4) == pytest.approx(0.2)   # down riser: the upper tread's edge
    assert terrain.height(1.4 + 1e-9) == pytest.approx(0.0)


@pytest.mark.parametrize("text, words", [
    ("0.15:0.35,abc", ['pair 2', '"abc"']),
    ("0.15;0.35", ['pair 1', '"0.15;0.35"']),
    ("0.15:x", ['pair 1', '"0.15:x"']),
    ("0.4:0.35", ['pair 1', 'rise 0.4 m']),
    ("0.1:0.35,-0.5:0.35", ['pair 2', 'rise -0.5 m']),
    ("0.1:0.15", ['pair 1', 'run 0.15 m']),
    ("0.1:2.5", ['pair 1', 'run 2.5 m']),
    ("0:0.1", ['pair 1', 'flat run of 0.1 m']),
    ("0.1:nan", ['pair 1', 'finite']),
    # the value as given, not rounded to 0.35 (inside the range) by the message
    ("0.3500001:0.3", ['pair 1', 'rise 0.3500001 m is outside [-0.35, 0.35] m']),
    ("0.1:0.1999999", ['pair 1', 'run 0.1999999 m']),
    # float() reads other scripts' digits, underscores and words: refused
    ("0.\u0661:0.35", ['pair 1', 'ASCII digits']),
    ("\uff10.1:0.35", ['pair 1', 'ASCII digits']),
    ("0.1:0.3\u0665", ['pair 1', 'ASCII digits']),
    ("0.1:0_35", ['pair 1', 'ASCII digits']),
    ("0.1:infinity", ['pair 1', 'finite']),
])
def test_bad_stairs_are_errors_naming_the_pair_and_the_value(text, words):
    with pytest.raises(TerrainError) as error:
        parse_stairs(text)
    for word in words:
        assert word in str(error.value)


def test_documented_range_limits_are_accepted():
    pairs = parse_stairs(f"{STAIR_RISE_MAX_M}:{STAIR_RUN_MIN_M},"
                         f"-{STAIR_RISE_MAX_M}:{STAIR_RUN_MAX_M},0:5")
    assert len(pairs) == 3
    assert parse_stairs("") == () and parse_stairs("  ") == ()
    assert parse_stairs(format_stairs(pairs)) == pairs


def test_random_stairs_are_seeded_and_inside_their_ranges():
    kwargs = dict(up=6, down=4, rise_min=0.08, rise_max=0.22, run_min=0.3, run_max=0.6, landing=1.2)
    first = random_stairs(3, **kwargs)
    assert first == random_stairs(3, **kwargs)
    assert first != random_stairs(4, **kwargs)
    ups, flats, downs = first[:6], first[6:7], first[7:]
    assert all(0.08 <= r <= 0.22 and 0.3 <= l <= 0.6 for r, l in ups)
    assert flats == ((0.0, 1.2),)
    assert all(-0.22 <= r <= -0.08 and 0.3 <= l <= 0.6 for r, l in downs)
    terrain = Terrain(first, start_x=0.8)
    assert terrain.treads[6].z == pytest.approx(sum(r for r, _ in ups))
    assert terrain.treads[-1].z == pytest.approx(sum(r for r, _ in first))


def test_random_stairs_out_of_range_settings_are_errors_naming_them():
    with pytest.raises(TerrainError, match="rise_max 0.5"):
        random_stairs(1, rise_max=0.5)
    with pytest.raises(TerrainError, match="run_min 0.1"):
        random_stairs(1, run_min=0.1)


def test_profile_is_a_staircase_polyline():
    terrain = Terrain.from_string("0.15:0.35,-0.15:0.5", start_x=1.0)
    points = terrain.profile(0.0, 3.0)
    expected = [(0.0, 0.0), (1.0, 0.0), (1.0, 0.15), (1.35, 0.15), (1.35, 0.0), (3.0, 0.0)]
    np.testing.assert_allclose(points, expected)


def test_segment_clearance_sees_risers_edges_and_treads():
    terrain = Terrain.from_string("0.2:0.4", start_x=1.0)
    # a foot just in front of the riser, below the upper tread: its toe is inside the riser
    assert terrain.segment_clearance((0.9, 0.1), (1.1, 0.1)) == pytest.approx(-0.1)
    # the same foot above the stair edge is clear by 0.05
    assert terrain.segment_clearance((0.9, 0.25), (1.1, 0.25)) == pytest.approx(0.05)
    # a shank crossing the stair edge
    assert terrain.segment_clearance((0.9, 0.5), (1.1, 0.3)) == pytest.approx(0.1)
    # both ends clear by 0.15 m, but it passes 0.0214 m below the stair edge at x = 1.0
    assert terrain.segment_clearance((0.95, 0.15), (1.3, 0.35)) == pytest.approx(
        0.15 + 0.2 * 0.05 / 0.35 - 0.2)
    # a foot lying on the ground touches it
    assert terrain.segment_clearance((0.1, 0.0), (0.3, 0.0)) == 0.0
    # below a tread
    assert terrain.segment_clearance((0.1, -0.01), (0.3, 0.05)) == pytest.approx(-0.01)


def test_euclidean_distances_to_the_surface():
    terrain = Terrain.from_string("0.2:0.4", start_x=1.0)
    assert terrain.point_distance((0.9, 0.1)) == pytest.approx(0.1)    # 0.1 from the riser face
    assert terrain.point_distance((0.5, 0.3)) == pytest.approx(0.3)
    assert terrain.point_distance((1.2, 0.1)) == pytest.approx(-0.1)   # inside the step
    assert terrain.segment_distance((0.5, 0.3), (0.8, 0.3)) == pytest.approx(math.hypot(0.2, 0.1))
    assert terrain.segment_distance((0.9, 0.1), (1.1, 0.1)) == pytest.approx(-0.1)


def test_sensor_going_up_reports_the_tread_here_and_the_next_one():
    terrain = Terrain.from_string("0.15:0.35,0.15:0.35", start_x=1.0)
    reading = terrain.sensor(0.3)          # on the ground before the stairs
    assert reading.tread_here_z == 0.0 and reading.tread_here_end_x == pytest.approx(1.0)
    assert reading.tread_ahead_z == pytest.approx(0.15)
    assert reading.tread_ahead_x == pytest.approx(1.0)
    assert reading.tread_ahead_depth == pytest.approx(0.35)
    reading = terrain.sensor(1.05)         # on the first stair
    assert reading.tread_here_z == pytest.approx(0.15)
    assert reading.tread_here_end_x == pytest.approx(1.35)
    assert reading.tread_ahead_z == pytest.approx(0.30)
    assert reading.tread_ahead_depth == pytest.approx(ENDLESS_TREAD_DEPTH_M)  # flat after the last


def test_sensor_going_down_and_on_the_endless_flat():
    terrain = Terrain.from_string("0.2:0.4,-0.2:0.4", start_x=1.0)
    reading = terrain.sensor(1.1)
    assert reading.tread_here_z == pytest.approx(0.2)
    assert reading.tread_ahead_z == pytest.approx(0.0)
    assert reading.tread_ahead_x == pytest.approx(1.4)
    reading = terrain.sensor(5.0)          # the endless ground after the last pair
    assert reading.tread_here_z == pytest.approx(0.0)
    assert reading.tread_here_end_x == pytest.approx(1.4 + ENDLESS_TREAD_DEPTH_M)
    assert reading.tread_ahead_z == pytest.approx(0.0)
    assert reading.tread_ahead_depth == ENDLESS_TREAD_DEPTH_M
    flat = Terrain.from_string("", start_x=1.0).sensor(0.0)
    assert flat.tread_here_end_x == pytest.approx(1.0 + ENDLESS_TREAD_DEPTH_M)
    assert all(math.isfinite(v) for v in flat.as_dict().values())
