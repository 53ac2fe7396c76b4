"""SA-NMP's multi-task objective (paper Section III-C, eq. 9):

    L = lambda_plan L_plan + lambda_cls L_cls + lambda_reg L_reg + lambda_A L_A  (+ lambda ||w||^2)

The weight decay term is NOT computed here: it goes in the optimizer
(``torch.optim.Adam(params, weight_decay=LossConfig.weight_decay)``, L2 as the paper's eq. 9).

- **Planning** (max-margin, eqs. 10-11), per sample, over N sampled negatives:
  ``L_plan = max_i sum_t max(0, c_t(expert) - c_t(neg_i) + ||p_t - p_t^i|| + v_t^i)``, where
  ``c_t(p)`` is the cost volume at step t looked up bilinearly at ego-frame point p (see
  :func:`lookup_costs`) and ``v_t^i`` the traffic-rule violation of negative i at step t
  (:func:`violations`: lane / drivable area / collision, weighted by ``LossConfig``).
  Mean over the batch. **Hard negatives**: each frame's N negatives are chosen from a pool of
  ``negative_pool_factor * N`` sampled candidates (:func:`choose_negatives`): at least
  ``hard_negative_share`` of them collide with an actor's future box (first) or leave the
  drivable area, when the pool has that many, ``near_actor_share`` pass near an actor, the
  rest are drawn uniformly. Without them the max over negatives is mostly decided by
  negatives far from the expert (the distance term), and the cost at the actors' boxes gets
  little gradient.
- **Detection and forecasting** (eqs. 12-14): per 1/4-resolution location, BCE summed over
  anchors and SmoothL1 summed over the 6 deltas and steps t = 0..T of the positive anchors.
- **Attention reweighting** (eqs. 15-16): ``gamma1 * sum_ij A_ij L_ij + gamma0 * sum_ij L_ij``
  with A the mask actually used (learned or static; all ones when dense, so the weight is
  gamma1 + gamma0 = 1), max-pooled from 1/2 to 1/4 resolution (a 1/4 cell counts as attended if
  any of its 2x2 children is). As in the paper, the gradient of the first sum flows into A and,
  through the Gumbel straight-through estimator, into the attention logits
  (``detach_reweight=False``, the default): dL/dA_ij = gamma1 L_ij, which pushes the mask off
  where detection is hard, against the planning loss that needs the actors attended.
  ``detach_reweight=True`` detaches A here (the attention then learns from the planning loss
  and the sparsity term only; which shipped weights train with it: docs/paper_deviations.md).
  Both sums are divided by the number of positive anchors in the batch (at least 1) - a
  normalisation the paper leaves unstated.
- **Sparsity** (eq. 17): ``L_A = sum_ij A_ij / (H/2 * W/2)``, i.e. the mean of the
  straight-through mask (gradient via the Gumbel relaxation), averaged over the batch. Because of
  this normalisation ``lambda_attention`` is NOT on the paper's scale (1e-6 for a sum over
  a far larger grid).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from pad_sim.agents.boxes import anchor_boxes, anchor_headings, encode_boxes, head_cell_centres
from pad_sim.agents.model_config import ModelConfig
from pad_sim.geometry import box_corners, boxes_overlap
from pad_sim.grid import GridSpec
from pad_sim.map_checks import MapChecks, box_violations
from pad_sim.mask_coverage import box_region, mask_cell_centres


@dataclass(frozen=True, kw_only=True)
class LossConfig:
    """Weights and margin terms of the multi-task loss (see the module docstring)."""

    lambda_plan: float = 0.001
    lambda_cls: float = 1.0
    lambda_reg: float = 0.5
    lambda_attention: float = 0.05
    """Weight of the mean-attention sparsity loss (only for mask="learned")."""
    attention_target: float = 0.0
    """The attended share the sparsity loss pushes down to: ``L_A = max(0, mean(A) - target)``
    per batch (:func:`sparsity_term`), so nothing pushes the mask off once it attends no more
    than ``target``; 0 = the paper's ``L_A = mean(A)``, a push off at every share. A deviation
    (docs/paper_deviations.md): from random initialisation the plain mean emptied the mask
    (99.4% sparse by step 700, the scratch chain's first sa-nmp run)."""
    attention_two_sided: bool = False
    """With ``attention_target > 0``: ``L_A = |mean(A) - target|``, a push back on as well when
    the mask attends less than ``target`` (DynConv's budget loss is two-sided too, Verelst &
    Tuytelaars 2020). A deviation (docs/paper_deviations.md): with the one-sided target the
    scratch chain's second sa-nmp run still emptied its mask once the Gumbel noise had
    annealed away (train_sparsity 0.985 -> 1.000 between steps 7,250 and 9,000)."""
    gamma1: float = 0.9
    """Weight of attended locations in the detection losses."""
    gamma0: float = 0.1
    """Weight of all locations in the detection losses."""
    detach_reweight: bool = False
    """Detach A in the detection reweighting (see the module docstring). False = the paper's
    eqs. 15-16, the gradient of ``gamma1 * sum A_ij L_ij`` reaches the attention logits; True =
    the attention learns from the planning loss and the sparsity term only."""
    num_negatives: int = 64
    """Sampled negative trajectories per frame for the planning loss."""
    negative_pool_factor: int = 4
    """The negatives are chosen from ``negative_pool_factor * num_negatives`` sampled candidates
    (:func:`choose_negatives`; 1 with both shares 0 = the first ``num_negatives`` of the sampler,
    no selection)."""
    hard_negative_share: float = 0.25
    """Minimum share of every frame's negatives that collide with an actor's future box or leave
    the drivable area (colliding ones first), when the pool has that many."""
    near_actor_share: float = 0.25
    """Further share of the negatives drawn among the pool's candidates that pass within
    ``near_actor_m`` of an actor at the same step (after the hard ones)."""
    near_actor_m: float = 6.0
    """Centre distance [m] from an actor's future box, at the same step, that makes a candidate
    pass near the actor."""
    distance_weight: float = 1.0
    """Scale of the ||p_t - p_t^i|| [m] term of the task loss."""
    violation_lane: float = 1.0
    """v for a negative's box crossing a solid lane line at a step."""
    violation_drivable: float = 1.0
    """v for a negative's box corner outside the drivable area at a step."""
    violation_collision: float = 5.0
    """v for a negative's box overlapping an actor's (future) box at a step."""
    ego_length_m: float = 5.0
    """Ego box used for violations (highway-env's vehicle: 5 m x 2 m)."""
    ego_width_m: float = 2.0
    smooth_l1_beta: float = 1.0
    lambda_actor_cost: float = 0.0
    """Weight of the actor-cost term (:func:`actor_cost_loss`; a deviation from the paper, whose
    cost volume learns from the planning loss alone; 0: off): the cost at the actors' future
    boxes should stand ``actor_cost_margin`` road-cost SDs above the road's mean."""
    actor_cost_margin: float = 1.5
    """In road-cost SDs of the same slice (1.28 is the 90th percentile of a normal road)."""
    lambda_offroad_cost: float = 0.0
    """Weight of the same term over the off-road cells (the raster's ``drivable`` < 0.5; a
    deviation, 0: off), at the same margin: with the actors' term alone they fall below the
    road."""
    actor_cost_sweep: int = 0
    """The actors' term marks, in each future slice, an actor's boxes of this many neighbouring
    steps on either side too (:func:`sweep_cells`: the box swept along its logged path; 0: the
    slice's own box)."""
    lambda_occupancy: float = 0.0
    """Weight of the occupancy term (:func:`occupancy_loss`: per-pixel binary cross-entropy of
    the model's ``occupancy_logits`` against the actors' future boxes; needs
    ``ModelConfig.occupancy_head``; a deviation from the paper, 0: off)."""
    occupancy_pos_weight: float = 1.0
    """The occupancy term's weight on a pixel inside an actor's box against one outside (the
    actors fill a few % of the raster)."""
    weight_decay: float = 1e-4
    """For the optimizer (NOT added by :func:`total_loss`)."""

    def __post_init__(self) -> None:
        for name in (
            "lambda_plan",
            "lambda_cls",
            "lambda_reg",
            "lambda_attention",
            "gamma1",
            "gamma0",
            "distance_weight",
            "violation_lane",
            "violation_drivable",
            "violation_collision",
            "weight_decay",
            "hard_negative_share",
            "near_actor_share",
            "lambda_actor_cost",
            "actor_cost_margin",
            "lambda_offroad_cost",
            "lambda_occupancy",
            "occupancy_pos_weight",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v >= 0):
                raise ValueError(f"LossConfig.{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.actor_cost_sweep, int) and self.actor_cost_sweep >= 0):
            raise ValueError("LossConfig.actor_cost_sweep must be an integer >= 0, got "
                             f"{self.actor_cost_sweep!r}")
        if not (isinstance(self.attention_target, int | float)
                and 0 <= self.attention_target < 1):
            raise ValueError("LossConfig.attention_target must be in [0, 1), got "
                             f"{self.attention_target!r}")
        if not isinstance(self.attention_two_sided, bool):
            raise ValueError("LossConfig.attention_two_sided must be a bool, got "
                             f"{self.attention_two_sided!r}")
        if self.attention_two_sided and self.attention_target == 0:
            raise ValueError("LossConfig.attention_two_sided needs an attention_target > 0")
        for name in ("hard_negative_share", "near_actor_share"):
            if getattr(self, name) > 1:
                raise ValueError(f"LossConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.hard_negative_share + self.near_actor_share > 1:
            raise ValueError(
                "LossConfig.hard_negative_share + near_actor_share must be <= 1, got "
                f"{self.hard_negative_share} + {self.near_actor_share}"
            )
        if not isinstance(self.detach_reweight, bool):
            raise ValueError(
                f"LossConfig.detach_reweight must be a bool, got {self.detach_reweight!r}"
            )
        for name in ("ego_length_m", "ego_width_m", "smooth_l1_beta", "near_actor_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"LossConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("num_negatives", "negative_pool_factor"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"LossConfig.{name} must be an int >= 1, got {v!r}")


# ----------------------------------------------------------------------------- detection targets


def _angle_mod_pi(a: np.ndarray) -> np.ndarray:
    """|a| folded to [0, pi/2]: distance between box axes (boxes are symmetric under pi)."""
    return np.abs((a + np.pi / 2) % np.pi - np.pi / 2)


def frame_detection_targets(
    labels: Mapping[str, Any], config: ModelConfig
) -> dict[str, np.ndarray]:
    """Per-anchor targets for one frame from ``labels`` (PAD-v0 labels, ego frame):

    - ``"cls_target"`` ``(A, H/4, W/4)`` float32 in {0, 1};
    - ``"reg_target"`` ``(A, T+1, 6, H/4, W/4)`` float32 deltas (:func:`encode_boxes`), 0 where
      not a target;
    - ``"reg_valid"``  ``(A, T+1, H/4, W/4)`` bool: positive anchor and box known at step t.

    Assignment: an actor is positive at every 1/4-res cell whose centre lies inside its current
    box, and always at the cell containing its centre; the anchor is the one whose axis is
    closest to the actor's heading (mod pi). A cell/anchor claimed by several actors goes to the
    one whose centre is nearest. Step 0 is the current box (``actor_boxes``), steps 1..T the
    future boxes (``actor_future_boxes`` where ``actor_future_valid`` and finite), all encoded
    against the same anchor.
    """
    a_n, t_n = config.num_anchors, config.horizon
    h, w = config.head_shape
    cls = np.zeros((a_n, h, w), np.float32)
    reg = np.zeros((a_n, t_n + 1, 6, h, w), np.float32)
    valid = np.zeros((a_n, t_n + 1, h, w), bool)
    boxes = np.asarray(labels["actor_boxes"], np.float64).reshape(-1, 5)
    fut = np.asarray(labels["actor_future_boxes"], np.float64).reshape(len(boxes), -1, 5)
    fut_valid = np.asarray(labels["actor_future_valid"], bool).reshape(len(boxes), -1)
    if fut.shape[1] != t_n:
        raise ValueError(f"labels have {fut.shape[1]} future steps, the model {t_n}")
    keep = np.isfinite(boxes).all(1)
    if not keep.any():
        return {"cls_target": cls, "reg_target": reg, "reg_valid": valid}
    idx = np.nonzero(keep)[0]
    grid = config.grid
    res4 = 4 * grid.resolution_m
    flat = head_cell_centres(config).reshape(-1, 2)  # (h * w, 2) ego (x, y) of 1/4 cell centres
    heads = anchor_headings(config)
    claims: list[tuple[float, int, int, int]] = []  # (distance, cell, anchor, box)
    for b in idx:
        x, y, th, ln, wd = boxes[b]
        d = flat - (x, y)
        c, s = np.cos(th), np.sin(th)
        lon, lat = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
        inside = set(np.nonzero((np.abs(lon) <= ln / 2) & (np.abs(lat) <= wd / 2))[0].tolist())
        r, cc = int(np.floor((grid.x_max_m - x) / res4)), int(np.floor((grid.y_half_m - y) / res4))
        if 0 <= r < h and 0 <= cc < w:
            inside.add(r * w + cc)
        k = int(np.argmin(_angle_mod_pi(th - heads)))
        for cell in inside:
            claims.append((float(np.hypot(*d[cell])), cell, k, int(b)))
    owner: dict[tuple[int, int], int] = {}
    for _dist, cell, k, b in sorted(claims, reverse=True):  # nearest written last -> wins
        owner[(cell, k)] = b
    if not owner:
        return {"cls_target": cls, "reg_target": reg, "reg_valid": valid}
    anchors = anchor_boxes(config)  # (A, h, w, 5)
    keys = np.array(list(owner.keys()))  # (P, 2): cell, anchor
    bs = np.array(list(owner.values()))
    rr, cc, kk = keys[:, 0] // w, keys[:, 0] % w, keys[:, 1]
    seq = np.concatenate([boxes[bs][:, None], fut[bs]], 1)  # (P, T+1, 5)
    ok = np.concatenate([np.ones((len(bs), 1), bool), fut_valid[bs]], 1) & np.isfinite(seq).all(-1)
    seq = np.where(ok[..., None], seq, anchors[kk, rr, cc][:, None])  # placeholders encode to ~0
    deltas = encode_boxes(torch.from_numpy(seq), torch.from_numpy(anchors[kk, rr, cc])[:, None])
    deltas = deltas.numpy().astype(np.float32) * ok[..., None]  # (P, T+1, 6)
    cls[kk, rr, cc] = 1.0
    reg[kk, :, :, rr, cc] = deltas
    valid[kk, :, rr, cc] = ok
    return {"cls_target": cls, "reg_target": reg, "reg_valid": valid}


def detection_targets(
    labels_batch: Sequence[Mapping[str, Any]], grid: GridSpec, config: ModelConfig
) -> dict[str, torch.Tensor]:
    """:func:`frame_detection_targets` for a batch of labels, stacked into tensors with a leading
    batch axis (``cls_target`` (B, A, h, w), ``reg_target`` (B, A, T+1, 6, h, w), ``reg_valid``)."""
    if grid != config.grid:
        raise ValueError(f"detection_targets: grid {grid} differs from the model's {config.grid}")
    frames = [frame_detection_targets(lb, config) for lb in labels_batch]
    if not frames:
        raise ValueError("detection_targets: empty labels batch")
    return {k: torch.from_numpy(np.stack([f[k] for f in frames])) for k in frames[0]}


def vehicle_seg_targets(labels: Mapping[str, Any], grid: GridSpec) -> np.ndarray:
    """``(1, H/2, W/2)`` float32 vehicle occupancy for VehicleSegNet: a 1/2-res cell is 1 if its
    centre lies inside any actor's current box (``labels["actor_boxes"]``, ego frame)."""
    h, w = grid.height // 2, grid.width // 2
    occ = box_region(labels["actor_boxes"], mask_cell_centres(grid, (h, w)))
    return occ.reshape(1, h, w).astype(np.float32)


def vehicle_seg_loss(
    logits: torch.Tensor, target: torch.Tensor, *, pos_weight: float = 5.0
) -> torch.Tensor:
    """Mean BCE of VehicleSegNet logits ``(B, 1, H/2, W/2)`` against :func:`vehicle_seg_targets`
    (positives up-weighted: vehicles cover a few percent of the grid)."""
    pw = torch.tensor(pos_weight, dtype=logits.dtype, device=logits.device)
    return F.binary_cross_entropy_with_logits(logits.float(), target.float(), pos_weight=pw.float())


# ----------------------------------------------------------------------------- planning


def lookup_costs(cost_volume: torch.Tensor, xy: torch.Tensor, grid: GridSpec) -> torch.Tensor:
    """Bilinear cost at ego-frame points: ``cost_volume`` ``(B, T, H, W)``, ``xy`` ``(B, K, T, 2)``
    [m] -> ``(B, K, T)``; point k at step t reads plane t. Differentiable w.r.t. the volume.

    Pixel convention of :meth:`GridSpec.to_pixel`: row = (x_max - x) / res, col = (y_half - y) /
    res, pixel (r, c) has its centre at (r + 0.5, c + 0.5), so a point at a pixel centre reads that
    pixel exactly. Points off the grid read the nearest border value.
    """
    b, t, h, w = cost_volume.shape
    if xy.shape[0] != b or xy.shape[2] != t or xy.shape[-1] != 2:
        raise ValueError(f"lookup_costs: xy must be (B={b}, K, T={t}, 2), got {tuple(xy.shape)}")
    k = xy.shape[1]
    row = (grid.x_max_m - xy[..., 0]) / grid.resolution_m
    col = (grid.y_half_m - xy[..., 1]) / grid.resolution_m
    # grid_sample (align_corners=False): -1 is the left edge of pixel 0, so u = 2 col / W - 1
    g = torch.stack([2 * col / w - 1, 2 * row / h - 1], -1)  # (B, K, T, 2) as (x=col, y=row)
    g = g.permute(0, 2, 1, 3).reshape(b * t, 1, k, 2).to(cost_volume.dtype)
    planes = cost_volume.reshape(b * t, 1, h, w)
    out = F.grid_sample(planes, g, mode="bilinear", padding_mode="border", align_corners=False)
    return out.reshape(b, t, k).permute(0, 2, 1)  # (B, K, T)


def planning_margins(
    cost_volume: torch.Tensor,
    expert_traj: torch.Tensor,
    negatives: torch.Tensor,
    violations: torch.Tensor,
    grid: GridSpec,
    *,
    distance_weight: float = 1.0,
) -> torch.Tensor:
    """Each negative's margin term ``sum_t max(0, c_t(expert) - c_t(neg_i) + ||p_t - p_t^i|| +
    v_t^i)``, ``(B, N)``: what :func:`planning_loss` takes the max of.

    cost_volume ``(B, T, H, W)``; expert_traj ``(B, T, 3)`` and negatives ``(B, N, T, 3)`` ego
    frame (x, y, heading) [m, rad]; violations ``(B, N, T)``. Steps where the expert is not finite
    contribute nothing (a sample with no known step contributes 0).
    """
    b, t = cost_volume.shape[:2]
    if (
        expert_traj.shape != (b, t, 3)
        or negatives.ndim != 4
        or negatives.shape[0] != b
        or negatives.shape[2:] != (t, 3)
        or violations.shape != negatives.shape[:3]
    ):
        raise ValueError(
            f"planning_loss: shapes cost {tuple(cost_volume.shape)}, expert "
            f"{tuple(expert_traj.shape)}, negatives {tuple(negatives.shape)}, violations "
            f"{tuple(violations.shape)} do not fit (B, T, H, W), (B, T, 3), (B, N, T, 3), (B, N, T)"
        )
    cv = cost_volume.float()
    step_ok = torch.isfinite(expert_traj).all(-1)  # (B, T)
    exp_xy = torch.where(step_ok[..., None], expert_traj[..., :2].float(), 0.0)
    neg_xy = negatives[..., :2].float()
    c_exp = lookup_costs(cv, exp_xy[:, None], grid)[:, 0]  # (B, T)
    c_neg = lookup_costs(cv, neg_xy, grid)  # (B, N, T)
    dist = torch.linalg.vector_norm(exp_xy[:, None] - neg_xy, dim=-1)  # (B, N, T)
    margin = c_exp[:, None] - c_neg + distance_weight * dist + violations.float()
    per_step = F.relu(margin) * step_ok[:, None].float()
    return per_step.sum(-1)


def planning_loss(
    cost_volume: torch.Tensor,
    expert_traj: torch.Tensor,
    negatives: torch.Tensor,
    violations: torch.Tensor,
    grid: GridSpec,
    *,
    distance_weight: float = 1.0,
) -> torch.Tensor:
    """Max-margin planning loss (module docstring), mean over the batch: the largest of
    :func:`planning_margins` per sample (same arguments)."""
    margins = planning_margins(cost_volume, expert_traj, negatives, violations, grid,
                               distance_weight=distance_weight)
    return margins.amax(-1).mean()


def violation_flags(
    negatives: np.ndarray, labels: Mapping[str, Any], config: LossConfig | None = None
) -> dict[str, np.ndarray]:
    """Per negative and step, ``(N, T)`` bool each, for the ego box (``ego_length_m`` x
    ``ego_width_m``) at the negative's waypoints (ego frame):

    - ``"lane"``: the box meets a solid line (``labels["solid_lines"]``);
    - ``"drivable"``: a box corner lies outside every lane polygon (``labels["lane_polygons"]``;
      no polygons -> no drivable-area information -> False);
    - ``"collision"``: the box overlaps an actor's box at that step
      (``actor_future_boxes`` where ``actor_future_valid``).

    ``"lane"`` and ``"drivable"`` are :func:`pad_sim.map_checks.box_violations` (the definition
    the events and the open-loop metrics use), on the frame's ego-frame polylines.
    """
    return flags_and_distances(negatives, labels, config)[0]


def flags_and_distances(
    negatives: np.ndarray, labels: Mapping[str, Any], config: LossConfig | None = None
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """``(violation_flags(...), actor_distances(...))`` of the same trajectories, from one
    computation of the centre distances to the actors (what a frame's negatives need)."""
    cfg = config or LossConfig()
    trajs = np.asarray(negatives, np.float64)
    if trajs.ndim != 3 or trajs.shape[-1] != 3:
        raise ValueError(f"violation_flags: negatives must be (N, T, 3), got {trajs.shape}")
    n, t, _ = trajs.shape
    corners = box_corners(
        trajs[..., 0], trajs[..., 1], trajs[..., 2], cfg.ego_length_m, cfg.ego_width_m
    )  # (N, T, 4, 2)
    checks = MapChecks.build(labels.get("lane_polygons", ()), labels.get("solid_lines", ()))
    drivable, lane = box_violations(corners, checks)  # (N, T) each

    collision = np.zeros((n, t), bool)
    near = np.full(n, np.inf)
    actors = _actor_centre_d2(trajs, labels)
    if actors is not None:
        f, ok, d2 = actors
        near = np.sqrt(np.where(ok[None], d2, np.inf).min((1, 2)))
        ac = box_corners(f[..., 0], f[..., 1], f[..., 2], f[..., 3], f[..., 4])  # (M, T, 4, 2)
        # candidates: bounding circles intersect, then the exact separating-axis test
        r_e = 0.5 * np.hypot(cfg.ego_length_m, cfg.ego_width_m)
        r_a = 0.5 * np.hypot(f[..., 3], f[..., 4])  # (M, T)
        ni, mi, ti = np.nonzero((d2 <= (r_e + r_a[None]) ** 2) & ok[None])
        if len(ni):
            hit = boxes_overlap(corners[ni, ti], ac[mi, ti])
            collision[ni[hit], ti[hit]] = True
    return {"lane": lane, "drivable": drivable, "collision": collision}, near


def _actor_centre_d2(trajs: np.ndarray, labels: Mapping[str, Any]
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The actors' future boxes ``f (M, T, 5)`` (zeros where unknown), where they are known
    ``ok (M, T)``, and the squared centre distances ``(N, M, T)`` of the trajectories ``(N, T,
    3)`` to them; None when no actor box is known."""
    t = trajs.shape[1]
    fut = np.asarray(labels.get("actor_future_boxes", np.zeros((0, t, 5))), np.float64)
    if not fut.size:
        return None
    fut = fut.reshape(-1, fut.shape[-2], 5)
    if fut.shape[1] != t:
        raise ValueError(f"labels have {fut.shape[1]} future steps, trajectories {t}")
    ok = np.asarray(labels["actor_future_valid"], bool).reshape(fut.shape[:2])
    ok &= np.isfinite(fut).all(-1)
    if not ok.any():
        return None
    f = np.where(ok[..., None], fut, 0.0)
    # dx^2 + dy^2 term by term: the same float64 arithmetic as ((...) ** 2).sum(-1) over the
    # two coordinates, bit for bit, in half the time (no (N, M, T, 2) temporaries)
    dx = trajs[:, None, :, 0] - f[None, ..., 0]
    dy = trajs[:, None, :, 1] - f[None, ..., 1]
    return f, ok, dx * dx + dy * dy


def violations(
    negatives: np.ndarray, labels: Mapping[str, Any], config: LossConfig | None = None
) -> np.ndarray:
    """``v`` of the task loss, ``(N, T)`` float64: the weighted sum of :func:`violation_flags`
    (``violation_lane``, ``violation_drivable``, ``violation_collision``)."""
    cfg = config or LossConfig()
    return weighted_violations(violation_flags(negatives, labels, cfg), cfg)


def weighted_violations(flags: Mapping[str, np.ndarray], config: LossConfig) -> np.ndarray:
    """``v`` ``(N, T)`` float64 from :func:`violation_flags`' output (the config's weights)."""
    return (
        config.violation_lane * flags["lane"]
        + config.violation_drivable * flags["drivable"]
        + config.violation_collision * flags["collision"]
    ).astype(np.float64)


# ----------------------------------------------------------------------------- hard negatives


class NegativeKind(IntEnum):
    """Why :func:`choose_negatives` chose a negative (the sample's ``negative_kind``)."""

    RANDOM = 0
    """Drawn uniformly from what the other tiers left."""
    COLLISION = 1
    """Hard: its box overlaps an actor's future box at some step."""
    OFF_ROAD = 2
    """Hard: a box corner leaves the drivable area at some step (and no collision)."""
    NEAR_ACTOR = 3
    """Passes within ``near_actor_m`` of an actor at some step."""


def actor_distances(trajs: np.ndarray, labels: Mapping[str, Any]) -> np.ndarray:
    """``(N,)`` the smallest centre distance [m] of each trajectory ``(N, T, 3)`` (ego frame) to
    an actor's future box at the same step (``actor_future_boxes`` where
    ``actor_future_valid``); inf where no actor is known. The square root of the smallest
    squared distance: the same number as the smallest distance, bit for bit (the root is
    monotonic and correctly rounded)."""
    trajs = np.asarray(trajs, np.float64)
    actors = _actor_centre_d2(trajs, labels)
    if actors is None:
        return np.full(trajs.shape[0], np.inf)
    _, ok, d2 = actors
    return np.sqrt(np.where(ok[None], d2, np.inf).min((1, 2)))


def choose_negatives(
    flags: Mapping[str, np.ndarray],
    near_m: np.ndarray,
    n: int,
    config: LossConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Which ``n`` of a pool of candidates are a frame's negatives: ``(indices (n,), kinds (n,)
    int8 NegativeKind)``.

    ``flags``: :func:`violation_flags` of the pool (``(P, T)`` each); ``near_m``: its
    :func:`actor_distances` ``(P,)``. Tiers, each drawn without replacement uniformly among the
    pool's candidates not yet chosen:

    1. ``ceil(hard_negative_share * n)`` hard negatives: colliding candidates first, then
       off-road ones (fewer when the pool has fewer);
    2. ``ceil(near_actor_share * n)`` candidates within ``near_actor_m`` of an actor;
    3. the rest uniformly. A pool of exactly ``n`` with both shares 0 is kept as it is, in its
       order (no selection).
    """
    p = len(near_m)
    if p < n:
        raise ValueError(f"choose_negatives: a pool of {p} candidates cannot give {n} negatives")
    if p == n and config.hard_negative_share == 0 and config.near_actor_share == 0:
        return np.arange(n), np.zeros(n, np.int8)
    collide = flags["collision"].any(1)
    off_road = flags["drivable"].any(1) & ~collide
    near = np.asarray(near_m) <= config.near_actor_m
    free = np.ones(p, bool)
    chosen: list[np.ndarray] = []
    kinds: list[np.ndarray] = []

    def draw(candidates: np.ndarray, k: int, kind: NegativeKind) -> int:
        pick = np.nonzero(candidates & free)[0]
        if k <= 0 or not len(pick):
            return 0
        pick = rng.choice(pick, size=min(k, len(pick)), replace=False)
        free[pick] = False
        chosen.append(pick)
        kinds.append(np.full(len(pick), kind, np.int8))
        return len(pick)

    k_hard = int(np.ceil(config.hard_negative_share * n - 1e-9))
    k_hard -= draw(collide, k_hard, NegativeKind.COLLISION)
    draw(off_road, k_hard, NegativeKind.OFF_ROAD)
    taken = sum(len(c) for c in chosen)
    k_near = min(int(np.ceil(config.near_actor_share * n - 1e-9)), n - taken)
    draw(near, k_near, NegativeKind.NEAR_ACTOR)
    draw(np.ones(p, bool), n - sum(len(c) for c in chosen), NegativeKind.RANDOM)
    return np.concatenate(chosen), np.concatenate(kinds)


# ----------------------------------------------------------------------------- PnP + total


def head_weights(
    mask: torch.Tensor | None, head_shape: tuple[int, int], *, detach: bool
) -> torch.Tensor | None:
    """The mask at head resolution ``(B, h, w)`` (max-pooled 2x2 from 1/2 res), or None."""
    if mask is None:
        return None
    m = mask.detach() if detach else mask
    m = F.adaptive_max_pool2d(m.float(), head_shape)
    return m[:, 0]


def detection_cell_losses(
    outputs: Mapping[str, Any], batch: Mapping[str, torch.Tensor], config: LossConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The detection losses per head cell before the reweighting: ``(l_cls (B, h, w), l_reg
    (B, h, w), norm)``, BCE summed over anchors and SmoothL1 summed over the deltas and steps of
    the positive anchors, and ``norm`` the number of positive anchors in the batch (at least 1)
    that :func:`detection_losses` divides by."""
    cls_logits = outputs["cls_logits"].float()  # (B, A, h, w)
    reg = outputs["reg"].float()  # (B, A, T+1, 6, h, w)
    cls_t = batch["cls_target"].float()
    reg_t = batch["reg_target"].float()
    valid = batch["reg_valid"].bool()
    if cls_t.shape != cls_logits.shape or reg_t.shape != reg.shape:
        raise ValueError(
            f"detection targets {tuple(cls_t.shape)}, {tuple(reg_t.shape)} do not match outputs "
            f"{tuple(cls_logits.shape)}, {tuple(reg.shape)}"
        )
    l_cls = F.binary_cross_entropy_with_logits(cls_logits, cls_t, reduction="none").sum(1)
    l_reg = F.smooth_l1_loss(reg, reg_t, reduction="none", beta=config.smooth_l1_beta).sum(3)
    l_reg = (l_reg * valid.float()).sum((1, 2))  # (B, h, w)
    return l_cls, l_reg, cls_t.sum().clamp(min=1.0)


def detection_losses(
    outputs: Mapping[str, Any], batch: Mapping[str, torch.Tensor], config: LossConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """Attention-reweighted ``(L_cls, L_reg)`` (module docstring)."""
    l_cls, l_reg, norm = detection_cell_losses(outputs, batch, config)
    a = head_weights(outputs.get("mask"), tuple(l_cls.shape[-2:]), detach=config.detach_reweight)
    w = (config.gamma1 + config.gamma0) if a is None else config.gamma1 * a + config.gamma0
    return (w * l_cls).sum() / norm, (w * l_reg).sum() / norm


MASK_TERMS = ("plan", "cls", "reg", "reweight", "sparsity")
"""The loss terms whose push on the mask logits :func:`mask_loss_terms` separates."""


def mask_loss_terms(
    outputs: Mapping[str, Any],
    batch: Mapping[str, torch.Tensor],
    config: LossConfig,
    *,
    grid: GridSpec,
) -> dict[str, torch.Tensor]:
    """The weighted loss terms that reach the mask, one scalar per :data:`MASK_TERMS`, each
    with its own path to the mask (``outputs["mask"]``, the straight-through mask of the
    attention logits):

    - ``plan``: ``lambda_plan * L_plan`` (through the gated features and the header's pooling);
    - ``cls`` / ``reg``: ``lambda_cls * L_cls`` / ``lambda_reg * L_reg`` with the reweighting's
      A held fixed (through the features only);
    - ``reweight``: the direct path of the reweighting, ``gamma1 * sum_ij A_ij (lambda_cls
      L_cls,ij + lambda_reg L_reg,ij) / norm`` with the per-cell losses held fixed: what the
      gradient through A adds (``detach_reweight=False``; a run with ``detach_reweight=True``
      trains without it);
    - ``sparsity``: ``lambda_attention * L_A``.

    ``cls + reg + reweight`` has the gradient of ``lambda_cls L_cls + lambda_reg L_reg`` with
    the gradient through A on. Needs a model output with a mask (``ValueError`` otherwise)."""
    mask = outputs.get("mask")
    if mask is None:
        raise ValueError("mask_loss_terms: the outputs have no mask")
    l_plan = planning_loss(outputs["cost_volume"], batch["expert"], batch["negatives"],
                           batch["violations"], grid, distance_weight=config.distance_weight)
    l_cls, l_reg, norm = detection_cell_losses(outputs, batch, config)
    a = head_weights(mask, tuple(l_cls.shape[-2:]), detach=False)
    w_fixed = config.gamma1 * a.detach() + config.gamma0
    per_cell = (config.lambda_cls * l_cls + config.lambda_reg * l_reg).detach()
    return {
        "plan": config.lambda_plan * l_plan,
        "cls": config.lambda_cls * (w_fixed * l_cls).sum() / norm,
        "reg": config.lambda_reg * (w_fixed * l_reg).sum() / norm,
        "reweight": config.gamma1 * (a * per_cell).sum() / norm,
        "sparsity": config.lambda_attention * sparsity_term(mask.float().mean(), config),
    }


def gradient_stats(grad: torch.Tensor) -> tuple[float, float]:
    """``(L2 norm, mean sign)`` of a gradient on the mask logits: the norm over every element,
    and the mean of ``sign(grad)`` over the elements where it is not 0 (0.0 when none is).
    A positive gradient is a push towards switching the cell off (gradient descent lowers the
    logit), so a mean sign near +1 is a consistent push off, near -1 a consistent push on, near
    0 no consistent direction."""
    g = grad.detach().double()
    nonzero = g != 0
    sign = float(torch.sign(g[nonzero]).mean()) if bool(nonzero.any()) else 0.0
    return float(torch.linalg.vector_norm(g)), sign


def sparsity_term(mean_attention: torch.Tensor, config: LossConfig) -> torch.Tensor:
    """``L_A`` from the mask's mean: the mean itself (``attention_target = 0``, the paper's), only
    what exceeds ``attention_target`` (zero, and no gradient, at or below it), or with
    ``attention_two_sided`` the distance from it either way."""
    if config.attention_target > 0:
        if config.attention_two_sided:
            return torch.abs(mean_attention - config.attention_target)
        return torch.clamp(mean_attention - config.attention_target, min=0.0)
    return mean_attention


def attention_loss(outputs: Mapping[str, Any]) -> torch.Tensor | None:
    """Mean of the learned (straight-through) mask over locations and batch; None when the
    model has no learned attention."""
    if outputs.get("attention_logits") is None or outputs.get("mask") is None:
        return None
    return outputs["mask"].float().mean()


def sweep_cells(cells: torch.Tensor, steps: int) -> torch.Tensor:
    """``cells`` (bool ``(B, T, H, W)``) with each slice ``t`` also holding the cells of slices
    ``t - steps .. t + steps`` (those that exist): a box swept along its path in time."""
    out = cells.bool().clone()
    for s in range(1, min(steps, cells.shape[1] - 1) + 1):
        out[:, s:] |= cells[:, :-s].bool()
        out[:, :-s] |= cells[:, s:].bool()
    return out


def actor_cost_loss(cost_volume: torch.Tensor, actor_cells: torch.Tensor,
                    road_cells: torch.Tensor, margin: float) -> torch.Tensor:
    """Mean over the actors' cells of ``relu(margin - z)``, ``z`` the cell's cost in SDs above
    the mean of the same slice's road cells (road and not an actor's; the mean and SD are held
    fixed, so only the actors' cells are pushed, up). ``cost_volume`` ``(B, T, H, W)``,
    ``actor_cells`` bool ``(B, T, H, W)`` (:func:`pad_sim.cost_diagnostics.box_cells`),
    ``road_cells`` bool ``(B, H, W)``. 0 (with a gradient path) without actor cells."""
    cost = cost_volume.float()
    actors = actor_cells.bool()
    if actors.shape != cost.shape or road_cells.shape != (cost.shape[0], *cost.shape[2:]):
        raise ValueError(f"actor_cost_loss: actor cells {tuple(actors.shape)} and road cells "
                         f"{tuple(road_cells.shape)} do not fit the cost volume "
                         f"{tuple(cost.shape)}")
    road = road_cells.bool()[:, None] & ~actors
    with torch.no_grad():
        n = road.sum((2, 3)).clamp(min=1)
        mean = (cost * road).sum((2, 3)) / n
        var = (((cost - mean[..., None, None]) ** 2) * road).sum((2, 3)) / n
        sd = var.sqrt().clamp(min=1e-6)
    z = (cost - mean[..., None, None]) / sd[..., None, None]
    hinge = torch.relu(margin - z) * actors
    count = actors.sum()
    return hinge.sum() / count.clamp(min=1)


def occupancy_loss(occupancy_logits: torch.Tensor, actor_cells: torch.Tensor,
                   pos_weight: float = 1.0) -> torch.Tensor:
    """Mean over every pixel and step of the binary cross-entropy of ``occupancy_logits``
    ``(B, T, H, W)`` against ``actor_cells`` (bool, the same shape: the pixel centre lies inside
    an actor's box at that step, :func:`pad_sim.cost_diagnostics.box_cells`), the positive
    pixels' term weighted by ``pos_weight``. A per-pixel
    classifier of where the other vehicles will be: its probabilities rank the actors' cells
    above the rest (the actors' percentile is a ranking), where a hinge stops pushing at its
    margin."""
    logits = occupancy_logits.float()
    if tuple(actor_cells.shape) != tuple(logits.shape):
        raise ValueError(f"occupancy_loss: actor cells {tuple(actor_cells.shape)} do not fit the "
                         f"occupancy logits {tuple(logits.shape)}")
    weight = torch.tensor(float(pos_weight), device=logits.device)
    return F.binary_cross_entropy_with_logits(logits, actor_cells.float(), pos_weight=weight)


def total_loss(
    outputs: Mapping[str, Any],
    batch: Mapping[str, torch.Tensor],
    config: LossConfig,
    *,
    grid: GridSpec,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The weighted multi-task loss and its parts.

    ``outputs``: :class:`~pad_sim.agents.sanmp.SANMP` output dict. ``batch`` (tensors with a
    leading batch axis): ``"expert"`` (B, T, 3), ``"negatives"`` (B, N, T, 3), ``"violations"``
    (B, N, T), ``"cls_target"``, ``"reg_target"``, ``"reg_valid"`` (:func:`detection_targets`).
    ``grid``: the model's GridSpec (for the cost lookup). Returns ``(loss, parts)`` with parts
    ``plan``, ``cls``, ``reg``, ``attention`` (unweighted; detached) and ``sparsity`` (1 - mean
    mask, 0 when dense).
    """
    missing = [
        k
        for k in ("expert", "negatives", "violations", "cls_target", "reg_target", "reg_valid")
        if k not in batch
    ]
    if missing:
        raise ValueError(f"total_loss: batch lacks {missing}")
    l_plan = planning_loss(
        outputs["cost_volume"],
        batch["expert"],
        batch["negatives"],
        batch["violations"],
        grid,
        distance_weight=config.distance_weight,
    )
    l_cls, l_reg = detection_losses(outputs, batch, config)
    loss = config.lambda_plan * l_plan + config.lambda_cls * l_cls + config.lambda_reg * l_reg
    l_att = attention_loss(outputs)
    if l_att is not None:
        loss = loss + config.lambda_attention * sparsity_term(l_att, config)
    mask = outputs.get("mask")
    zero = torch.zeros((), device=loss.device)
    l_actor = l_offroad = zero
    if config.lambda_actor_cost > 0 or config.lambda_offroad_cost > 0:
        if "actor_cells" not in batch or "road_cells" not in batch:
            raise ValueError("total_loss: lambda_actor_cost / lambda_offroad_cost > 0 needs the "
                             "batch's actor_cells and road_cells (the task's targets add them)")
        cv, road = outputs["cost_volume"], batch["road_cells"].bool()
        if config.lambda_actor_cost > 0:
            actors = batch["actor_cells"]
            if config.actor_cost_sweep:
                actors = sweep_cells(actors, config.actor_cost_sweep)
            l_actor = actor_cost_loss(cv, actors, road, config.actor_cost_margin)
            loss = loss + config.lambda_actor_cost * l_actor
        if config.lambda_offroad_cost > 0:  # off the road, against the same road statistics
            off = (~road)[:, None].expand(cv.shape).clone() & ~batch["actor_cells"].bool()
            l_offroad = actor_cost_loss(cv, off, road, config.actor_cost_margin)
            loss = loss + config.lambda_offroad_cost * l_offroad
    l_occ = zero
    if config.lambda_occupancy > 0:
        if outputs.get("occupancy_logits") is None:
            raise ValueError("total_loss: lambda_occupancy > 0 needs a model with "
                             "occupancy_head=true (--model occupancy_head=true)")
        if "actor_cells" not in batch:
            raise ValueError("total_loss: lambda_occupancy > 0 needs the batch's actor_cells "
                             "(the task's targets add them)")
        l_occ = occupancy_loss(outputs["occupancy_logits"], batch["actor_cells"],
                               config.occupancy_pos_weight)
        loss = loss + config.lambda_occupancy * l_occ
    parts = {
        "plan": l_plan.detach(),
        "cls": l_cls.detach(),
        "reg": l_reg.detach(),
        "attention": (l_att.detach() if l_att is not None else zero),
        "sparsity": (1.0 - mask.detach().float().mean()) if mask is not None else zero,
    }
    if config.lambda_actor_cost > 0:
        parts["actor_cost"] = l_actor.detach()
    if config.lambda_offroad_cost > 0:
        parts["offroad_cost"] = l_offroad.detach()
    if config.lambda_occupancy > 0:
        parts["occupancy"] = l_occ.detach()
    return loss, parts
