"""Bird's-eye-view detection AP (the paper's Table IV): rotated box IoU, rotated NMS, the region
filter and average precision over frames. Pure numpy + shapely; no torch.

Boxes are ``(N, 5)`` rows ``[x, y, heading, length, width]`` (metres, radians; any planar frame,
in PAD the ego frame), as :func:`pad_sim.geometry.box_corners` reads them.

- :func:`box_iou`: the exact IoU of every pair of two box sets (shapely polygon intersection;
  pairs whose circumscribed circles are apart are 0 without a polygon operation);
- :func:`rotated_nms`: greedy non-maximum suppression by descending score;
- :func:`centres_in_mask`: which box centres lie in the active cells of a boolean mask over a
  :class:`~pad_sim.grid.GridSpec` (any cell size that divides the grid, e.g. the half-resolution
  attention mask), and :func:`filter_frame` which keeps, of a frame's predictions and ground
  truth, those whose centre does (the paper's *Attended Region*; an all-true mask gives the
  *Full* grid);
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


@dataclass(frozen=True)
class Frame:
    """One frame's predictions ``(K, 5)`` with their scores ``(K,)`` and its ground-truth boxes
    ``(N, 5)``."""

    boxes: np.ndarray
    scores: np.ndarray
    gt: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "boxes", _boxes(self.boxes, "Frame.boxes"))
        object.__setattr__(self, "scores",
                           _scores(self.scores, len(self.boxes), "Frame.scores"))
        object.__setattr__(self, "gt", _boxes(self.gt, "Frame.gt"))


def filter_frame(frame: Frame, mask: np.ndarray, grid: GridSpec) -> Frame:
    """The frame with only the predictions and the ground-truth boxes whose centre lies in
    ``mask``'s active cells (:func:`centres_in_mask`)."""
    keep = centres_in_mask(frame.boxes, mask, grid)
    keep_gt = centres_in_mask(frame.gt, mask, grid)
    return Frame(frame.boxes[keep], frame.scores[keep], frame.gt[keep_gt])


def match_frame(frame: Frame, iou_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """``(scores, tp)`` of the frame's predictions in descending score order (ties: the earlier
    index first): ``tp[k]`` is True when prediction k, in that order, claims the still
    unmatched ground-truth box of highest IoU and that IoU reaches ``iou_threshold``."""
    if not 0.0 < iou_threshold <= 1.0:
        raise ValueError(f"match_frame: iou_threshold must be in (0, 1], got {iou_threshold}")
    order = np.argsort(-frame.scores, kind="stable")
    iou = box_iou(frame.boxes[order], frame.gt)
    free = np.ones(len(frame.gt), dtype=bool)
    tp = np.zeros(len(order), dtype=bool)
    for k in range(len(order)):
        if not free.any():
            break
        cand = np.where(free, iou[k], -1.0)
        g = int(np.argmax(cand))
        if cand[g] >= iou_threshold:
            tp[k], free[g] = True, False
    return frame.scores[order], tp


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
    scores, tps = [], []
    n_gt = 0
    for frame in frames:
        s, tp = match_frame(frame, iou_threshold)
        scores.append(s)
        tps.append(tp)
        n_gt += len(frame.gt)
    s = np.concatenate(scores) if scores else np.zeros(0)
    tp = np.concatenate(tps) if tps else np.zeros(0, dtype=bool)
    order = np.argsort(-s, kind="stable")
    tp = tp[order]
    cum_tp = np.cumsum(tp)
    precision = cum_tp / np.arange(1, len(tp) + 1)
    if n_gt == 0:
        return APResult(float("nan"), 0, len(tp), 0, precision, np.zeros(len(tp)))
    recall = cum_tp / n_gt
    n_tp = int(cum_tp[-1]) if len(tp) else 0
    return APResult(interpolated_ap(precision, recall), n_gt, len(tp), n_tp, precision, recall)
