"""What the board's episode viewer draws: one closed-loop episode, extracted from its log.

:func:`episode_data` turns an :class:`~pad_sim.episode_log.EpisodeLog` (and, when the run wrote
one, its plans file) into a JSON-ready dict that the viewer script (``static/viewer.js``) draws
on a canvas, one simulation step (10 Hz) at a time:

- ``dt_s``, ``steps`` (S), ``plan_every``;
- ``vehicles``: one entry per vehicle of the log (index 0 is the ego) with ``id``, ``length``,
  ``width`` and per-step ``x``, ``y``, ``h`` (world frame, m / rad; ``null`` where the vehicle
  is absent), and for the ego ``v`` (speed, m/s);
- ``plans``: ``steps`` (the simulation step each plan was made at) and ``world``: each plan's
  waypoints ``[x, y, heading]`` in the world frame (the log stores them in the ego frame at
  planning time); the plan in force at step s is the last one made at or before s;
- ``events``: per event name (:data:`EVENTS`) the inclusive step intervals ``[first, last]``
  during which its flag was set; ``hit``: ``{step: vehicle index}`` where the ego overlapped
  another vehicle;
- ``map``: the map around the ego's path (lane polygons, solid and dashed lines whose bounding
  box comes within :data:`MAP_MARGIN_M` of the path's, and the route's points there);
- ``layers`` (only with a plans file): the raster ``grid`` (a
  :class:`~pad_sim.grid.GridSpec`: ego frame at planning time), the plans file's ``steps``,
  and ``attention`` / ``cost`` as one PNG data URL per plan (attention in orange with the mask as
  alpha; the cost slice on a blue-to-yellow ramp over ``cost_range``, non-finite cells clear).

Coordinates are rounded to 1 cm, headings to 1 mrad, so the page stays small.

The plans file, ``RUN/episodes/<stem>.plans.npz``, holds ``steps`` (P,), ``trajectory``
(P, 6, 3) and optionally ``attention`` (P, h, w) uint8 (0/1 or 0-255) and ``cost_slice``
(P, H, W) in the grid; :func:`read_plans` checks it and says what is wrong with a bad one.
"""

from __future__ import annotations

import base64
import io
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from pad_sim.conventions import State
from pad_sim.episode_log import EVENT_NAMES, EpisodeLog, read_npz
from pad_sim.geometry import ego_to_world
from pad_sim.grid import GridSpec

EVENTS = ("collision", "collision_at_fault", "off_road", "lane_violation", "wrong_way")
"""Event flags the viewer marks on its timeline (columns of the log's ``events``)."""
MAP_MARGIN_M = 90.0
"""The map is kept within this distance [m] of the bounding box of the ego's path."""
ATTENTION_RGB = (255, 120, 0)
COST_RAMP = np.array([[13, 8, 135], [84, 2, 163], [185, 50, 137], [248, 149, 64],
                      [240, 249, 33]], dtype=np.float64)
"""The cost slice's colour ramp, low to high (plasma-like)."""


class PlansFileError(ValueError):
    """A plans file that cannot be read or whose arrays do not fit together."""


