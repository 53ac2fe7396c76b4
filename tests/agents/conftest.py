"""Tiny model configs shared by the model tests (32 x 32 raster, width 8)."""

from __future__ import annotations

import pytest

from pad_sim.agents.model_config import ModelConfig
from pad_sim.grid import GridSpec

TINY_GRID = GridSpec(x_min_m=-4.0, x_max_m=12.0, y_half_m=8.0, resolution_m=0.5)  # 32 x 32


def tiny_config(**overrides) -> ModelConfig:
    kw = dict(
        in_channels=7,
        grid=TINY_GRID,
        width=8,
        branch_width=4,
        depth=2,
        feature_width=8,
        head_width=8,
        attention_width=4,
        vehicle_seg_width=4,
        nmp_widths=(8, 8, 8, 8),
        proximity_radius_m=4.0,
        plan_ego=False,  # the ego_state input has its own tests (test_sanmp.py)
    )
    kw.update(overrides)
    return ModelConfig(**kw)


@pytest.fixture
def tiny() -> ModelConfig:
    return tiny_config()
