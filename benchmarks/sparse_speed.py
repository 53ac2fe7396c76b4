"""Backbone latency: dense masked vs block-sparse execution of SA-NMP's gated blocks.

The "backbone" here is the stack of ``depth`` gated CrossScaleBlocks at 1/2 raster resolution
(the part the attention mask switches; stem and down conv are dense either way). For each
sparsity (share of inactive mask pixels) it times, side by side in one run, one thread:

- ``dense``:    the blocks as SA-NMP runs them, ``x = block(x, mask)`` (eval mode, NCHW);
- ``dense_cl``: the same in channels_last memory format (a stronger dense baseline);
- ``sparse``:   :class:`pad_sim.agents.sparse.SparseBackbone`, always sparse, including the
  per-call mask -> tile plan reduction.

Calls are interleaved (dense, dense_cl, sparse, ... in rotating order) so load changes hit all
modes alike; the table shows medians over masks x repeats. Next to the measured time ratio it
prints the theoretical FLOP ratio (dense FLOPs / FLOPs of the active output locations, the
paper's count, 2 FLOPs per multiply-add) and the FLOP ratio of what the tile executor actually
computes. The speedup is against the FASTER dense baseline (conservative). It also sweeps the
active-tile fraction to measure the break-even used by ``SparseBackbone``
(:data:`pad_sim.agents.sparse.BREAK_EVEN_ACTIVE_TILE_FRACTION`).

Masks: synthetic clustered masks (Gaussian blobs around random centres, the top pixels kept
to hit the sparsity exactly, like a learned attention mask), a tile-granular mask at 95%
(whole tiles, 5% of them on, as ``ModelConfig.attention_tile`` masks are: the
``tile_mask_speedup_at_95`` line), and the real learned masks of a trained SA-NMP when
``agents/sa-nmp.toml`` and its weights exist (skipped with a message otherwise; ``--agent
sa-nmp@vK`` or ``--card CARD`` times another version's, the ``learned_mask_speedup`` line).

    python benchmarks/sparse_speed.py                       # the full sweep
    python benchmarks/sparse_speed.py --quick --out DIR     # fewer masks and repeats

Writes the curves to ``DIR/sparse_speed.png`` (``--out DIR``; default ``results/sparse_speed/``
in the checkout, which git ignores) and nothing else; the last line printed is
``backbone_speedup_at_95: <r>``.
"""

from __future__ import annotations

import copy
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

import pad_sim  # noqa: F401  (registers PAD-v0)
from pad_sim.agents import make_agent
from pad_sim.agents.blocks import CrossScaleBlock
from pad_sim.agents.model_config import ModelConfig
from pad_sim.agents.sparse import (
    BREAK_EVEN_ACTIVE_TILE_FRACTION,
    DEFAULT_TILE,
    SparseBackbone,
    SparseConfig,
    active_tile_fraction,
    block_flops,
)
from pad_sim.cli_args import parse
from pad_sim.config import REPO_ROOT as REPO

SPARSITIES = (0.0, 0.5, 0.75, 0.9, 0.95, 0.99)


@dataclass(frozen=True)
class Args:
    """Command line (``--name value``)."""

    quick: bool = False
    """Fewer masks and repeats, coarser break-even sweep: under a minute."""
    height: int = 0
    """Feature-map height [px]; 0 = SA-NMP default (ModelConfig half_shape)."""
    width: int = 0
    """Feature-map width [px]; 0 = SA-NMP default."""
    channels: int = 0
    """Block channels; 0 = SA-NMP default width."""
    branch_channels: int = 0
    """Branch channels; 0 = SA-NMP default branch_width."""
    depth: int = 0
    """Number of gated blocks; 0 = SA-NMP default depth."""
    tile: int = DEFAULT_TILE
    """Tile edge at block resolution [px]."""
    masks: int = 0
    """Masks per sparsity (0 = 6, quick 3)."""
    repeats: int = 0
    """Timed calls per mask and mode (0 = 15, quick 6)."""
    threads: int = 1
    """torch.set_num_threads."""
    seed: int = 0
    device: str = "cpu"
    """torch device (the same code path runs on cuda)."""
    out: str = ""
    """Folder for ``sparse_speed.png`` (empty: ``results/sparse_speed`` in the checkout)."""
    agent: str = "sa-nmp"
    """The trained agent whose masks are timed (``NAME`` or ``NAME@vK``)."""
    card: str = ""
    """A card TOML to load that agent from instead (e.g. a chain's export); empty: its card."""


