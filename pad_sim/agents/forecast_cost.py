"""The model's own detections and forecasts rendered into its cost volume (a deviation from the
paper, off unless a planner spec asks for it: ``PlannerSpec.forecast``,
:mod:`pad_sim.agents.spec`).

SA-NMP and its baselines learn a detection header (boxes now and at the plan times,
:class:`pad_sim.agents.headers.DetectionHeader`) beside the planning cost, but the paper plans on
the cost volume alone, and a learned cost need not rank the actors' future boxes above the road
where the same network's forecasts find them (why this term exists: docs/paper_deviations.md).
:class:`ForecastCost` adds, to every slice ``t`` of the cost volume, a penalty where a detected
actor will be at ``t``:

    C'[t] = C[t] + spread(C[t]) * (weight * occupancy[t] + occupancy_weight * p[t])

``occupancy[t]`` is, at each pixel, the highest detection score of the forecast boxes at ``t``
that cover it, each box grown by ``margin_m`` on every side (the ego's half length: a pixel is
the ego's centre, so the ego's box overlaps the actor's where the centre is within about half
its length of it) plus ``growth_mps * t`` (the forecasts' error grows with the horizon; 0: the
same margin at every step). ``spread(C[t])`` is the spread of the slice's own costs (95th minus
5th percentile, :func:`slice_spread`), so ``weight`` is in units of the learned cost's range and
means the same for every model. ``p[t]`` is the model's own per-pixel probability that another
vehicle will be there at ``t``, from its occupancy header
(``pad_sim.agents.model_config.ModelConfig.occupancy_head``,
:class:`pad_sim.agents.headers.OccupancyHeader`; ``occupancy_weight`` > 0 needs one): where the
boxes put each car at one place, the probabilities spread over where it may be. With both
weights 0 the planner is the paper's.

Frames: the raster grid of :mod:`pad_sim.grid` (ego frame, ISO, rows along -x); boxes
``[x, y, heading, length, width]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pad_sim.conventions import PLAN_TIMES_S
from pad_sim.grid import GridSpec

__all__ = ["ForecastCost", "decode_detections", "render_occupancy", "slice_spread"]


def slice_spread(cost_volume: np.ndarray) -> np.ndarray:
    """``(T,)``: each slice's cost spread, its 95th minus its 5th percentile (at least 1e-6):
    the unit of the penalties the planner adds to a learned cost volume (:class:`ForecastCost`,
    :class:`pad_sim.agents.map_cost.MapCost`), so that a weight means the same for every
    model.

    The percentiles are ``np.percentile``'s (``method="linear"``, in float64) bit for bit: for a
    finite float32 / float64 volume they are read from each slice sorted
    (:func:`_linear_percentiles`, several times faster than ``np.percentile``'s multi-``kth``
    partition), anything else goes through ``np.percentile`` itself."""
    cost = np.asarray(cost_volume)
    rows = cost.reshape(len(cost), -1)
    if rows.dtype in (np.float32, np.float64) and rows.shape[1] and np.isfinite(rows).all():
        lo, hi = _linear_percentiles(rows, (5.0, 95.0))
    else:
        lo, hi = np.percentile(rows.astype(np.float64), [5.0, 95.0], axis=1)
    return np.maximum(hi - lo, 1e-6)


def _linear_percentiles(rows: np.ndarray, percents: tuple[float, ...]) -> list[np.ndarray]:
    """``np.percentile(rows.astype(float64), percents, axis=1)`` for finite ``(T, N)`` float
    rows, as numpy computes it (virtual index ``(N - 1) q``, the two order statistics around
    it, numpy's ``_lerp``), with the order statistics taken from one sort per row."""
    n = rows.shape[1]
    ordered = np.sort(rows, axis=1)  # float32 -> float64 keeps the order and the values
    out = []
    for q in np.true_divide(np.asarray(percents, dtype=np.float64), 100):
        virtual = (n - 1) * q
        below = np.floor(virtual)
        t = virtual - below
        i = int(below)
        a = ordered[:, i].astype(np.float64)
        b = ordered[:, min(i + 1, n - 1)].astype(np.float64)
        diff = b - a
        out.append(b - diff * (1 - t) if t >= 0.5 else a + diff * t)
    return out


@dataclass(frozen=True)
class ForecastCost:
    """How a learned planner adds its own forecasts to its cost volume (module docstring)."""

    weight: float = 0.0
    """Penalty at a surely occupied pixel, in units of the slice's cost spread (0: off)."""
    score_threshold: float = 0.3
    """Detections scoring below this are not rendered."""
    margin_m: float = 2.5
    """Each forecast box grows by this on every side [m] (about the ego's half length)."""
    growth_mps: float = 0.0
    """... and by this times the step's time [m/s * s] more: the margin at plan time ``t`` is
    ``margin_m + growth_mps * t``, for forecasts whose error grows with the horizon."""
    occupancy_weight: float = 0.0
    """Penalty at a pixel the occupancy header is sure of, in the same units (0: off)."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.weight) and self.weight >= 0):
            raise ValueError(f"ForecastCost.weight must be finite and >= 0, got {self.weight}")
        if not 0.0 <= self.score_threshold < 1.0:
            raise ValueError("ForecastCost.score_threshold must be in [0, 1), got "
                             f"{self.score_threshold}")
        if not (np.isfinite(self.margin_m) and self.margin_m >= 0):
            raise ValueError(f"ForecastCost.margin_m must be finite and >= 0, got {self.margin_m}")
        if not (np.isfinite(self.growth_mps) and self.growth_mps >= 0):
            raise ValueError("ForecastCost.growth_mps must be finite and >= 0, got "
                             f"{self.growth_mps}")
        if not (np.isfinite(self.occupancy_weight) and self.occupancy_weight >= 0):
            raise ValueError("ForecastCost.occupancy_weight must be finite and >= 0, got "
                             f"{self.occupancy_weight}")

    @property
    def uses_probabilities(self) -> bool:
        """Whether the occupancy header's probabilities are added (the planner runs the header
        only then)."""
        return self.occupancy_weight > 0

    @property
    def enabled(self) -> bool:
        return self.weight > 0 or self.uses_probabilities

    def margins_m(self, steps: int) -> np.ndarray:
        """``(steps,)``: the margin [m] at each plan time (:data:`PLAN_TIMES_S`)."""
        return self.margin_m + self.growth_mps * PLAN_TIMES_S[:steps]

    def apply(self, cost_volume: np.ndarray, boxes: np.ndarray, scores: np.ndarray,
              grid: GridSpec, spread: np.ndarray | None = None,
              probabilities: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(C', occupancy)``, both ``(T, H, W)``: the cost volume with the forecasts added,
        from ``boxes (K, T, 5)`` at the cost volume's time steps (the plan times) and their
        ``scores (K,)``, and with ``occupancy_weight`` > 0 the occupancy header's
        ``probabilities`` ``(T, H, W)``. ``occupancy`` is what was added over the spread
        (``weight * box occupancy + occupancy_weight * probabilities``, over ``weight`` when it
        is > 0, so a box's pixels read its score). ``spread`` ``(T,)``: the cost spread to scale
        by (default: this cost volume's own, :func:`slice_spread`)."""
        cost = np.asarray(cost_volume, dtype=np.float64)
        s = slice_spread(cost) if spread is None else np.asarray(spread, dtype=np.float64)
        # the terms are >= 0 (scores, probabilities), so starting from the first term instead
        # of zeros + it is the same sum bit for bit
        added = None
        if self.weight > 0:
            added = self.weight * render_occupancy(boxes, scores, grid,
                                                   self.margins_m(len(cost)))
        if self.uses_probabilities:
            if probabilities is None:
                raise ValueError("ForecastCost: occupancy_weight > 0 needs the occupancy "
                                 "header's probabilities")
            p = np.asarray(probabilities, dtype=np.float64)
            if p.shape != cost.shape:
                raise ValueError(f"ForecastCost: probabilities {p.shape} must be {cost.shape}")
            if added is None:
                added = self.occupancy_weight * p
            else:
                added += self.occupancy_weight * p
        if added is None:
            added = np.zeros_like(cost)
        elif added.shape != cost.shape:  # boxes of one step: broadcast over the volume
            added = np.zeros_like(cost) + added
        out = cost + s.reshape(-1, 1, 1) * added
        occ = added / (self.weight if self.weight > 0 else 1.0)
        return out.astype(np.asarray(cost_volume).dtype), occ


