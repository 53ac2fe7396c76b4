"""SA-NMP model: shapes, gating, static masks, anchors and the delta parameterisation."""

from __future__ import annotations

import math
import subprocess
import tomllib

import numpy as np
import pytest
import torch

from pad_sim.agents.blocks import CrossScaleBlock
from pad_sim.agents.boxes import anchor_boxes, decode_boxes, encode_boxes, head_cell_centres
from pad_sim.agents.cards import (
    AGENTS_DIR,
    ARCHIVE_COMMIT,
    ARCHIVES,
    archive_reachable,
    archived_versions,
    load_card,
    parse_card,
)
from pad_sim.agents.headers import OccupancyHeader, PlanningHeader
from pad_sim.agents.model_config import MASKS, NEW_MODEL_DEFAULTS, SCENE_POOLS, ModelConfig
from pad_sim.agents.registry import SHIPPED_LEARNED
from pad_sim.agents.sanmp import SANMP, VehicleSegNet
from pad_sim.agents.static_masks import proximity_disc, road_mask
from pad_sim.config import REPO_ROOT, from_mapping, to_dict
from pad_sim.grid import GridSpec
from pad_sim.sampler import SamplerConfig, TrajectorySampler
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


def test_plan_ego_starts_as_the_header_without_it() -> None:
    cfg = tiny_config()
    kw = dict(in_channels=8, width=8, horizon=6, cell_xy=head_cell_centres(cfg))
    ctx = PlanningHeader(**kw).eval()
    ego = PlanningHeader(**kw, ego_state=True).eval()
    missing = ego.load_state_dict(ctx.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith("ego.") for k in missing)
    x = torch.rand(2, 8, 8, 8)
    state = torch.tensor([[25.0, 0.0], [5.0, 0.1]])
    torch.testing.assert_close(ego(x, state), ctx(x), rtol=0, atol=0)


def test_plan_ego_cost_follows_each_frames_own_speed_and_curvature() -> None:
    cfg = tiny_config()
    head = PlanningHeader(in_channels=8, width=8, horizon=6, cell_xy=head_cell_centres(cfg),
                          ego_state=True).eval()
    torch.nn.init.normal_(head.ego[2].weight, 0.0, 0.5)
    x = torch.rand(1, 8, 8, 8).expand(2, -1, -1, -1)  # the same features for both frames
    same = head(x, torch.tensor([[10.0, 0.0], [10.0, 0.0]]))
    torch.testing.assert_close(same[0], same[1], rtol=0, atol=0)
    for other in ([30.0, 0.0], [10.0, 0.05]):  # speed, then curvature, of frame 1 only
        c = head(x, torch.tensor([[10.0, 0.0], other]))
        torch.testing.assert_close(c[0], same[0], rtol=0, atol=0)
        assert (c[1] - same[1]).abs().max() > 1e-3


def test_plan_ego_input_is_checked() -> None:
    model = SANMP(config=tiny_config(plan_ego=True)).eval()
    x = torch.rand(2, 7, 32, 32)
    assert model(x, ego_state=torch.ones(2, 2))["cost_volume"].shape == (2, 6, 32, 32)
    with pytest.raises(ValueError, match="plan_ego needs ego_state"):
        model(x)
    for bad in (torch.ones(2, 3), torch.ones(1, 2), torch.tensor([[1.0, 0.0], [math.nan, 0.0]])):
        with pytest.raises(ValueError, match="ego_state must be finite"):
            model(x, ego_state=bad)
    # ignored by a model without the input; the header alone refuses what it cannot use
    off = SANMP(config=tiny_config()).eval()
    torch.testing.assert_close(off(x, ego_state=torch.ones(2, 2))["cost_volume"],
                               off(x)["cost_volume"])
    with pytest.raises(ValueError, match="built without ego_state"):
        off.planning(torch.rand(2, 8, 8, 8), torch.ones(2, 2))
    with pytest.raises(ValueError, match="plan_ego needs plan_context"):
        tiny_config(plan_ego=True, plan_context=False)
    with pytest.raises(ValueError, match="plan_ego must be a bool"):
        tiny_config(plan_ego=1)
    extra = set(model.state_dict()) - set(off.state_dict())
    assert extra and all(k.startswith("planning.ego.") for k in extra)


