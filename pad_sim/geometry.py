"""Rigid transforms and oriented boxes over arrays (pure numpy); frames: pad_sim.conventions."""

from __future__ import annotations

import numpy as np

from pad_sim.conventions import wrap_angle


def rotation(theta: np.ndarray | float) -> np.ndarray:
    """Rotation matrices for angles ``theta`` [rad]: shape ``(*theta.shape, 2, 2)``."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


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

    Order: front-left, rear-left, rear-right, front-right.
    """
    x, y, heading, length, width = np.broadcast_arrays(
        *(np.asarray(v, dtype=np.float64) for v in (x, y, heading, length, width))
    )
    hl, hw = length / 2, width / 2
    local = np.stack(
        [np.stack([hl, hw], -1), np.stack([-hl, hw], -1), np.stack([-hl, -hw], -1),
         np.stack([hl, -hw], -1)], -2
    )  # (..., 4, 2)
    rot = rotation(heading)  # (..., 2, 2)
    return np.einsum("...ij,...kj->...ki", rot, local) + np.stack([x, y], -1)[..., None, :]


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
