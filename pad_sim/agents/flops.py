"""Mask-aware backbone FLOPs and sparsity (paper Table I "Backbone FLOPs").

Convention (one, used by every agent and every benchmark record):

- **2 FLOPs per multiply-add.** A conv layer costs ``2 * C_out * (C_in / groups) * k_h * k_w``
  FLOPs per output location it computes. Batch norm, ReLU, pooling, upsampling, the residual
  add and the mask multiplies are ignored (not multiply-adds). This is exactly what
  ``torch.utils.flop_counter.FlopCounterMode`` counts for a dense forward (tested).
- **Backbone** = what produces the 1/4-resolution features the headers read: for
  ``backbone="cross-scale"`` the stem conv, the ``depth`` gated cross-scale blocks and the
  stride-2 down conv; for ``backbone="nmp"`` the five NMP blocks. Headers are not counted (as in
  the paper). The mask generator (attention U-Net, VehicleSegNet) is NOT part of the backbone
  count either (the paper's vehicle mask likewise excludes its PSPNet); :func:`mask_net_flops`
  reports it separately so the extra cost of producing a mask is never hidden.
- **Masks.** Ungated layers (stem, down conv, NMP) are dense. A gated layer (every conv inside a
  CrossScaleBlock) at branch stride ``s`` counts ``dense FLOPs x active fraction`` of its output
  grid, where the active set is the 1/2-resolution mask max-pooled by ``s`` (as
  :func:`pad_sim.agents.blocks.mask_at_scale`) and then, with ``halo=True`` (default), DILATED by
  the conv's radius ``r = dilation * (k // 2)`` (1 for the 3x3 convs, 0 for the 1x1 fuse): the
  ring of halo locations a block-sparse executor gathers around each active tile is counted as
  computed. That makes the count a slight over-estimate of an exact sparse conv (``halo=False``
  counts active outputs only) and never an under-estimate. A full mask gives the dense count.
- FLOPs are **per sample** (mean over the mask's batch).

``sparsity(mask) = 1 - mean(mask)`` over the 1/2-resolution mask (0 for dense).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from pad_sim.agents.blocks import CrossScaleBlock, mask_at_scale


@dataclass(frozen=True)
class ConvRecord:
    """One conv layer of a backbone as the FLOP counter sees it."""

    name: str
    flops_per_location: float
    """2 * C_out * C_in / groups * k_h * k_w."""
    out_hw: tuple[int, int]
    gate_scale: int | None
    """Stride of the mask this layer is gated by (None: ungated, dense)."""
    radius: int
    """Halo radius of the conv: dilation * (k // 2)."""

    @property
    def dense_flops(self) -> float:
        return self.flops_per_location * self.out_hw[0] * self.out_hw[1]


def _gate_scales(backbone: nn.Module) -> dict[nn.Module, int]:
    """Conv modules inside CrossScaleBlocks -> the stride of the mask gating their output."""
    scales: dict[nn.Module, int] = {}
    for blk in backbone.modules():
        if isinstance(blk, CrossScaleBlock):
            for br in blk.branches:
                for m in br.modules():
                    if isinstance(m, nn.Conv2d):
                        scales[m] = br.scale
            scales[blk.fuse] = 1
    return scales


def conv_records(model: nn.Module) -> list[ConvRecord]:
    """The backbone's conv layers with their output sizes (one dry forward, cached on ``model``).

    ``model`` is an :class:`~pad_sim.agents.sanmp.SANMP` (its ``.backbone`` and ``.config``).
    """
    cached = getattr(model, "_pad_conv_records", None)
    if cached is not None:
        return cached
    backbone: nn.Module = model.backbone
    cfg = model.config
    scales = _gate_scales(backbone)
    names = {m: n for n, m in backbone.named_modules()}
    records: list[ConvRecord] = []

    def hook(mod: nn.Conv2d, _inp: tuple, out: torch.Tensor) -> None:
        kh, kw = mod.kernel_size
        per = 2.0 * mod.out_channels * (mod.in_channels // mod.groups) * kh * kw
        radius = max(mod.dilation[0] * (kh // 2), mod.dilation[1] * (kw // 2))
        records.append(ConvRecord(names[mod], per, tuple(out.shape[-2:]), scales.get(mod), radius))

    handles = [
        m.register_forward_hook(hook) for m in backbone.modules() if isinstance(m, nn.Conv2d)
    ]
    was_training = backbone.training
    try:
        backbone.eval()  # no BN statistics update from the dry run
        p = next(backbone.parameters())
        with torch.no_grad():
            backbone(
                torch.zeros(1, cfg.in_channels, *cfg.grid.shape, dtype=p.dtype, device=p.device)
            )
    finally:
        backbone.train(was_training)
        for h in handles:
            h.remove()
    object.__setattr__(model, "_pad_conv_records", records)
    return records


def _active_fraction(mask: torch.Tensor, scale: int, radius: int) -> float:
    m = mask_at_scale(mask.float(), scale)
    if radius > 0:
        m = F.max_pool2d(m, 2 * radius + 1, stride=1, padding=radius)
    return float(m.mean())


def backbone_flops(model: nn.Module, mask: torch.Tensor | None, *, halo: bool = True) -> float:
    """Backbone FLOPs per sample for ``mask`` ``(B, 1, H/2, W/2)`` (or ``(H/2, W/2)``) in {0, 1}
    or None (dense). See the module docstring for the convention."""
    records = conv_records(model)
    if mask is not None:
        mask = torch.as_tensor(mask)
        if mask.ndim == 2:
            mask = mask[None, None]
        want = tuple(model.config.half_shape)
        if mask.ndim != 4 or mask.shape[1] != 1 or tuple(mask.shape[-2:]) != want:
            raise ValueError(
                f"backbone_flops: mask must be (B, 1, {want[0]}, {want[1]}), got "
                f"{tuple(mask.shape)}"
            )
        mask = mask.detach()
    total = 0.0
    fractions: dict[tuple[int, int], float] = {}
    for r in records:
        if r.gate_scale is None or mask is None:
            total += r.dense_flops
            continue
        key = (r.gate_scale, r.radius if halo else 0)
        if key not in fractions:
            fractions[key] = _active_fraction(mask, *key)
        total += r.dense_flops * fractions[key]
    return total


def dense_backbone_flops(model: nn.Module) -> float:
    """Backbone FLOPs per sample without a mask (equals FlopCounterMode on ``model.backbone``)."""
    return backbone_flops(model, None)


def mask_net_flops(model: nn.Module) -> float:
    """FLOPs per sample of the network producing the mask (attention U-Net or VehicleSegNet;
    0 for dense / road / proximity), counted with FlopCounterMode (same 2-per-MAC convention)."""
    cfg = model.config
    net = model.attention if model.attention is not None else model.vehicle_net
    if net is None:
        return 0.0
    p = next(model.parameters())
    if net is model.attention:
        x = torch.zeros(1, cfg.width, *cfg.half_shape, dtype=p.dtype, device=p.device)
    else:
        x = torch.zeros(1, cfg.lidar_channels, *cfg.grid.shape, dtype=p.dtype, device=p.device)
    return _counted_flops(net, x)


def _counted_flops(net: nn.Module, *inputs: Any) -> float:
    """FlopCounterMode's FLOPs of ``net(*inputs)`` in eval mode without grad (its training mode
    restored after)."""
    from torch.utils.flop_counter import FlopCounterMode

    was_training = net.training
    try:
        net.eval()
        with torch.no_grad(), FlopCounterMode(display=False) as fc:
            net(*inputs)
    finally:
        net.train(was_training)
    return float(fc.get_total_flops())


def sparsity(mask: torch.Tensor | None) -> float:
    """``1 - mean(mask)`` (0.0 for None = dense)."""
    if mask is None:
        return 0.0
    return 1.0 - float(torch.as_tensor(mask).float().mean())


def planning_header_flops(model: nn.Module) -> float:
    """FLOPs per sample of the planning header (the one header an own-cost plan runs), counted
    with FlopCounterMode on zero features (same 2-per-MAC convention); the same for every mask,
    since the header runs on every 1/4-resolution cell."""
    cfg = model.config
    p = next(model.parameters())
    feats = torch.zeros(1, cfg.feature_width, *cfg.head_shape, dtype=p.dtype, device=p.device)
    ego = torch.zeros(1, 2, dtype=p.dtype, device=p.device) if cfg.plan_ego else None
    return _counted_flops(model.planning, feats, ego, None)


@dataclass(frozen=True)
class DenseCandidate:
    """A dense cross-scale model of reduced width or depth, and its FLOPs per own-cost plan."""

    kind: str
    """``"width"`` (``width`` and ``branch_width`` reduced together, depth kept) or ``"depth"``."""
    width: int
    branch_width: int
    depth: int
    gflops: float
    """Backbone + planning header GFLOPs per plan (dense: no mask net)."""

    @property
    def model_flags(self) -> list[str]:
        """The ``--model`` flags that build it (``python -m pad_sim.train``)."""
        return [f"--model width={self.width}", f"--model branch_width={self.branch_width}",
                f"--model depth={self.depth}"]


def dense_candidates(config: Any) -> list[DenseCandidate]:
    """The reduced dense models of issue 30's equal-compute controls, from ``config`` (a
    ModelConfig; its mask is replaced by none): every ``width`` from 4 up to the config's
    with ``branch_width = width * config.branch_width / config.width`` (halves rounded up, at
    least 1) at the config's depth, and every ``depth`` from 0 up to the config's at its width."""
    import dataclasses

    from pad_sim.agents.sanmp import SANMP

    base = dataclasses.replace(config, mask="none", attention_tile=1, attention_keep=0.0)
    ratio = base.branch_width / base.width
    shapes = [("width", w, max(1, int(w * ratio + 0.5)), base.depth)  # halves round up
              for w in range(4, base.width + 1)]
    shapes += [("depth", base.width, base.branch_width, d) for d in range(0, base.depth + 1)]
    out = []
    for kind, w, bw, d in shapes:
        model = SANMP(config=dataclasses.replace(base, width=w, branch_width=bw, depth=d))
        total = dense_backbone_flops(model) + planning_header_flops(model)
        out.append(DenseCandidate(kind=kind, width=w, branch_width=bw, depth=d,
                                  gflops=total / 1e9))
    return out


def nearest_dense(candidates: list[DenseCandidate], target_gflops: float, kind: str
                  ) -> DenseCandidate:
    """The candidate of ``kind`` whose GFLOPs are nearest ``target_gflops`` (ties: the larger)."""
    pool = [c for c in candidates if c.kind == kind]
    if not pool:
        raise ValueError(f"nearest_dense: no candidate of kind {kind!r}")
    return min(pool, key=lambda c: (abs(c.gflops - target_gflops), -c.gflops))