def parse_args(argv: list[str] | None = None) -> Args:
    return parse(Args, argv, prog="python benchmarks/sparse_speed.py")


def sanmp_defaults() -> tuple[int, int, int, int, int]:
    """(H/2, W/2, width, branch_width, depth) of SA-NMP's default ModelConfig."""
    c = ModelConfig(in_channels=16)  # in_channels does not shape the blocks
    h, w = c.half_shape
    return h, w, c.width, c.branch_width, c.depth


def random_blocks(c: int, cb: int, depth: int, seed: int, device: str) -> list[CrossScaleBlock]:
    """Random weights and non-trivial BatchNorm statistics, eval mode."""
    g = torch.Generator().manual_seed(seed)
    blocks = []
    for _ in range(depth):
        b = CrossScaleBlock(channels=c, branch_channels=cb)
        with torch.no_grad():
            for m in b.modules():
                if isinstance(m, nn.Conv2d):
                    m.weight.copy_(
                        torch.randn(m.weight.shape, generator=g) / m.weight[0].numel() ** 0.5
                    )
                elif isinstance(m, nn.BatchNorm2d):
                    n = m.num_features
                    m.running_mean.copy_(torch.randn(n, generator=g) * 0.3)
                    m.running_var.copy_(torch.rand(n, generator=g) + 0.5)
        blocks.append(b.eval().to(device))
    return blocks


def clustered_mask(h: int, w: int, sparsity: float, rng: np.random.Generator) -> np.ndarray:
    """(h, w) float32 0/1: blobs around 2-5 random centres; exactly round((1-s) h w) on."""
    yy, xx = np.mgrid[0:h, 0:w]
    field = np.zeros((h, w))
    for _ in range(rng.integers(2, 6)):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        sy, sx = rng.uniform(2.0, 8.0, size=2)
        field = np.maximum(field, np.exp(-0.5 * (((yy - cy) / sy) ** 2 + ((xx - cx) / sx) ** 2)))
    k = int(round((1.0 - sparsity) * h * w))
    out = np.zeros(h * w, np.float32)
    out[np.argsort(-(field.ravel() + 1e-9 * rng.random(h * w)))[:k]] = 1.0
    return out.reshape(h, w)


