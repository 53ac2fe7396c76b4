"""Block-sparse (SBNet-style) inference for gated cross-scale blocks.

A gated block computes ``out = x + A * F(x * A)`` with every layer of ``F`` masked (see
:mod:`pad_sim.agents.blocks`), so an inactive location holds exactly zero at every layer. This
module runs such blocks on the active tiles only and returns the same numbers as the dense
masked computation ``block(x, mask)`` (within float rounding):

1. The mask is reduced to active tiles of ``tile x tile`` full-resolution pixels (a tile is
   active if any pixel in it is non-zero). At stride ``s`` the same tile covers ``tile / s``
   pixels, so ``tile`` must be divisible by the largest stride (4).
2. Every layer's input lives in a PRE-PADDED buffer, one padded map per stride, all strides
   concatenated into one ``(rows, channels)`` channels-last matrix that is allocated once per
   shape and reused. It holds zeros everywhere except on the active tiles (plus the one-pixel
   zero border a 3x3 conv reads at the map edge); stale tiles from a previous mask are
   re-zeroed, so no step costs in proportion to the whole map.
3. A 3x3 conv on the stacked tiles is one gather and one GEMM: the 3x3 neighbourhood (the
   one-pixel halo) of every active tile pixel is gathered with precomputed flat indices
   (``index_select``, no unfold) and multiplied by the conv weight reshaped to
   ``(9 * C_in, C_out)`` with BatchNorm folded into weight and bias (``addmm``), which on CPU
   beats ``conv2d`` on haloed tile stacks. ReLU and the mask are applied on the tile rows,
   which are then scattered (``index_copy_``) into the next layer's buffer. All three branches share
   the buffers, so each layer is one gather, one GEMM per branch, one ReLU/mask, one scatter
   (gather + GEMM in chunks of ``CHUNK_ROWS`` rows when many tiles are active, for cache).
   The halo is read, never computed, so small tiles waste least: the default is 4.
4. Average pooling runs per tile on the stack (``avg_pool2d`` on a channels-last view);
   nearest upsampling and the concatenation are never materialised: the 1x1 fuse conv is
   split per branch, applied at each branch's own stride and broadcast-added to the
   full-resolution tile (1x1 convs commute with nearest upsampling).
5. The residual is added on the active tiles of a channels-last copy of ``x``, so the output
   equals ``x`` outside the mask. That copy (once per backbone call, shared by all blocks)
   and the one-channel mask -> tile reduction are the only whole-map steps; the output is
   returned in channels_last memory format.

The executor is inference-only (blocks must be in eval mode; BatchNorm is folded). Training
stays dense and masked. :class:`SparseBackbone` runs a sequence of gated blocks and picks
sparse or dense execution per block from the mask's active-tile fraction and
:data:`BREAK_EVEN_ACTIVE_TILE_FRACTION`, which ``benchmarks/sparse_speed.py`` measures.

Tensors follow the input's device and dtype; CPU is what the tests cover.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from pad_sim.agents.blocks import CrossScaleBlock
from pad_sim.agents.model_config import SCALES

BREAK_EVEN_ACTIVE_TILE_FRACTION = 0.88
"""Active-tile fraction (active tiles / all tiles) above which dense masked execution is faster
than block-sparse execution, for the default SA-NMP backbone (4 blocks, 32 channels, branch
width 16, 80x48, batch 1, 4x4 tiles, one thread), against the faster dense baseline
(channels_last): the ``break_even_active_tile_fraction`` line of ``benchmarks/sparse_speed.py``
(the measurement: docs/speed.md). Override per backbone with ``SparseConfig(break_even=...)``."""

DEFAULT_TILE = 4
"""Tile edge [px at block resolution]. With gathered 3x3 neighbourhoods a tile costs no halo
compute, so the smallest tile the stride-4 branch allows (4: 4x4 / 2x2 / 1x1) wastes the least
work on inactive pixels."""

CHUNK_ROWS = 512
"""Output rows per im2col gather + GEMM chunk (gathered columns stay in cache)."""


@dataclass(frozen=True)
class SparseConfig:
    """Block-sparse execution settings.

    tile: tile edge in full-resolution pixels of the block's input; divisible by the largest
        branch stride (4), so 8 gives 8x8 / 4x4 / 2x2 tiles at strides 1 / 2 / 4.
    break_even: active-tile fraction in [0, 1] at or below which a block runs sparse; above
        it the block runs dense and masked. 1.0 = always sparse, a negative value = always dense.
    """

    tile: int = DEFAULT_TILE
    break_even: float = BREAK_EVEN_ACTIVE_TILE_FRACTION

    def __post_init__(self) -> None:
        if not isinstance(self.tile, int) or self.tile <= 0 or self.tile % max(SCALES):
            raise ValueError(
                f"tile must be a positive multiple of {max(SCALES)} pixels, got {self.tile!r}"
            )
        if not (math.isfinite(self.break_even) and self.break_even <= 1.0):
            raise ValueError(f"break_even must be a finite fraction <= 1, got {self.break_even!r}")


# --------------------------------------------------------------------------------------------
# Weights: eval-mode blocks with BatchNorm folded into GEMM-shaped weights.


def _fold_bn(weight: torch.Tensor, bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    """Conv weight (Co, Ci, k, k) without bias followed by eval BN -> (weight, bias)."""
    if bn.running_mean is None or bn.running_var is None:
        raise ValueError("BatchNorm without running statistics cannot be folded")
    scale = bn.running_var.add(bn.eps).rsqrt()
    if bn.weight is not None:
        scale = scale * bn.weight
    shift = -bn.running_mean * scale
    if bn.bias is not None:
        shift = shift + bn.bias
    return weight * scale.view(-1, 1, 1, 1), shift


def _gemm_weight(weight: torch.Tensor) -> torch.Tensor:
    """(Co, Ci, 3, 3) -> (9 * Ci, Co), rows ordered (ky, kx, ci) like the gathered columns."""
    co, ci, kh, kw = weight.shape
    return weight.permute(2, 3, 1, 0).reshape(kh * kw * ci, co).contiguous()


@dataclass(frozen=True)
class FoldedBlock:
    """A :class:`CrossScaleBlock`'s eval-mode weights in GEMM form (BatchNorm folded).

    conv1[k], conv2[k]: (9 * C_in, Cb) weights of the branch at stride ``scales[k]``, rows
        ordered (ky, kx, c_in);
    bias1[k], bias2[k]: (Cb,); fuse[k]: (Cb, C) slice of the 1x1 fuse conv with its BN scale;
    fuse_bias: (C,).
    """

    channels: int
    branch_channels: int
    scales: tuple[int, ...]
    conv1: tuple[torch.Tensor, ...]
    bias1: tuple[torch.Tensor, ...]
    conv2: tuple[torch.Tensor, ...]
    bias2: tuple[torch.Tensor, ...]
    fuse: tuple[torch.Tensor, ...]
    fuse_bias: torch.Tensor


@torch.no_grad()
def fold_block(block: CrossScaleBlock) -> FoldedBlock:
    """Fold an eval-mode :class:`CrossScaleBlock` into :class:`FoldedBlock` weights."""
    if not isinstance(block, CrossScaleBlock):
        raise ValueError(f"block must be a CrossScaleBlock, got {type(block).__name__}")
    if block.training:
        raise ValueError("block-sparse execution is inference-only: call block.eval() first")
    scales = tuple(int(b.scale) for b in block.branches)
    conv1, bias1, conv2, bias2 = [], [], [], []
    for branch in block.branches:
        for layer in (branch.conv1, branch.conv2):
            conv = layer.conv
            if conv.kernel_size != (3, 3) or conv.padding != (1, 1) or conv.stride != (1, 1):
                raise ValueError("block-sparse execution supports 3x3 convs, padding 1, stride 1")
            if conv.dilation != (1, 1) or conv.groups != 1 or conv.bias is not None:
                raise ValueError("block-sparse execution supports plain bias-free convs")
        w1, b1 = _fold_bn(branch.conv1.conv.weight, branch.conv1.bn)
        w2, b2 = _fold_bn(branch.conv2.conv.weight, branch.conv2.bn)
        conv1.append(_gemm_weight(w1))
        bias1.append(b1.contiguous())
        conv2.append(_gemm_weight(w2))
        bias2.append(b2.contiguous())
    wf, bf = _fold_bn(block.fuse.weight, block.fuse_bn)  # (C, 3 Cb, 1, 1)
    wf = wf[:, :, 0, 0].t()  # (3 Cb, C)
    cb = block.branch_channels
    fuse = tuple(wf[k * cb : (k + 1) * cb].contiguous() for k in range(len(scales)))
    return FoldedBlock(
        channels=block.channels,
        branch_channels=cb,
        scales=scales,
        conv1=tuple(conv1),
        bias1=tuple(bias1),
        conv2=tuple(conv2),
        bias2=tuple(bias2),
        fuse=fuse,
        fuse_bias=bf.contiguous(),
    )


# --------------------------------------------------------------------------------------------
# Tile plans: everything that depends on the mask only, shared by all blocks using that mask.


@dataclass(frozen=True)
class _Geometry:
    """Index templates for one (batch, H, W, tile, scales, device); cached."""

    batch: int
    height: int
    width: int
    tile: int
    padded_height: int  # H rounded up to a multiple of tile [px]
    padded_width: int
    scales: tuple[int, ...]
    offsets: tuple[int, ...]  # first buffer row of each stride's padded maps
    map_rows: tuple[int, ...]  # rows of one sample's padded map at each stride
    map_widths: tuple[int, ...]  # padded map width (W_s + 2) at each stride
    # Flat indices are affine in a tile's [b, tile_row, tile_col]: index = const + tile @ coef.
    rows_const: tuple[torch.Tensor, ...]  # (t_s^2,) buffer rows of tile (0, 0, 0)'s pixels
    rows_coef: tuple[torch.Tensor, ...]  # (3, t_s^2)
    cols_const: tuple[torch.Tensor, ...]  # (9 t_s^2,) their 3x3 neighbourhoods
    cols_coef: tuple[torch.Tensor, ...]  # (3, 9 t_s^2)
    center_const: torch.Tensor  # (tile^2,) activation rows of tile (0, 0, 0)'s pixels
    center_coef: torch.Tensor  # (3, tile^2)
    buffer_rows: int


_GEOMETRY_CACHE: dict[tuple, _Geometry] = {}


def _geometry(
    batch: int, height: int, width: int, tile: int, scales: tuple[int, ...], device: torch.device
) -> _Geometry:
    key = (batch, height, width, tile, scales, str(device))
    geo = _GEOMETRY_CACHE.get(key)
    if geo is not None:
        return geo
    hc, wc = -(-height // tile) * tile, -(-width // tile) * tile
    offsets, map_rows, map_widths = [], [], []
    rows_const, rows_coef, cols_const, cols_coef = [], [], [], []
    d = torch.arange(-1, 2, device=device)

    def coef(per_b: int, per_row: int, per_col: int, n: int) -> torch.Tensor:
        return torch.tensor([[per_b], [per_row], [per_col]], device=device).expand(3, n).clone()

    row = 0
    for s in scales:
        t = tile // s
        hp, wp = hc // s + 2, wc // s + 2
        offsets.append(row)
        map_rows.append(hp * wp)
        map_widths.append(wp)
        ar = torch.arange(t, device=device)
        rc = (row + wp + 1 + ar[:, None] * wp + ar[None, :]).reshape(-1)  # skip the pad ring
        rows_const.append(rc)
        rows_coef.append(coef(hp * wp, t * wp, t, t * t))
        cols_const.append((rc[:, None] + (d[:, None] * wp + d[None, :]).reshape(1, -1)).reshape(-1))
        cols_coef.append(coef(hp * wp, t * wp, t, 9 * t * t))
        row += batch * hp * wp
    ar = torch.arange(tile, device=device)
    geo = _Geometry(
        batch=batch,
        height=height,
        width=width,
        tile=tile,
        padded_height=hc,
        padded_width=wc,
        scales=scales,
        offsets=tuple(offsets),
        map_rows=tuple(map_rows),
        map_widths=tuple(map_widths),
        rows_const=tuple(rows_const),
        rows_coef=tuple(rows_coef),
        cols_const=tuple(cols_const),
        cols_coef=tuple(cols_coef),
        center_const=(ar[:, None] * wc + ar[None, :]).reshape(-1),
        center_coef=coef(hc * wc, tile * wc, tile, tile * tile),
        buffer_rows=row,
    )
    if len(_GEOMETRY_CACHE) > 64:
        _GEOMETRY_CACHE.clear()
    _GEOMETRY_CACHE[key] = geo
    return geo


@dataclass(frozen=True)
class TilePlan:
    """Active tiles of one mask and the flat indices the executor gathers and scatters with.

    Row layouts: the ACTIVATION is (B * Hc * Wc, C) channels-last (Hc, Wc = H, W rounded up to
    the tile); the BUFFER is the per-stride padded maps (B, Hc/s + 2, Wc/s + 2) of all strides
    stacked, (buffer_rows, channels). Tile pixels are ordered tile-major, then row-major.

    tiles: (N, 3) int64 [b, tile_row, tile_col] of the N active tiles.
    center: (N * tile^2,) activation rows of the active tiles' pixels.
    rows: (R,) buffer rows of the active tiles' pixels at every stride, R = sum_s N (tile/s)^2.
    cols: (R * 9,) buffer rows of each of those pixels' 3x3 neighbourhoods (im2col gather).
    mask_full: (N * tile^2, 1) mask at ``center``; mask_rows: (R, 1) mask at each stride
        (max-pooled, as :func:`pad_sim.agents.blocks.mask_at_scale`).
    splits: (start, stop) of each stride's rows in ``rows``.
    """

    geometry: _Geometry
    tiles: torch.Tensor
    center: torch.Tensor
    rows: torch.Tensor
    cols: torch.Tensor
    mask_full: torch.Tensor
    mask_rows: torch.Tensor
    splits: tuple[tuple[int, int], ...]

    @property
    def num_active(self) -> int:
        return int(self.tiles.shape[0])

    @property
    def num_tiles(self) -> int:
        g = self.geometry
        return g.batch * (g.padded_height // g.tile) * (g.padded_width // g.tile)

    @property
    def active_fraction(self) -> float:
        """Active tiles / all tiles (partial edge tiles count as tiles)."""
        return self.num_active / self.num_tiles


def _check_mask(mask: torch.Tensor) -> None:
    if mask.dim() != 4 or mask.shape[1] != 1:
        raise ValueError(f"mask must be (B, 1, H, W), got {tuple(mask.shape)}")
    if mask.shape[-2] % max(SCALES) or mask.shape[-1] % max(SCALES):
        raise ValueError(
            f"mask H and W must be divisible by {max(SCALES)}, got {tuple(mask.shape[-2:])}"
        )


def _tile_activity(mask: torch.Tensor, tile: int) -> torch.Tensor:
    """(B, 1, H, W) mask -> (B, ceil(H/tile), ceil(W/tile)) bool: any non-zero pixel."""
    return F.max_pool2d(mask.ne(0).to(torch.float32), tile, ceil_mode=True)[:, 0] > 0


def active_tile_fraction(mask: torch.Tensor, tile: int = DEFAULT_TILE) -> float:
    """Fraction of ``tile x tile`` tiles of a (B, 1, H, W) mask with any non-zero pixel."""
    _check_mask(mask)
    SparseConfig(tile=tile)
    return float(_tile_activity(mask, tile).float().mean())


@torch.no_grad()
def make_plan(
    mask: torch.Tensor, tile: int = DEFAULT_TILE, scales: tuple[int, ...] = SCALES
) -> TilePlan:
    """Reduce a (B, 1, H, W) mask to active tiles and precompute all gather/scatter indices.

    Cost is one pass over the (one-channel) mask to find the active tiles, then work in
    proportion to the active tiles only.
    """
    _check_mask(mask)
    SparseConfig(tile=tile)
    if tile % max(scales):
        raise ValueError(f"tile {tile} must be divisible by every stride {scales}")
    b_, _, h, w = mask.shape
    geo = _geometry(b_, h, w, tile, tuple(scales), mask.device)
    hc, wc = geo.padded_height, geo.padded_width
    tiles = _tile_activity(mask, tile).nonzero()  # (N, 3) [b, tile_row, tile_col]
    n = tiles.shape[0]
    m = mask if (hc, wc) == (h, w) else F.pad(mask, (0, wc - w, 0, hc - h))
    center = torch.addmm(geo.center_const, tiles, geo.center_coef).view(-1)  # (N * tile^2,)
    mask_full = m.reshape(-1).index_select(0, center)
    mt = mask_full.view(n, tile, tile)
    rows, cols, mrows, splits = [], [], [], []
    start = 0
    for k, s in enumerate(scales):
        t = tile // s
        rows.append(torch.addmm(geo.rows_const[k], tiles, geo.rows_coef[k]).view(-1))
        cols.append(torch.addmm(geo.cols_const[k], tiles, geo.cols_coef[k]).view(-1))
        mrows.append(mt if s == 1 else mt.view(n, t, s, t, s).amax(dim=(2, 4)))
        splits.append((start, start + n * t * t))
        start += n * t * t
    return TilePlan(
        geometry=geo,
        tiles=tiles,
        center=center,
        rows=torch.cat(rows),
        cols=torch.cat(cols),
        mask_full=mask_full[:, None],
        mask_rows=torch.cat([r.reshape(-1) for r in mrows])[:, None],
        splits=tuple(splits),
    )


# --------------------------------------------------------------------------------------------
# Execution.


class _Buffer:
    """A reusable zero-initialised (rows, channels) buffer that remembers which rows are dirty."""

    def __init__(self, rows: int, channels: int, like: torch.Tensor) -> None:
        self.data = torch.zeros(rows, channels, dtype=like.dtype, device=like.device)
        self.plan: TilePlan | None = None

    def use(self, plan: TilePlan) -> torch.Tensor:
        """Make the buffer zero everywhere except (soon overwritten) ``plan.rows``."""
        if self.plan is not plan:
            if self.plan is not None and self.plan.rows.numel():
                self.data.index_fill_(0, self.plan.rows, 0)
            self.plan = plan
        return self.data


class _Workspace:
    """Per-(plan, C, Cb) scratch tensors and their views, allocated once and reused."""

    def __init__(self, plan: TilePlan, c: int, cb: int, like: torch.Tensor) -> None:
        n, tile, total = plan.num_active, plan.geometry.tile, plan.rows.shape[0]
        kw = {"dtype": like.dtype, "device": like.device}
        self.plan = plan
        self.stage = torch.empty(total, c, **kw)  # layer-1 inputs, every stride
        lo, hi = plan.splits[0]
        self.xa = self.stage[lo:hi]  # (N * tile^2, C)
        # (N, C, tile, tile) views of channels-last tile stacks (what avg_pool2d reads/writes).
        self.xa_nchw = self.xa.view(n, tile, tile, c).permute(0, 3, 1, 2)
        self.pooled = [
            self.stage[lo:hi].view(n, tile // s, tile // s, c).permute(0, 3, 1, 2)
            for s, (lo, hi) in zip(plan.geometry.scales[1:], plan.splits[1:], strict=True)
        ]
        self.h = torch.empty(total, cb, **kw)
        # im2col in chunks of at most CHUNK_ROWS output rows, so that the gathered columns are
        # still in cache when the GEMM reads them; a chunk may span several strides.
        step = min(total, CHUNK_ROWS)
        self.cols_in = torch.empty(step * 9, c, **kw)
        self.cols_mid = torch.empty(step * 9, cb, **kw)
        self.chunks: list[tuple[torch.Tensor, int, list[tuple[int, int, int, torch.Tensor]]]] = []
        for start in range(0, total, step):
            stop = min(start + step, total)
            pieces = []
            for k, (lo, hi) in enumerate(plan.splits):
                a, b = max(lo, start), min(hi, stop)
                if a < b:
                    pieces.append((k, a - start, b - start, self.h[a:b]))
            self.chunks.append((plan.cols[start * 9 : stop * 9], stop - start, pieces))
        self.h_parts = [self.h[lo:hi] for lo, hi in plan.splits]


class BlockSparseExecutor:
    """Runs folded blocks on tile plans, reusing pre-padded buffers across calls.

    One executor per model (not thread-safe: the buffers are shared state). Buffers are kept
    per shape; scratch workspaces for the most recent plans only.
    """

    def __init__(self) -> None:
        self._buffers: dict[tuple, _Buffer] = {}
        self._workspaces: dict[tuple, _Workspace] = {}

    def _buffer(self, plan: TilePlan, channels: int, like: torch.Tensor, slot: int) -> torch.Tensor:
        key = (plan.geometry.buffer_rows, channels, like.dtype, str(like.device), slot)
        buf = self._buffers.get(key)
        if buf is None:
            buf = self._buffers[key] = _Buffer(plan.geometry.buffer_rows, channels, like)
        return buf.use(plan)

    def _workspace(self, plan: TilePlan, c: int, cb: int, like: torch.Tensor) -> _Workspace:
        key = (c, cb, like.dtype, str(like.device))
        ws = self._workspaces.get(key)
        if ws is None or ws.plan is not plan:
            ws = self._workspaces[key] = _Workspace(plan, c, cb, like)
        return ws

    @staticmethod
    def _conv(
        src: torch.Tensor,
        cols: torch.Tensor,
        weights: tuple[torch.Tensor, ...],
        biases: tuple[torch.Tensor, ...],
        ws: _Workspace,
    ) -> None:
        """``ws.h = conv3x3(src)`` on the plan's rows: gather 3x3 neighbourhoods, GEMM."""
        cin = src.shape[1]
        for index, n, pieces in ws.chunks:
            torch.index_select(src, 0, index, out=cols[: n * 9])
            mat = cols[: n * 9].view(n, 9 * cin)
            for k, a, b, h in pieces:
                torch.addmm(biases[k], mat[a:b], weights[k], out=h)

    @torch.no_grad()
    def run_block(self, fb: FoldedBlock, plan: TilePlan, act: torch.Tensor) -> None:
        """In place: ``act[center] += A * F(x * A)`` on the active tiles.

        act: (B * Hc * Wc, C) channels-last activation in the plan's row layout.
        """
        n = plan.num_active
        if n == 0:
            return
        c, cb, tile = fb.channels, fb.branch_channels, plan.geometry.tile
        if fb.scales != plan.geometry.scales:
            raise ValueError(f"block strides {fb.scales} != plan strides {plan.geometry.scales}")
        buf_in = self._buffer(plan, c, act, 0)
        buf_mid = self._buffer(plan, cb, act, 1)
        ws = self._workspace(plan, c, cb, act)
        # Layer-1 inputs at every stride: x * A on the tiles, average-pooled per tile.
        torch.mul(act.index_select(0, plan.center), plan.mask_full, out=ws.xa)
        for s, pooled in zip(fb.scales[1:], ws.pooled, strict=True):
            pooled.copy_(F.avg_pool2d(ws.xa_nchw, s))
        buf_in.index_copy_(0, plan.rows, ws.stage)
        # Two 3x3 conv-BN-ReLU layers per branch: gather 3x3 neighbourhoods (im2col by flat
        # index), one GEMM per branch, ReLU and mask on the tile rows, scatter.
        self._conv(buf_in, ws.cols_in, fb.conv1, fb.bias1, ws)
        ws.h.relu_().mul_(plan.mask_rows)
        buf_mid.index_copy_(0, plan.rows, ws.h)
        self._conv(buf_mid, ws.cols_mid, fb.conv2, fb.bias2, ws)
        ws.h.relu_().mul_(plan.mask_rows)
        # 1x1 fuse at each branch's stride, broadcast-added to the full-resolution tiles
        # (equal to nearest-upsampling, concatenating and fusing).
        y = torch.addmm(fb.fuse_bias, ws.h_parts[0], fb.fuse[0])  # (N * tile^2, C)
        for s, w, h in zip(fb.scales[1:], fb.fuse[1:], ws.h_parts[1:], strict=True):
            t = tile // s
            y.view(n, t, s, t, s, c).add_(torch.mm(h, w).view(n, t, 1, t, 1, c))
        act.index_add_(0, plan.center, y.mul_(plan.mask_full))