# speeds and curvatures within the sampler's lateral-acceleration limit (4 m/s2), which would
# otherwise clip the anchor's curvature
@pytest.mark.parametrize(("speed", "curvature"),
                         [(0.0, 0.0), (12.0, 0.0), (9.0, 0.03), (6.0, -0.1)])
def test_plan_ego_offsets_are_from_the_samplers_constant_velocity_arc(speed, curvature) -> None:
    # parity with an independent implementation: the sampler's anchor 2 is the circle at the
    # ego's curvature and constant speed; the header's offsets must point at exactly its poses
    # in the frame of its start direction (the header's circle starts along the body heading,
    # the sampler's along the direction of travel, start_slip_rad from it: the shipped models
    # were trained with the former)
    cfg = tiny_config()
    head = PlanningHeader(in_channels=8, width=8, horizon=6, cell_xy=head_cell_centres(cfg),
                          ego_state=True)
    feats = head.ego_features(torch.tensor([[speed, curvature]]))[0].double()
    assert feats.shape == (4 + 12, 8, 8)
    cells = torch.from_numpy(head_cell_centres(cfg)).permute(2, 0, 1)  # (2, h, w) [m]
    torch.testing.assert_close(feats[:2] * 32.0, cells)
    torch.testing.assert_close(feats[2:4, 0, 0], torch.tensor([speed / 20.0, curvature * 10.0],
                                                              dtype=torch.float64))
    cv_x = cells[0] - 8.0 * feats[4:10]  # (T, h, w): the same pose at every cell
    cv_y = cells[1] - 8.0 * feats[10:16]
    anchor = TrajectorySampler(SamplerConfig(num_samples=8), 0).sample_detailed(speed, curvature)
    b = -anchor.start_slip_rad[2]
    xy = anchor.poses[2, :, :2]
    arc = np.stack([np.cos(b) * xy[:, 0] - np.sin(b) * xy[:, 1],
                    np.sin(b) * xy[:, 0] + np.cos(b) * xy[:, 1]], -1)
    np.testing.assert_allclose(cv_x.numpy(), np.broadcast_to(arc[:, :1, None], cv_x.shape),
                               atol=2e-5)
    np.testing.assert_allclose(cv_y.numpy(), np.broadcast_to(arc[:, 1:2, None], cv_y.shape),
                               atol=2e-5)


# ----------------------------------------------------------------------------- plan_scene_pool


def _far_change_model(pool: str) -> tuple[SANMP, torch.Tensor, torch.Tensor]:
    """A proximity-mask SA-NMP on a 64 x 32 grid (ego at row 48, disc of 3 m) whose pooled-scene
    and position terms are switched on, and two rasters that differ only in rows 0-11 (x > 18 m,
    far outside the disc and the attended cells' receptive field)."""
    grid = GridSpec(x_min_m=-8.0, x_max_m=24.0, y_half_m=8.0, resolution_m=0.5)
    cfg = tiny_config(grid=grid, mask="proximity", proximity_radius_m=3.0, plan_scene_pool=pool)
    torch.manual_seed(0)
    model = SANMP(config=cfg).eval()
    for mlp in (model.planning.position, model.planning.scene):
        if mlp is not None:
            torch.nn.init.normal_(mlp[2].weight, 0.0, 0.5)
    g = torch.Generator().manual_seed(1)
    x = torch.rand(1, 7, 64, 32, generator=g)
    y = x.clone()
    y[:, :, :12] = 3.0 * torch.rand(1, 7, 12, 32, generator=g)
    return model, x, y


@pytest.mark.parametrize(("pool", "invariant"), [("mask", True), ("none", True), ("all", False)])
def test_unattended_cells_reach_attended_costs_only_through_the_old_whole_grid_pool(
        pool: str, invariant: bool) -> None:
    model, x, y = _far_change_model(pool)
    with torch.no_grad():
        ox, oy = model(x), model(y)
    mask = ox["mask"]  # (1, 1, 32, 16), the same for both rasters
    torch.testing.assert_close(oy["mask"], mask, rtol=0, atol=0)
    assert mask[..., :6, :].eq(0).all() and mask.sum() > 0  # the changed rows are unattended
    attended = mask.repeat_interleave(2, 2).repeat_interleave(2, 3)[0, 0].bool()  # (64, 32)
    diff = (ox["cost_volume"] - oy["cost_volume"]).abs()[0][:, attended]  # (T, cells)
    if invariant:
        assert float(diff.max()) <= 1e-6
    else:
        assert float(diff.max()) > 1e-3
    # the unattended changed cells' own costs do change, in every variant (their stem features)
    assert float((ox["cost_volume"] - oy["cost_volume"]).abs()[0, :, :8].max()) > 1e-3