def tile_mask(h: int, w: int, tile: int, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """(h, w) mask with round(fraction * tiles) whole tiles on, grown around a random centre."""
    ny, nx = -(-h // tile), -(-w // tile)
    k = int(round(fraction * ny * nx))
    ty, tx = np.mgrid[0:ny, 0:nx]
    cy, cx = rng.uniform(0, ny), rng.uniform(0, nx)
    order = np.argsort(((ty - cy) ** 2 + (tx - cx) ** 2 + 1e-6 * rng.random((ny, nx))).ravel())
    on = np.zeros(ny * nx, bool)
    on[order[:k]] = True
    full = np.kron(on.reshape(ny, nx), np.ones((tile, tile), bool))[:h, :w]
    return full.astype(np.float32)


def learned_masks(
    h: int, w: int, count: int, name: str = "sa-nmp", card: str = ""
) -> tuple[list[np.ndarray], list | None, str]:
    """Real masks of a trained agent (``name``, or ``card``) on PAD-v0 frames, its blocks, and
    a message."""
    shipped = REPO / "agents" / f"{name.split('@')[0]}.toml"
    if card and not Path(card).is_file():
        return [], None, f"skipped: no card at {card}"
    if not card and not shipped.is_file():
        return [], None, f"skipped: no trained {name} ({shipped.relative_to(REPO)} not found)"
    try:
        agent = make_agent(name, card=card) if card else make_agent(name)
        masks: list[np.ndarray] = []
        for scenario in ("highway", "merge", "intersection", "roundabout"):
            env = gym.make("PAD-v0", scenario=scenario, traffic="reactive")
            obs, info = env.reset(seed=0)
            for _ in range(max(1, count // 4)):
                plan = agent.act(obs, info)
                if plan.attention is not None:
                    masks.append(np.asarray(plan.attention, np.float32))
                obs, _, term, trunc, info = env.step(plan.trajectory)
                if term or trunc:
                    break
            env.close()
        if not masks or masks[0].shape != (h, w):
            return (
                [],
                None,
                f"skipped: learned masks unusable (shape {masks[0].shape if masks else None})",
            )
        blocks = [b.eval() for b in agent.model.backbone.blocks]
        return masks, blocks, f"{len(masks)} learned masks of {card or name} from PAD-v0 frames"
    except Exception as e:  # report, never fake
        return [], None, f"skipped: could not run {card or name} ({type(e).__name__}: {e})"


def time_interleaved(
    fns: dict[str, Callable[[], object]], repeats: int, sync: Callable[[], None]
) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Wall-clock and thread-CPU seconds per call for each fn, interleaved in rotating order.

    The CPU time of the calling thread (one torch thread) is robust to other processes
    competing for the cores; wall-clock is the latency. Both are reported."""
    names = list(fns)
    for fn in fns.values():  # warm-up (allocations, plan caches, mkldnn primitives)
        fn()
        fn()
    wall: dict[str, list[float]] = {n: [] for n in names}
    cpu: dict[str, list[float]] = {n: [] for n in names}
    for r in range(repeats):
        for n in names[r % len(names) :] + names[: r % len(names)]:
            sync()
            c0, t0 = time.thread_time(), time.perf_counter()
            fns[n]()
            sync()
            wall[n].append(time.perf_counter() - t0)
            cpu[n].append(time.thread_time() - c0)
    return wall, cpu


@dataclass
class Row:
    label: str
    sparsity: float
    tile_fraction: float
    dense_gflops: float
    masked_gflops: float
    executed_gflops: float
    ms: dict[str, float]
    cpu_ms: dict[str, float]
    max_err: float

    @property
    def flop_ratio(self) -> float:
        return self.dense_gflops / max(self.masked_gflops, 1e-12)

    @property
    def tile_flop_ratio(self) -> float:
        return self.dense_gflops / max(self.executed_gflops, 1e-12)

    @property
    def best_dense_ms(self) -> float:
        return min(self.ms["dense"], self.ms["dense_cl"])

    @property
    def speedup(self) -> float:
        """Wall-clock median of the faster dense baseline / block-sparse median."""
        return self.best_dense_ms / self.ms["sparse"]

    @property
    def cpu_speedup(self) -> float:
        """The same from thread CPU time (robust to other load on the machine)."""
        return min(self.cpu_ms["dense"], self.cpu_ms["dense_cl"]) / self.cpu_ms["sparse"]


def measure(
    label: str,
    masks: list[np.ndarray],
    blocks: list[CrossScaleBlock],
    args: Args,
    repeats: int,
    c: int,
) -> Row:
    dev = torch.device(args.device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    blocks_cl = [copy.deepcopy(b).to(memory_format=torch.channels_last) for b in blocks]
    sparse = SparseBackbone(blocks, config=SparseConfig(tile=args.tile, break_even=1.0))
    h, w = masks[0].shape
    g = torch.Generator().manual_seed(args.seed)
    x = torch.randn(1, c, h, w, generator=g).to(dev)
    x_cl = x.contiguous(memory_format=torch.channels_last)
    times: dict[str, list[float]] = {"dense": [], "dense_cl": [], "sparse": []}
    cpu_times: dict[str, list[float]] = {"dense": [], "dense_cl": [], "sparse": []}
    flops = np.zeros(3)
    fractions, err = [], 0.0
    for m_np in masks:
        m = torch.from_numpy(m_np)[None, None].to(dev)

        def dense(m=m):
            y = x
            for b in blocks:
                y = b(y, m)
            return y

        def dense_cl(m=m):
            y = x_cl
            for b in blocks_cl:
                y = b(y, m)
            return y

        with torch.inference_mode():
            err = max(err, float((sparse(x, m) - dense()).abs().max()))
            t, tc = time_interleaved(
                {"dense": dense, "dense_cl": dense_cl, "sparse": lambda m=m: sparse(x, m)},
                repeats,
                sync,
            )
        for k, v in t.items():
            times[k] += v
            cpu_times[k] += tc[k]
        mc = m.cpu()
        full = torch.ones_like(mc)
        for b in blocks:
            flops += [
                block_flops(b, full),
                block_flops(b, mc),
                block_flops(b, mc, tile=args.tile),
            ]
        fractions.append(active_tile_fraction(mc, args.tile))
    n = len(masks)
    return Row(
        label=label,
        sparsity=float(np.mean([1.0 - m.mean() for m in masks])),
        tile_fraction=float(np.mean(fractions)),
        dense_gflops=flops[0] / n / 1e9,
        masked_gflops=flops[1] / n / 1e9,
        executed_gflops=flops[2] / n / 1e9,
        ms={k: statistics.median(v) * 1e3 for k, v in times.items()},
        cpu_ms={k: statistics.median(v) * 1e3 for k, v in cpu_times.items()},
        max_err=err,
    )


def print_row(r: Row) -> None:
    print(
        f"{r.label:>10} {100 * r.sparsity:6.1f}% {100 * r.tile_fraction:6.1f}% "
        f"{r.dense_gflops:7.3f} {r.masked_gflops:7.3f} {r.flop_ratio:7.1f}x "
        f"{r.tile_flop_ratio:7.1f}x {r.ms['dense']:8.2f} {r.ms['dense_cl']:8.2f} "
        f"{r.ms['sparse']:8.2f} {r.speedup:6.2f}x {r.cpu_speedup:6.2f}x {r.max_err:8.1e}",
        flush=True,
    )


def break_even(fracs: list[float], ratios: list[float]) -> float:
    """Largest active-tile fraction where sparse is still at least as fast (ratio >= 1),
    linearly interpolated at the first crossing; 1.0 if sparse never loses, 0.0 if it
    never wins."""
    if ratios[0] < 1.0:
        return 0.0
    for i in range(1, len(fracs)):
        if ratios[i] < 1.0:
            f0, f1, r0, r1 = fracs[i - 1], fracs[i], ratios[i - 1], ratios[i]
            return f0 + (r0 - 1.0) / (r0 - r1) * (f1 - f0)
    return 1.0


def plot(rows: list[Row], learned: Row | None, sweep: tuple, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    s = [100 * r.sparsity for r in rows]
    ax.plot(s, [r.flop_ratio for r in rows], "o--", label="theoretical FLOP ratio (active px)")
    ax.plot(s, [r.tile_flop_ratio for r in rows], "s--", label="FLOP ratio of executed tiles")
    ax.plot(s, [r.speedup for r in rows], "o-", lw=2, label="measured speedup vs best dense")
    ax.plot(s, [r.ms["dense"] / r.ms["sparse"] for r in rows], "^:", label="measured vs dense NCHW")
    if learned is not None:
        ax.plot([100 * learned.sparsity], [learned.speedup], "r*", ms=14, label="learned masks")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(3.0, color="g", lw=0.8, ls=":", label="target 3x at 95%")
    ax.set_yscale("log")
    ax.set_xlabel("mask sparsity [% inactive pixels]")
    ax.set_ylabel("dense / sparse")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fr, ratio, be = sweep
    ax2.plot([100 * f for f in fr], ratio, "o-")
    ax2.axhline(1.0, color="k", lw=0.8)
    ax2.axvline(100 * be, color="r", ls="--", label=f"break-even {100 * be:.0f}% tiles")
    ax2.set_xlabel("active tiles [%]")
    ax2.set_ylabel("best dense time / sparse time")
    ax2.set_title("break-even sweep (whole active tiles)", fontsize=9)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> float:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    h0, w0, c0, cb0, d0 = sanmp_defaults()
    h, w = args.height or h0, args.width or w0
    c, cb, depth = args.channels or c0, args.branch_channels or cb0, args.depth or d0
    n_masks = args.masks or (3 if args.quick else 6)
    repeats = args.repeats or (6 if args.quick else 15)
    rng = np.random.default_rng(args.seed)
    blocks = random_blocks(c, cb, depth, args.seed, args.device)
    title = (
        f"{depth} gated blocks, {c}/{cb} ch, {h}x{w}, tile {args.tile}, "
        f"{args.threads} thread(s), {args.device}, torch {torch.__version__}"
    )
    print(f"sparse_speed: {title}; {n_masks} masks x {repeats} repeats per point; medians")
    print(
        f"{'masks':>10} {'sparse':>7} {'tiles':>7} {'GFLOPd':>7} {'GFLOPm':>7} {'flop_r':>8} "
        f"{'tile_r':>8} {'dense_ms':>8} {'dcl_ms':>8} {'sparse_ms':>8} {'speedup':>7} "
        f"{'cpu_sp':>7} {'max_err':>8}"
    )
    rows = []
    for s in SPARSITIES:
        masks = [clustered_mask(h, w, s, rng) for _ in range(n_masks)]
        rows.append(measure("clustered", masks, blocks, args, repeats, c))
        print_row(rows[-1])
    # a tile-granular mask (ModelConfig.attention_tile = the tile): 95% sparse is 5% of tiles
    tiled95 = measure("tile-95", [tile_mask(h, w, args.tile, 0.05, rng) for _ in range(n_masks)],
                      blocks, args, repeats, c)
    print_row(tiled95)
    masks, lblocks, msg = learned_masks(h, w, 4 * n_masks, args.agent, args.card)
    print(f"learned masks: {msg}")
    learned = None
    if lblocks is not None:
        learned = measure("learned", masks, lblocks, args, repeats, c)
        print_row(learned)
    fracs = (
        [0.1, 0.3, 0.5, 0.7, 0.85, 1.0]
        if args.quick
        else [0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
    )
    ratios = []
    for f in fracs:
        r = measure(
            "tiles",
            [tile_mask(h, w, args.tile, f, rng) for _ in range(2)],
            blocks,
            args,
            repeats,
            c,
        )
        ratios.append(r.speedup)
        print_row(r)
    be = break_even(fracs, ratios)
    print(
        f"break_even_active_tile_fraction: {be:.2f} "
        f"(constant in pad_sim/agents/sparse.py: {BREAK_EVEN_ACTIVE_TILE_FRACTION:.2f})"
    )
    out = (Path(args.out) if args.out else REPO / "results" / "sparse_speed") / "sparse_speed.png"
    plot(rows, learned, (fracs, ratios, be), out, title)
    print(f"wrote {out}")
    at95 = next(r for r in rows if abs(r.sparsity - 0.95) < 1e-3)
    print(f"tile_mask_speedup_at_95: {tiled95.speedup:.2f}")
    if learned is not None:
        print(f"learned_mask_speedup: {learned.speedup:.2f} (sparsity {learned.sparsity:.3f})")
    print(f"backbone_speedup_at_95: {at95.speedup:.2f}")
    return at95.speedup


if __name__ == "__main__":
    main()