def _to_activation(x: torch.Tensor, geo: _Geometry) -> torch.Tensor:
    """(B, C, H, W) -> a fresh (B * Hc * Wc, C) channels-last copy (zero-extended to tiles)."""
    b, c, h, w = x.shape
    hc, wc = geo.padded_height, geo.padded_width
    if (hc, wc) == (h, w):
        return x.permute(0, 2, 3, 1).clone(memory_format=torch.contiguous_format).view(-1, c)
    act = x.new_zeros(b, hc, wc, c)
    act[:, :h, :w].copy_(x.permute(0, 2, 3, 1))
    return act.view(-1, c)


def _from_activation(act: torch.Tensor, geo: _Geometry, c: int) -> torch.Tensor:
    """Inverse of :func:`_to_activation`: (B, C, H, W) in channels_last memory format."""
    hc, wc = geo.padded_height, geo.padded_width
    out = act.view(geo.batch, hc, wc, c).permute(0, 3, 1, 2)
    if (hc, wc) == (geo.height, geo.width):
        return out
    return out[:, :, : geo.height, : geo.width].contiguous(memory_format=torch.channels_last)


def _check_input(x: torch.Tensor, mask: torch.Tensor, channels: int) -> None:
    if x.dim() != 4 or x.shape[1] != channels:
        raise ValueError(f"x must be (B, {channels}, H, W), got {tuple(x.shape)}")
    _check_mask(mask)
    if mask.shape[0] != x.shape[0] or mask.shape[-2:] != x.shape[-2:]:
        raise ValueError(
            f"mask {tuple(mask.shape)} does not match x {tuple(x.shape)} (need (B, 1, H, W))"
        )