def test_masked_pooling_known_answer() -> None:
    cfg = tiny_config(plan_scene_pool="mask")
    head = PlanningHeader(in_channels=8, width=8, horizon=6, cell_xy=head_cell_centres(cfg),
                          scene_pool="mask")
    x = torch.rand(2, 8, 8, 8, generator=torch.Generator().manual_seed(0))
    mask = torch.zeros(2, 1, 16, 16)
    mask[0, 0, 3, 5] = 1.0  # -> 1/4 cell (1, 2)
    mask[0, 0, 10:12, 0:4] = 1.0  # -> 1/4 cells (5, 0), (5, 1)
    cells = [(1, 2), (5, 0), (5, 1)]
    got = head.pooled(x, mask)
    sel = torch.stack([x[0, :, r, c] for r, c in cells], -1)  # (8, 3)
    torch.testing.assert_close(got[0, :8, 0, 0], sel.mean(-1))
    torch.testing.assert_close(got[0, 8:, 0, 0], sel.amax(-1))
    assert got[1].abs().max() == 0  # frame 1 attends nothing: pooled features 0
    # no mask (dense) or scene_pool="all": the whole grid, as before
    whole = torch.cat([x.mean((2, 3), keepdim=True), x.amax((2, 3), keepdim=True)], 1)
    torch.testing.assert_close(head.pooled(x, None), whole, rtol=0, atol=0)
    head.scene_pool = "all"
    torch.testing.assert_close(head.pooled(x, mask), whole, rtol=0, atol=0)
    # a learned mask's straight-through gradient reaches the masked mean
    m = mask.clone().requires_grad_(True)
    head.scene_pool = "mask"
    head.pooled(x, m)[:, :8].sum().backward()
    assert m.grad is not None and m.grad.abs().sum() > 0


def test_a_dense_model_is_the_same_under_every_scene_pool_but_none() -> None:
    x = torch.rand(2, 7, 32, 32, generator=torch.Generator().manual_seed(3))
    outs = {}
    for pool in ("all", "mask"):
        torch.manual_seed(0)
        model = SANMP(config=tiny_config(mask="none", plan_scene_pool=pool)).eval()
        torch.nn.init.normal_(model.planning.scene[2].weight, 0.0, 0.5)
        outs[pool] = model(x)["cost_volume"]
    torch.testing.assert_close(outs["mask"], outs["all"], rtol=0, atol=0)


def test_scene_pool_key_defaults_to_the_old_behaviour_for_stored_configs() -> None:
    stored = to_dict(tiny_config())
    del stored["plan_scene_pool"]  # a card or checkpoint from before the key
    assert from_mapping(ModelConfig, stored).plan_scene_pool == "all"
    assert NEW_MODEL_DEFAULTS["plan_scene_pool"] == "mask" and "mask" in SCENE_POOLS
    cards = sorted(AGENTS_DIR.glob("*.toml"))
    assert {p.stem for p in cards} == set(SHIPPED_LEARNED)
    for path in cards:  # the shipped version was trained with the new defaults
        assert load_card(path).model.plan_scene_pool == "mask", path
    with pytest.raises(ValueError, match="plan_scene_pool"):
        tiny_config(plan_scene_pool="attended")
    none = SANMP(config=tiny_config(plan_scene_pool="none"))
    assert none.planning.scene is None
    assert not any(k.startswith("planning.scene.") for k in none.state_dict())


def test_archived_cards_read_the_scene_pool_they_were_trained_with() -> None:
    """v1 and v2 (cards without the key) pool over the whole grid; v3 on over attended cells."""
    if not archive_reachable():
        pytest.skip(f"commit {ARCHIVE_COMMIT} (the archived cards) is not in this checkout")
    for name in SHIPPED_LEARNED:
        for version in archived_versions(name):
            where = f"{ARCHIVES[version]}:agents/{name}/v{version}.toml"
            text = subprocess.run(["git", "-C", str(REPO_ROOT), "show", where], check=True,
                                  capture_output=True, text=True, timeout=60).stdout
            card = parse_card(tomllib.loads(text), where)
            assert card.model.plan_scene_pool == ("all" if version <= 2 else "mask"), where


