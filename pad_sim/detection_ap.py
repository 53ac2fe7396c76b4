"""Bird's-eye-view detection AP (the paper's Table IV): rotated box IoU, rotated NMS, the region
filter and average precision over frames. Pure numpy + shapely; no torch.

Boxes are ``(N, 5)`` rows ``[x, y, heading, length, width]`` (metres, radians; any planar frame,
in PAD the ego frame), as :func:`pad_sim.geometry.box_corners` reads them.

- :func:`box_iou`: the exact IoU of every pair of two box sets (shapely polygon intersection;
  pairs whose circumscribed circles are apart are 0 without a polygon operation);
- :func:`rotated_nms`: greedy non-maximum suppression by descending score;
- :func:`centres_in_mask`: which box centres lie in the active cells of a boolean mask over a
  :class:`~pad_sim.grid.GridSpec` (any cell size that divides the grid, e.g. the half-resolution
  attention mask); a region of the grid (the paper's *Attended Region*; an all-true mask gives
  the *Full* grid) is scored either by :func:`region_frame`, COCO's rule for a subset of the
  objects (the cars outside are ignored, with the predictions that match them, and an
  unmatched prediction is a false positive only inside), or by :func:`filter_frame`, a hard cut
  of the cars and the predictions by their centres (which counts a box straddling the edge as
  a miss or a false positive);
- :func:`match_frame` and :func:`average_precision`: each frame's predictions, by descending
  score, claim the unmatched ground-truth box of highest IoU if it reaches the threshold (each
  ground-truth box matched once; a prediction that finds none is a false positive), then the
  predictions of all frames are ranked by score into one precision-recall curve.

**Interpolation: all-point** (PASCAL VOC 2010 onwards): AP is the area under the precision
envelope ``p_interp(r) = max_{r' >= r} p(r')``, summed exactly over the recall steps. The paper
does not name its AP; it reports it as "mAP" on its own data set in the tradition of the Uber
ATG detectors it builds on (PIXOR, PnPNet), which give AP as the area under the precision-recall
curve, and all-point is that area exactly, where KITTI's 40 recall points (or VOC 2007's 11) are
a sampled approximation of it. With no ground truth the AP is undefined: ``nan`` (not 0 nor 1);
with ground truth and no prediction it is 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from pad_sim.geometry import box_corners
from pad_sim.grid import GridSpec


def _boxes(boxes: np.ndarray, name: str) -> np.ndarray:
    """``boxes`` as a float ``(N, 5)`` array; raises on a bad shape, a non-finite value or a
    non-positive length / width."""
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 5)
    if arr.ndim != 2 or arr.shape[1] != 5:
        raise ValueError(f"{name} must be (N, 5) [x, y, heading, length, width], got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} holds a non-finite value")
    if len(arr) and not (arr[:, 3:] > 0).all():
        raise ValueError(f"{name}: every length and width must be > 0")
    return arr


def _scores(scores: np.ndarray, n: int, name: str) -> np.ndarray:
    arr = np.asarray(scores, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name} must be ({n},), one per box, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} holds a non-finite value")
    return arr


def _polygons(boxes: np.ndarray) -> np.ndarray:
    corners = box_corners(*boxes.T)  # (N, 4, 2), counter-clockwise
    return shapely.polygons(corners)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(N, M)``: the intersection over union of the rotated boxes ``a`` ``(N, 5)`` and ``b``
    ``(M, 5)`` (exact polygon areas)."""
    a, b = _boxes(a, "box_iou: a"), _boxes(b, "box_iou: b")
    out = np.zeros((len(a), len(b)))
    if not len(a) or not len(b):
        return out
    # circumscribed circles apart -> no overlap (and no polygon operation)
    ra, rb = 0.5 * np.hypot(a[:, 3], a[:, 4]), 0.5 * np.hypot(b[:, 3], b[:, 4])
    dist = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    i, j = np.nonzero(dist < ra[:, None] + rb[None, :])
    if not len(i):
        return out
    pa, pb = _polygons(a), _polygons(b)
    inter = shapely.area(shapely.intersection(pa[i], pb[j]))
    area_a, area_b = a[:, 3] * a[:, 4], b[:, 3] * b[:, 4]
    out[i, j] = inter / (area_a[i] + area_b[j] - inter)
    return out


