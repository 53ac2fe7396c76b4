"""Synthetic roof LiDAR: ray casting against the other vehicles' 3-D boxes, and its BEV raster.

Pure numpy over a :class:`~pad_sim.scene.Scene`; frames per :mod:`pad_sim.conventions`.

The sensor sits on the ego's roof at ``(ego x, ego y, sensor_height_m)``. It fires one ray per
(azimuth, elevation) pair; azimuths are uniform over the full circle starting at the ego
heading, elevations are the configured vertical beam angles. Every other vehicle is a box: its
footprint from the state columns ``X, Y, HEADING, LENGTH, WIDTH`` and ``z`` in
``[0, HEIGHT]``. A ray returns the NEAREST box surface it meets within ``max_range_m``
(occlusion is real: a car hidden behind another returns nothing; a ray that passes over a
low box carries on to the boxes behind it; top faces count). The ground returns nothing, nor
does the ego's own body.

The BEV raster (:func:`bev_occupancy`) bins the last ``cfg.sweeps`` sweeps, each
motion-compensated into the CURRENT ego frame, into the grid's pixels and ``Z`` height bins:
channel ``k * Z + z`` (``k = 0`` the current sweep, ``k = sweeps - 1`` the oldest), value 1.0
where a pixel holds at least one return (binary occupancy), else 0.0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pad_sim.conventions import LIDAR_SWEEPS, State
from pad_sim.geometry import box_corners
from pad_sim.grid import GridSpec
from pad_sim.scene import Scene

DEFAULT_ELEVATION_DEG = (-12.0, -7.7, -4.9, -3.1, -2.0, -1.25, -0.8, -0.5)
"""Default vertical beam angles [deg] (negative = downwards).

