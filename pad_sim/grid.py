"""The BEV raster grid: which ego-frame point each pixel covers. One convention, tested.

Raster arrays are ``(C, H, W)``, ego-centred and ego-aligned: image up = ego forward (+x),
image left = ego left (+y). Row 0 is the far front edge (x = x_max), column 0 the far left
edge (y = y_max). Pixel ``(r, c)`` covers x in [x_max - (r+1) res, x_max - r res] and its
centre is at fractional index (r + 0.5, c + 0.5) in the continuous coordinates below.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GridSpec:
    """Extent and resolution of the ego-frame raster."""

    x_min_m: float = -16.0
    """Rear edge [m] (negative: behind the ego)."""
    x_max_m: float = 64.0
    """Front edge [m]."""
    y_half_m: float = 24.0
    """Half of the lateral extent [m]; the grid spans y in [-y_half, y_half]."""
    resolution_m: float = 0.5
    """Pixel size [m/px]."""

    def __post_init__(self) -> None:
        if not self.resolution_m > 0:
            raise ValueError(f"GridSpec.resolution_m must be > 0, got {self.resolution_m}")
        if not self.x_max_m > self.x_min_m:
            raise ValueError("GridSpec.x_max_m must exceed x_min_m")
        if not self.y_half_m > 0:
            raise ValueError(f"GridSpec.y_half_m must be > 0, got {self.y_half_m}")
        for name, extent in (("x", self.x_max_m - self.x_min_m), ("y", 2 * self.y_half_m)):
            n = extent / self.resolution_m
            if abs(n - round(n)) > 1e-6:
                raise ValueError(f"GridSpec {name} extent {extent} m is not a whole number of px")

    @property
    def height(self) -> int:
        """H: rows, along ego x."""
        return round((self.x_max_m - self.x_min_m) / self.resolution_m)

    @property
    def width(self) -> int:
        """W: columns, along ego y."""
        return round(2 * self.y_half_m / self.resolution_m)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W)."""
        return self.height, self.width

    def to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """Ego-frame points ``(..., 2)`` [m] -> continuous (row, col) ``(..., 2)``.

        A pixel's centre is at (r + 0.5, c + 0.5); ``floor`` gives the pixel index.
        """
        xy = np.asarray(xy, dtype=np.float64)
        row = (self.x_max_m - xy[..., 0]) / self.resolution_m
        col = (self.y_half_m - xy[..., 1]) / self.resolution_m
        return np.stack([row, col], -1)

    def to_ego(self, rc: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_pixel`: continuous (row, col) -> ego-frame (x, y) [m]."""
        rc = np.asarray(rc, dtype=np.float64)
        x = self.x_max_m - rc[..., 0] * self.resolution_m
        y = self.y_half_m - rc[..., 1] * self.resolution_m
        return np.stack([x, y], -1)

    def pixel_centres(self) -> np.ndarray:
        """Ego-frame (x, y) of every pixel centre, shape ``(H, W, 2)``."""
        r, c = np.meshgrid(np.arange(self.height) + 0.5, np.arange(self.width) + 0.5, indexing="ij")
        return self.to_ego(np.stack([r, c], -1))

    def ego_pixel(self) -> tuple[int, int]:
        """Index (row, col) of the pixel containing the ego origin."""
        r, c = np.floor(self.to_pixel(np.zeros(2))).astype(int)
        return int(r), int(c)