@torch.no_grad()
def sparse_block_forward(
    block: CrossScaleBlock,
    x: torch.Tensor,
    mask: torch.Tensor,
    *,
    tile: int = DEFAULT_TILE,
    executor: BlockSparseExecutor | None = None,
) -> torch.Tensor:
    """Block-sparse ``block(x, mask)`` for one eval-mode block (folds weights every call).

    x: (B, C, H, W); mask: (B, 1, H, W). Returns (B, C, H, W) (channels_last memory format).
    """
    fb = fold_block(block)
    _check_input(x, mask, fb.channels)
    plan = make_plan(mask.to(x.dtype), tile, fb.scales)
    act = _to_activation(x, plan.geometry)
    (executor or BlockSparseExecutor()).run_block(fb, plan, act)
    return _from_activation(act, plan.geometry, fb.channels)


class SparseBackbone:
    """Inference runner for a sequence of gated blocks, sparse or dense per block.

    blocks: eval-mode :class:`CrossScaleBlock` s applied in order (``x = block(x, mask)``).
    Weights are folded (BatchNorm into conv weight and bias) at construction and re-folded
    automatically when any parameter or buffer of the blocks changed since (in-place version
    counter or storage, e.g. ``load_state_dict`` or ``.to(device)``). A block runs block-sparse
    when its mask's active-tile fraction is at most ``config.break_even``, else dense and
    masked (``block(x, mask)``). Training must use the blocks directly; calling this with a
    block in training mode raises. ``last_modes`` records the choice per block.
    """

    def __init__(
        self, blocks: Sequence[CrossScaleBlock], *, config: SparseConfig | None = None
    ) -> None:
        self.blocks = list(blocks)
        if not self.blocks:
            raise ValueError("SparseBackbone needs at least one block")
        self.config = config or SparseConfig()
        self.executor = BlockSparseExecutor()
        self.last_modes: tuple[str, ...] = ()
        self.refresh()

    def refresh(self) -> None:
        """Re-fold the blocks' weights (done automatically when they change)."""
        self._folded = [fold_block(b) for b in self.blocks]
        self._tensors = [t for b in self.blocks for t in (*b.parameters(), *b.buffers())]
        self._versions = self._weights_key()

    def _weights_key(self) -> tuple[int, ...]:
        # In-place writes (optimizer steps, load_state_dict's copy_) bump _version; moving the
        # module (.to / .cuda / .half) swaps every storage, so one data_ptr catches it.
        return (self._tensors[0].data_ptr(), *(t._version for t in self._tensors))

    @torch.no_grad()
    def __call__(
        self, x: torch.Tensor, mask: torch.Tensor | Sequence[torch.Tensor]
    ) -> torch.Tensor:
        """x: (B, C, H, W); mask: one (B, 1, H, W) mask for every block, or one per block."""
        if any(b.training for b in self.blocks):
            raise ValueError("SparseBackbone is inference-only: call .eval() on the blocks")
        if self._weights_key() != self._versions:
            self.refresh()
        masks = [mask] * len(self.blocks) if isinstance(mask, torch.Tensor) else list(mask)
        if len(masks) != len(self.blocks):
            raise ValueError(f"got {len(masks)} masks for {len(self.blocks)} blocks")
        tile = self.config.tile
        plans: dict[int, tuple[torch.Tensor, TilePlan]] = {}
        modes: list[str] = []
        dense: torch.Tensor | None = x
        act: torch.Tensor | None = None
        geo: _Geometry | None = None
        for block, fb, m in zip(self.blocks, self._folded, masks, strict=True):
            cached = plans.get(id(m))  # the same mask tensor shares one plan
            if cached is None:
                _check_input(x, m, fb.channels)
                mc = m.to(dtype=x.dtype)
                cached = plans[id(m)] = (mc, make_plan(mc, tile, fb.scales))
            m, plan = cached
            if plan.active_fraction <= self.config.break_even:
                if act is None:
                    geo = plan.geometry
                    act = _to_activation(dense, geo)
                    dense = None
                self.executor.run_block(fb, plan, act)
                modes.append("sparse")
            else:
                if dense is None:
                    dense = _from_activation(act, geo, fb.channels)
                    act = None
                dense = block(dense, m)
                modes.append("dense")
        self.last_modes = tuple(modes)
        return dense if act is None else _from_activation(act, geo, self._folded[-1].channels)


