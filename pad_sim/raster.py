"""Static map raster: rasterise an episode's :class:`MapGeometry` once, crop it per step.

:meth:`MapRaster.build` draws the map's layers into one WORLD-frame, axis-aligned raster (with
Pillow; once per episode). :meth:`MapRaster.crop` then samples that raster at the ego grid's
pixel centres, transformed to the world frame (nearest lookup, zero outside): a few array ops
per step, no re-rasterising.

Channels (:data:`MAP_CHANNELS`, in observation order): ``drivable`` (filled lane polygons; their
union is the drivable area), ``centerline`` (lane centre lines), ``solid`` and ``dashed`` (painted
lane boundaries, drawn as continuous lines: the channel, not a stripe pattern, says which
kind), ``route`` (the ego's route polyline). Lines are ``line_width_px`` world pixels wide and
mark the cells that contain them; polygons mark every cell they touch (Pillow fills inclusively,
so an area's edge lying exactly on a cell boundary also marks the cell beyond it).

World raster convention (internal): cell ``(i, j)`` covers world
``x in [x0 + j res, x0 + (j + 1) res)``, ``y in [y0 + i res, y0 + (i + 1) res)``. The five
layers are bit-packed into one uint8 array (bit ``m`` = channel ``m``), one byte per cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from PIL import Image, ImageDraw

from pad_sim.grid import GridSpec
from pad_sim.scene import MapGeometry

MAP_CHANNELS: tuple[str, ...] = ("drivable", "centerline", "solid", "dashed", "route")
"""Names of the map channels, in the order :meth:`MapRaster.crop` returns them."""

DEFAULT_MAX_CELLS = 32_000_000
"""Default cap on world-raster cells (= bytes). A larger map is rasterised coarser."""


def _polylines(lines) -> list[np.ndarray]:
    out = []
    for line in lines:
        a = np.asarray(line, dtype=np.float64).reshape(-1, 2)
        a = a[np.all(np.isfinite(a), axis=1)]
        if len(a):
            out.append(a)
    return out


@dataclass(frozen=True)
class MapRaster:
    """World-frame raster of an episode's static map (see the module docstring).

    Build with :meth:`build`; crop with :meth:`crop`.
    """

    packed: np.ndarray
    """``(rows, cols)`` uint8, bit ``m`` set where channel ``MAP_CHANNELS[m]`` is drawn."""
    origin_xy: tuple[float, float]
    """World (x0, y0) [m] of the raster's lower-left corner."""
    resolution_m: float
    """World cell size [m]; equals the requested one unless the map exceeded ``max_cells``."""
    _centres: dict = field(default_factory=dict, repr=False, compare=False)
    """Cache: grid -> flattened ego-frame pixel centres (x, y)."""

    def __post_init__(self) -> None:
        if self.packed.ndim != 2 or self.packed.dtype != np.uint8:
            raise ValueError("MapRaster.packed must be a 2-D uint8 array")
        if not self.resolution_m > 0:
            raise ValueError(f"MapRaster.resolution_m must be > 0, got {self.resolution_m}")

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the world raster (rows along world y, cols along world x)."""
        return self.packed.shape

    @classmethod
    def build(
        cls,
        map: MapGeometry,
        resolution_m: float = 0.5,
        margin_m: float = 10.0,
        *,
        line_width_px: int = 1,
        max_cells: int = DEFAULT_MAX_CELLS,
    ) -> MapRaster:
        """Rasterise ``map`` (world frame) once.

        The raster spans the bounding box of all the map's geometry grown by ``margin_m`` [m].
        ``resolution_m`` [m/cell] should be the ego grid's (``GridSpec.resolution_m``). If that
        box would need more than ``max_cells`` cells (a long diagonal road, say), the
        resolution is coarsened just enough to fit and stored in :attr:`resolution_m`; crops
        then stay correct in metres but are blockier. An empty map gives an all-zero raster.
        """
        if not (np.isfinite(resolution_m) and resolution_m > 0):
            raise ValueError(f"MapRaster.build: resolution_m must be > 0, got {resolution_m}")
        if not (np.isfinite(margin_m) and margin_m >= 0):
            raise ValueError(f"MapRaster.build: margin_m must be >= 0, got {margin_m}")
        if not (isinstance(line_width_px, int) and line_width_px >= 1):
            raise ValueError(
                f"MapRaster.build: line_width_px must be an int >= 1, got {line_width_px}"
            )
        if not max_cells >= 1:
            raise ValueError(f"MapRaster.build: max_cells must be >= 1, got {max_cells}")
        layers = (
            _polylines(map.lane_polygons),
            _polylines(map.centerlines),
            _polylines(map.solid_lines),
            _polylines(map.dashed_lines),
            _polylines([map.route]),
        )
        every = [a for layer in layers for a in layer]
        if not every:
            return cls(np.zeros((1, 1), np.uint8), (0.0, 0.0), float(resolution_m))
        pts = np.concatenate(every)
        lo = pts.min(0) - margin_m
        hi = pts.max(0) + margin_m
        res = float(resolution_m)
        cells = math.ceil((hi[0] - lo[0]) / res) * math.ceil((hi[1] - lo[1]) / res)
        if cells > max_cells:
            res *= math.sqrt(cells / max_cells) * 1.001
        lo = np.floor(lo / res) * res  # cell edges on multiples of res: aligned with an ego grid
        cols = max(1, math.ceil((hi[0] - lo[0]) / res))
        rows = max(1, math.ceil((hi[1] - lo[1]) / res))
        packed = np.zeros((rows, cols), dtype=np.uint8)
        for bit, layer in enumerate(layers):
            if not layer:
                continue
            img = Image.new("L", (cols, rows), 0)
            draw = ImageDraw.Draw(img)
            for a in layer:
                # Pillow truncates coordinates: u in [j, j + 1) lands in cell j, as in the grid.
                uv = (a - lo) / res
                xy = [tuple(p) for p in uv.tolist()]
                if bit == 0:
                    if len(xy) >= 3:
                        draw.polygon(xy, fill=1, outline=1)
                elif len(xy) == 1:
                    draw.point(xy, fill=1)
                else:
                    draw.line(xy, fill=1, width=line_width_px, joint="curve")
            packed |= np.asarray(img, dtype=np.uint8) << bit
        return cls(packed, (float(lo[0]), float(lo[1])), res)

    def _grid_centres(self, grid: GridSpec) -> tuple[np.ndarray, np.ndarray]:
        hit = self._centres.get(grid)
        if hit is None:
            xy = grid.pixel_centres().reshape(-1, 2)
            hit = (np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1]))
            self._centres[grid] = hit
        return hit

    def crop(self, ego_xy: np.ndarray, ego_heading: float, grid: GridSpec) -> np.ndarray:
        """Map channels in the ego grid: float32 ``(len(MAP_CHANNELS), H, W)`` in {0, 1}.

        ``ego_xy`` [m] and ``ego_heading`` [rad] are the ego pose in the world frame. Each grid
        pixel takes the value of the world cell under its centre (nearest); pixels whose centre
        falls outside the world raster are 0. Raster axes per :mod:`pad_sim.grid` (row 0 = front,
        col 0 = left).
        """
        gx, gy = self._grid_centres(grid)  # (H*W,) ego-frame centres [m]
        c, s = math.cos(ego_heading), math.sin(ego_heading)
        inv = 1.0 / self.resolution_m
        ox = (float(ego_xy[0]) - self.origin_xy[0]) * inv
        oy = (float(ego_xy[1]) - self.origin_xy[1]) * inv
        j = np.floor(ox + (c * inv) * gx - (s * inv) * gy)  # world column of each centre
        i = np.floor(oy + (s * inv) * gx + (c * inv) * gy)  # world row
        rows, cols = self.packed.shape
        ok = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
        flat = (i * cols + j).astype(np.intp)
        flat[~ok] = 0
        vals = self.packed.reshape(-1)[flat]
        vals[~ok] = 0
        h, w = grid.shape
        out = np.empty((len(MAP_CHANNELS), h * w), dtype=np.float32)
        for m in range(len(MAP_CHANNELS)):
            np.bitwise_and(vals >> m, 1, out=out[m], casting="unsafe")
        return out.reshape(len(MAP_CHANNELS), h, w)