Spaced geometrically in ``tan(elevation)`` (ratio ~1.58) so that, from a 1.7 m roof, several
beams hit a 1.5 m tall car at every range from ~1 m to ~70 m: a downward beam of slope ``k``
hits such a car's side for horizontal ranges ``[0.2 / k, 1.7 / k]``. Beams at or above the
horizon would only ever hit vehicles taller than the sensor, so none are spent there.
"""


@dataclass(frozen=True)
class LidarConfig:
    """Beam pattern and binning of the synthetic LiDAR."""

    azimuth_beams: int = 512
    """Rays per revolution, uniform over [0, 2 pi) from the ego heading (CCW)."""
    elevation_deg: tuple[float, ...] = DEFAULT_ELEVATION_DEG
    """Vertical beam angles [deg], each in (-90, 90); negative points down."""
    max_range_m: float = 70.0
    """Largest 3-D range [m] that returns a point."""
    sensor_height_m: float = 1.7
    """Height of the sensor above the ground [m] (the ego's roof)."""
    z_bin_edges_m: tuple[float, ...] = (0.0, 0.6, 1.2, 2.0)
    """Increasing edges [m] of the ``Z = len - 1`` height bins of the BEV raster. Bins are
    half-open ``[e_i, e_{i+1})`` except the last, which includes its top edge; returns outside
    ``[e_0, e_Z]`` are dropped from the raster."""
    sweeps: int = LIDAR_SWEEPS
    """Sweeps stacked in the BEV raster (T')."""

    def __post_init__(self) -> None:
        if not (isinstance(self.azimuth_beams, int | np.integer) and self.azimuth_beams >= 1):
            raise ValueError(
                f"LidarConfig.azimuth_beams must be a positive int, got {self.azimuth_beams!r}"
            )
        elev = np.asarray(self.elevation_deg, dtype=np.float64)
        if elev.ndim != 1 or elev.size == 0:
            raise ValueError("LidarConfig.elevation_deg must be a non-empty tuple of angles")
        if not (np.all(np.isfinite(elev)) and np.all(np.abs(elev) < 90.0)):
            raise ValueError(
                f"LidarConfig.elevation_deg must lie in (-90, 90), got {self.elevation_deg}"
            )
        if not (np.isfinite(self.max_range_m) and self.max_range_m > 0):
            raise ValueError(f"LidarConfig.max_range_m must be > 0, got {self.max_range_m}")
        if not (np.isfinite(self.sensor_height_m) and self.sensor_height_m > 0):
            raise ValueError(
                f"LidarConfig.sensor_height_m must be > 0, got {self.sensor_height_m}"
            )
        edges = np.asarray(self.z_bin_edges_m, dtype=np.float64)
        if edges.ndim != 1 or edges.size < 2:
            raise ValueError("LidarConfig.z_bin_edges_m needs at least two edges")
        if not (np.all(np.isfinite(edges)) and np.all(np.diff(edges) > 0)):
            raise ValueError(
                f"LidarConfig.z_bin_edges_m must be finite and increasing, got {self.z_bin_edges_m}"
            )
        if not (isinstance(self.sweeps, int | np.integer) and self.sweeps >= 1):
            raise ValueError(f"LidarConfig.sweeps must be a positive int, got {self.sweeps!r}")
        # Normalise sequences (e.g. lists from TOML) to tuples so the config stays hashable.
        object.__setattr__(self, "elevation_deg", tuple(float(v) for v in elev))
        object.__setattr__(self, "z_bin_edges_m", tuple(float(v) for v in edges))

    @property
    def z_bins(self) -> int:
        """Z: height bins per sweep."""
        return len(self.z_bin_edges_m) - 1

    @property
    def channels(self) -> int:
        """Channels of :func:`bev_occupancy`: ``sweeps * Z``."""
        return self.sweeps * self.z_bins

    @property
    def rays(self) -> int:
        """Rays per sweep: ``azimuth_beams * len(elevation_deg)``."""
        return self.azimuth_beams * len(self.elevation_deg)


def channel_names(cfg: LidarConfig) -> tuple[str, ...]:
    """Names of the BEV LiDAR channels in order: ``lidar_t{k}_z{z}``, index ``k * Z + z``."""
    return tuple(f"lidar_t{k}_z{z}" for k in range(cfg.sweeps) for z in range(cfg.z_bins))


_EPS = 1e-12


def _slab(origin: np.ndarray, direction: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, ...]:
    """Ray parameter interval inside ``[-half, half]`` along one axis (arrays broadcast)."""
    d = np.where(np.abs(direction) < _EPS, _EPS, direction)
    t1 = (-half - origin) / d
    t2 = (half - origin) / d
    return np.minimum(t1, t2), np.maximum(t1, t2)


def sweep(scene: Scene, cfg: LidarConfig) -> np.ndarray:
    """One LiDAR sweep of ``scene``: hit points ``(P, 3)`` float64 [m] in the WORLD frame.

    Rays start at ``(ego x, ego y, cfg.sensor_height_m)``; ray ``(e, a)`` has azimuth
    ``ego heading + 2 pi a / azimuth_beams`` and elevation ``elevation_deg[e]``. Each ray
    returns its nearest box hit with 3-D range ``<= max_range_m`` (none if it hits nothing).
    Points are ordered by ray index ``e * azimuth_beams + a``. Actors with non-finite states
    or non-positive size are ignored; a box that contains the sensor returns nothing.

    Vectorised in two stages: a 2-D slab test of every (azimuth, box) pair gives the
    horizontal-distance interval ``[s0, s1]`` in which the ray is over the footprint; then, only
    for the pairs that pass, each elevation's slope ``k`` intersects it with the interval in
    which ``0 <= h + k s <= HEIGHT``.
    """
    actors = np.asarray(scene.actors, dtype=np.float64)
    ego = np.asarray(scene.ego, dtype=np.float64)
    ok = (
        np.all(np.isfinite(actors), axis=1)
        & (actors[:, State.LENGTH] > 0)
        & (actors[:, State.WIDTH] > 0)
        & (actors[:, State.HEIGHT] > 0)
    )
    boxes = actors[ok]
    ex, ey, eh = ego[State.X], ego[State.Y], ego[State.HEADING]
    # Cull boxes that cannot be reached within max range.
    dx, dy = boxes[:, State.X] - ex, boxes[:, State.Y] - ey
    reach = 0.5 * np.hypot(boxes[:, State.LENGTH], boxes[:, State.WIDTH])
    boxes = boxes[np.hypot(dx, dy) - reach <= cfg.max_range_m]
    if boxes.shape[0] == 0:
        return np.zeros((0, 3))

    n_az = cfg.azimuth_beams
    d_az = 2.0 * np.pi / n_az
    bx, by, bh = boxes[:, State.X], boxes[:, State.Y], boxes[:, State.HEADING]
    hl, hw = 0.5 * boxes[:, State.LENGTH], 0.5 * boxes[:, State.WIDTH]
    c, s = np.cos(bh), np.sin(bh)
    px = c * (ex - bx) + s * (ey - by)  # (N,) sensor position in each box's frame
    py = -s * (ex - bx) + c * (ey - by)
    # Azimuth culling: each box only meets the beams inside the angular span of its corners.
    phi = np.arctan2(by - ey, bx - ex)  # (N,) bearing of the box centre
    corners = box_corners(bx, by, bh, 2 * hl, 2 * hw) - np.array([ex, ey])  # (N, 4, 2)
    cp, sp = np.cos(phi)[:, None], np.sin(phi)[:, None]
    alpha = np.arctan2(
        cp * corners[..., 1] - sp * corners[..., 0], cp * corners[..., 0] + sp * corners[..., 1]
    )  # (N, 4) corner bearings relative to the centre's, in (-pi/2, pi/2] outside the box
    a_lo = np.floor((phi + alpha.min(1) - eh) / d_az).astype(np.int64)
    count = np.ceil((phi + alpha.max(1) - eh) / d_az).astype(np.int64) - a_lo + 1
    inside = (np.abs(px) <= hl) & (np.abs(py) <= hw)  # sensor over the footprint: every beam
    a_lo[inside] = 0
    count = np.where(inside, n_az, np.minimum(count, n_az))
    n_idx = np.repeat(np.arange(boxes.shape[0]), count)  # (K,) candidate (beam, box) pairs
    offset = np.arange(n_idx.size) - np.repeat(np.cumsum(count) - count, count)
    a_idx = (a_lo[n_idx] + offset) % n_az
    az = eh + d_az * np.arange(n_az)  # (A,) world-frame beam azimuths
    ca, sa = np.cos(az), np.sin(az)
    cn, sn = c[n_idx], s[n_idx]
    ux = ca[a_idx] * cn + sa[a_idx] * sn  # (K,) horizontal unit ray direction, box frame
    uy = sa[a_idx] * cn - ca[a_idx] * sn
    lo_x, hi_x = _slab(px[n_idx], ux, hl[n_idx])
    lo_y, hi_y = _slab(py[n_idx], uy, hw[n_idx])
    s0 = np.maximum(lo_x, lo_y)  # (K,) horizontal distance [m] where the ray enters the footprint
    s1 = np.minimum(hi_x, hi_y)  # where it leaves
    max_s = cfg.max_range_m  # horizontal distance never exceeds the 3-D range
    keep = (s0 <= s1) & (s1 > 0) & (s0 <= max_s)
    if not keep.any():
        return np.zeros((0, 3))
    a_idx, n_idx, s0, s1 = a_idx[keep], n_idx[keep], s0[keep], s1[keep]
    height = boxes[n_idx, State.HEIGHT]  # (K,)

    elev = np.deg2rad(np.asarray(cfg.elevation_deg))  # (E,)
    k = np.tan(elev)[:, None]  # (E, 1) vertical slope per metre of horizontal distance
    h0 = cfg.sensor_height_m
    lo_z, hi_z = _slab(h0 - 0.5 * height[None, :], k, 0.5 * height[None, :])  # (E, K)
    lo = np.maximum(s0[None, :], lo_z)
    hi = np.minimum(s1[None, :], hi_z)
    rng = lo / np.cos(elev)[:, None]  # (E, K) 3-D range at entry
    hit = (lo <= hi) & (lo > 0) & (rng <= cfg.max_range_m)
    cand = np.flatnonzero(hit.ravel())
    if cand.size == 0:
        return np.zeros((0, 3))
    e_hit, k_hit = np.divmod(cand, hit.shape[1])
    ray = e_hit * n_az + a_idx[k_hit]  # (Q,) ray index of each candidate hit
    dist = lo.ravel()[cand]  # horizontal distance [m] of each candidate, in (0, max_s]
    # Nearest hit per ray: one sort on the key ray + dist / (2 max_s) (ray-major, then
    # distance), keep each ray's first candidate.
    order = np.argsort(ray + dist / (2.0 * max_s), kind="stable")
    ray, dist, e_hit = ray[order], dist[order], e_hit[order]
    first = np.ones(ray.size, dtype=bool)
    first[1:] = ray[1:] != ray[:-1]
    ray, dist, e_hit = ray[first], dist[first], e_hit[first]
    a_world = az[ray % n_az]
    return np.stack(
        [ex + dist * np.cos(a_world), ey + dist * np.sin(a_world), h0 + dist * k[e_hit, 0]], -1
    )


RETURN_TOLERANCE_M = 0.05
"""A return within this of a box's footprint counts as the box's (hits lie on its faces)."""


def returns_per_box(points: np.ndarray, boxes: np.ndarray,
                    tol_m: float = RETURN_TOLERANCE_M) -> np.ndarray:
    """int64 ``(N,)``: how many of the hit ``points`` ``(P, >=2)`` lie in each box's footprint
    grown by ``tol_m`` on every side. ``boxes`` ``(N, >=5)`` are ``[x, y, heading, length,
    width]`` in the points' frame; a box with a non-finite field counts 0. A point on two grown
    footprints counts for both (ray hits are on the nearest face, so this needs boxes closer
    than ``2 tol_m``)."""
    points = np.asarray(points, dtype=np.float64)
    boxes = np.asarray(boxes, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < 2 or boxes.ndim != 2 or boxes.shape[1] < 5:
        raise ValueError(f"returns_per_box: points (P, >=2) and boxes (N, >=5), got "
                         f"{points.shape} and {boxes.shape}")
    out = np.zeros(len(boxes), dtype=np.int64)
    ok = np.isfinite(boxes[:, :5]).all(1)
    if not ok.any() or len(points) == 0:
        return out
    b = boxes[ok]
    dx = points[None, :, 0] - b[:, None, 0]  # (N', P)
    dy = points[None, :, 1] - b[:, None, 1]
    c, s = np.cos(b[:, 2:3]), np.sin(b[:, 2:3])
    inside = ((np.abs(c * dx + s * dy) <= 0.5 * b[:, 3:4] + tol_m)
              & (np.abs(-s * dx + c * dy) <= 0.5 * b[:, 4:5] + tol_m))
    out[ok] = inside.sum(1)
    return out


def bev_occupancy(
    sweeps: Sequence[np.ndarray],
    ego_xy: np.ndarray,
    ego_heading: float,
    grid: GridSpec,
    cfg: LidarConfig,
) -> np.ndarray:
    """Binary BEV occupancy of the last sweeps, float32 ``(cfg.sweeps * Z, H, W)``.

    ``sweeps[k]`` is the world-frame point array ``(P_k, 3)`` of the sweep ``k`` steps ago
    (``k = 0`` current). Fewer than ``cfg.sweeps`` arrays (episode start) leave the missing
    older channels empty; more raise ``ValueError``. Every sweep is motion-compensated into the
    CURRENT ego frame (``ego_xy`` [m], ``ego_heading`` [rad], world frame): a static object
    lands in the same pixels in every sweep. Pixels per :meth:`GridSpec.to_pixel` (floor);
    height bins per ``cfg.z_bin_edges_m``; channel ``k * Z + z``; points outside the grid or
    the height range are dropped.
    """
    if len(sweeps) > cfg.sweeps:
        raise ValueError(f"bev_occupancy: got {len(sweeps)} sweeps, cfg.sweeps is {cfg.sweeps}")
    n_z = cfg.z_bins
    h, w = grid.shape
    size = cfg.sweeps * n_z * h * w
    buf = np.zeros(size + 1, dtype=np.float32)  # the extra last cell collects dropped points
    out = buf[:size].reshape(cfg.sweeps * n_z, h, w)
    pts, ks = [], []
    for k, p in enumerate(sweeps):
        p = np.asarray(p, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"bev_occupancy: sweeps[{k}] must be (P, 3), got {p.shape}")
        if p.shape[0]:
            pts.append(p)
            ks.append(np.full(p.shape[0], k * n_z, dtype=np.float64))
    if not pts:
        return out
    p = np.concatenate(pts)
    channel = np.concatenate(ks)  # (P,) k * Z, then + z bin
    # World -> current ego frame -> continuous (row, col), fused (see world_to_ego, to_pixel).
    c, s = np.cos(ego_heading), np.sin(ego_heading)
    dx = p[:, 0] - float(ego_xy[0])
    dy = p[:, 1] - float(ego_xy[1])
    inv = 1.0 / grid.resolution_m
    row = np.floor((grid.x_max_m - (c * dx + s * dy)) * inv)
    col = np.floor((grid.y_half_m - (c * dy - s * dx)) * inv)
    z = p[:, 2]
    edges = cfg.z_bin_edges_m
    for e in edges[1:-1]:  # z bin = number of inner edges at or below z
        channel += z >= e
    keep = (row >= 0) & (row < h) & (col >= 0) & (col < w) & (z >= edges[0]) & (z <= edges[-1])
    flat = np.where(keep, (channel * h + row) * w + col, size).astype(np.intp)
    buf[flat] = 1.0
    return out
