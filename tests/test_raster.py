"""Map raster on hand-built roads: expected rows/columns per channel, rotation, image axes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pad_sim.grid import GridSpec
from pad_sim.raster import MAP_CHANNELS, MapRaster
from pad_sim.scene import MapGeometry

GRID = GridSpec()  # x in [-16, 64], y in [-24, 24], 0.5 m/px -> (160, 96)
SQUARE = GridSpec(x_min_m=-24.0, x_max_m=24.0, y_half_m=24.0)  # (96, 96), ego at the centre
DRIVABLE, CENTERLINE, SOLID, DASHED, ROUTE = range(5)


def hline(y: float, x0: float = -30.0, x1: float = 40.25) -> np.ndarray:
    return np.array([[x0, y], [x1, y]])


def rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def two_lane_road(x0: float = -30.0, x1: float = 40.25) -> MapGeometry:
    """Two lanes along +x: right lane y in [-3.75, 0.25], left lane [0.25, 4.25].

    Solid outer boundaries at y = -3.75 and 4.25, dashed middle line at y = 0.25, centre lines
    at -1.75 and 2.25, the route along the left lane. Every line lies inside a 0.5 m cell
    (not on a cell edge), so the expected pixels are unambiguous.
    """
    return MapGeometry(
        centerlines=(hline(-1.75, x0, x1), hline(2.25, x0, x1)),
        solid_lines=(hline(-3.75, x0, x1), hline(4.25, x0, x1)),
        dashed_lines=(hline(0.25, x0, x1),),
        lane_polygons=(rect(x0, x1, -3.75, 0.25), rect(x0, x1, 0.25, 4.25)),
        route=hline(2.25, x0, x1),
    )


def expected_straight(row0: int, col_shift: int = 0) -> np.ndarray:
    """Channels for the two-lane road seen from an ego facing +x (see two_lane_road)."""
    # y -> col = floor((24 - y) / 0.5): 4.25 -> 39, 2.25 -> 43, 0.25 -> 47, -1.75 -> 51,
    # -3.75 -> 55. The road ends at x = 40.25 - ego x, in row floor((64 - x_end) / 0.5).
    e = np.zeros((5, 160, 96), np.float32)
    c = col_shift
    e[DRIVABLE, row0:, 39 + c : 56 + c] = 1
    for col in (43, 51):
        e[CENTERLINE, row0:, col + c] = 1
    for col in (39, 55):
        e[SOLID, row0:, col + c] = 1
    e[DASHED, row0:, 47 + c] = 1
    e[ROUTE, row0:, 43 + c] = 1
    return e


def test_channel_names():
    assert MAP_CHANNELS == ("drivable", "centerline", "solid", "dashed", "route")


def test_straight_road_rows_and_columns():
    r = MapRaster.build(two_lane_road(), GRID.resolution_m, margin_m=5.0)
    out = r.crop(np.zeros(2), 0.0, GRID)
    assert out.shape == (5, 160, 96) and out.dtype == np.float32
    # x = 40.25 lies in row floor((64 - 40.25) / 0.5) = 47: rows 0..46 (x > 40.5) are empty.
    np.testing.assert_array_equal(out, expected_straight(47))


def test_translated_ego_shifts_the_raster():
    r = MapRaster.build(two_lane_road(), GRID.resolution_m)
    # Ego 10 m further along and 0.5 m to the left: the road end moves 20 rows down
    # (x_end = 30.25 -> row 67) and every line one column right.
    out = r.crop(np.array([10.0, 0.5]), 0.0, GRID)
    np.testing.assert_array_equal(out, expected_straight(67, col_shift=1))


def test_ego_rotated_90_degrees_rotates_the_raster():
    r = MapRaster.build(two_lane_road(-100.0, 100.25), SQUARE.resolution_m)
    a0 = r.crop(np.zeros(2), 0.0, SQUARE)
    a90 = r.crop(np.zeros(2), math.pi / 2, SQUARE)
    # Turning the ego left (CCW) turns the image clockwise: a90[r, c] = a0[N - 1 - c, r].
    np.testing.assert_array_equal(a90, np.rot90(a0, k=-1, axes=(1, 2)))
    # Facing +y, the road runs across the image: the left solid line (world y = 4.25) is
    # 4.25 m ahead, row floor((24 - 4.25) / 0.5) = 39; dashed (0.25) -> row 47; right solid
    # (-3.75) -> row 55; every column; world +x (the road's direction) is to the ego's right.
    for row, ch in ((39, SOLID), (47, DASHED), (55, SOLID)):
        assert a90[ch, row].all()
    assert set(np.nonzero(a90[SOLID].any(1))[0]) == {39, 55}
    assert set(np.nonzero(a90[DRIVABLE].any(1))[0]) == set(range(39, 56))


def test_image_axes_front_left_patch():
    # A 1.8 m square patch centred 51 m ahead, 11 m to the left: cells x in [50, 52),
    # y in [10, 12) -> rows floor((64 - 52) / 0.5) = 24 .. 27, cols (24 - 12) / 0.5 = 24 .. 27.
    m = MapGeometry((), (), (), (rect(50.1, 51.9, 10.1, 11.9),))
    out = MapRaster.build(m, 0.5).crop(np.zeros(2), 0.0, GRID)
    rows, cols = np.nonzero(out[DRIVABLE])
    assert set(rows) == {24, 25, 26, 27} and set(cols) == {24, 25, 26, 27}
    assert out[DRIVABLE].sum() == 16 and out[1:].sum() == 0


def test_outside_the_map_is_zero_and_empty_map():
    r = MapRaster.build(two_lane_road(), 0.5, margin_m=2.0)
    assert r.crop(np.array([1000.0, 1000.0]), 0.3, GRID).sum() == 0
    empty = MapRaster.build(MapGeometry((), (), (), ()), 0.5)
    out = empty.crop(np.zeros(2), 0.0, GRID)
    assert out.shape == (5, 160, 96) and out.sum() == 0


def test_long_road_memory_is_capped_and_still_right():
    # A 10 km road on a diagonal would need ~14k x 14k cells at 0.5 m: coarsen to the cap.
    d = np.array([1.0, 1.0]) / math.sqrt(2)
    centre = np.array([[0.0, 0.0], [10_000 * d[0], 10_000 * d[1]]])
    lane = np.concatenate([centre + 2 * np.array([-d[1], d[0]]), centre[::-1] - 2 * np.array(
        [-d[1], d[0]])])
    m = MapGeometry((centre,), (), (), (lane,), route=centre)
    r = MapRaster.build(m, 0.5, max_cells=4_000_000)
    assert r.packed.size <= 4_000_000 and r.resolution_m > 0.5
    ego = centre[0] + 5000 * d
    out = r.crop(ego, math.pi / 4, GRID)  # facing along the road
    ego_r, ego_c = GRID.ego_pixel()
    assert out[DRIVABLE, ego_r - 20, ego_c] == 1 and out[DRIVABLE, ego_r, 0] == 0
    # A long straight road along x at the default cap keeps the requested resolution.
    r = MapRaster.build(two_lane_road(0.0, 10_000.25), 0.5)
    assert r.resolution_m == 0.5 and r.packed.nbytes < 2_000_000


def test_build_validation():
    for kwargs, word in [
        ({"resolution_m": 0.0}, "resolution_m"),
        ({"margin_m": -1.0}, "margin_m"),
        ({"line_width_px": 0}, "line_width_px"),
    ]:
        with pytest.raises(ValueError, match=word):
            MapRaster.build(two_lane_road(), **kwargs)
