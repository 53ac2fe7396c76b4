"""Known-answer and round-trip tests of frames and oriented boxes; box overlap vs shapely."""

import numpy as np
import pytest
from shapely import Polygon

from pad_sim.conventions import from_highway, to_highway, wrap_angle
from pad_sim.geometry import (
    box_corners,
    boxes_overlap,
    ego_to_world,
    poses_to_ego,
    poses_to_world,
    world_to_ego,
)


def test_world_to_ego_known_answer():
    # Ego at (10, 5) facing +y (left turn of 90 deg): a point 3 m further along +y is 3 m ahead.
    p = world_to_ego(np.array([10.0, 8.0]), np.array([10.0, 5.0]), np.pi / 2)
    np.testing.assert_allclose(p, [3.0, 0.0], atol=1e-12)
    # A point at +x in the world is to the ego's right (negative y).
    p = world_to_ego(np.array([12.0, 5.0]), np.array([10.0, 5.0]), np.pi / 2)
    np.testing.assert_allclose(p, [0.0, -2.0], atol=1e-12)


def test_ego_frame_round_trip():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(100, 7, 2)) * 50
    ego, yaw = rng.normal(size=2) * 100, 2.3
    np.testing.assert_allclose(ego_to_world(world_to_ego(pts, ego, yaw), ego, yaw), pts, atol=1e-9)
    poses = np.concatenate([pts, rng.uniform(-np.pi, np.pi, size=(100, 7, 1))], -1)
    back = poses_to_world(poses_to_ego(poses, ego, yaw), ego, yaw)
    np.testing.assert_allclose(back[..., :2], poses[..., :2], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(back[..., 2] - poses[..., 2]), 0, atol=1e-9)


def test_highway_conversion_is_an_involution_and_copies():
    xy = np.array([3.0, 4.0])
    pad_xy, pad_h = from_highway(xy, 0.5)
    np.testing.assert_allclose(pad_xy, [3.0, -4.0])
    assert pad_h == -0.5
    back, h = to_highway(pad_xy, pad_h)
    np.testing.assert_allclose(back, xy)
    assert h == 0.5
    pad_xy[0] = 99  # the input array is never aliased
    assert xy[0] == 3.0


def test_box_corners_known_answer():
    c = box_corners(0.0, 0.0, np.pi / 2, 4.0, 2.0)
    # Facing +y: front-left corner is at (-1, 2).
    np.testing.assert_allclose(c[0], [-1.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(c.mean(0), [0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_boxes_overlap_agrees_with_shapely(seed):
    rng = np.random.default_rng(seed)
    n = 500
    a = box_corners(*rng.uniform(-5, 5, (2, n)), rng.uniform(-np.pi, np.pi, n),
                    rng.uniform(1, 6, n), rng.uniform(0.5, 3, n))
    b = box_corners(*rng.uniform(-5, 5, (2, n)), rng.uniform(-np.pi, np.pi, n),
                    rng.uniform(1, 6, n), rng.uniform(0.5, 3, n))
    ours = boxes_overlap(a, b)
    ref = np.array([Polygon(p).intersects(Polygon(q)) for p, q in zip(a, b, strict=True)])
    assert 0.1 < ours.mean() < 0.9  # both outcomes are exercised
    np.testing.assert_array_equal(ours, ref)