def test_the_occupancy_header_leaves_every_other_output_as_it_was() -> None:
    """Weights trained without the header load into a model with it (the header newly
    initialised, as a fine-tune's --init does) and give the same cost volume and detections:
    the header only reads the features. Its logits start at the prior p = 0.01 on average."""
    torch.manual_seed(0)
    plain = SANMP(config=tiny_config(mask="none")).eval()
    with_occ = SANMP(config=tiny_config(mask="none", occupancy_head=True)).eval()
    missing = set(with_occ.state_dict()) - set(plain.state_dict())
    assert missing and all(k.startswith("occupancy.") for k in missing)
    with_occ.load_state_dict(plain.state_dict(), strict=False)
    x = torch.rand(2, 7, 32, 32, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        a, b = plain(x), with_occ(x)
    for key in ("cost_volume", "cls_logits", "reg"):
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    assert a["occupancy_logits"] is None and b["occupancy_logits"].shape == (2, 6, 32, 32)
    assert torch.sigmoid(b["occupancy_logits"]).mean().item() == pytest.approx(0.01, abs=0.01)
    with pytest.raises(ValueError, match="occupancy_head"):
        tiny_config(occupancy_head=1)


@pytest.mark.parametrize("context", [0, 1, 2])
def test_occupancy_context_widens_the_headers_reach_by_its_dilations(context) -> None:
    """A change of the 1/4-res features at one cell moves the logits exactly as far as the
    header reads: the trunk's 3x3 conv (1 cell), the dilated convs (1 + 2 + ... cells) and the
    last 3x3 conv at full resolution (1 pixel past the cell's 4 x 4 pixels)."""
    torch.manual_seed(0)
    head = OccupancyHeader(in_channels=4, width=8, horizon=2, context=context).eval()
    assert len(head.context) == context
    x = torch.rand(1, 4, 24, 24, generator=torch.Generator().manual_seed(1))
    y = x.clone()
    y[..., 12, 12] += 5.0
    with torch.no_grad():
        moved = ((head(x) - head(y)).abs().amax(dim=(0, 1)) > 0).nonzero()
    reach = 1 + (2**context - 1)  # cells
    for axis in (0, 1):
        assert moved[:, axis].min().item() == 4 * (12 - reach) - 1
        assert moved[:, axis].max().item() == 4 * (12 + reach) + 3 + 1


def test_occupancy_context_and_width_are_checked_and_default_to_the_stored_header() -> None:
    """Stored configs without the keys build the header they were trained with (no context,
    ``head_width`` channels); bad values name the key."""
    plain = SANMP(config=tiny_config(occupancy_head=True))
    wide = SANMP(config=tiny_config(occupancy_head=True, occupancy_context=2, occupancy_width=8))
    assert len(plain.occupancy.context) == 0 and len(wide.occupancy.context) == 2
    assert plain.occupancy.net[0].conv.out_channels == tiny_config().head_width
    assert wide.occupancy.net[0].conv.out_channels == 8
    assert not any(k.startswith("occupancy.context.") for k in plain.state_dict())
    for bad in ({"occupancy_context": -1}, {"occupancy_context": True}, {"occupancy_width": 1.5}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            tiny_config(occupancy_head=True, **bad)
    with pytest.raises(ValueError, match="occupancy_context = 2 needs occupancy_head"):
        tiny_config(occupancy_context=2)


@pytest.mark.parametrize("mask", ["learned", "none"])
def test_freeze_except_trains_only_the_named_header_and_keeps_the_rest_at_inference(mask) -> None:
    """``freeze_except(("occupancy",))``: only the occupancy header requires a gradient and is
    in train mode; an Adam step on a training loss moves only it, and in train() the frozen part
    gives bit-for-bit the outputs of eval() (no Gumbel noise, batch norms at their statistics)."""
    torch.manual_seed(0)
    model = SANMP(config=tiny_config(mask=mask, occupancy_head=True))
    x = torch.rand(2, 7, 32, 32, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        want = model.eval()(x)
    model.freeze_except(["occupancy"])
    model.train()
    assert model.occupancy.training and not model.backbone.training
    assert not model.planning.training and not model.detection.training
    trainable = {n for n, p in model.named_parameters() if p.requires_grad}
    assert trainable and all(n.startswith("occupancy.") for n in trainable)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    out = model(x)
    for key in ("cost_volume", "cls_logits", "reg", "mask"):
        if want[key] is not None:
            torch.testing.assert_close(out[key], want[key], rtol=0, atol=0)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    (out["occupancy_logits"].mean() + out["cost_volume"].mean()).backward()
    opt.step()
    after = model.state_dict()
    moved = {k for k in before if not torch.equal(before[k], after[k])}
    assert moved and all(k.startswith("occupancy.") for k in moved)
    with pytest.raises(ValueError, match="choose from"):
        model.freeze_except(["occupancy", "backbon"])
    with pytest.raises(ValueError, match="nothing"):
        model.freeze_except([])


@pytest.mark.parametrize("upsample", ["deconv", "resize"])
def test_planning_header_lattice_from_a_uniform_scene(upsample: str) -> None:
    """Features equal at every 1/4-res cell: the transposed convolutions give each output pixel
    phase its own weights, so the cost is exactly 4-periodic and not flat (a lattice ratio near
    1); resize-convolution shares its weights across phases, so away from the zero-padded border
    the cost is flat (no lattice)."""
    from pad_sim.cost_diagnostics import lattice_ratio

    torch.manual_seed(0)
    header = PlanningHeader(in_channels=8, width=16, horizon=2, upsample=upsample).eval()
    with torch.no_grad():
        for m in header.modules():  # BN statistics off their identity start
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 1.5)
        cost = header(torch.ones(1, 8, 20, 20))[0, -1].numpy()  # (80, 80)
    inner = cost[16:-16, 16:-16]  # beyond the zero-padded border's reach (about 11 pixels)
    if upsample == "deconv":
        np.testing.assert_allclose(inner, np.tile(inner[:4, :4], (12, 12)), rtol=1e-5, atol=1e-6)
        assert inner.std() > 1e-4
        assert lattice_ratio(inner) > 0.9
    else:
        np.testing.assert_allclose(inner, inner[0, 0], rtol=1e-5, atol=1e-6)


def test_plan_upsample_config_and_state_dict_keys() -> None:
    with pytest.raises(ValueError, match="plan_upsample"):
        tiny_config(plan_upsample="nearest")
    assert ModelConfig(in_channels=3, num_map_channels=1).plan_upsample == "deconv"
    deconv = SANMP(config=tiny_config()).state_dict()
    resize = SANMP(config=tiny_config(plan_upsample="resize")).state_dict()
    # the two upsamplings share the first conv and the context terms, and no other name, so a
    # deconv card initialises a resize header's first conv only (no shape clash on load)
    shared = {k for k in deconv.keys() & resize.keys() if k.startswith("planning.")}
    assert shared and all(k.startswith(("planning.net.0.", "planning.position.",
                                        "planning.scene.", "planning.ego.")) for k in shared)
    assert all(deconv[k].shape == resize[k].shape for k in deconv.keys() & resize.keys())


@pytest.mark.parametrize("training", [True, False])
def test_tile_mask_switches_whole_tiles_and_its_active_tiles_are_its_attended_share(
    training: bool,
) -> None:
    from pad_sim.agents.sparse import active_tile_fraction

    torch.manual_seed(11)
    model = SANMP(config=tiny_config(attention_tile=4, attention_init_logit=0.0)).train(training)
    model.generator = torch.Generator().manual_seed(12)
    x = torch.rand(3, 7, 32, 32)
    with torch.no_grad():  # centre the tile logits on 0 so that both decisions occur in eval
        model.attention.out.weight.normal_(0.0, 3.0)
        model.attention.out.bias -= model.eval()(x)["attention_logits"].median()
    model.train(training)
    out = model(x)
    mask, logits = out["mask"], out["attention_logits"]
    assert mask.shape == logits.shape == (3, 1, 16, 16)
    blocks = mask.unfold(-2, 4, 4).unfold(-1, 4, 4)  # (3, 1, 4, 4, 4, 4): tiles x cells
    assert torch.equal(blocks.amin((-2, -1)), blocks.amax((-2, -1)))  # constant on each tile
    assert 0 < mask.mean() < 1
    assert active_tile_fraction(mask) == pytest.approx(float(mask.mean()), abs=1e-6)
    if not training:
        assert torch.equal(mask, (logits >= 0).float())


def test_tile_mask_logits_get_the_planning_gradient() -> None:
    model = SANMP(config=tiny_config(attention_tile=4)).train()
    model.generator = torch.Generator().manual_seed(0)
    out = model(torch.rand(2, 7, 32, 32))
    g = torch.autograd.grad(out["cost_volume"].mean(), out["attention_logits"],
                            retain_graph=True)[0]
    assert torch.isfinite(g).all() and g.abs().sum() > 0  # the expanded logits are upstream


def test_attention_tile_is_checked_and_a_stored_config_means_the_cell_mask() -> None:
    with pytest.raises(ValueError, match="attention_tile=3 must divide"):
        tiny_config(attention_tile=3)
    with pytest.raises(ValueError, match="needs mask='learned'"):
        tiny_config(mask="road", attention_tile=4)
    with pytest.raises(ValueError, match="attention_tile must be a positive int"):
        tiny_config(attention_tile=0)
    stored = to_dict(tiny_config())
    del stored["attention_tile"]
    assert from_mapping(ModelConfig, stored).attention_tile == 1
    assert SANMP(config=tiny_config(attention_tile=4)).state_dict().keys() == SANMP(
        config=tiny_config()).state_dict().keys()


@pytest.mark.parametrize("tile", [1, 4])
@pytest.mark.parametrize("training", [True, False])
def test_a_top_k_mask_keeps_its_share_of_every_frames_decisions(tile: int, training: bool) -> None:
    """attention_keep = 0.1: ceil(0.1 * n) of each frame's n decisions (cells, or 4 x 4 tiles)
    on, in training (with noise) and in eval, however negative the logits; a tile is whole."""
    torch.manual_seed(13)
    model = SANMP(config=tiny_config(attention_tile=tile, attention_keep=0.1,
                                     attention_init_logit=-20.0)).train(training)
    model.generator = torch.Generator().manual_seed(14)
    out = model(torch.rand(3, 7, 32, 32))
    mask = out["mask"]
    assert mask.shape == out["attention_logits"].shape == (3, 1, 16, 16)
    n = (16 // tile) ** 2
    k = math.ceil(0.1 * n)
    assert mask.flatten(1).sum(1).tolist() == [float(k * tile * tile)] * 3
    if tile > 1:
        blocks = mask.unfold(-2, tile, tile).unfold(-1, tile, tile)
        assert torch.equal(blocks.amin((-2, -1)), blocks.amax((-2, -1)))
    if training:  # the logits take the planning gradient through the estimator
        g = torch.autograd.grad(out["cost_volume"].mean(), out["attention_logits"])[0]
        assert torch.isfinite(g).all() and g.abs().sum() > 0


def test_attention_keep_is_checked_and_a_stored_config_means_the_threshold() -> None:
    for bad in (-0.1, 1.0, True, "0.05"):
        with pytest.raises(ValueError, match="attention_keep must be in"):
            tiny_config(attention_keep=bad)
    with pytest.raises(ValueError, match="attention_keep=0.05 needs mask='learned'"):
        tiny_config(mask="road", attention_keep=0.05)
    stored = to_dict(tiny_config())
    del stored["attention_keep"]
    assert from_mapping(ModelConfig, stored).attention_keep == 0.0
    assert SANMP(config=tiny_config(attention_keep=0.05)).state_dict().keys() == SANMP(
        config=tiny_config()).state_dict().keys()


def test_a_top_k_masks_training_share_follows_the_schedule_and_eval_keeps_the_configs() -> None:
    model = SANMP(config=tiny_config(attention_tile=4, attention_keep=0.25)).train()
    model.generator = torch.Generator().manual_seed(15)
    x = torch.rand(2, 7, 32, 32)
    model.attention_keep_now = 0.75  # the training loop's budget schedule (AttentionTask)
    assert model(x)["mask"].mean().item() == pytest.approx(12 / 16)  # ceil(0.75 * 16) tiles
    model.attention_keep_now = None
    assert model(x)["mask"].mean().item() == pytest.approx(4 / 16)
    model.attention_keep_now = 0.75
    assert model.eval()(x)["mask"].mean().item() == pytest.approx(4 / 16)  # eval: the config's
