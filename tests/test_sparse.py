"""Block-sparse execution of gated cross-scale blocks equals dense masked execution."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from pad_sim.agents.blocks import CrossScaleBlock
from pad_sim.agents.sparse import (
    BREAK_EVEN_ACTIVE_TILE_FRACTION,
    SparseBackbone,
    SparseConfig,
    active_tile_fraction,
    block_flops,
    fold_block,
    make_plan,
    sparse_block_forward,
)

TOL = {"atol": 1e-5, "rtol": 1e-5}


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny tensors: one intra-op thread avoids OpenMP spin-waits on a busy 2-core runner."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def make_block(channels: int = 32, branch_channels: int = 16, seed: int = 0) -> CrossScaleBlock:
    """Random weights and non-trivial BatchNorm statistics, eval mode."""
    g = torch.Generator().manual_seed(seed)
    block = CrossScaleBlock(channels=channels, branch_channels=branch_channels)
    with torch.no_grad():
        for mod in block.modules():
            if isinstance(mod, nn.Conv2d):
                fan_in = mod.weight[0].numel()
                mod.weight.copy_(torch.randn(mod.weight.shape, generator=g) / fan_in**0.5)
            if isinstance(mod, nn.BatchNorm2d):
                n = mod.num_features
                mod.running_mean.copy_(torch.randn(n, generator=g) * 0.5)
                mod.running_var.copy_(torch.rand(n, generator=g) * 2.0 + 0.2)
                mod.weight.copy_(torch.rand(n, generator=g) + 0.5)
                mod.bias.copy_(torch.randn(n, generator=g) * 0.5)
    return block.eval()


def random_mask(b: int, h: int, w: int, active: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, 1, h, w, generator=g) < active).float()


def clustered_mask(b: int, h: int, w: int, active: float, seed: int) -> torch.Tensor:
    """Blobs around random centres; exactly round(active * h * w) pixels on per sample."""
    rng = np.random.default_rng(seed)
    out = np.zeros((b, 1, h, w), np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    for i in range(b):
        field = np.zeros((h, w))
        for _ in range(rng.integers(1, 5)):
            cy, cx, sig = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(1.5, 6.0)
            field = np.maximum(field, np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * sig**2)))
        k = int(round(active * h * w))
        if k:
            idx = np.argsort(-(field + 1e-9 * rng.random((h, w))).ravel())[:k]
            out[i, 0].ravel()[idx] = 1.0
    return torch.from_numpy(out)


MASKS = [
    ("none", lambda b, h, w, s: torch.zeros(b, 1, h, w)),
    ("all", lambda b, h, w, s: torch.ones(b, 1, h, w)),
    ("random50", lambda b, h, w, s: random_mask(b, h, w, 0.5, s)),
    ("random10", lambda b, h, w, s: random_mask(b, h, w, 0.1, s)),
    ("random1", lambda b, h, w, s: random_mask(b, h, w, 0.01, s)),
    ("clustered25", lambda b, h, w, s: clustered_mask(b, h, w, 0.25, s)),
    ("clustered5", lambda b, h, w, s: clustered_mask(b, h, w, 0.05, s)),
    ("clustered1", lambda b, h, w, s: clustered_mask(b, h, w, 0.01, s)),
]
# (H, W, tile): the default SA-NMP size, maps not divisible by the tile (partial edge tiles),
# a non-power-of-two tile, the smallest tile.
SHAPES = [(80, 48, 8), (20, 28, 8), (24, 36, 12), (16, 20, 4), (36, 44, 4)]


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: "x".join(map(str, s)))
@pytest.mark.parametrize("name,make_mask", MASKS, ids=[m[0] for m in MASKS])
def test_sparse_block_equals_dense_masked(shape, name, make_mask):
    h, w, tile = shape
    block = make_block(channels=16, branch_channels=8, seed=h + w)
    x = torch.randn(2, 16, h, w, generator=torch.Generator().manual_seed(1))
    mask = make_mask(2, h, w, 3)
    want = block(x, mask)
    got = sparse_block_forward(block, x, mask, tile=tile)
    torch.testing.assert_close(got, want, **TOL)
    # Outside the mask the output is exactly x.
    off = (mask == 0).expand_as(x)
    assert torch.equal(got[off], x[off])


@pytest.mark.parametrize("tile", [4, 8])
def test_default_size_block_and_backbone_equal_dense(tile):
    """The SA-NMP default: 4 blocks, 32 channels, branch 16, 80 x 48, batch 1."""
    blocks = [make_block(seed=i) for i in range(4)]
    x = torch.randn(1, 32, 80, 48, generator=torch.Generator().manual_seed(2))
    backbone = SparseBackbone(blocks, config=SparseConfig(tile=tile, break_even=1.0))
    for k, mask in enumerate(
        [clustered_mask(1, 80, 48, a, k) for k, a in enumerate((0.05, 0.1, 0.3, 1.0, 0.0))]
    ):
        want = x
        for b in blocks:
            want = b(want, mask)
        got = backbone(x, mask)
        assert backbone.last_modes == ("sparse",) * 4, k
        torch.testing.assert_close(got, want, **TOL)


def test_chunked_gemm_spans_strides(monkeypatch):
    """Small im2col chunks (boundaries inside and across strides) give the same result."""
    import pad_sim.agents.sparse as sp

    block = make_block(channels=8, branch_channels=4)
    x = torch.randn(1, 8, 24, 32, generator=torch.Generator().manual_seed(6))
    mask = clustered_mask(1, 24, 32, 0.4, 2)
    want = block(x, mask)
    for rows in (7, 64, 10_000):
        monkeypatch.setattr(sp, "CHUNK_ROWS", rows)
        torch.testing.assert_close(sparse_block_forward(block, x, mask), want, **TOL)


def test_buffers_are_reused_and_stale_tiles_cleared():
    """Alternating masks on one backbone (shared pre-padded buffers) stay exact."""
    blocks = [make_block(channels=8, branch_channels=4, seed=i) for i in range(2)]
    backbone = SparseBackbone(blocks, config=SparseConfig(break_even=1.0))
    x = torch.randn(1, 8, 32, 40, generator=torch.Generator().manual_seed(3))
    masks = [clustered_mask(1, 32, 40, 0.2, s) for s in range(3)] + [torch.ones(1, 1, 32, 40)]
    for mask in masks + masks[::-1]:
        want = blocks[1](blocks[0](x, mask), mask)
        torch.testing.assert_close(backbone(x, mask), want, **TOL)
    assert len(backbone.executor._buffers) == 2  # one input and one mid buffer, reused


def test_per_block_masks_and_mixed_modes():
    """One mask per block; blocks above the break-even run dense, the rest sparse."""
    blocks = [make_block(channels=8, branch_channels=4, seed=i) for i in range(4)]
    x = torch.randn(1, 8, 32, 32, generator=torch.Generator().manual_seed(4))
    masks = [
        clustered_mask(1, 32, 32, 0.02, 0),
        torch.ones(1, 1, 32, 32),
        clustered_mask(1, 32, 32, 0.05, 1),
        torch.ones(1, 1, 32, 32),
    ]
    backbone = SparseBackbone(blocks, config=SparseConfig(tile=8, break_even=0.5))
    want = x
    for b, m in zip(blocks, masks, strict=True):
        want = b(want, m)
    torch.testing.assert_close(backbone(x, masks), want, **TOL)
    assert backbone.last_modes == ("sparse", "dense", "sparse", "dense")
    always_dense = SparseBackbone(blocks, config=SparseConfig(break_even=-1.0))
    torch.testing.assert_close(always_dense(x, masks), want, **TOL)
    assert always_dense.last_modes == ("dense",) * 4


def test_refresh_after_weight_change():
    block = make_block(channels=8, branch_channels=4)
    backbone = SparseBackbone([block])
    x, mask = torch.randn(1, 8, 16, 16), clustered_mask(1, 16, 16, 0.3, 0)
    torch.testing.assert_close(backbone(x, mask), block(x, mask), **TOL)
    with torch.no_grad():
        block.fuse_bn.bias.add_(1.0)  # in place: re-folded automatically
    torch.testing.assert_close(backbone(x, mask), block(x, mask), **TOL)
    other = make_block(channels=8, branch_channels=4, seed=9)
    block.load_state_dict(other.state_dict())
    torch.testing.assert_close(backbone(x, mask), other(x, mask), **TOL)


def test_inference_only():
    block = make_block(channels=8, branch_channels=4).train()
    x, mask = torch.randn(1, 8, 16, 16), torch.ones(1, 1, 16, 16)
    with pytest.raises(ValueError, match="inference-only"):
        sparse_block_forward(block, x, mask)
    with pytest.raises(ValueError, match="inference-only"):
        SparseBackbone([block])
    backbone = SparseBackbone([block.eval()])
    block.train()
    with pytest.raises(ValueError, match="inference-only"):
        backbone(x, mask)


def test_input_validation():
    block = make_block(channels=8, branch_channels=4)
    with pytest.raises(ValueError, match="tile"):
        SparseConfig(tile=6)
    with pytest.raises(ValueError, match="break_even"):
        SparseConfig(break_even=1.5)
    with pytest.raises(ValueError, match="mask"):
        sparse_block_forward(block, torch.randn(1, 8, 16, 16), torch.ones(1, 16, 16))
    with pytest.raises(ValueError, match="does not match"):
        sparse_block_forward(block, torch.randn(1, 8, 16, 16), torch.ones(1, 1, 16, 20))
    with pytest.raises(ValueError, match="x must be"):
        sparse_block_forward(block, torch.randn(1, 4, 16, 16), torch.ones(1, 1, 16, 16))
    with pytest.raises(ValueError, match="masks"):
        SparseBackbone([block])(torch.randn(1, 8, 16, 16), [torch.ones(1, 1, 16, 16)] * 2)
    assert 0.0 <= BREAK_EVEN_ACTIVE_TILE_FRACTION <= 1.0


def test_plan_known_answer():
    """One active pixel at (row 9, col 17) of an 80 x 48 map: tile (1, 2) of a 10 x 6 grid."""
    mask = torch.zeros(1, 1, 80, 48)
    mask[0, 0, 9, 17] = 1.0
    plan = make_plan(mask, 8)
    assert plan.tiles.tolist() == [[0, 1, 2]]
    assert plan.num_tiles == 60 and plan.active_fraction == pytest.approx(1 / 60)
    assert active_tile_fraction(mask, 8) == pytest.approx(1 / 60)
    # Tile pixels in the (80 x 48) activation: rows 8..15, cols 16..23.
    assert plan.center[0].item() == 8 * 48 + 16 and plan.center[-1].item() == 15 * 48 + 23
    # 64 + 16 + 4 tile pixels at strides 1, 2, 4, each with a 3x3 neighbourhood.
    assert plan.rows.numel() == 84 and plan.cols.numel() == 84 * 9
    assert plan.mask_full.sum().item() == 1.0
    # The pixel's stride-2 / stride-4 cells are active: 1 of 16 and 1 of 4.
    assert plan.mask_rows.sum().item() == 3.0
    # Partial edge tiles count: 20 x 28 with tile 8 is a 3 x 4 grid.
    assert make_plan(torch.ones(1, 1, 20, 28), 8).num_tiles == 12


def test_flops_known_answers():
    c, cb, h, w = 32, 16, 80, 48
    block = make_block(c, cb)
    full = torch.ones(1, 1, h, w)
    # Dense: per stride s, (h w / s^2) * 9 * cb * (c + cb) MACs; fuse h w * 3 cb * c.
    px = sum(h * w / s**2 for s in (1, 2, 4))
    dense = 2 * (px * 9 * cb * (c + cb) + h * w * 3 * cb * c)
    assert block_flops(block, full) == pytest.approx(dense)
    with FlopCounterMode(display=False) as fc:
        block(torch.zeros(1, c, h, w))
    assert fc.get_total_flops() == pytest.approx(dense)
    # The executor on a full mask computes fewer fuse FLOPs (fuse at each branch's stride).
    executed = 2 * (px * 9 * cb * (c + cb) + px * cb * c)
    assert block_flops(block, full, tile=8) == pytest.approx(executed)
    # One pixel: 1 location at each stride; executor: one 8x8 tile = 64 + 16 + 4 pixels.
    one = torch.zeros(1, 1, h, w)
    one[0, 0, 40, 20] = 1.0
    assert block_flops(block, one) == pytest.approx(2 * (3 * 9 * cb * (c + cb) + 3 * cb * c))
    assert block_flops(block, one, tile=8) == pytest.approx(2 * 84 * (9 * cb * (c + cb) + cb * c))


def test_folded_weights_shapes_and_float64():
    block = make_block(channels=12, branch_channels=4).double()
    fb = fold_block(block)
    assert [w.shape for w in fb.conv1] == [(9 * 12, 4)] * 3
    assert [w.shape for w in fb.conv2] == [(9 * 4, 4)] * 3
    assert [w.shape for w in fb.fuse] == [(4, 12)] * 3
    x = torch.randn(1, 12, 24, 32, dtype=torch.float64)
    mask = clustered_mask(1, 24, 32, 0.2, 5).double()
    torch.testing.assert_close(
        sparse_block_forward(block, x, mask), block(x, mask), atol=1e-12, rtol=1e-12
    )


def test_trained_sa_nmp_masks_if_available():
    """With a trained SA-NMP (agents/sa-nmp.toml + weights): its own mask and blocks."""
    from pad_sim.config import REPO_ROOT

    card_path = REPO_ROOT / "agents" / "sa-nmp.toml"
    if not card_path.is_file():
        pytest.skip(f"no trained SA-NMP ({card_path} not found)")
    from pad_sim.agents.learned import load_card, load_weights

    model = load_weights(load_card(card_path), card_path).eval()
    cfg = model.config
    blocks = list(model.backbone.blocks)
    backbone = SparseBackbone(blocks, config=SparseConfig(break_even=1.0))
    for seed in range(3):
        g = torch.Generator().manual_seed(seed)
        raster = torch.rand(1, cfg.in_channels, *cfg.grid.shape, generator=g)
        with torch.no_grad():
            _, mask, _ = model.features(raster)  # the mask only: no planning header
            feats = model.backbone.stem(raster)
            if mask is None:
                pytest.skip("the trained SA-NMP returned no mask")
            want = feats
            for b in blocks:
                want = b(want, mask)
        # Trained activations reach O(100): 1e-5 relative to the activation scale is fp32
        # rounding of a different summation order, not a difference in what is computed.
        scale = max(1.0, float(want.abs().max()))
        torch.testing.assert_close(backbone(feats, mask), want, atol=1e-5 * scale, rtol=1e-5)


def test_sa_nmp_backbone_blocks_integration():
    """SA-NMP's own gated stack (random weights): sparse blocks + its down conv == gated()."""
    from pad_sim.agents.model_config import ModelConfig
    from pad_sim.agents.sanmp import SANMP

    cfg = ModelConfig(in_channels=15)
    model = SANMP(config=cfg)
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for mod in model.backbone.modules():
            if isinstance(mod, nn.BatchNorm2d):
                mod.running_mean.copy_(torch.randn(mod.num_features, generator=g) * 0.3)
                mod.running_var.copy_(torch.rand(mod.num_features, generator=g) + 0.5)
    model.eval()
    h, w = cfg.half_shape
    raster = torch.rand(1, 15, *cfg.grid.shape, generator=g)
    mask = clustered_mask(1, h, w, 0.05, 8)
    backbone = SparseBackbone(list(model.backbone.blocks))
    with torch.no_grad():
        feats = model.backbone.stem(raster)
        want = model.backbone.gated(feats, mask)
        got = model.backbone.down(backbone(feats, mask))
    assert backbone.last_modes == ("sparse",) * cfg.depth
    torch.testing.assert_close(got, want, **TOL)


