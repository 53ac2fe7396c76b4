"""SA-NMP model: shapes, gating, static masks, anchors and the delta parameterisation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pad_sim.agents.blocks import CrossScaleBlock
from pad_sim.agents.sanmp import (
    MASKS,
    SANMP,
    ModelConfig,
    PlanningHeader,
    VehicleSegNet,
    anchor_boxes,
    decode_boxes,
    encode_boxes,
    head_cell_centres,
    proximity_disc,
    road_mask,
)
from pad_sim.config import from_mapping, to_dict
from tests.agents.conftest import TINY_GRID, tiny_config

VARIANTS = [(m, "cross-scale") for m in MASKS] + [("none", "nmp")]


@pytest.mark.parametrize(("mask", "backbone"), VARIANTS)
def test_output_shapes(mask: str, backbone: str) -> None:
    cfg = tiny_config(mask=mask, backbone=backbone)
    model = SANMP(config=cfg)
    x = torch.rand(2, 7, 32, 32, generator=torch.Generator().manual_seed(0))
    for train in (True, False):
        model.train(train)
        out = model(x)
        assert out["cls_logits"].shape == (2, 2, 8, 8)
        assert out["reg"].shape == (2, 2, 7, 6, 8, 8)  # A, T+1, 6, H/4, W/4
        assert out["cost_volume"].shape == (2, 6, 32, 32)
        if mask == "learned":
            assert out["attention_logits"].shape == (2, 1, 16, 16)
        else:
            assert out["attention_logits"] is None
        if mask == "none":
            assert out["mask"] is None
        else:
            m = out["mask"]
            assert m.shape == (2, 1, 16, 16) and ((m == 0) | (m == 1)).all()


def test_all_zero_mask_block_returns_input() -> None:
    torch.manual_seed(0)
    blk = CrossScaleBlock(channels=8, branch_channels=4).train()
    x = torch.randn(2, 8, 16, 16)
    out = blk(x, torch.zeros(2, 1, 16, 16))
    assert torch.equal(out, x)
    # partially masked: inactive locations are untouched, active ones change
    m = torch.zeros(2, 1, 16, 16)
    m[..., 4:8, 4:8] = 1
    out = blk(x, m)
    off = (m == 0).expand_as(x)
    assert torch.equal(out[off], x[off]) and not torch.equal(out[~off], x[~off])


def test_learned_mask_gets_gradient_through_straight_through() -> None:
    cfg = tiny_config()
    model = SANMP(config=cfg).train()
    model.generator = torch.Generator().manual_seed(0)
    out = model(torch.rand(2, 7, 32, 32))
    (out["cost_volume"].mean() + out["mask"].mean()).backward()
    g = model.attention.out.bias.grad
    assert g is not None and torch.isfinite(g).all() and g.abs() > 0


def test_eval_mask_is_threshold_of_logits() -> None:
    model = SANMP(config=tiny_config()).eval()
    out = model(torch.rand(1, 7, 32, 32))
    assert torch.equal(out["mask"], (out["attention_logits"] >= 0).float())


def test_road_mask_from_drivable_channel() -> None:
    cfg = tiny_config(mask="road")
    x = torch.zeros(1, 7, 32, 32)
    x[0, cfg.drivable_channel, :, 10:13] = 1.0  # raster columns 10..12 drivable
    m = road_mask(x, cfg)
    cols = torch.nonzero(m[0, 0].any(0)).flatten().tolist()
    assert cols == [5, 6]  # 1/2-res cells covering raster columns 10-11 and 12-13
    out = SANMP(config=cfg).eval()(x)
    assert torch.equal(out["mask"], m)


def test_proximity_disc_known_answer() -> None:
    cfg = tiny_config(mask="proximity", proximity_radius_m=1.6)
    d = proximity_disc(cfg)[0, 0]
    # 1 m cells; ego at x=0, y=0 lies on a cell corner: rows 11/12 are x=+0.5/-0.5, cols 7/8
    # are y=+0.5/-0.5; centres within 1.6 m: the 4 around the corner (0.71 m) + 8 at 1.58 m
    assert int(d.sum()) == 12
    assert d[11:13, 7:9].all() and not d[10, 6] and d[10, 7]


def test_static_mask_argument_and_vehicle_net_frozen() -> None:
    cfg = tiny_config(mask="vehicle")
    model = SANMP(config=cfg).train()
    assert not any(p.requires_grad for p in model.vehicle_net.parameters())
    assert not model.vehicle_net.training
    given = torch.zeros(2, 1, 16, 16)
    given[:, :, :4] = 1
    out = model(torch.rand(2, 7, 32, 32), static_mask=given)
    assert torch.equal(out["mask"], given)
    with pytest.raises(ValueError, match="static_mask must be"):
        model(torch.rand(2, 7, 32, 32), static_mask=torch.zeros(2, 1, 8, 8))
    with pytest.raises(ValueError, match="static_mask given"):
        SANMP(config=tiny_config())(torch.rand(1, 7, 32, 32), static_mask=torch.zeros(1, 1, 16, 16))


def test_vehicle_mask_threshold_and_dilation() -> None:
    logits = torch.full((1, 1, 8, 8), -10.0)
    logits[0, 0, 4, 4] = 10.0
    m = VehicleSegNet.mask_from_logits(logits, threshold=0.5, dilation_px=1)
    assert int(m.sum()) == 9 and m[0, 0, 3:6, 3:6].all()


def test_anchor_layout() -> None:
    cfg = tiny_config()
    a = anchor_boxes(cfg)  # (A, h, w, 5)
    assert a.shape == (2, 8, 8, 5)
    # cell (0, 0): raster rows/cols 0-3, centre at (2.0, 2.0) px -> x = 12 - 1, y = 8 - 1
    np.testing.assert_allclose(a[0, 0, 0], [11.0, 7.0, 0.0, 4.5, 2.0])
    # cell (7, 7): centre at (30, 30) px -> x = 12 - 15, y = 8 - 15
    np.testing.assert_allclose(a[1, 7, 7], [-3.0, -7.0, math.pi / 2, 4.5, 2.0])


def test_delta_known_answer_and_round_trip() -> None:
    anchor = torch.tensor([10.0, 6.0, 0.0, 4.5, 2.0], dtype=torch.float64)
    box = torch.tensor([11.0, 5.0, 0.3, 5.0, 1.8], dtype=torch.float64)
    d = encode_boxes(box, anchor)
    expect = [
        (10 - 11) / 4.5,
        (6 - 5) / 2.0,
        math.log(5 / 4.5),
        math.log(1.8 / 2.0),
        math.sin(-0.3),
        math.cos(-0.3),
    ]
    torch.testing.assert_close(d, torch.tensor(expect, dtype=torch.float64))
    torch.testing.assert_close(decode_boxes(d, anchor), box)
    # batch round trip, headings all around the circle
    g = torch.Generator().manual_seed(0)
    boxes = torch.stack(
        [
            torch.rand(50, generator=g) * 40 - 10,
            torch.rand(50, generator=g) * 20,
            torch.rand(50, generator=g) * 2 * math.pi - math.pi,
            torch.rand(50, generator=g) * 3 + 3,
            torch.rand(50, generator=g) + 1.5,
        ],
        -1,
    ).double()
    anchors = torch.from_numpy(anchor_boxes(tiny_config())[1, 3, 2])[None].expand(50, 5)
    torch.testing.assert_close(decode_boxes(encode_boxes(boxes, anchors), anchors), boxes)


def test_config_validation_and_round_trip() -> None:
    cfg = tiny_config(mask="proximity")
    assert from_mapping(ModelConfig, to_dict(cfg)) == cfg
    with pytest.raises(ValueError, match="mask"):
        tiny_config(mask="bogus")
    with pytest.raises(ValueError, match="backbone='nmp'"):
        tiny_config(backbone="nmp", mask="learned")
    with pytest.raises(ValueError, match="divisible"):
        ModelConfig(in_channels=7, grid=type(TINY_GRID)(x_min_m=-4.0, x_max_m=13.0))
    with pytest.raises(ValueError, match="unknown config key"):
        from_mapping(ModelConfig, {"in_channels": 7, "widht": 3})
    with pytest.raises(TypeError):
        ModelConfig(7)  # keyword-only
    with pytest.raises(ValueError, match="raster must be"):
        SANMP(config=cfg)(torch.zeros(1, 6, 32, 32))


def test_bf16_autocast_forward() -> None:
    model = SANMP(config=tiny_config()).train()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(torch.rand(2, 7, 32, 32))
    m = out["mask"]
    assert ((m == 0) | (m == 1)).all() and torch.isfinite(out["cost_volume"].float()).all()


def _headers(cfg: ModelConfig) -> tuple[PlanningHeader, PlanningHeader]:
    """A header without and one with plan context, sharing every weight they both have."""
    torch.manual_seed(0)
    kw = dict(in_channels=cfg.feature_width, width=cfg.head_width, horizon=cfg.horizon)
    plain = PlanningHeader(**kw).eval()
    ctx = PlanningHeader(**kw, cell_xy=head_cell_centres(cfg)).eval()
    missing = ctx.load_state_dict(plain.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith(("position.", "scene.")) for k in missing)
    return plain, ctx


def test_plan_context_starts_as_the_plain_header() -> None:
    # zero-initialised last layers: a header loaded from one without context computes the same
    plain, ctx = _headers(tiny_config())
    x = torch.rand(2, 8, 8, 8)
    torch.testing.assert_close(ctx(x), plain(x), rtol=0, atol=0)


def test_plan_context_sees_position_and_the_whole_scene() -> None:
    plain, ctx = _headers(tiny_config())
    for mlp in (ctx.position, ctx.scene):
        torch.nn.init.normal_(mlp[2].weight, 0.0, 0.5)
    # uniform features: the plain header's cost repeats with the 4-pixel period of its two
    # stride-2 deconvs everywhere inside the padding border; with the position term it does not
    x = torch.ones(1, 8, 8, 8)
    for head, periodic in ((plain, True), (ctx, False)):
        c = head(x)
        a, b = c[..., 8:20, 8:20], c[..., 12:24, 12:24]  # clear of the padded border
        assert torch.allclose(a, b, atol=1e-6) is periodic
    # a change of the features at one corner cell reaches the far corner's cost only with context
    y = x.clone()
    y[..., 0, 0] = 3.0
    far = (slice(None), slice(None), slice(-4, None), slice(-4, None))
    torch.testing.assert_close(plain(y)[far], plain(x)[far], rtol=0, atol=0)
    assert (ctx(y)[far] - ctx(x)[far]).abs().max() > 1e-3


def test_plan_context_is_a_config_switch() -> None:
    on, off = SANMP(config=tiny_config()), SANMP(config=tiny_config(plan_context=False))
    assert on.planning.position is not None and off.planning.position is None
    extra = set(on.state_dict()) - set(off.state_dict())
    assert extra and all(k.startswith(("planning.position.", "planning.scene.")) for k in extra)
    assert from_mapping(ModelConfig, {**to_dict(tiny_config()), "plan_context": False}) == (
        tiny_config(plan_context=False)
    )
    with pytest.raises(ValueError, match="plan_context"):
        tiny_config(plan_context=1)
