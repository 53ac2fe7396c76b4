"""SA-NMP's attention: a small U-Net giving one logit per 1/2-resolution location, binarised by a
Gumbel-sigmoid with the straight-through estimator (paper Section III-B).

Binary attention (paper eqs. 4-8), with ``z`` the U-Net logit at a location:

    pi      = sigmoid(z)
    alpha0  = log pi       + g0        log pi       = logsigmoid(z)   (stable for any z)
    alpha1  = log (1 - pi) + g1        log (1 - pi) = logsigmoid(-z)
    A       = 1 if alpha0 >= alpha1 else 0                           (forward: exactly binary)
    A~      = exp(alpha0/K) / (exp(alpha0/K) + exp(alpha1/K)) = sigmoid((alpha0 - alpha1) / K)

``g = -log(-log u)``, ``u ~ Uniform(0, 1)``, drawn in float32 whatever the logits' dtype. The
straight-through estimator uses ``A`` in the forward pass and the gradient of ``A~`` in the
backward pass. Since ``g0 - g1`` is standard logistic noise, ``P(A = 1) = sigmoid(z)``. At
inference (``training=False``) the mask is deterministic: ``A = [z >= 0]`` (the noise-free
comparison ``alpha0 >= alpha1``).

Noise scale ``s`` (``noise_scale``; 1 = the paper's sampler): ``alpha_i = log pi_i + s g_i``,
so ``P(A = 1) = sigmoid(z / s)``, and ``s = 0`` gives exactly the inference mask ``[z >= 0]`` in
the forward pass while the backward pass keeps the relaxation's gradient, d sigmoid(z/K) / dz.
Training anneals ``s`` towards 0 (``pad_sim.train.loop``) because a model that only ever saw
sampled masks is evaluated on thresholded ones: locations with ``z`` slightly below 0 are on in
training a good share of the time and always off at inference, and the sparsity loss pushes many
logits just below 0 (the measured gap: docs/paper_deviations.md).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from pad_sim.agents.blocks import ConvBNReLU

_EPS = 1e-10  # keeps log(-log u) finite; float32 has resolution to spare at this size


def gumbel_noise(
    shape: torch.Size | tuple[int, ...],
    *,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Two independent standard Gumbel samples ``(g0, g1)`` of ``shape``, float32.

    Drawn as ONE ``torch.rand((2, *shape))`` call (g0 = first half), so a test that seeds a
    generator the same way reproduces the exact noise :func:`gumbel_sigmoid` used.
    """
    u = torch.rand((2, *shape), generator=generator, device=device, dtype=torch.float32)
    u = u.clamp(_EPS, 1.0 - 1e-7)
    g = -torch.log(-torch.log(u))
    return g[0], g[1]


