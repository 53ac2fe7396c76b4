"""Frame labels from an EpisodeLog: the single pure definition of what a planner is scored on.

``frame_labels(log, step)`` gives, in the EGO frame at ``step``:

- ``actor_ids (N,)`` the other vehicles present at ``step``;
- ``actor_boxes (N, 5)`` ``[x, y, heading, length, width]`` now;
- ``actor_future_boxes (N, T, 5)`` at ``step + k * PLAN_DT_S`` (k = 1..T), NaN where unknown;
- ``actor_future_valid (N, T)`` bool: the log holds the actor at that future step;
- ``expert_future (T, 3)`` the logged ego's future poses, NaN where unknown;
- ``solid_lines``, ``lane_polygons``: tuples of ``(K, 2)`` polylines near the grid.

:func:`pad_sim.envs.frames.observe`, which has the sensor, adds ``actor_lidar_points (N,)``
int64: the LiDAR returns on each actor's box over the observation's sweeps (each sweep against
the actor's box at that sweep's step, :func:`pad_sim.lidar.returns_per_box`). 0 means the input
holds no trace of the actor (hidden behind other cars, out of range, or off the raster until
now): detection benchmarks leave such actors out of their scores (nuScenes keeps boxes with at
least one LiDAR or radar point), and :mod:`pad_sim.cost_diagnostics` reports them apart.

Futures are known wherever the log has them: for a recorded log (dataset, open-loop frames,
replayed traffic) every step up to the log's end; during a live reactive run the log ends at
the current step, so every future is unknown (NaN, ``actor_future_valid`` all False).

The returned :class:`Labels` is a read-only mapping whose equality compares arrays exactly with
NaN equal to NaN (unknown equals unknown), so two identical frames compare equal.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from pad_sim.conventions import PLAN_DT_S, PLAN_STEPS, State
from pad_sim.episode_log import EpisodeLog
from pad_sim.geometry import poses_to_ego, world_to_ego
from pad_sim.scene import MapGeometry

CROP_RADIUS_M = 90.0
"""Polylines with a bounding box within this distance of the ego are included."""

_BBOX_CACHE: dict[int, tuple[MapGeometry, dict[str, np.ndarray]]] = {}


class Labels(Mapping):
    """Read-only mapping of a frame's labels (keys in the module docstring)."""

    def __init__(self, data: Mapping[str, Any]) -> None:
        self._data = dict(data)

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f"Labels({sorted(self._data)})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Labels) or self._data.keys() != other._data.keys():
            return False
        return all(_equal(self._data[k], other._data[k]) for k in self._data)

    __hash__ = None  # type: ignore[assignment]


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(
            _equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.shape == b.shape and a.dtype == b.dtype
                and bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f")))
    return bool(a == b)


def _bboxes(map: MapGeometry) -> dict[str, np.ndarray]:
    hit = _BBOX_CACHE.get(id(map))
    if hit is not None and hit[0] is map:
        return hit[1]
    out = {}
    for kind in ("solid_lines", "lane_polygons"):
        lines = getattr(map, kind)
        out[kind] = (np.array([[*line.min(0), *line.max(0)] for line in lines])
                     if lines else np.zeros((0, 4)))
        out[kind + "_sizes"] = np.array([len(line) for line in lines], dtype=np.intp)
        out[kind + "_points"] = np.concatenate(lines) if lines else np.zeros((0, 2))
        out[kind + "_starts"] = np.concatenate([[0], np.cumsum(out[kind + "_sizes"])[:-1]]
                                               ).astype(np.intp) if lines else np.zeros(0, np.intp)
    if len(_BBOX_CACHE) > 32:
        _BBOX_CACHE.clear()
    _BBOX_CACHE[id(map)] = (map, out)
    return out


def crop_polylines(map: MapGeometry, kind: str, ego_xy: np.ndarray, ego_heading: float,
                   radius_m: float = CROP_RADIUS_M) -> tuple[np.ndarray, ...]:
    """``map.<kind>`` polylines whose bounding box is within ``radius_m`` of the ego, ego frame."""
    boxes = _bboxes(map)[kind]
    if len(boxes) == 0:
        return ()
    x, y = float(ego_xy[0]), float(ego_xy[1])
    near = np.flatnonzero((boxes[:, 0] <= x + radius_m) & (boxes[:, 2] >= x - radius_m)
                          & (boxes[:, 1] <= y + radius_m) & (boxes[:, 3] >= y - radius_m))
    if near.size == 0:
        return ()
    cache = _bboxes(map)
    sizes, starts = cache[kind + "_sizes"][near], cache[kind + "_starts"][near]
    idx = np.repeat(starts - np.concatenate([[0], np.cumsum(sizes)[:-1]]), sizes) + np.arange(
        sizes.sum())
    pts = world_to_ego(cache[kind + "_points"][idx], ego_xy, ego_heading)
    return tuple(np.split(pts, np.cumsum(sizes)[:-1]))


def future_steps(log: EpisodeLog, step: int) -> np.ndarray:
    """Simulation steps of the T future waypoints after ``step``, ``(T,)``."""
    stride = int(round(PLAN_DT_S / log.sim_dt_s))
    return step + stride * np.arange(1, PLAN_STEPS + 1)


def frame_labels(log: EpisodeLog, step: int) -> Labels:
    """Labels of frame ``step`` of ``log`` (see the module docstring)."""
    if not 0 <= step < log.num_steps or not log.valid[step, 0]:
        raise ValueError(
            f"frame_labels: step {step} has no ego state in a {log.num_steps}-step log")
    ego = log.states[step, 0]
    ego_xy, ego_h = ego[[State.X, State.Y]], float(ego[State.HEADING])
    ids = np.flatnonzero(log.valid[step])
    ids = ids[ids != 0].astype(np.int64)
    cols = [State.X, State.Y, State.HEADING]
    now = log.states[step, ids]
    boxes = np.concatenate([poses_to_ego(now[:, cols], ego_xy, ego_h),
                            now[:, [State.LENGTH, State.WIDTH]]], -1)
    fs = future_steps(log, step)
    in_log = fs < log.num_steps
    fut = np.full((len(ids), PLAN_STEPS, 5), np.nan)
    valid = np.zeros((len(ids), PLAN_STEPS), dtype=bool)
    expert = np.full((PLAN_STEPS, 3), np.nan)
    if in_log.any():
        k = fs[in_log]
        st = log.states[k][:, ids]  # (T', N, 7)
        v = log.valid[k][:, ids].T  # (N, T')
        fb = np.concatenate([poses_to_ego(st[..., cols], ego_xy, ego_h),
                             st[..., [State.LENGTH, State.WIDTH]]], -1).transpose(1, 0, 2)
        fb[~v] = np.nan
        fut[:, in_log] = fb
        valid[:, in_log] = v
        ego_ok = log.valid[k, 0]
        e = poses_to_ego(log.states[k, 0][:, cols], ego_xy, ego_h)
        e[~ego_ok] = np.nan
        expert[in_log] = e
    return Labels({
        "actor_ids": ids,
        "actor_boxes": boxes,
        "actor_future_boxes": fut,
        "actor_future_valid": valid,
        "expert_future": expert,
        "solid_lines": crop_polylines(log.map, "solid_lines", ego_xy, ego_h),
        "lane_polygons": crop_polylines(log.map, "lane_polygons", ego_xy, ego_h),
    })