def test_benchmark_smoke(tmp_path):
    """benchmarks/sparse_speed.py end to end on a tiny backbone (subprocess, tiny budget): it
    writes its curve into the --out folder and nothing into the checkout."""
    import subprocess
    import sys

    from pad_sim.config import REPO_ROOT

    out = tmp_path / "sparse"
    args = "--height 16 --width 16 --channels 4 --branch-channels 2 --depth 1"
    cmd = [sys.executable, str(REPO_ROOT / "benchmarks" / "sparse_speed.py"), *args.split()]
    cmd += ["--masks", "1", "--repeats", "1", "--quick", "--out", str(out)]
    cmd += ["--card", str(tmp_path / "no-such-card.toml")]  # a named card that is not there
    tracked = REPO_ROOT / "benchmarks" / "results" / "sparse_speed.png"
    before = tracked.stat().st_mtime_ns if tracked.exists() else None
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    last = res.stdout.strip().splitlines()[-1]
    assert last.startswith("backbone_speedup_at_95: ")
    assert float(last.split(": ")[1]) > 0
    assert "break_even_active_tile_fraction:" in res.stdout
    assert float(res.stdout.split("tile_mask_speedup_at_95: ")[1].split()[0]) > 0
    assert "learned masks: skipped: no card at " in res.stdout
    assert "learned_mask_speedup" not in res.stdout
    assert [p.name for p in out.iterdir()] == ["sparse_speed.png"]
    assert (out / "sparse_speed.png").stat().st_size > 1000
    assert (tracked.stat().st_mtime_ns if tracked.exists() else None) == before