# --------------------------------------------------------------------------------------------
# FLOP accounting (multiply-adds x 2; BN/ReLU/pool/elementwise ignored).


def block_flops(
    block: CrossScaleBlock, mask: torch.Tensor | None = None, *, tile: int | None = None
) -> float:
    """FLOPs (2 x multiply-adds) of one block's convolutions for a (B, 1, H, W) mask.

    mask None: dense (needs ``tile`` None and is then per sample of a 1 x H x W map: pass
    ``torch.ones`` instead for a shape). tile None: the theoretical masked count, only output
    locations active in each layer's mask (as the paper counts). tile given: what the
    block-sparse executor computes (every pixel of every active tile at every stride; the
    fuse slice of a branch is applied at that branch's stride).
    """
    if mask is None:
        raise ValueError("pass a mask (torch.ones(B, 1, H, W) for the dense count)")
    _check_mask(mask)
    c, cb = block.channels, block.branch_channels
    total = 0.0
    if tile is None:
        active = mask.ne(0).to(torch.float32)
        for branch in block.branches:
            s = branch.scale
            px = float((active if s == 1 else F.max_pool2d(active, s)).sum())
            total += px * 9 * cb * (c + cb)
        total += float(active.sum()) * len(block.branches) * cb * c
    else:
        n = float(_tile_activity(mask, tile).sum())
        for branch in block.branches:
            px = n * (tile // branch.scale) ** 2
            total += px * (9 * cb * (c + cb) + cb * c)
    return 2.0 * total
