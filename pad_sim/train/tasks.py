"""What each trainable network is: its model, its per-frame targets, its loss and its metrics.

One :class:`Task` subclass per kind of network (:attr:`pad_sim.agents.registry.LearnedSpec.task`):

========================  ===========================================================
task                      agents (``pad_sim.agents.registry.LEARNED``)
========================  ===========================================================
:class:`PlannerTask`      ``dense``, ``road-mask``, ``vehicle-mask``, ``proximity-mask``,
                          ``nmp``: an SANMP (``pad_sim.agents.sanmp``) with the mask / backbone
                          its registry entry fixes
:class:`AttentionTask`    ``sa-nmp``: a planner whose Gumbel noise is annealed per step
:class:`SegmentationTask` ``vehicle-seg``: the VehicleSegNet alone (vehicle occupancy from the
                          LiDAR channels; the frozen mask of ``vehicle-mask``)
========================  ===========================================================

The planners share one loss, ``pad_sim.train.losses.total_loss`` (max-margin planning over the
sampled negatives, attention-reweighted detection BCE + SmoothL1, L1 attention sparsity).

Validation planning metric (:func:`planning_metrics`): the plan the agent would drive, computed
by the inference planner itself (:func:`pad_sim.agents.learned.plan_from_cost_volume`: the
:class:`pad_sim.sampler.TrajectorySampler` candidates at the frame's speed and curvature, argmin
of the predicted cost volume), never a candidate set that holds the expert. ``plan_l2_3s_m`` /
``plan_l2_mean_m``: that plan vs the expert; ``expert_rank_frac``: the share of the planner's
candidates cheaper than the expert's own trajectory; ``cv_l2_3s_m``: the sampler's anchor 0
(straight at constant speed) vs the expert, a reference; and the mask's ``sparsity``. The
network runs in fp32 for validation, as at inference.

Cost-volume diagnostics (:func:`cost_diagnostics`, :meth:`Task.diagnostics`): on a fixed set of
validation frames (:func:`pad_sim.train.dataset.diagnostic_frames`), does the cost volume see
the other cars? The median percentile of the cost at the actors' future boxes among road cells,
of the off-road cells, and the rise at the actors' boxes against the same frames without them.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from pad_sim.agents.attention import expand_tiles, tile_values, top_k_attention
from pad_sim.config import from_mapping, merge, to_dict
from pad_sim.conventions import PLAN_STEPS
from pad_sim.mask_coverage import (
    CoverageRegions,
    coverage_regions,
    mask_coverage,
)


def parse_overrides(items: tuple[str, ...]) -> dict[str, Any]:
    """``("a=1", "b=[2, 3]", "c='x'")`` -> ``{"a": 1, "b": [2, 3], "c": "x"}`` (TOML values;
    a bare word that is not valid TOML is taken as a string)."""
    import tomllib

    out: dict[str, Any] = {}
    for kv in items:
        key, value = kv.split("=", 1)
        try:
            out[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value
    return out


NOISE_ANNEAL_FRACTION = 0.75
"""Share of the steps over which the Gumbel noise scale falls to ``attention_noise_end``."""


def attention_noise(step: int, steps: int, end: float) -> float:
    """Gumbel noise scale for optimisation step ``step`` (0-based) of ``steps``: linear from 1.0
    at step 0 to ``end`` at ``NOISE_ANNEAL_FRACTION * steps``, then ``end``. A pure function of
    the step, so a resumed run continues the same schedule."""
    ramp = max(NOISE_ANNEAL_FRACTION * steps, 1.0)
    return 1.0 + (end - 1.0) * min(step / ramp, 1.0)


KEEP_ANNEAL_FRACTION = 0.5
"""Share of the steps over which a top-k mask's kept share falls to the model's
``attention_keep`` (:func:`attention_keep`)."""


def attention_keep(step: int, steps: int, start: float, end: float) -> float:
    """A top-k mask's kept share for optimisation step ``step`` (0-based) of ``steps``: from
    ``start`` at step 0 to ``end`` at ``KEEP_ANNEAL_FRACTION * steps``, then ``end``, along the
    cubic of gradual pruning (Zhu & Gupta, 2017: ``end + (start - end) (1 - t / T)^3``, fast
    at first, slowly near the end). A pure function of the step, so a resumed run continues
    the same schedule."""
    ramp = max(KEEP_ANNEAL_FRACTION * steps, 1.0)
    return end + (start - end) * (1.0 - min(step / ramp, 1.0)) ** 3


def model_config_for(args: Any, spec: Any) -> Any:
    """The ``ModelConfig`` of ``args.agent`` for rasters of ``spec`` (a
    :class:`~pad_sim.train.dataset.RasterSpec`; ``--model`` overrides the
    keys the agent's registry entry does not fix). A new model starts from
    :data:`pad_sim.agents.model_config.NEW_MODEL_DEFAULTS` (e.g. ``plan_scene_pool="mask"``; the
    dataclass default stays what a stored config without the key was trained with)."""
    from pad_sim.agents.model_config import NEW_MODEL_DEFAULTS, ModelConfig
    from pad_sim.agents.registry import LEARNED

    fixed = LEARNED[args.agent].model_keys
    base = {"in_channels": len(spec.channel_names), "channel_names": list(spec.channel_names),
            "grid": to_dict(spec.grid), **NEW_MODEL_DEFAULTS, **fixed}
    overrides = parse_overrides(args.model)
    clash = set(fixed) & set(overrides)
    if clash:
        raise ValueError(f"--model cannot override {sorted(clash)} for agent {args.agent!r}")
    return from_mapping(ModelConfig, merge(base, overrides), "ModelConfig")


def _cast_outputs(out: dict[str, Any]) -> dict[str, Any]:
    return {k: (v.float() if isinstance(v, torch.Tensor) else v) for k, v in out.items()}


def _autocast(enabled: bool):
    return torch.autocast("cpu", dtype=torch.bfloat16) if enabled else contextlib.nullcontext()


def _raster(batch: dict[str, torch.Tensor], channels_last: bool) -> torch.Tensor:
    x = batch["raster"]
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x


def planning_metrics(cost_volumes: torch.Tensor, ego_motion: torch.Tensor, expert: torch.Tensor,
                     sampler: Any, grid: Any) -> dict[str, float]:
    """Open-loop planning metrics of a batch, planned exactly as at inference.

    ``cost_volumes`` ``(B, T, H, W)``, ``ego_motion`` ``(B, 2)`` (speed [m/s], curvature [1/m]:
    :func:`pad_sim.sampler.ego_motion` of each frame), ``expert`` ``(B, T, 3)``; ``sampler`` the
    planner's :class:`~pad_sim.sampler.TrajectorySampler`. Each frame's plan is
    :func:`pad_sim.agents.learned.plan_from_cost_volume`; the expert is never a candidate.
    Returns batch means of ``plan_l2_3s_m``, ``plan_l2_mean_m``, ``expert_rank_frac`` and
    ``cv_l2_3s_m`` (module docstring).
    """
    from pad_sim.agents.learned import plan_from_cost_volume
    from pad_sim.cost_volume import trajectory_costs

    l2_3s, l2_mean, rank, cv = [], [], [], []
    volumes = cost_volumes.detach().float().cpu().numpy()
    egos = ego_motion.detach().double().cpu().numpy()
    experts = expert.detach().double().cpu().numpy()
    for vol, ego, exp in zip(volumes, egos, experts, strict=True):
        best, trajs, costs = plan_from_cost_volume(vol, (float(ego[0]), float(ego[1])), sampler,
                                                   grid)
        err = np.linalg.norm(best[:, :2] - exp[:, :2], axis=-1)
        l2_3s.append(err[-1])
        l2_mean.append(err.mean())
        expert_cost = trajectory_costs(vol, exp[None], grid, out_of_grid_cost=None)[0]
        rank.append(float((costs < expert_cost).mean()))
        cv.append(float(np.linalg.norm(trajs[0, -1, :2] - exp[-1, :2])))
    return {"plan_l2_3s_m": float(np.mean(l2_3s)), "plan_l2_mean_m": float(np.mean(l2_mean)),
            "expert_rank_frac": float(np.mean(rank)), "cv_l2_3s_m": float(np.mean(cv))}


def cost_diagnostics(cost_with: np.ndarray, cost_without: np.ndarray, frames: Any
                     ) -> dict[str, float]:
    """Medians over frames of :mod:`pad_sim.cost_diagnostics` (what
    ``python -m pad_sim.diagnostics.cost`` reports): ``diag_actor_pct`` (percentile of the cost at
    the actors' future boxes among road cells), ``diag_seen_actor_pct`` (the same over the
    actors with a LiDAR return in the input:
    :func:`pad_sim.cost_diagnostics.seen_actor_percentile`), ``diag_offroad_pct`` (the
    off-road cells' percentile) and ``diag_actor_rise_sd`` (rise of the cost at the actors'
    boxes from the frame without them, in road-cost SDs). The actor values are over the frames
    that have such actor cells; a value with no frame to take it from is left out (not NaN).
    :meth:`PlannerTask.diagnostics` also measures a model's occupancy probabilities this way
    (``diag_occupancy_*``, ``ModelConfig.occupancy_head``).

    ``cost_with`` / ``cost_without`` ``(K, T, H, W)``: the cost volumes of ``frames`` (a
    :class:`~pad_sim.train.dataset.DiagnosticFrames`) and of the same frames without actors.
    """
    from pad_sim import cost_diagnostics as cd

    rows: dict[str, list[float]] = {"diag_actor_pct": [], "diag_seen_actor_pct": [],
                                    "diag_offroad_pct": [], "diag_actor_rise_sd": []}
    for k in range(len(frames)):
        cost, cost0 = np.asarray(cost_with[k], np.float64), np.asarray(cost_without[k], np.float64)
        actors, road = frames.actors[k], frames.road[k]
        rows["diag_offroad_pct"].append(cd.offroad_percentile(cost, road))
        if actors.any():
            rows["diag_actor_pct"].append(cd.actor_percentile(cost, actors, road))
            rows["diag_actor_rise_sd"].append(cd.actor_sensitivity(cost, cost0, actors, road))
        if frames.seen[k].any():
            rows["diag_seen_actor_pct"].append(cd.seen_actor_percentile(
                cost, frames.seen[k], frames.unseen[k], road))
    out = {}
    for key, vals in rows.items():
        vals = [v for v in vals if np.isfinite(v)]
        if vals:
            out[key] = float(np.median(vals))
    return out


def straight_through_outputs(model: nn.Module, raster: torch.Tensor,
                             ego_state: torch.Tensor | None, *, keep: float | None = None
                             ) -> dict[str, Any]:
    """A learned-mask SANMP's outputs with the attention logits as a leaf that takes gradients
    (``out["attention_logits"]``, requires_grad): the model's own modules as they are (call it
    in eval mode: no Gumbel noise, no BatchNorm update), and the mask the straight-through
    estimator of its Gumbel sigmoid without noise, ``(z >= 0) + sigmoid(z / temperature) -
    stop_grad(...)``: in the forward pass exactly the eval mask, so the outputs equal
    ``model(raster)``'s, and each loss's gradient on the logits is the one training's estimator
    gives at noise 0. Neither the model's parameters' ``.grad`` nor its generator are touched.
    With a tile mask (``attention_tile > 1``) the leaf is the U-Net's output, one logit per
    tile (the decisions' own logits), and ``out["attention_logits"]`` is its spread over the
    cells (:func:`~pad_sim.agents.attention.expand_tiles`) as ``model(raster)`` returns it;
    ``out["tile_logits"]`` is the leaf, ``out["mask_values"]`` the mask the blocks and heads
    used (its gradient: the loss's on A itself). ``keep`` replaces a top-k mask's kept share
    (a probe at another budget, e.g. 1.0: every tile on); None: the model's
    ``attention_keep``."""
    c = model.config
    if c.mask != "learned" or c.backbone == "nmp":
        raise ValueError(f"straight_through_outputs: the model has no learned mask ({c.mask!r})")
    bb = model.backbone
    x = bb.stem(raster)
    leaf = model.attention(x).detach().float().requires_grad_(True)
    logits = expand_tiles(leaf, c.attention_tile)
    if c.attention_keep:  # the top-k mask's estimator at noise 0: the eval mask forward
        mask = expand_tiles(top_k_attention(tile_values(logits, c.attention_tile),
                                            keep=keep or c.attention_keep,
                                            temperature=c.temperature, training=True,
                                            noise_scale=0.0), c.attention_tile).to(x.dtype)
    elif keep is not None:
        raise ValueError("straight_through_outputs: keep needs a top-k mask (attention_keep)")
    else:
        soft = torch.sigmoid(logits / c.temperature)
        mask = ((logits >= 0).float() + (soft - soft.detach())).to(x.dtype)
    out = _cast_outputs(model.heads(bb.gated(x, mask), mask, logits, ego_state=ego_state))
    return {**out, "tile_logits": leaf, "mask_values": mask}


def mask_logit_gradients(model: nn.Module, batch: dict[str, torch.Tensor], loss_config: Any,
                         *, keep: float | None = None) -> dict[str, float]:
    """Each loss term's push on a learned mask's logits for one batch (a training batch's keys:
    raster, ego_state, expert, negatives, violations and the detection targets):
    ``mask_grad_<term>`` (L2 norm of ``d term / d logits`` over the batch) and
    ``mask_grad_sign_<term>`` (its mean sign, +1 = all push off) for each term of
    :func:`pad_sim.train.losses.mask_loss_terms` (:func:`pad_sim.train.losses.gradient_stats`),
    with :func:`torch.autograd.grad` on the logits of :func:`straight_through_outputs`; and
    ``mask_grad_corridor_<term>``, where the term pushes (:func:`corridor_push`: > 0 raises the
    expert's 3 s path corridor above the rest of the grid; for a tile mask the tiles holding any
    corridor cell, :func:`tiles_holding`); ``mask_value_corridor_<term>``, the
    same of its gradient on the mask's values A (the estimator's slope left out: > 0, switching
    the corridor's cells on lowers the term more than the rest's). ``keep``: a top-k mask's kept
    share for the probe (:func:`straight_through_outputs`)."""
    from pad_sim.mask_coverage import mask_cell_centres, path_corridor
    from pad_sim.train import losses

    with torch.enable_grad():
        out = straight_through_outputs(model, batch["raster"].float(), batch.get("ego_state"),
                                       keep=keep)
        terms = losses.mask_loss_terms(out, batch, loss_config, grid=model.config.grid)
        logits, mask = out["tile_logits"], out["mask_values"]  # logits per cell, or per tile
        expert = batch["expert"].detach().cpu().numpy()

        centres = mask_cell_centres(model.config.grid, tuple(mask.shape[-2:]))
        cells = np.stack([path_corridor(e[:, :2], centres) for e in expert])
        corridor = tiles_holding(cells, mask.shape[-1] // logits.shape[-1])
        result: dict[str, float] = {}
        names = list(terms)
        for name in names:
            g, gm = torch.autograd.grad(terms[name], (logits, mask), retain_graph=True,
                                        allow_unused=True)
            g = torch.zeros_like(logits) if g is None else g
            gm = torch.zeros_like(mask) if gm is None else gm
            norm, sign = losses.gradient_stats(g)
            result[f"mask_grad_{name}"] = norm
            result[f"mask_grad_sign_{name}"] = sign
            result[f"mask_grad_corridor_{name}"] = corridor_push(
                g.detach().double().cpu().numpy().reshape(corridor.shape), corridor)
            result[f"mask_value_corridor_{name}"] = corridor_push(
                gm.detach().double().cpu().numpy().reshape(cells.shape), cells)
    return result


def tiles_holding(cells: np.ndarray, tile: int) -> np.ndarray:
    """``(..., h * tile, w * tile)`` bool -> ``(..., h, w)``: the tiles that hold any true cell
    (a tile decision is on the corridor when part of its cells are)."""
    if tile == 1:
        return np.asarray(cells, bool)
    *lead, hh, ww = np.shape(cells)
    return np.asarray(cells, bool).reshape(*lead, hh // tile, tile, ww // tile, tile).any((-3, -1))


def outputs_with_tile_mask(model: nn.Module, raster: torch.Tensor,
                           ego_state: torch.Tensor | None, tiles: torch.Tensor
                           ) -> dict[str, Any]:
    """A tile-mask SANMP's outputs with its mask set to ``tiles`` ``(B, 1, h, w)`` in {0, 1}
    (one decision per ``attention_tile`` x ``attention_tile`` tile) instead of its own choice:
    the same stem, gated blocks and heads as ``model(raster)`` (which this equals when
    ``tiles`` is its eval mask). No gradient, no occupancy header."""
    c = model.config
    if c.mask != "learned" or c.backbone == "nmp" or c.attention_tile < 2:
        raise ValueError("outputs_with_tile_mask: needs a learned tile mask (attention_tile > 1)")
    with torch.no_grad():
        x = model.backbone.stem(raster)
        return _outputs_from_stem(model, x, model.attention(x), tiles, ego_state)


def _outputs_from_stem(model: nn.Module, x: torch.Tensor, tile_logits: torch.Tensor,
                       tiles: torch.Tensor, ego_state: torch.Tensor | None) -> dict[str, Any]:
    """:func:`outputs_with_tile_mask` from the stem's features ``x`` and the attention net's
    ``tile_logits`` (so a caller that tries many masks on one frame runs the stem once)."""
    c = model.config
    with torch.no_grad():
        logits = expand_tiles(tile_logits, c.attention_tile)
        cells = expand_tiles(tiles.to(x.dtype), c.attention_tile)
        if cells.shape != logits.shape:
            raise ValueError(f"outputs_with_tile_mask: tiles {tuple(tiles.shape)} do not cover "
                             f"the mask's {tuple(logits.shape)} at tile {c.attention_tile}")
        return model.heads(model.backbone.gated(x, cells), cells, logits, ego_state=ego_state,
                           occupancy=False)


def tile_switch_effects(model: nn.Module, batch: dict[str, torch.Tensor], loss_config: Any,
                        *, chunk: int = 24) -> list[dict[str, Any]]:
    """What switching one more tile on does to the planning term, by finite differences on the
    trained network (no estimator): for each frame of ``batch`` (a training batch's keys) and
    each tile a top-k tile mask's eval choice leaves off, ``lambda_plan * L_plan`` of that frame
    with the tile on minus with the eval mask (:func:`outputs_with_tile_mask`; ``chunk`` tiles
    per forward pass). One dict per frame: ``delta`` ``(h, w)`` (NaN on the kept tiles),
    ``corridor`` ``(h, w)`` bool (the tiles holding any cell of the expert's 3 s path corridor,
    :func:`pad_sim.mask_coverage.path_corridor`, :func:`tiles_holding`) and ``base`` (the eval
    mask's term)."""
    from pad_sim.mask_coverage import mask_cell_centres, path_corridor
    from pad_sim.train import losses

    c = model.config
    if not c.attention_keep or c.attention_tile < 2:
        raise ValueError("tile_switch_effects: needs a top-k tile mask (attention_keep, "
                         "attention_tile > 1)")
    raster = batch["raster"].float()
    ego = batch.get("ego_state")
    with torch.no_grad():
        stem = model.backbone.stem(raster)  # once per batch: every trial mask reuses it
        tile_logits = model.attention(stem)
        tiles = top_k_attention(tile_logits.float(), keep=c.attention_keep,
                                temperature=c.temperature, training=False)
    h, w = tiles.shape[-2:]
    centres = mask_cell_centres(c.grid, (h * c.attention_tile, w * c.attention_tile))

    def term(out: dict[str, Any], rows: slice | list[int]) -> torch.Tensor:
        margins = losses.planning_margins(
            out["cost_volume"].float(), batch["expert"][rows], batch["negatives"][rows],
            batch["violations"][rows], c.grid, distance_weight=loss_config.distance_weight)
        return loss_config.lambda_plan * margins.amax(-1)

    def outputs(b: int, trials: torch.Tensor) -> dict[str, Any]:
        """Frame ``b``'s outputs under each of the masks ``trials`` ``(n, 1, h, w)``."""
        n = trials.shape[0]
        return _outputs_from_stem(
            model, stem[b:b + 1].expand(n, *stem.shape[1:]),
            tile_logits[b:b + 1].expand(n, *tile_logits.shape[1:]), trials,
            None if ego is None else ego[b:b + 1].expand(n, *ego.shape[1:]))

    frames = []
    for b in range(raster.shape[0]):
        base_tiles = tiles[b:b + 1]
        base = float(term(outputs(b, base_tiles), [b])[0])
        off = torch.nonzero(base_tiles.flatten() == 0).flatten().tolist()
        delta = np.full(h * w, np.nan)
        for k in range(0, len(off), chunk):
            idx = off[k:k + chunk]
            trial = base_tiles.repeat(len(idx), 1, 1, 1).flatten(1)
            trial[torch.arange(len(idx)), torch.tensor(idx)] = 1.0
            out = outputs(b, trial.view(len(idx), 1, h, w))
            delta[idx] = (term(out, [b] * len(idx)) - base).double().cpu().numpy()
        expert = batch["expert"][b].detach().cpu().numpy()
        frames.append({"delta": delta.reshape(h, w), "base": base,
                       "corridor": tiles_holding(path_corridor(expert[:, :2], centres),
                                                 c.attention_tile)})
    return frames


def summarise_switch_effects(frames: list[dict[str, Any]]) -> dict[str, float]:
    """Over :func:`tile_switch_effects`' frames: ``corridor_push`` (the mean over frames of
    (mean -delta on the corridor's off tiles - mean -delta on the other off tiles) / their
    standard deviation: > 0, switching the corridor on lowers the term more than the rest),
    ``best_in_corridor`` (share of frames whose best tile to switch on lies in the corridor)
    against ``corridor_share`` (the corridor's mean share of the off tiles: chance),
    ``mean_corridor`` / ``mean_rest`` (mean delta, loss units) and ``helps_share`` (share of
    off tiles whose delta is < 0)."""
    push, best, share, dc, dr, helps = [], [], [], [], [], []
    for f in frames:
        d, cor = f["delta"], f["corridor"]
        off = np.isfinite(d)
        on_c, on_r = off & cor, off & ~cor
        if not off.any():
            continue
        share.append(on_c.sum() / off.sum())
        best.append(bool(cor.flat[int(np.nanargmin(d))]))
        helps.append(float((d[off] < 0).mean()))
        dr.append(float(d[on_r].mean()) if on_r.any() else np.nan)
        if on_c.any():
            dc.append(float(d[on_c].mean()))
            sd = float(d[off].std())
            if on_r.any() and sd > 0:
                push.append(float((-d[on_c]).mean() - (-d[on_r]).mean()) / sd)
    mean = lambda v: float(np.nanmean(v)) if len(v) else float("nan")  # noqa: E731
    return {"frames": len(share), "corridor_push": mean(push), "best_in_corridor": mean(best),
            "corridor_share": mean(share), "mean_corridor": mean(dc), "mean_rest": mean(dr),
            "helps_share": mean(helps)}


def corridor_push(grad: np.ndarray, corridor: np.ndarray) -> float:
    """Where a gradient on mask logits ``grad`` ``(B, h, w)`` moves them, relative to the
    region ``corridor`` (bool, the same shape): per frame, the mean of ``-grad`` (a descent
    step's direction) over the corridor minus its mean over the rest, in units of the frame's
    standard deviation of ``grad``; the mean over frames that have both regions and a gradient.
    > 0: a step raises the corridor's logits above the rest's (the mask moves onto it); < 0:
    it moves off; 0.0 when no frame counts."""
    vals = []
    for g, c in zip(np.asarray(grad, np.float64), np.asarray(corridor, bool), strict=True):
        sd = float(g.std())
        if c.any() and (~c).any() and sd > 0:
            vals.append(float((-g[c]).mean() - (-g[~c]).mean()) / sd)
    return float(np.mean(vals)) if vals else 0.0


@dataclass
class Task:
    """A trainable network with its per-frame targets, training step and validation metrics.

    Subclasses say what differs; the training loop (:func:`pad_sim.train.loop.train`) calls
    only these methods and never asks which agent it trains.
    """

    agent: str
    model: nn.Module
    model_config: Any
    loss_config: Any
    fast_paths: tuple[bool, bool] = (False, False)
    """(bf16 autocast, channels_last) used when the CLI says ``auto``."""
    extra: dict[str, Any] = field(default_factory=dict)

    needs_negatives = True
    """Samples carry sampled negatives and their violations (the planning loss)."""
    find_unused_parameters = True
    """DDP: some parameters get no gradient in some steps (e.g. the frozen vehicle net)."""

    @property
    def model_config_dict(self) -> dict[str, Any]:
        return to_dict(self.model_config)

    @property
    def targets(self) -> Any:
        """Picklable per-frame target function ``(labels, obs, info) -> {name: array}``."""
        lc = self.loss_config
        return _DetTargets(self.model_config, lc.lambda_actor_cost > 0
                           or lc.lambda_offroad_cost > 0 or lc.lambda_occupancy > 0)

    def before_step(self, step: int, steps: int) -> dict[str, float]:
        """Called before optimisation step ``step`` (0-based) of ``steps``; returns values to log
        (``train_<key>``) with that step's losses."""
        return {}

    def forward(self, model: nn.Module, batch: dict[str, torch.Tensor], *, autocast: bool,
                channels_last: bool) -> dict[str, Any]:
        x = _raster(batch, channels_last)
        with _autocast(autocast):
            out = model(x, ego_state=batch["ego_state"])
        return _cast_outputs(out)

    def step(self, model: nn.Module, batch: dict[str, torch.Tensor], *, autocast: bool,
             channels_last: bool) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Forward + loss on one batch: ``(total loss, {part: value})``."""
        from pad_sim.train import losses

        out = self.forward(model, batch, autocast=autocast, channels_last=channels_last)
        return losses.total_loss(out, batch, self.loss_config, grid=self.model_config.grid)

    def evaluate(self, model: nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """Validation losses and metrics of one batch (model in eval mode, no grad, fp32)."""
        raise NotImplementedError

    def diagnostics(self, model: nn.Module, frames: Any) -> dict[str, float]:
        """Cost-volume diagnostics on fixed validation frames (:func:`cost_diagnostics`; model in
        eval mode, no grad, fp32); ``{}`` for a network without a cost volume."""
        return {}

    def mask_diagnostics(self, model: nn.Module, frames: Any) -> dict[str, float]:
        """The mask's coverage and each loss term's push on its logits on the same fixed
        validation frames (model in eval mode; it takes the gradients it needs itself);
        ``{}`` for a network without a mask."""
        return {}


@dataclass
class PlannerTask(Task):
    """An SANMP cost-volume planner (module docstring)."""

    _sampler: Any = None
    _mask_frames: Any = None
    """(frames key, their CoverageRegions, their loss batch) of :meth:`mask_diagnostics`."""

    @property
    def sampler(self) -> Any:
        """The inference planner's sampler (what :class:`~pad_sim.agents.learned.LearnedAgent`
        builds without a card ``[planner]`` table: default config, seed 0)."""
        if self._sampler is None:
            from pad_sim.sampler import TrajectorySampler

            self._sampler = TrajectorySampler(None, 0)
        return self._sampler

    def evaluate(self, model: nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        from pad_sim.train import losses

        out = self.forward(model, batch, autocast=False, channels_last=False)
        loss, parts = losses.total_loss(out, batch, self.loss_config,
                                        grid=self.model_config.grid)
        metrics = {"loss": float(loss), **{k: float(v) for k, v in parts.items()}}
        metrics.update(planning_metrics(out["cost_volume"], batch["ego_motion"], batch["expert"],
                                        self.sampler, self.model_config.grid))
        mask = out.get("mask")
        metrics["sparsity"] = 0.0 if mask is None else float(1 - mask.float().mean())
        return metrics

    def diagnostics(self, model: nn.Module, frames: Any) -> dict[str, float]:
        if frames is None or len(frames) == 0:
            return {}
        ego = torch.from_numpy(frames.ego_state)
        volumes, occupancy = [], []
        for raster in (frames.raster, frames.raster_without_actors):
            batch = {"raster": torch.from_numpy(raster), "ego_state": ego}
            out = self.forward(model, batch, autocast=False, channels_last=False)
            volumes.append(out["cost_volume"].detach().double().cpu().numpy())
            if out.get("occupancy_logits") is not None:
                occupancy.append(torch.sigmoid(out["occupancy_logits"].detach().double())
                                 .cpu().numpy())
        diag = cost_diagnostics(volumes[0], volumes[1], frames)
        if occupancy:  # the same measures over the occupancy header's probabilities
            diag.update({k.replace("diag_", "diag_occupancy_"): v
                         for k, v in cost_diagnostics(occupancy[0], occupancy[1], frames).items()})
        return diag

    def mask_diagnostics(self, model: nn.Module, frames: Any) -> dict[str, float]:
        """On the fixed validation frames, for a model with a mask: :func:`mask_coverage` of the
        mask the model uses (``mask_corridor``, ``mask_corridor_far``, ``mask_actors_now``,
        ``mask_actors_future``, ``mask_sparsity``) and, for a learned mask,
        :func:`mask_logit_gradients` of the frames as one batch (``mask_grad_<term>``,
        ``mask_grad_sign_<term>``; negatives drawn as the dataset draws them, seed ``(0, k)``
        for frame k). The frames' labels and targets are built once per set of frames."""
        c = self.model_config
        if c.mask == "none" or c.backbone == "nmp" or frames is None or len(frames) == 0:
            return {}
        regions, batch = self._mask_frames_batch(frames)
        with torch.no_grad():
            out = self.forward(model, batch, autocast=False, channels_last=False)
        if out.get("mask") is None:
            return {}
        result = mask_coverage(out["mask"][:, 0].cpu().numpy(), regions)
        if c.mask == "learned":
            result.update(mask_logit_gradients(model, batch, self.loss_config))
        return result

    def _mask_frames_batch(self, frames: Any) -> tuple[list[CoverageRegions], dict[str, Any]]:
        if self._mask_frames is not None and self._mask_frames[0] == frames.frames:
            return self._mask_frames[1], self._mask_frames[2]
        from pad_sim.envs import frames as envframes
        from pad_sim.train.dataset import (
            collate,
            env_config_of,
            frame_negatives,
            load_log,
            with_dagger_label,
        )

        lc, c = self.loss_config, self.model_config
        regions, samples = [], []
        for k, (path, step) in enumerate(frames.frames):
            log = load_log(path)
            obs, info = envframes.observe(log, step, env_config_of(log), envframes.FrameCache())
            labels = with_dagger_label(path, log, step, info["labels"])  # the training label
            info = dict(info, labels=labels)
            regions.append(coverage_regions(labels, c.grid, tuple(c.half_shape)))
            neg = frame_negatives(info, labels, lc.num_negatives, (0, k), lc)
            sample = {"raster": np.asarray(frames.raster[k], np.float32),
                      "ego_state": np.asarray(frames.ego_state[k], np.float32),
                      "expert": np.asarray(labels["expert_future"], np.float32),
                      "negatives": neg["negatives"].astype(np.float32),
                      "violations": neg["violations"].astype(np.float32)}
            sample.update(self.targets(labels, obs, info))
            samples.append(sample)
        batch = collate(samples)
        self._mask_frames = (frames.frames, regions, batch)
        return regions, batch


@dataclass
class AttentionTask(PlannerTask):
    """SA-NMP: the Gumbel noise scale falls from 1 to ``noise_end`` over the first 3/4 of the
    steps (:func:`attention_noise`) and is logged as ``attention_noise``."""

    noise_end: float = 1.0
    keep_start: float = 0.0
    """With a top-k mask (``ModelConfig.attention_keep``) and ``keep_start > 0``: the kept share
    falls from ``keep_start`` to the model's over the first half of the steps
    (:func:`attention_keep`), logged as ``attention_keep``; 0: the model's share throughout."""

    def before_step(self, step: int, steps: int) -> dict[str, float]:
        noise = attention_noise(step, steps, self.noise_end)
        self.model.attention_noise = noise
        logged = {"attention_noise": noise}
        if self.keep_start:
            keep = attention_keep(step, steps, self.keep_start,
                                  self.model_config.attention_keep)
            self.model.attention_keep_now = keep
            logged["attention_keep"] = keep
        return logged


@dataclass
class SegmentationTask(Task):
    """The VehicleSegNet alone: BCE on vehicle occupancy at 1/2 resolution."""

    needs_negatives = False
    find_unused_parameters = False

    @property
    def targets(self) -> Any:
        return _SegTargets(self.model_config)

    def forward(self, model: nn.Module, batch: dict[str, torch.Tensor], *, autocast: bool,
                channels_last: bool) -> dict[str, Any]:
        x = _raster(batch, channels_last)
        with _autocast(autocast):
            out = {"logits": model(x[:, : self.model_config.lidar_channels])}
        return _cast_outputs(out)

    def step(self, model: nn.Module, batch: dict[str, torch.Tensor], *, autocast: bool,
             channels_last: bool) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        from pad_sim.train import losses

        out = self.forward(model, batch, autocast=autocast, channels_last=channels_last)
        loss = losses.vehicle_seg_loss(out["logits"], batch["vehicle_occupancy"])
        return loss, {"seg_bce": loss}

    def evaluate(self, model: nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        from pad_sim.train import losses

        out = self.forward(model, batch, autocast=False, channels_last=False)
        logits, target = out["logits"], batch["vehicle_occupancy"]
        pred = logits >= 0
        tgt = target >= 0.5
        inter = (pred & tgt).sum().item()
        union = (pred | tgt).sum().item()
        return {
            "seg_bce": float(losses.vehicle_seg_loss(logits, target)),
            "seg_iou": inter / union if union else 1.0,
            "seg_recall": inter / max(tgt.sum().item(), 1),
            "mask_density": pred.float().mean().item(),
        }


TASKS: dict[str, type[Task]] = {"planner": PlannerTask, "attention": AttentionTask,
                                "segmentation": SegmentationTask}
"""``LearnedSpec.task`` -> the Task class."""


def build_task(args: Any, spec: Any) -> Task:
    """The :class:`Task` of ``args.agent`` (``args``: a :class:`~pad_sim.train.loop.TrainArgs`)
    for rasters of ``spec`` (a :class:`~pad_sim.train.dataset.RasterSpec`)."""
    from pad_sim.agents.registry import LEARNED
    from pad_sim.agents.sanmp import SANMP, VehicleSegNet
    from pad_sim.train import losses
    from pad_sim.train.checkpoint import load_checkpoint, restore_model

    entry = LEARNED[args.agent]
    cls = TASKS[entry.task]
    mcfg = model_config_for(args, spec)
    lcfg = from_mapping(losses.LossConfig, parse_overrides(args.loss), "LossConfig")
    common = dict(agent=args.agent, model_config=mcfg, loss_config=lcfg,
                  fast_paths=entry.fast_paths)
    if cls is SegmentationTask:
        seg = VehicleSegNet(in_channels=mcfg.lidar_channels, width=mcfg.vehicle_seg_width)
        return SegmentationTask(model=seg, **common)
    model = SANMP(config=mcfg)
    if entry.needs_seg_checkpoint:  # frozen; without a checkpoint, the --init card holds it
        if args.seg_checkpoint:
            seg_ckpt = load_checkpoint(args.seg_checkpoint, agent="vehicle-seg")
            restore_model(model.vehicle_net, seg_ckpt["model"], args.seg_checkpoint)
        model.vehicle_net.requires_grad_(False)
    if cls is AttentionTask:
        model.generator = torch.Generator().manual_seed(int(args.seed))
        keep_start = float(args.attention_keep_start)
        if keep_start and not keep_start > mcfg.attention_keep > 0:
            raise ValueError(f"--attention-keep-start {keep_start} needs a top-k mask kept "
                             f"share below it (--model attention_keep=Q, 0 < Q < "
                             f"{keep_start}); got attention_keep={mcfg.attention_keep}")
        return AttentionTask(model=model, noise_end=args.attention_noise_end,
                             keep_start=keep_start, **common)
    return cls(model=model, **common)


class _DetTargets:
    """Picklable per-frame target function: detection / forecasting targets from the labels."""

    def __init__(self, config: Any, actor_cells: bool = False) -> None:
        self.config, self.actor_cells = config, actor_cells

    def __call__(self, labels: dict[str, Any], obs: np.ndarray, info: dict[str, Any]
                 ) -> dict[str, np.ndarray]:
        from pad_sim.train import losses

        out = losses.frame_detection_targets(labels, self.config)
        if self.actor_cells:  # for the cost / occupancy terms: the actors' future cells, road
            from pad_sim.cost_diagnostics import box_cells

            boxes = np.asarray(labels["actor_future_boxes"], dtype=np.float64)
            out["actor_cells"] = box_cells(boxes.reshape(-1, PLAN_STEPS, 5), self.config.grid)
            drivable = list(info["channel_names"]).index("drivable")
            out["road_cells"] = np.asarray(obs[drivable]) > 0.5
        return out


class _SegTargets:
    """Picklable per-frame target function: vehicle occupancy at 1/2 resolution."""

    def __init__(self, config: Any) -> None:
        self.config = config

    def __call__(self, labels: dict[str, Any], obs: np.ndarray, info: dict[str, Any]
                 ) -> dict[str, np.ndarray]:
        from pad_sim.train import losses

        return {"vehicle_occupancy": np.asarray(
            losses.vehicle_seg_targets(labels, self.config.grid), dtype=np.float32)}