def read_plans(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a plans file (``steps``, ``trajectory``, optional ``attention``,
    ``cost_slice``), checked: ``steps`` (P,) and every other array with P rows; raises
    :class:`PlansFileError` naming the problem."""
    path = Path(path)
    try:
        arrays = read_npz(path.read_bytes())
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise PlansFileError(f"{path.name}: unreadable ({e})") from None
    if "steps" not in arrays:
        raise PlansFileError(f"{path.name}: no 'steps' array")
    n = arrays["steps"].shape[0] if arrays["steps"].ndim == 1 else -1
    if n < 0:
        raise PlansFileError(f"{path.name}: 'steps' has shape {arrays['steps'].shape}, not (P,)")
    for name, ndim in (("trajectory", 3), ("attention", 3), ("cost_slice", 3)):
        a = arrays.get(name)
        if a is not None and (a.ndim != ndim or a.shape[0] != n):
            raise PlansFileError(f"{path.name}: '{name}' has shape {a.shape}, expected {n} rows "
                                 f"of {ndim - 1}-d arrays")
    return arrays


def grid_of(log: EpisodeLog) -> GridSpec:
    """The raster grid of the episode: the log's resolved config's, else the default grid
    (:class:`pad_sim.grid.GridSpec`, the environment's default)."""
    grid = (log.meta.get("config") or {}).get("grid")
    if isinstance(grid, dict):
        try:
            return GridSpec(**grid)
        except (TypeError, ValueError):
            pass
    return GridSpec()


def _r(a: np.ndarray, digits: int) -> list:
    """Rounded list with None where not finite."""
    a = np.round(np.asarray(a, dtype=np.float64), digits)
    return [None if not np.isfinite(v) else float(v) for v in a]


def intervals(flag: np.ndarray) -> list[list[int]]:
    """Inclusive ``[first, last]`` step intervals where ``flag`` is set (> 0, NaN = unset)."""
    on = np.nan_to_num(np.asarray(flag, dtype=np.float64)) > 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(np.int8), [0]])))
    return [[int(a), int(b) - 1] for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _crop_map(log: EpisodeLog) -> dict[str, list]:
    ego = log.states[:, 0, :2]
    ego = ego[np.isfinite(ego).all(1)]
    lo, hi = ego.min(0) - MAP_MARGIN_M, ego.max(0) + MAP_MARGIN_M

    def near(line: np.ndarray) -> bool:  # its bounding box overlaps the kept area
        return bool((line[:, :2].min(0) <= hi).all() and (line[:, :2].max(0) >= lo).all())

    def pts(line: np.ndarray) -> list:
        return np.round(line[:, :2], 2).tolist()

    out: dict[str, list] = {}
    for key, kind in (("lanes", "lane_polygons"), ("solid", "solid_lines"),
                      ("dashed", "dashed_lines")):
        out[key] = [pts(line) for line in getattr(log.map, kind) if len(line) and near(line)]
    route = np.asarray(log.map.route)
    if len(route):
        inside = ((route >= lo) & (route <= hi)).all(1)
        keep = inside | np.roll(inside, 1) | np.roll(inside, -1)
        out["route"] = pts(route[keep])
    else:
        out["route"] = []
    return out


def _png(rgba: np.ndarray) -> str:
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgba, dtype=np.uint8)).save(buf, "PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def attention_png(mask: np.ndarray) -> str:
    """One attention mask ``(h, w)`` as an RGBA PNG data URL: orange, alpha 0.6 x the mask
    (a 0/1 mask, or 0-255 scaled to 0-1)."""
    m = np.nan_to_num(np.asarray(mask, dtype=np.float64))
    scale = 1.0 if m.max(initial=0) <= 1 else 255.0
    rgba = np.zeros((*m.shape, 4))
    rgba[..., :3] = ATTENTION_RGB
    rgba[..., 3] = np.clip(m / scale, 0, 1) * 0.6 * 255
    return _png(np.round(rgba))


def cost_range(costs: np.ndarray) -> tuple[float, float]:
    """The colour range of an episode's cost slices: their 2nd and 98th percentiles over the
    finite cells ((0, 1) when none is finite; hi > lo always)."""
    c = np.asarray(costs, dtype=np.float64)
    c = c[np.isfinite(c)]
    if not c.size:
        return 0.0, 1.0
    lo, hi = (float(v) for v in np.percentile(c, [2, 98]))
    return lo, hi if hi > lo else lo + 1.0


def cost_png(cost: np.ndarray, lo: float, hi: float) -> str:
    """One cost slice ``(H, W)`` as an RGBA PNG data URL on :data:`COST_RAMP` over [lo, hi],
    alpha 0.55; non-finite cells transparent."""
    c = np.asarray(cost, dtype=np.float64)
    ok = np.isfinite(c)
    t = np.clip((np.where(ok, c, lo) - lo) / (hi - lo), 0, 1) * (len(COST_RAMP) - 1)
    i = np.minimum(np.floor(t).astype(int), len(COST_RAMP) - 2)
    f = (t - i)[..., None]
    rgba = np.zeros((*c.shape, 4))
    rgba[..., :3] = COST_RAMP[i] * (1 - f) + COST_RAMP[i + 1] * f
    rgba[..., 3] = np.where(ok, 0.55 * 255, 0)
    return _png(np.round(rgba))


def episode_data(log: EpisodeLog, plans: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
    """The viewer's data of one episode (schema in the module docstring); ``plans`` is
    :func:`read_plans` of the episode's plans file, or None."""
    s = log.states
    vehicles = []
    for v in range(s.shape[1]):
        valid = log.valid[:, v] & np.isfinite(s[:, v, State.X])
        if not valid.any():
            continue
        first = int(np.argmax(valid))

        def col(c: int, digits: int, v: int = v, valid: np.ndarray = valid) -> list:
            return _r(np.where(valid, s[:, v, c], np.nan), digits)

        entry = {"id": v, "length": round(float(s[first, v, State.LENGTH]), 2),
                 "width": round(float(s[first, v, State.WIDTH]), 2),
                 "x": col(State.X, 2), "y": col(State.Y, 2), "h": col(State.HEADING, 3)}
        if v == 0:
            entry["v"] = col(State.SPEED, 2)
        vehicles.append(entry)
    world = []
    for p, step in enumerate(log.plan_steps):
        ego = s[int(step), 0]
        xy = ego_to_world(log.plans[p, :, :2], ego[:2], float(ego[State.HEADING]))
        h = log.plans[p, :, 2] + ego[State.HEADING]
        world.append(np.round(np.concatenate([xy, h[:, None]], 1), 3).tolist())
    events = {name: intervals(log.event(name)) for name in EVENTS if name in EVENT_NAMES}
    hit = {str(int(i)): int(log.collided_with[i]) for i in np.flatnonzero(log.collided_with >= 0)}
    data: dict[str, Any] = {
        "dt_s": log.sim_dt_s, "steps": int(log.num_steps),
        "plan_every": int(log.meta.get("plan_every", 1)),
        "vehicles": vehicles,
        "plans": {"steps": [int(x) for x in log.plan_steps], "world": world},
        "events": events, "hit": hit, "map": _crop_map(log), "layers": None,
    }
    if plans is not None and ("attention" in plans or "cost_slice" in plans):
        grid = grid_of(log)
        layers: dict[str, Any] = {
            "grid": {"x_min_m": grid.x_min_m, "x_max_m": grid.x_max_m,
                     "y_half_m": grid.y_half_m, "resolution_m": grid.resolution_m},
            "steps": [int(x) for x in plans["steps"]],
            "poses": [_r(s[min(int(x), log.num_steps - 1), 0, :3], 3) for x in plans["steps"]],
        }
        if "attention" in plans:
            layers["attention"] = [attention_png(m) for m in plans["attention"]]
        if "cost_slice" in plans:
            lo, hi = cost_range(plans["cost_slice"])
            layers["cost"] = [cost_png(c, lo, hi) for c in plans["cost_slice"]]
            layers["cost_range"] = [round(lo, 4), round(hi, 4)]
        data["layers"] = layers
    return data


__all__ = ["EVENTS", "PlansFileError", "attention_png", "cost_png", "cost_range",
           "episode_data", "grid_of", "intervals", "read_plans"]