def rotated_nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices of the boxes greedy NMS keeps, by descending score (ties: the earlier index
    first): a box is dropped when its IoU with a kept, higher-ranked box exceeds
    ``iou_threshold``."""
    boxes = _boxes(boxes, "rotated_nms: boxes")
    scores = _scores(scores, len(boxes), "rotated_nms: scores")
    if not 0.0 <= iou_threshold <= 1.0:
        raise ValueError(f"rotated_nms: iou_threshold must be in [0, 1], got {iou_threshold}")
    order = np.argsort(-scores, kind="stable")
    iou = box_iou(boxes[order], boxes[order])
    alive = np.ones(len(order), dtype=bool)
    keep = []
    for r in range(len(order)):
        if not alive[r]:
            continue
        keep.append(order[r])
        alive[r + 1:] &= ~(iou[r, r + 1:] > iou_threshold)
    return np.asarray(keep, dtype=np.intp)


def centres_in_mask(boxes: np.ndarray, mask: np.ndarray, grid: GridSpec) -> np.ndarray:
    """``(N,)`` bool: whether each box's centre lies in an active cell of ``mask`` ``(h, w)``
    bool, a mask over ``grid``'s extent whose cells are ``grid.height / h`` by
    ``grid.width / w`` pixels (the full grid or a coarser one, e.g. the attention mask at half
    resolution). A centre off the grid is outside; one on a cell edge belongs to the cell
    ahead / on its left (the one :meth:`GridSpec.to_pixel` floors to)."""
    boxes = _boxes(boxes, "centres_in_mask: boxes")
    mask = np.asarray(mask)
    if mask.dtype != bool or mask.ndim != 2:
        raise ValueError(f"centres_in_mask: mask must be a 2-D bool array, got {mask.dtype} "
                         f"{mask.shape}")
    h, w = mask.shape
    if grid.height % h or grid.width % w:
        raise ValueError(f"centres_in_mask: a mask of {mask.shape} cells does not divide the "
                         f"grid's {grid.shape} pixels")
    rc = grid.to_pixel(boxes[:, :2]) / np.array([grid.height // h, grid.width // w])
    r, c = np.floor(rc[:, 0]).astype(np.intp), np.floor(rc[:, 1]).astype(np.intp)
    on = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    out = np.zeros(len(boxes), dtype=bool)
    out[on] = mask[r[on], c[on]]
    return out


def _flags(flags: np.ndarray | None, n: int, name: str) -> np.ndarray:
    if flags is None:
        return np.zeros(n, dtype=bool)
    arr = np.asarray(flags)
    if arr.dtype != bool or arr.shape != (n,):
        raise ValueError(f"{name} must be ({n},) bool, one per box, got {arr.dtype} {arr.shape}")
    return arr


@dataclass(frozen=True)
class Frame:
    """One frame's predictions ``(K, 5)`` with their scores ``(K,)`` and its ground-truth boxes
    ``(N, 5)``; optionally which ground-truth boxes are *ignored* (``gt_ignore`` ``(N,)``: not
    counted, and a prediction matching one is neither a true nor a false positive) and which
    predictions are *outside* (``pred_outside`` ``(K,)``: not a false positive when they match
    nothing), COCO's rule for scoring a subset of the objects (:func:`region_frame`)."""

    boxes: np.ndarray
    scores: np.ndarray
    gt: np.ndarray
    gt_ignore: np.ndarray | None = None
    pred_outside: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "boxes", _boxes(self.boxes, "Frame.boxes"))
        object.__setattr__(self, "scores",
                           _scores(self.scores, len(self.boxes), "Frame.scores"))
        object.__setattr__(self, "gt", _boxes(self.gt, "Frame.gt"))
        object.__setattr__(self, "gt_ignore",
                           _flags(self.gt_ignore, len(self.gt), "Frame.gt_ignore"))
        object.__setattr__(self, "pred_outside",
                           _flags(self.pred_outside, len(self.boxes), "Frame.pred_outside"))


def filter_frame(frame: Frame, mask: np.ndarray, grid: GridSpec) -> Frame:
    """The frame with only the predictions and the ground-truth boxes whose centre lies in
    ``mask``'s active cells (:func:`centres_in_mask`): a hard cut, where a car inside whose box
    is predicted with its centre just outside is a miss, and the reverse a false positive (the
    boundary counts twice; :func:`region_frame` does not)."""
    keep = centres_in_mask(frame.boxes, mask, grid)
    keep_gt = centres_in_mask(frame.gt, mask, grid)
    return Frame(frame.boxes[keep], frame.scores[keep], frame.gt[keep_gt],
                 frame.gt_ignore[keep_gt], frame.pred_outside[keep])


def region_frame(frame: Frame, mask: np.ndarray, grid: GridSpec) -> Frame:
    """The frame scored on the cars whose centre lies in ``mask``'s active cells
    (:func:`centres_in_mask`), by COCO's rule for a subset of the objects (its area ranges):
    the other cars are ignored (a prediction that matches one counts neither way), and a
    prediction that matches no car is a false positive only when its own centre is inside."""
    return Frame(frame.boxes, frame.scores, frame.gt,
                 frame.gt_ignore | ~centres_in_mask(frame.gt, mask, grid),
                 frame.pred_outside | ~centres_in_mask(frame.boxes, mask, grid))


