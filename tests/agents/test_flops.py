"""Mask-aware backbone FLOPs (2 FLOPs per multiply-add) and sparsity."""

from __future__ import annotations

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from pad_sim.agents.flops import (
    backbone_flops,
    conv_records,
    dense_backbone_flops,
    mask_net_flops,
    sparsity,
)
from pad_sim.agents.model_config import ModelConfig
from pad_sim.agents.sanmp import SANMP
from tests.agents.conftest import tiny_config


def _counted(module: torch.nn.Module, x: torch.Tensor) -> float:
    with torch.no_grad(), FlopCounterMode(display=False) as fc:
        module(x)
    return float(fc.get_total_flops())


@pytest.mark.parametrize("backbone", ["cross-scale", "nmp"])
def test_dense_matches_flop_counter(backbone: str) -> None:
    cfg = tiny_config(mask="none", backbone=backbone)
    model = SANMP(config=cfg).eval()
    x = torch.rand(3, 7, 32, 32)
    assert dense_backbone_flops(model) == pytest.approx(_counted(model.backbone, x) / 3, rel=1e-12)


def test_dense_matches_flop_counter_default_size() -> None:
    model = SANMP(config=ModelConfig(in_channels=35, mask="none")).eval()
    assert dense_backbone_flops(model) == pytest.approx(
        _counted(model.backbone, torch.zeros(1, 35, 160, 96)), rel=1e-12
    )


def test_stem_known_answer() -> None:
    model = SANMP(config=tiny_config())
    stem = [r for r in conv_records(model) if r.name.startswith("stem")]
    assert len(stem) == 1 and stem[0].gate_scale is None
    # 3x3 conv 7 -> 8 channels at 16 x 16, 2 FLOPs per multiply-add
    assert stem[0].dense_flops == 2 * 8 * 7 * 9 * 16 * 16


def test_flops_scale_with_mask() -> None:
    model = SANMP(config=tiny_config())
    dense = dense_backbone_flops(model)
    full = backbone_flops(model, torch.ones(2, 1, 16, 16))
    empty = backbone_flops(model, torch.zeros(2, 1, 16, 16))
    assert full == pytest.approx(dense)
    ungated = sum(r.dense_flops for r in conv_records(model) if r.gate_scale is None)
    assert empty == pytest.approx(ungated) and empty < dense
    half = torch.zeros(1, 1, 16, 16)
    half[..., :8, :] = 1  # aligned to the stride-4 cells: exactly half at every scale
    exact = backbone_flops(model, half, halo=False)
    assert (exact - ungated) == pytest.approx(0.5 * (dense - ungated), rel=1e-9)
    with_halo = backbone_flops(model, half)
    assert exact < with_halo < ungated + 0.8 * (dense - ungated)  # halo rows add a little


def test_flops_are_per_sample_mean() -> None:
    model = SANMP(config=tiny_config())
    m = torch.zeros(2, 1, 16, 16)
    m[0] = 1
    a = backbone_flops(model, m)
    assert a == pytest.approx(0.5 * (backbone_flops(model, m[:1]) + backbone_flops(model, m[1:])))
    with pytest.raises(ValueError, match="mask must be"):
        backbone_flops(model, torch.ones(1, 1, 8, 8))


def test_dry_run_does_not_touch_batch_norm_stats() -> None:
    model = SANMP(config=tiny_config(mask="none")).train()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    conv_records(model)
    assert model.training
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())


def test_mask_net_flops() -> None:
    assert mask_net_flops(SANMP(config=tiny_config(mask="none"))) == 0.0
    learned = SANMP(config=tiny_config())
    assert mask_net_flops(learned) == pytest.approx(
        _counted(learned.attention, torch.zeros(1, 8, 16, 16))
    )
    assert mask_net_flops(SANMP(config=tiny_config(mask="vehicle"))) > 0


def test_sparsity() -> None:
    assert sparsity(None) == 0.0
    m = torch.zeros(1, 1, 4, 4)
    m[..., 0, :] = 1
    assert sparsity(m) == pytest.approx(0.75)
