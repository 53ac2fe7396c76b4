"""Rigid transforms and oriented boxes over arrays (pure numpy); frames: pad_sim.conventions."""

from __future__ import annotations

import numpy as np

from pad_sim.conventions import wrap_angle


def world_to_ego(xy: np.ndarray, ego_xy: np.ndarray, ego_heading: float) -> np.ndarray:
    """Points ``(..., 2)`` in the world frame -> the frame of a pose (x forward, y left)."""
    d = np.asarray(xy, dtype=np.float64) - np.asarray(ego_xy, dtype=np.float64)
    c, s = np.cos(ego_heading), np.sin(ego_heading)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def ego_to_world(xy: np.ndarray, ego_xy: np.ndarray, ego_heading: float) -> np.ndarray:
    """Inverse of :func:`world_to_ego`."""
    p = np.asarray(xy, dtype=np.float64)
    c, s = np.cos(ego_heading), np.sin(ego_heading)
    out = np.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]], -1)
    return out + np.asarray(ego_xy, dtype=np.float64)


def poses_to_ego(poses: np.ndarray, ego_xy: np.ndarray, ego_heading: float) -> np.ndarray:
    """Poses ``(..., 3)`` = (x, y, heading) in the world -> in the ego frame."""
    poses = np.asarray(poses, dtype=np.float64)
    xy = world_to_ego(poses[..., :2], ego_xy, ego_heading)
    return np.concatenate([xy, wrap_angle(poses[..., 2:3] - ego_heading)], -1)


def poses_to_world(poses: np.ndarray, ego_xy: np.ndarray, ego_heading: float) -> np.ndarray:
    """Inverse of :func:`poses_to_ego`."""
    poses = np.asarray(poses, dtype=np.float64)
    xy = ego_to_world(poses[..., :2], ego_xy, ego_heading)
    return np.concatenate([xy, wrap_angle(poses[..., 2:3] + ego_heading)], -1)


def box_corners(
    x: np.ndarray, y: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray
) -> np.ndarray:
    """Corners of oriented boxes, shape ``(..., 4, 2)``, counter-clockwise from front-left.

    Order: front-left, rear-left, rear-right, front-right. By broadcasting (no per-box matrix
    product): cheap for the oracle's 2,000 candidates x 30 steps.
    """
    x, y, heading, length, width = np.broadcast_arrays(
        *(np.asarray(v, dtype=np.float64) for v in (x, y, heading, length, width))
    )
    lx = (length / 2)[..., None] * np.array([1.0, -1.0, -1.0, 1.0])  # (..., 4)
    ly = (width / 2)[..., None] * np.array([1.0, 1.0, -1.0, -1.0])
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    return np.stack([(c * lx + (-s) * ly) + x[..., None], (s * lx + c * ly) + y[..., None]], -1)


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Separating-axis test for convex quadrilaterals ``a, b`` of shape ``(..., 4, 2)``.

    Broadcasts over leading axes; returns a bool array. Touching edges count as overlap.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = np.broadcast_arrays(a, b)
    edges = np.concatenate([np.roll(a, -1, -2) - a, np.roll(b, -1, -2) - b], -2)  # (..., 8, 2)
    axes = np.stack([-edges[..., 1], edges[..., 0]], -1)  # normals (..., 8, 2)
    pa = np.einsum("...kd,...pd->...kp", axes, a)  # (..., 8, 4)
    pb = np.einsum("...kd,...pd->...kp", axes, b)
    separated = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
    return ~separated.any(-1)
