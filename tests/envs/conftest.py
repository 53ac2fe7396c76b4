"""Small, fast settings for the env tests (tiny grid, few beams, short episodes)."""

from __future__ import annotations

import pytest

SMALL = {
    "grid": {"x_min_m": -8.0, "x_max_m": 24.0, "y_half_m": 12.0, "resolution_m": 1.0},
    "lidar": {"azimuth_beams": 64, "elevation_deg": [-8.0, -3.0, -1.0]},
}
"""Overrides that keep the env cheap: a 32 x 24 grid and 192 LiDAR rays."""


@pytest.fixture
def small():
    """``small(**more)`` -> SMALL overrides merged with ``more``."""
    def make(**more):
        return {**SMALL, **more}

    return make