def decode_detections(cls_logits: np.ndarray, reg: np.ndarray, anchors: np.ndarray,
                      score_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """The detection header's boxes ``(K, T+1, 5)`` (t = 0 .. T) and scores ``(K,)`` for one
    frame: every anchor whose score ``sigmoid(logit)`` reaches ``score_threshold``.

    Args:
        cls_logits: ``(A, h, w)`` anchor logits.
        reg: ``(A, T+1, 6, h, w)`` box deltas (:func:`pad_sim.agents.boxes.encode_boxes`).
        anchors: ``(A, h, w, 5)`` :func:`pad_sim.agents.boxes.anchor_boxes`.

    No suppression: an actor is claimed by every cell inside its box, and the occupancy takes
    the maximum over boxes, so duplicates cover the same pixels.
    """
    import torch

    from pad_sim.agents.boxes import decode_boxes

    logits = np.asarray(cls_logits, dtype=np.float64)
    scores = 1.0 / (1.0 + np.exp(-logits))
    a, i, j = np.nonzero(scores >= score_threshold)
    if not len(a):
        return np.zeros((0, np.shape(reg)[1], 5)), np.zeros(0)
    deltas = torch.as_tensor(np.asarray(reg)[a, :, :, i, j], dtype=torch.float64)  # (K, T+1, 6)
    anchor = torch.as_tensor(np.asarray(anchors)[a, i, j], dtype=torch.float64)[:, None, :]
    boxes = decode_boxes(deltas, anchor).numpy()
    return boxes, scores[a, i, j]


def render_occupancy(boxes: np.ndarray, scores: np.ndarray, grid: GridSpec,
                     margin_m: float | np.ndarray = 0.0) -> np.ndarray:
    """``(T, H, W)`` float: at each pixel centre and step, the highest score of the boxes
    ``(K, T, 5)`` that cover it, each grown by ``margin_m`` on every side (one value, or one
    per step ``(T,)``; 0 where none does; non-finite boxes are skipped).

    Vectorised over the K x T boxes: each box is tested on the pixel centres of its own
    bounding window (all windows padded to the largest, in chunks of at most
    :data:`_RENDER_CHUNK` pixels), with the per-pixel arithmetic of one box at a time, so the
    result is the same bit for bit; the scores are max-scattered into the output."""
    boxes = np.asarray(boxes, dtype=np.float64)
    scores = np.asarray(scores, dtype=np.float64)
    if boxes.ndim != 3 or boxes.shape[-1] != 5 or scores.shape != boxes.shape[:1]:
        raise ValueError(f"render_occupancy: boxes must be (K, T, 5) with scores (K,), got "
                         f"{boxes.shape} and {scores.shape}")
    steps = boxes.shape[1]
    margins = np.broadcast_to(np.asarray(margin_m, dtype=np.float64), boxes.shape[1:2])
    height, width = grid.shape
    out = np.zeros((steps, height, width))
    flat_boxes = boxes.reshape(-1, 5)  # box k at step t is row k * T + t
    keep = np.isfinite(flat_boxes).all(axis=1)
    if not keep.any():
        return out
    t_idx = np.tile(np.arange(steps), len(boxes))[keep]
    score = np.repeat(scores, steps)[keep]
    x, y, h, length, wid = flat_boxes[keep].T
    half_l, half_w = 0.5 * length + margins[t_idx], 0.5 * wid + margins[t_idx]
    c, s = np.cos(h), np.sin(h)
    ex, ey = np.abs(c) * half_l + np.abs(s) * half_w, np.abs(s) * half_l + np.abs(c) * half_w
    res = grid.resolution_m
    # pixel window of each box's bounding box (rows along -x, columns along -y), clipped
    r0 = np.clip(np.floor((grid.x_max_m - x - ex) / res), 0, height).astype(np.intp)
    r1 = np.clip(np.ceil((grid.x_max_m - x + ex) / res), 0, height).astype(np.intp)
    c0 = np.clip(np.floor((grid.y_half_m - y - ey) / res), 0, width).astype(np.intp)
    c1 = np.clip(np.ceil((grid.y_half_m - y + ey) / res), 0, width).astype(np.intp)
    hit = (r0 < r1) & (c0 < c1)
    if not hit.any():
        return out
    (x, y, half_l, half_w, c, s, r0, r1, c0, c1, t_idx, score) = (
        a[hit] for a in (x, y, half_l, half_w, c, s, r0, r1, c0, c1, t_idx, score))
    rows_max, cols_max = int((r1 - r0).max()), int((c1 - c0).max())
    chunk = max(1, _RENDER_CHUNK // (rows_max * cols_max))
    flat_out = out.reshape(-1)
    for i in range(0, len(x), chunk):
        j = slice(i, i + chunk)
        rows = r0[j, None] + np.arange(rows_max)  # (N, R)
        cols = c0[j, None] + np.arange(cols_max)  # (N, C)
        px = grid.x_max_m - (rows + 0.5) * res - x[j, None]
        py = grid.y_half_m - (cols + 0.5) * res - y[j, None]
        cj, sj = c[j, None, None], s[j, None, None]
        along = cj * px[:, :, None] + sj * py[:, None, :]
        across = -sj * px[:, :, None] + cj * py[:, None, :]
        inside = ((np.abs(along) <= half_l[j, None, None])
                  & (np.abs(across) <= half_w[j, None, None])
                  & (rows < r1[j, None])[:, :, None] & (cols < c1[j, None])[:, None, :])
        n, r, q = np.nonzero(inside)
        where = (t_idx[j][n] * height + rows[n, r]) * width + cols[n, q]
        np.maximum.at(flat_out, where, score[j][n])
    return out


_RENDER_CHUNK = 1 << 20
"""Most padded window pixels :func:`render_occupancy` tests at once (bounds its memory)."""
