"""Synthetic LiDAR: hand-built scenes with known answers, and a brute-force reference caster."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pad_sim.conventions import LIDAR_SWEEPS, State
from pad_sim.grid import GridSpec
from pad_sim.lidar import LidarConfig, bev_occupancy, channel_names, sweep
from pad_sim.scene import Scene

GRID = GridSpec()  # x in [-16, 64], y in [-24, 24], 0.5 m/px -> (160, 96)


def car(x, y, heading=0.0, length=4.5, width=1.9, height=1.5, speed=0.0) -> list[float]:
    return [x, y, heading, speed, length, width, height]


def scene(actors, ego=(0.0, 0.0, 0.0)) -> Scene:
    a = np.array(actors, dtype=np.float64).reshape(-1, 7)
    e = np.array([ego[0], ego[1], ego[2], 0.0, 4.8, 1.9, 1.6])
    return Scene(0.0, e, a, np.arange(len(a), dtype=np.int64))


def elevations_hitting(zs, s_m, h=1.7) -> tuple[float, ...]:
    """Beam angles [deg] whose rays reach heights ``zs`` at horizontal distance ``s_m``."""
    return tuple(math.degrees(math.atan((z - h) / s_m)) for z in zs)


def near_box(points: np.ndarray, box, tol=1e-6) -> np.ndarray:
    """Bool per point: inside-or-on the 3-D box (grown by tol)."""
    c, s = math.cos(box[2]), math.sin(box[2])
    dx, dy = points[:, 0] - box[0], points[:, 1] - box[1]
    u, v = c * dx + s * dy, -s * dx + c * dy
    return (
        (np.abs(u) <= box[4] / 2 + tol)
        & (np.abs(v) <= box[5] / 2 + tol)
        & (points[:, 2] >= -tol)
        & (points[:, 2] <= box[6] + tol)
    )


def reference_sweep(sc: Scene, cfg: LidarConfig) -> np.ndarray:
    """Independent caster: every ray against every box with a full 3-D slab test."""
    ex, ey, eh = sc.ego[State.X], sc.ego[State.Y], sc.ego[State.HEADING]
    az = eh + 2 * np.pi * np.arange(cfg.azimuth_beams) / cfg.azimuth_beams
    el = np.deg2rad(np.array(cfg.elevation_deg))
    e_grid, a_grid = np.meshgrid(el, az, indexing="ij")  # ray index e * A + a
    d = np.stack(
        [np.cos(e_grid) * np.cos(a_grid), np.cos(e_grid) * np.sin(a_grid), np.sin(e_grid)], -1
    ).reshape(-1, 3)
    o = np.array([ex, ey, cfg.sensor_height_m])
    best = np.full(len(d), np.inf)
    for b in sc.actors:
        c, s = math.cos(b[State.HEADING]), math.sin(b[State.HEADING])
        rot = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])  # world -> box
        ol = rot @ (o - np.array([b[State.X], b[State.Y], b[State.HEIGHT] / 2]))
        dl = d @ rot.T
        half = np.array([b[State.LENGTH] / 2, b[State.WIDTH] / 2, b[State.HEIGHT] / 2])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - ol) / dl, (half - ol) / dl
        tn = np.nanmax(np.minimum(t1, t2), 1)
        tf = np.nanmin(np.maximum(t1, t2), 1)
        ok = (tn <= tf) & (tn > 0) & (tn <= cfg.max_range_m)
        best = np.where(ok & (tn < best), tn, best)
    hit = np.isfinite(best)
    return o + best[hit, None] * d[hit]


def test_config_validation_names_the_field():
    for kwargs, field in [
        ({"azimuth_beams": 0}, "azimuth_beams"),
        ({"elevation_deg": ()}, "elevation_deg"),
        ({"elevation_deg": (95.0,)}, "elevation_deg"),
        ({"max_range_m": -1.0}, "max_range_m"),
        ({"sensor_height_m": 0.0}, "sensor_height_m"),
        ({"z_bin_edges_m": (0.0, 1.0, 0.5)}, "z_bin_edges_m"),
        ({"z_bin_edges_m": (0.0,)}, "z_bin_edges_m"),
        ({"sweeps": 0}, "sweeps"),
    ]:
        with pytest.raises(ValueError, match=field):
            LidarConfig(**kwargs)
    cfg = LidarConfig(elevation_deg=[-2, -1], z_bin_edges_m=[0, 1])  # lists from TOML
    assert cfg.elevation_deg == (-2.0, -1.0) and hash(cfg) is not None


def test_channel_names_order():
    cfg = LidarConfig()
    names = channel_names(cfg)
    assert len(names) == LIDAR_SWEEPS * 3 == cfg.channels
    assert names[:4] == ("lidar_t0_z0", "lidar_t0_z1", "lidar_t0_z2", "lidar_t1_z0")
    assert names[-1] == "lidar_t9_z2"


def test_empty_scene_and_no_ground_returns():
    cfg = LidarConfig()
    assert sweep(scene([]), cfg).shape == (0, 3)
    far = sweep(scene([car(200.0, 0.0)]), cfg)  # beyond max range
    assert far.shape == (0, 3)


def test_matches_brute_force_reference_on_random_scenes():
    rng = np.random.default_rng(0)
    cfg = LidarConfig(azimuth_beams=256, max_range_m=60.0)
    for _ in range(5):
        n = 25
        actors = np.column_stack([
            rng.uniform(-50, 50, n), rng.uniform(-30, 30, n), rng.uniform(-np.pi, np.pi, n),
            np.zeros(n), rng.uniform(3.5, 12, n), rng.uniform(1.6, 2.6, n),
            rng.uniform(0.5, 3.8, n),
        ])
        sc = scene(actors, ego=(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3)))
        got, want = sweep(sc, cfg), reference_sweep(sc, cfg)
        assert got.shape == want.shape and got.shape[0] > 100
        np.testing.assert_allclose(got, want, atol=1e-9)


def test_points_lie_on_box_surfaces():
    rng = np.random.default_rng(1)
    n = 30
    actors = np.column_stack([
        rng.uniform(-50, 50, n), rng.uniform(-30, 30, n), rng.uniform(-np.pi, np.pi, n),
        np.zeros(n), np.full(n, 4.5), np.full(n, 1.9), rng.uniform(1.2, 3.5, n),
    ])
    pts = sweep(scene(actors), LidarConfig())
    assert len(pts) > 200
    on_surface = np.zeros(len(pts), dtype=bool)
    for b in actors:
        c, s = math.cos(b[2]), math.sin(b[2])
        dx, dy = pts[:, 0] - b[0], pts[:, 1] - b[1]
        u, v = c * dx + s * dy, -s * dx + c * dy
        inside = near_box(pts, b, tol=1e-7)
        face = (
            np.isclose(np.abs(u), b[4] / 2, atol=1e-7)
            | np.isclose(np.abs(v), b[5] / 2, atol=1e-7)
            | np.isclose(pts[:, 2], b[6], atol=1e-7)
        )
        on_surface |= inside & face
    assert on_surface.all()
    assert np.all(np.hypot(pts[:, 0], pts[:, 1]) <= 70.0)


def test_car_hidden_behind_a_truck_returns_nothing():
    cfg = LidarConfig(azimuth_beams=1024)
    truck = car(12.0, 0.0, length=8.0, width=2.5, height=3.2)  # taller than the sensor
    hidden = car(25.0, 0.0)  # its whole angular extent lies in the truck's shadow
    alone = sweep(scene([hidden]), cfg)
    assert len(alone) > 20  # visible without the truck
    pts = sweep(scene([truck, hidden]), cfg)
    assert len(pts) > 0
    assert not near_box(pts, hidden, tol=1e-3).any()
    assert near_box(pts, truck).all()


def test_rays_pass_over_a_low_box_to_the_one_behind():
    cfg = LidarConfig(azimuth_beams=1024)
    low = car(6.0, 0.0, length=2.0, width=2.0, height=0.5)
    behind = car(16.0, 0.0)
    pts = sweep(scene([low, behind]), cfg)
    on_low, on_behind = near_box(pts, low), near_box(pts, behind)
    assert on_low.any() and on_behind.any()
    assert (on_low | on_behind).all()
    assert np.any(np.isclose(pts[on_low, 2], 0.5))  # the low box's top face returns points
    # Rays in the low box's azimuth span that clear it still reach the car behind.
    assert np.any(on_behind & (np.abs(pts[:, 1]) < 0.9))


def test_car_at_known_range_lands_in_expected_pixels_and_height_bins():
    # Near face at x = 20.25 - 2 = 18.25 m: row floor((64 - 18.25) / 0.5) = floor(91.5) = 91.
    # Face spans y in [-0.95, 0.95]: cols floor((24 - 0.95) / 0.5) = 46 .. floor(24.95 / 0.5) = 49.
    # Beams aimed at z = 0.3, 0.9, 1.4 m on that face -> height bins 0, 1, 2 (edges 0/.6/1.2/2).
    cfg = LidarConfig(azimuth_beams=1024, elevation_deg=elevations_hitting((0.3, 0.9, 1.4), 18.25))
    sc = scene([car(20.25, 0.0, length=4.0, width=1.9, height=1.5)])
    pts = sweep(sc, cfg)
    np.testing.assert_allclose(pts[:, 0], 18.25, atol=1e-9)
    occ = bev_occupancy([pts], sc.ego_xy, sc.ego_heading, GRID, cfg)
    assert occ.shape == (LIDAR_SWEEPS * 3, 160, 96) and occ.dtype == np.float32
    expected = np.zeros_like(occ)
    expected[0:3, 91, 46:50] = 1.0
    np.testing.assert_array_equal(occ, expected)


def test_rotated_and_translated_ego():
    # Ego at (100, -50) facing +y (90 deg): a car 18.25 m ahead along world +y.
    cfg = LidarConfig(azimuth_beams=1024, elevation_deg=elevations_hitting((0.9,), 18.25))
    ego = (100.0, -50.0, math.pi / 2)
    sc = scene([car(100.0, -50.0 + 20.25, heading=math.pi / 2, length=4.0)], ego=ego)
    occ = bev_occupancy([sweep(sc, cfg)], sc.ego_xy, sc.ego_heading, GRID, cfg)
    rows, cols = np.nonzero(occ[1])
    assert set(rows) == {91} and set(cols) == {46, 47, 48, 49}
    assert occ.sum() == 4


def test_image_axes_front_left_car():
    cfg = LidarConfig(azimuth_beams=1024)
    occ = bev_occupancy([sweep(scene([car(30.0, 10.0)]), cfg)], np.zeros(2), 0.0, GRID, cfg)
    rows, cols = np.nonzero(occ.any(0))
    # Front (x = 27.75..32.25) -> rows ~63..72 (row 0 = front); left (y ~ 9..11) -> cols ~26..30.
    assert rows.min() >= 63 and rows.max() <= 72
    assert cols.min() >= 26 and cols.max() <= 30


def test_motion_compensation_static_car():
    cfg = LidarConfig(azimuth_beams=2048)
    static = car(30.0, 5.0, heading=0.3)
    past_pose, now_pose = (-4.0, -1.0, 0.15), (0.0, 0.0, 0.0)
    past = sweep(scene([static], ego=past_pose), cfg)
    now = sweep(scene([static], ego=now_pose), cfg)
    occ = bev_occupancy([now, past], np.zeros(2), 0.0, GRID, cfg)
    cur = occ[0:3].any(0)
    old = occ[3:6].any(0)
    assert cur.any() and old.any() and not occ[6:].any()  # missing older sweeps are empty
    # Both sweeps land on the car's footprint in the CURRENT ego frame.
    rc = np.argwhere(old | cur) + 0.5
    xy = GRID.to_ego(rc)
    c, s = math.cos(0.3), math.sin(0.3)
    u = c * (xy[:, 0] - 30.0) + s * (xy[:, 1] - 5.0)
    v = -s * (xy[:, 0] - 30.0) + c * (xy[:, 1] - 5.0)
    assert np.all(np.abs(u) <= 2.25 + 0.71) and np.all(np.abs(v) <= 0.95 + 0.71)
    assert (old & cur).sum() >= 0.5 * min(old.sum(), cur.sum())
    # A single static point seen in both sweeps lands in one and the same pixel.
    p = np.array([[30.1, 5.1, 1.0]])
    occ = bev_occupancy([p, p], np.zeros(2), 0.0, GRID, cfg)
    assert occ[1, 67, 37] == 1.0 and occ[4, 67, 37] == 1.0 and occ.sum() == 2
    # The same point seen from a moved, rotated ego: compensation uses the CURRENT pose.
    # Ego at (10, 4) facing +y: the point is 1.1 m ahead and 20.1 m to the right (-y), so
    # row floor((64 - 1.1) / 0.5) = 125, col floor((24 + 20.1) / 0.5) = 88.
    occ = bev_occupancy([p], np.array([10.0, 4.0]), math.pi / 2, GRID, cfg)
    assert occ[1, 125, 88] == 1.0 and occ.sum() == 1


def test_bev_height_bins_range_and_sweep_count():
    cfg = LidarConfig()
    pts = np.array([
        [10.1, 0.1, -0.01],  # below the lowest edge: dropped
        [10.1, 0.1, 0.0],  # bin 0
        [10.1, 0.1, 0.6],  # bin 1 (half-open bins)
        [10.1, 0.1, 2.0],  # top edge belongs to the last bin
        [10.1, 0.1, 2.01],  # above: dropped
        [70.0, 0.1, 1.0],  # beyond the grid's front edge: dropped
        [np.nan, 0.0, 1.0],  # non-finite: dropped
    ])
    occ = bev_occupancy([pts], np.zeros(2), 0.0, GRID, cfg)
    assert occ.sum() == 3 and occ[0, 107, 47] == occ[1, 107, 47] == occ[2, 107, 47] == 1.0
    assert bev_occupancy([], np.zeros(2), 0.0, GRID, cfg).sum() == 0
    with pytest.raises(ValueError, match="sweeps"):
        bev_occupancy([pts] * (LIDAR_SWEEPS + 1), np.zeros(2), 0.0, GRID, cfg)
    with pytest.raises(ValueError, match=r"\(P, 3\)"):
        bev_occupancy([pts[:, :2]], np.zeros(2), 0.0, GRID, cfg)


def test_returns_per_box_counts_each_box_its_own_hits():
    from pad_sim.lidar import returns_per_box

    cfg = LidarConfig(azimuth_beams=1024)
    truck = car(12.0, 0.0, length=8.0, width=2.5, height=3.2)
    hidden, side = car(25.0, 0.0), car(10.0, 9.0, heading=0.7)
    pts = sweep(scene([truck, hidden, side]), cfg)
    boxes = np.array([[b[0], b[1], b[2], b[4], b[5]] for b in (truck, hidden, side)])
    counts = returns_per_box(pts, boxes)
    assert counts[1] == 0  # in the truck's shadow
    assert counts[0] == near_box(pts, truck).sum() > 0
    assert counts[2] == near_box(pts, side).sum() > 0
    assert counts.sum() == len(pts)  # every hit is on exactly one box
    nan_box = np.vstack([boxes, [np.nan, 0.0, 0.0, 4.0, 2.0]])
    assert returns_per_box(pts, nan_box).tolist() == [*counts.tolist(), 0]
    assert returns_per_box(np.zeros((0, 3)), boxes).tolist() == [0, 0, 0]
    # Tolerance: a point 4 cm outside the footprint counts, one 6 cm outside does not.
    edge = np.array([[2.0 + 0.04, 0.0], [0.0, 1.0 + 0.06]])
    assert returns_per_box(edge, np.array([[0.0, 0.0, 0.0, 4.0, 2.0]])).tolist() == [1]
    with pytest.raises(ValueError, match="returns_per_box"):
        returns_per_box(pts, boxes[:, :4])