def match_frame(frame: Frame, iou_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """``(scores, tp)`` of the frame's counted predictions in descending score order (ties: the
    earlier index first). Each prediction in that order claims the still unmatched,
    not-ignored ground-truth box of highest IoU if that reaches ``iou_threshold`` (a true
    positive); failing that the unmatched ignored box of highest IoU if it does (not counted);
    failing that it is a false positive, or not counted when it lies outside
    (``frame.pred_outside``)."""
    if not 0.0 < iou_threshold <= 1.0:
        raise ValueError(f"match_frame: iou_threshold must be in (0, 1], got {iou_threshold}")
    order = np.argsort(-frame.scores, kind="stable")
    iou = box_iou(frame.boxes[order], frame.gt)
    free = np.ones(len(frame.gt), dtype=bool)
    tp = np.zeros(len(order), dtype=bool)
    counted = ~frame.pred_outside[order]
    for k in range(len(order)):
        for pool in (~frame.gt_ignore, frame.gt_ignore):
            cand = np.where(free & pool, iou[k], -1.0)
            g = int(np.argmax(cand)) if len(cand) else 0
            if len(cand) and cand[g] >= iou_threshold:
                free[g] = False
                tp[k], counted[k] = not frame.gt_ignore[g], not frame.gt_ignore[g]
                break
    return frame.scores[order][counted], tp[counted]


@dataclass(frozen=True)
class APResult:
    """Average precision over a set of frames, with its precision-recall curve (one point per
    prediction, by descending score)."""

    ap: float
    """All-point interpolated AP in [0, 1]; nan when there is no ground truth."""
    n_gt: int
    n_pred: int
    n_tp: int
    precision: np.ndarray
    recall: np.ndarray


def interpolated_ap(precision: np.ndarray, recall: np.ndarray) -> float:
    """The all-point interpolated AP of a precision-recall curve ordered by descending score
    (recall non-decreasing): sum over the recall steps of the step times the highest precision
    at that recall or beyond."""
    p = np.asarray(precision, dtype=np.float64)
    r = np.asarray(recall, dtype=np.float64)
    if p.shape != r.shape or p.ndim != 1:
        raise ValueError(f"interpolated_ap: precision and recall must be equal 1-D arrays, "
                         f"got {p.shape} and {r.shape}")
    if len(r) and (np.diff(r) < 0).any():
        raise ValueError("interpolated_ap: recall must be non-decreasing (descending score)")
    if not len(r):
        return 0.0
    envelope = np.maximum.accumulate(p[::-1])[::-1]
    steps = np.diff(np.concatenate([[0.0], r]))
    return float(np.sum(steps * envelope))


def average_precision(frames: Sequence[Frame], iou_threshold: float) -> APResult:
    """AP at ``iou_threshold`` of the predictions of all ``frames`` against their ground truth
    (matched per frame, :func:`match_frame`; ranked together by score, ties in frame order)."""
    return pooled_ap([match_frame(f, iou_threshold) for f in frames],
                     [int((~f.gt_ignore).sum()) for f in frames])


def pooled_ap(matches: Sequence[tuple[np.ndarray, np.ndarray]], n_gt: Sequence[int]
              ) -> APResult:
    """AP of frames already matched: ``matches`` the ``(scores, tp)`` of each frame
    (:func:`match_frame`) and ``n_gt`` its counted ground-truth boxes; ranked together by
    score, ties in frame order (a bootstrap over frames resamples these)."""
    if len(matches) != len(n_gt):
        raise ValueError(f"pooled_ap: {len(matches)} frames' matches but {len(n_gt)} counts")
    s = np.concatenate([m[0] for m in matches]) if len(matches) else np.zeros(0)
    tp = np.concatenate([m[1] for m in matches]) if len(matches) else np.zeros(0, dtype=bool)
    total = int(np.sum(n_gt))
    order = np.argsort(-s, kind="stable")
    tp = tp[order]
    cum_tp = np.cumsum(tp)
    precision = cum_tp / np.arange(1, len(tp) + 1)
    if total == 0:
        return APResult(float("nan"), 0, len(tp), 0, precision, np.zeros(len(tp)))
    recall = cum_tp / total
    n_tp = int(cum_tp[-1]) if len(tp) else 0
    return APResult(interpolated_ap(precision, recall), total, len(tp), n_tp, precision, recall)