def gumbel_sigmoid(
    logits: torch.Tensor,
    *,
    temperature: float,
    hard: bool = True,
    generator: torch.Generator | None = None,
    training: bool,
    noise_scale: float = 1.0,
    tile: int = 1,
) -> torch.Tensor:
    """Binary attention from logits ``z`` (any shape), see the module docstring.

    training=True: Gumbel noise; ``hard=True`` returns the straight-through mask (forward values
    exactly 0.0 / 1.0, gradient of ``sigmoid((alpha0 - alpha1) / K)``); ``hard=False`` returns
    the soft relaxation itself. training=False: the deterministic threshold ``z >= 0``.
    ``noise_scale`` multiplies the Gumbel noise (see the module docstring; 0 = no noise).
    ``tile > 1`` draws one noise pair per ``tile x tile`` block of the last two dimensions and
    spreads it over the block (:func:`expand_tiles`): with logits constant on each block (a
    tile mask's expanded logits) every cell of a block gets the same decision, and the block's
    gradient is the sum of its cells'.
    The result has the logits' dtype (0/1 are exact in bf16); the arithmetic runs in float32.
    """
    if not temperature > 0:
        raise ValueError(f"gumbel_sigmoid: temperature must be > 0, got {temperature}")
    if not noise_scale >= 0:
        raise ValueError(f"gumbel_sigmoid: noise_scale must be >= 0, got {noise_scale}")
    if not training:
        return (logits >= 0).to(logits.dtype)
    z = logits.float()
    shape = z.shape
    if tile != 1:
        if z.ndim < 2 or shape[-2] % tile or shape[-1] % tile:
            raise ValueError(f"gumbel_sigmoid: tile {tile} must divide the logits' last two "
                             f"dimensions, got shape {tuple(shape)}")
        shape = (*shape[:-2], shape[-2] // tile, shape[-1] // tile)
    g0, g1 = gumbel_noise(shape, generator=generator, device=z.device)
    g0, g1 = expand_tiles(g0, tile), expand_tiles(g1, tile)
    alpha0 = F.logsigmoid(z) + noise_scale * g0
    alpha1 = F.logsigmoid(-z) + noise_scale * g1
    soft = torch.sigmoid((alpha0 - alpha1) / temperature)
    if not hard:
        return soft.to(logits.dtype)
    binary = (alpha0 >= alpha1).to(torch.float32)
    # soft - soft.detach() is exactly 0.0 in the forward pass, so the values stay binary.
    return (binary + (soft - soft.detach())).to(logits.dtype)


def top_k_attention(
    logits: torch.Tensor,
    *,
    keep: float,
    temperature: float,
    training: bool,
    noise_scale: float = 1.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Binary attention with exactly ``k = ceil(keep * n)`` of each frame's ``n`` decisions on
    (``logits`` ``(B, ...)``: a frame per leading index; ``ModelConfig.attention_keep``).

    The decisions on are the ``k`` largest of ``y = z + s (g0 - g1)``: the logits plus the
    Gumbel-sigmoid's own logistic noise (``alpha0 - alpha1`` of the module docstring, ``s =
    noise_scale``, drawn as :func:`gumbel_noise`; none when ``training=False`` or ``s = 0``).
    The straight-through gradient is that of ``sigmoid((y - tau) / K)``, ``tau`` the midpoint
    between the ``k``-th and ``(k + 1)``-th largest ``y`` of the frame (held fixed), so a
    decision is pushed across the frame's own boundary instead of across 0. The sparsity is
    ``1 - k / n`` by construction, whatever the logits' scale: a mask that cannot empty (the
    Gumbel-sigmoid's threshold at 0 did, from random weights: docs/weights-v8.md). At
    inference the mask is the ``k`` largest logits (ties: ``torch.topk``'s order). The result
    has the logits' dtype; the arithmetic runs in float32. A stated deviation from the paper's
    threshold (docs/paper_deviations.md). ``keep = 1`` keeps every decision on (the start of a
    budget schedule, ``pad_sim.train.tasks.attention_keep``).
    """
    if not 0 < keep <= 1:
        raise ValueError(f"top_k_attention: keep must be in (0, 1], got {keep!r}")
    if not temperature > 0:
        raise ValueError(f"top_k_attention: temperature must be > 0, got {temperature}")
    if not noise_scale >= 0:
        raise ValueError(f"top_k_attention: noise_scale must be >= 0, got {noise_scale}")
    if logits.ndim < 2:
        raise ValueError(f"top_k_attention: logits must be (B, ...), got shape "
                         f"{tuple(logits.shape)}")
    y = logits.float()
    if training and noise_scale > 0:
        g0, g1 = gumbel_noise(y.shape, generator=generator, device=y.device)
        y = y + noise_scale * (g0 - g1)
    flat = y.flatten(1)
    n = flat.shape[1]
    k = keep_count(keep, n)
    top = flat.detach().topk(min(k + 1, n), dim=1)
    hard = torch.zeros_like(flat).scatter_(1, top.indices[:, :k], 1.0)
    if not training:
        return hard.view(logits.shape).to(logits.dtype)
    upper = top.values[:, k - 1]
    tau = (upper + top.values[:, k]) / 2 if k < n else upper - 1.0
    soft = torch.sigmoid((flat - tau[:, None]) / temperature)
    # soft - soft.detach() is exactly 0.0 in the forward pass, so the values stay binary.
    return (hard + (soft - soft.detach())).view(logits.shape).to(logits.dtype)


def keep_count(keep: float, n: int) -> int:
    """How many of ``n`` decisions :func:`top_k_attention` keeps on: ``ceil(keep * n)``, at
    least 1 and at most ``n``."""
    return min(n, max(1, math.ceil(keep * n - 1e-9)))


def expand_tiles(x: torch.Tensor, tile: int) -> torch.Tensor:
    """``(B, C, h, w)`` -> ``(B, C, h * tile, w * tile)``: each value repeated over its
    ``tile x tile`` block (nearest upsampling; the gradient of a block sums into its value)."""
    if tile == 1:
        return x
    return x.repeat_interleave(tile, dim=-2).repeat_interleave(tile, dim=-1)


def tile_values(x: torch.Tensor, tile: int) -> torch.Tensor:
    """The inverse of :func:`expand_tiles` on a map that is constant on each ``tile x tile``
    block: ``(B, C, h, w)`` -> ``(B, C, h / tile, w / tile)``, each block's value exactly (its
    max; the gradient reaches the block through one of its cells)."""
    if tile == 1:
        return x
    return F.max_pool2d(x, tile)


class AttentionUNet(nn.Module):
    """Small U-Net: two down / up stages with skip connections, one logit per input location,
    or per ``tile x tile`` block of locations.

    Input ``(B, in_channels, H, W)`` (SA-NMP feeds the stem features at 1/2 raster resolution);
    output ``(B, 1, H / tile, W / tile)`` logits: with ``tile = 1`` one per location (the
    paper's mask), otherwise the mean of the per-location logits over each block, so that the
    mask sampled from them switches whole blocks (``ModelConfig.attention_tile``; expand the
    block mask with :func:`expand_tiles`). H and W must be divisible by 4 and by ``tile``. The
    last layer's bias starts at ``init_logit`` (positive: the mask starts mostly on, so
    fine-tuning from dense weights begins near the dense model and the sparsity loss switches
    locations off).
    """

    def __init__(
        self, *, in_channels: int, width: int = 16, init_logit: float = 2.0, tile: int = 1
    ) -> None:
        super().__init__()
        if not isinstance(tile, int) or isinstance(tile, bool) or tile < 1:
            raise ValueError(f"AttentionUNet: tile must be a positive int, got {tile!r}")
        self.tile = tile
        w = width
        self.enc1 = ConvBNReLU(in_channels=in_channels, out_channels=w)  # H
        self.enc2 = ConvBNReLU(in_channels=w, out_channels=2 * w)  # H/2
        self.mid = ConvBNReLU(in_channels=2 * w, out_channels=2 * w)  # H/4
        self.dec2 = ConvBNReLU(in_channels=4 * w, out_channels=w)  # H/2, skip from enc2
        self.dec1 = ConvBNReLU(in_channels=2 * w, out_channels=w)  # H, skip from enc1
        self.out = nn.Conv2d(w, 1, 1)
        nn.init.normal_(self.out.weight, 0.0, 0.01)
        nn.init.constant_(self.out.bias, init_logit)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-2] % 4 or x.shape[-1] % 4:
            raise ValueError(f"AttentionUNet needs H, W divisible by 4, got {tuple(x.shape[-2:])}")
        if x.shape[-2] % self.tile or x.shape[-1] % self.tile:
            raise ValueError(f"AttentionUNet(tile={self.tile}) needs H, W divisible by the tile, "
                             f"got {tuple(x.shape[-2:])}")
        e1 = self.enc1(x)  # (B, w, H, W)
        e2 = self.enc2(F.max_pool2d(e1, 2))  # (B, 2w, H/2, W/2)
        m = self.mid(F.max_pool2d(e2, 2))  # (B, 2w, H/4, W/4)
        d2 = self.dec2(torch.cat([F.interpolate(m, scale_factor=2, mode="nearest"), e2], 1))
        d1 = self.dec1(torch.cat([F.interpolate(d2, scale_factor=2, mode="nearest"), e1], 1))
        logits = self.out(d1)  # (B, 1, H, W)
        return F.avg_pool2d(logits, self.tile) if self.tile > 1 else logits
