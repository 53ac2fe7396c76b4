"""pad_sim.detection_ap against hand-computed answers: rotated IoU, NMS, matching, the
all-point AP of hand-worked precision-recall curves, and the region filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pad_sim.detection_ap import (
    Frame,
    average_precision,
    box_iou,
    centres_in_mask,
    filter_frame,
    interpolated_ap,
    match_frame,
    region_frame,
    rotated_nms,
)
from pad_sim.grid import GridSpec

CAR = np.array([[10.0, 2.0, 0.3, 5.0, 2.0]])


def test_iou_of_a_box_with_itself_is_one():
    assert box_iou(CAR, CAR) == pytest.approx(np.ones((1, 1)))


def test_iou_of_two_axis_aligned_boxes_by_hand():
    # x in [-2, 2] and [-1, 3], y in [-1, 1]: overlap 3 x 2 = 6, union 8 + 8 - 6 = 10
    a = np.array([[0.0, 0.0, 0.0, 4.0, 2.0]])
    b = np.array([[1.0, 0.0, 0.0, 4.0, 2.0]])
    assert box_iou(a, b)[0, 0] == pytest.approx(0.6)
    # a 2 x 1 box inside a 4 x 2 one: 2 / 8
    inner = np.array([[0.5, 0.0, 0.0, 2.0, 1.0]])
    assert box_iou(a, inner)[0, 0] == pytest.approx(0.25)
    # apart (touching edges included): 0
    far = np.array([[4.0, 0.0, 0.0, 4.0, 2.0], [30.0, 0.0, 0.0, 4.0, 2.0]])
    assert box_iou(a, far) == pytest.approx(np.zeros((1, 2)))


def test_iou_of_a_square_and_itself_turned_a_quarter_is_one():
    sq = np.array([[3.0, -1.0, 0.2, 2.0, 2.0]])
    turned = sq + np.array([0.0, 0.0, math.pi / 2, 0.0, 0.0])
    assert box_iou(sq, turned)[0, 0] == pytest.approx(1.0)
    # a 4 x 2 box turned a quarter about its centre: a 2 x 2 overlap of two 8 m^2 boxes
    rect = np.array([[0.0, 0.0, 0.0, 4.0, 2.0]])
    assert box_iou(rect, rect + [0, 0, math.pi / 2, 0, 0])[0, 0] == pytest.approx(4 / 12)


def test_iou_of_a_square_turned_45_degrees_is_one_over_root_two():
    # side 2: the overlap is a regular octagon, 4 - 2 (2 - sqrt 2)^2 = 8 sqrt 2 - 8;
    # union 8 - that; the ratio is 1 / sqrt 2
    sq = np.array([[0.0, 0.0, 0.0, 2.0, 2.0]])
    turned = np.array([[0.0, 0.0, math.pi / 4, 2.0, 2.0]])
    assert box_iou(sq, turned)[0, 0] == pytest.approx(1 / math.sqrt(2))
    assert box_iou(turned, sq)[0, 0] == pytest.approx(1 / math.sqrt(2))


def test_iou_matrix_shape_and_bad_input():
    a = np.array([[0.0, 0.0, 0.0, 4.0, 2.0], [1.0, 0.0, 0.0, 4.0, 2.0]])
    iou = box_iou(a, a[:1])
    assert iou.shape == (2, 1) and iou[:, 0] == pytest.approx([1.0, 0.6])
    assert box_iou(np.zeros((0, 5)), a).shape == (0, 2)
    with pytest.raises(ValueError, match=r"\(N, 5\)"):
        box_iou(np.zeros((2, 4)), a)
    with pytest.raises(ValueError, match="non-finite"):
        box_iou(np.array([[np.nan, 0, 0, 4, 2]]), a)
    with pytest.raises(ValueError, match="length and width"):
        box_iou(np.array([[0, 0, 0, 0.0, 2]]), a)


def test_nms_keeps_the_higher_scored_of_two_overlapping_boxes():
    boxes = np.array([[0.0, 0.0, 0.0, 4.0, 2.0],    # IoU 0.6 with the next
                      [1.0, 0.0, 0.0, 4.0, 2.0],
                      [20.0, 0.0, 0.0, 4.0, 2.0]])  # alone
    assert list(rotated_nms(boxes, np.array([0.4, 0.9, 0.5]), 0.5)) == [1, 2]
    assert list(rotated_nms(boxes, np.array([0.9, 0.4, 0.5]), 0.5)) == [0, 2]
    # an overlap at or below the threshold survives
    assert sorted(rotated_nms(boxes, np.array([0.9, 0.4, 0.5]), 0.6)) == [0, 1, 2]
    # a chain: the middle box is suppressed by the first; the third, 0 IoU with the first, stays
    chain = np.array([[0.0, 0, 0, 4, 2], [2.0, 0, 0, 4, 2], [4.0, 0, 0, 4, 2]])
    assert list(rotated_nms(chain, np.array([0.9, 0.8, 0.7]), 0.3)) == [0, 2]
    assert len(rotated_nms(np.zeros((0, 5)), np.zeros(0), 0.1)) == 0
    with pytest.raises(ValueError, match="one per box"):
        rotated_nms(boxes, np.array([0.9, 0.4]), 0.5)


def _shifted(gt: np.ndarray, dx: float) -> np.ndarray:
    return gt + np.array([dx, 0.0, 0.0, 0.0, 0.0])


GT3 = np.array([[10.0, 0.0, 0.0, 4.0, 2.0], [20.0, 4.0, 0.0, 4.0, 2.0],
                [30.0, -4.0, 0.5, 4.0, 2.0]])


def test_perfect_predictions_have_ap_one():
    frames = [Frame(GT3, np.array([0.9, 0.8, 0.7]), GT3), Frame(GT3[:1], np.array([0.3]), GT3[:1])]
    for thr in (0.3, 0.5, 0.7):
        res = average_precision(frames, thr)
        assert res.ap == pytest.approx(1.0) and (res.n_gt, res.n_pred, res.n_tp) == (4, 4, 4)


def test_a_hand_worked_precision_recall_curve():
    # 3 GT; by score: TP, FP, TP, FP, TP -> precision 1, 1/2, 2/3, 1/2, 3/5 at recall
    # 1/3, 1/3, 2/3, 2/3, 1; the envelope at the recall steps 1/3, 2/3, 1 is 1, 2/3, 3/5:
    # AP = (1 + 2/3 + 3/5) / 3 = 34/45
    far = np.array([[50.0, 10.0, 0.0, 4.0, 2.0]])
    boxes = np.concatenate([GT3[:1], far, GT3[1:2], far + [5, 0, 0, 0, 0], GT3[2:]])
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5])
    res = average_precision([Frame(boxes, scores, GT3)], 0.5)
    assert res.precision == pytest.approx([1, 1 / 2, 2 / 3, 1 / 2, 3 / 5])
    assert res.recall == pytest.approx([1 / 3, 1 / 3, 2 / 3, 2 / 3, 1])
    assert res.ap == pytest.approx(34 / 45)
    # the same predictions split over three frames rank the same: the same AP
    frames = [Frame(boxes[[0, 1]], scores[[0, 1]], GT3[:1]),
              Frame(boxes[[2, 3]], scores[[2, 3]], GT3[1:2]),
              Frame(boxes[[4]], scores[[4]], GT3[2:])]
    assert average_precision(frames, 0.5).ap == pytest.approx(34 / 45)


def test_false_positives_with_higher_scores_lower_the_ap_by_hand():
    gt = GT3[:2]
    fp = np.array([[50.0, 10.0, 0.0, 4.0, 2.0]])
    # FP, TP, TP: precision 0, 1/2, 2/3 at recall 0, 1/2, 1: AP = 1/2 * 2/3 + 1/2 * 2/3 = 2/3
    # (the envelope: the raw curve would give 1/2 * 1/2 + 1/2 * 2/3 = 7/12)
    res = average_precision([Frame(np.concatenate([fp, gt]), np.array([0.9, 0.8, 0.7]), gt)], 0.5)
    assert res.ap == pytest.approx(2 / 3)
    # the same FP ranked last costs nothing: AP 1
    res = average_precision([Frame(np.concatenate([fp, gt]), np.array([0.1, 0.8, 0.7]), gt)], 0.5)
    assert res.ap == pytest.approx(1.0)
    # two FPs first: precision 1/3, 2/4 at recall 1/2, 1: AP = 1/2 * 1/2 + 1/2 * 1/2 = 1/2
    two = np.concatenate([fp, fp + [5, 0, 0, 0, 0], gt])
    res = average_precision([Frame(two, np.array([0.9, 0.85, 0.8, 0.7]), gt)], 0.5)
    assert res.ap == pytest.approx(0.5)


def test_the_iou_threshold_decides_a_match():
    # the prediction 1 m off a 4 x 2 box: IoU 0.6, a TP at 0.3 and 0.5, a miss at 0.7
    gt = GT3[:1]
    frame = Frame(_shifted(gt, 1.0), np.array([0.9]), gt)
    assert [average_precision([frame], t).ap for t in (0.3, 0.5, 0.7)] == \
        pytest.approx([1.0, 1.0, 0.0])


def test_each_ground_truth_box_is_matched_once():
    # two predictions on one car: the higher-scored one matches, the duplicate is an FP
    gt = GT3[:1]
    frame = Frame(np.concatenate([_shifted(gt, 0.5), gt]), np.array([0.9, 0.8]), gt)
    scores, tp = match_frame(frame, 0.5)
    assert list(scores) == [0.9, 0.8] and list(tp) == [True, False]
    # a prediction takes the *unmatched* box of highest IoU: the second prediction's best box
    # (IoU 6.8 / 9.2) is taken, so it claims the other (IoU 6.2 / 9.8 >= 0.5): two TPs, where
    # VOC's rule (the best box or nothing) would call it an FP
    gt2 = np.array([[0.0, 0.0, 0.0, 4.0, 2.0], [1.5, 0.0, 0.0, 4.0, 2.0]])
    pred = np.array([[0.0, 0.0, 0.0, 4.0, 2.0], [0.6, 0.0, 0.0, 4.0, 2.0]])
    assert box_iou(pred[1:], gt2)[0] == pytest.approx([6.8 / 9.2, 6.2 / 9.8])
    _, tp = match_frame(Frame(pred, np.array([0.9, 0.8]), gt2), 0.5)
    assert list(tp) == [True, True]
    _, tp = match_frame(Frame(pred, np.array([0.9, 0.8]), gt2), 0.7)  # 0.63 < 0.7
    assert list(tp) == [True, False]


def test_no_ground_truth_gives_nan_and_no_prediction_gives_zero():
    fp = np.array([[50.0, 10.0, 0.0, 4.0, 2.0]])
    res = average_precision([Frame(fp, np.array([0.9]), np.zeros((0, 5)))], 0.5)
    assert math.isnan(res.ap) and (res.n_gt, res.n_pred) == (0, 1)
    assert math.isnan(average_precision([], 0.5).ap)
    res = average_precision([Frame(np.zeros((0, 5)), np.zeros(0), GT3)], 0.5)
    assert res.ap == 0.0 and res.n_gt == 3
    with pytest.raises(ValueError, match="iou_threshold"):
        average_precision([Frame(fp, np.array([0.9]), fp)], 0.0)


def test_interpolated_ap_of_a_curve():
    # the envelope lifts the dip: precision 1, 1/2, 2/3 at recall 1/4, 1/2, 3/4 counts the
    # step to 1/2 at 2/3: 1/4 + 1/4 * 2/3 + 1/4 * 2/3 = 7/12 (the raw curve would give 13/24)
    assert interpolated_ap(np.array([1.0, 0.5, 2 / 3]), np.array([0.25, 0.5, 0.75])) == \
        pytest.approx(7 / 12)
    # a repeated recall (a false positive) adds no area: 1/4 * 1 + 0 + 1/4 * 2/3 = 5/12
    assert interpolated_ap(np.array([1.0, 0.5, 2 / 3]), np.array([0.25, 0.25, 0.5])) == \
        pytest.approx(5 / 12)
    with pytest.raises(ValueError, match="non-decreasing"):
        interpolated_ap(np.array([1.0, 1.0]), np.array([0.5, 0.25]))


GRID = GridSpec(x_min_m=-4.0, x_max_m=4.0, y_half_m=2.0, resolution_m=1.0)
"""8 x 4 pixels: rows along -x from x = 4, columns along -y from y = 2."""


def test_centres_in_a_mask_by_hand():
    mask = np.zeros((4, 2), dtype=bool)  # cells of 2 x 2 pixels (2 m x 2 m)
    mask[0, 0] = True  # x in [2, 4], y in [0, 2]
    mask[3, 1] = True  # x in [-4, -2], y in [-2, 0]
    boxes = np.array([[3.0, 1.0, 0, 4, 2],     # in cell (0, 0)
                      [3.0, -1.0, 0, 4, 2],    # cell (0, 1): off
                      [-3.0, -1.0, 0, 4, 2],   # cell (3, 1)
                      [0.5, 0.5, 0, 4, 2],     # cell (1, 0): off
                      [5.0, 1.0, 0, 4, 2],     # ahead of the grid
                      [-3.0, -2.5, 0, 4, 2]])  # right of the grid
    assert list(centres_in_mask(boxes, mask, GRID)) == [True, False, True, False, False, False]
    # a full-resolution mask of the same cells says the same
    fine = np.kron(mask, np.ones((2, 2), dtype=bool))
    assert list(centres_in_mask(boxes, fine, GRID)) == [True, False, True, False, False, False]
    # an all-true mask: the grid itself
    assert list(centres_in_mask(boxes, np.ones((1, 1), bool), GRID)) == \
        [True, True, True, True, False, False]
    with pytest.raises(ValueError, match="does not divide"):
        centres_in_mask(boxes, np.ones((3, 2), bool), GRID)
    with pytest.raises(ValueError, match="bool"):
        centres_in_mask(boxes, np.ones((4, 2)), GRID)


def test_region_filtering_changes_the_ap_by_hand():
    mask = np.zeros((4, 2), dtype=bool)
    mask[0, :] = True  # the front 2 m: x in [2, 4]
    gt = np.array([[3.0, 1.0, 0, 1.0, 0.8], [-3.0, 1.0, 0, 1.0, 0.8]])
    boxes = np.array([[3.0, -1.0, 0, 1.0, 0.8],    # FP, in the region
                      [-3.0, 1.0, 0, 1.0, 0.8],    # TP on the rear car, outside
                      [3.0, 1.0, 0, 1.0, 0.8]])    # TP on the front car, in
    frame = Frame(boxes, np.array([0.9, 0.8, 0.7]), gt)
    # full: FP, TP, TP -> 2/3 (as by hand above)
    assert average_precision([frame], 0.5).ap == pytest.approx(2 / 3)
    inside = filter_frame(frame, mask, GRID)
    assert inside.gt.tolist() == gt[:1].tolist() and list(inside.scores) == [0.9, 0.7]
    # region: FP, TP with one GT -> precision 1/2 at recall 1: AP 1/2
    assert average_precision([inside], 0.5).ap == pytest.approx(0.5)


def test_the_region_rule_ignores_the_cars_outside_by_hand():
    mask = np.zeros((4, 2), dtype=bool)
    mask[0, :] = True  # the region: x in [2, 4]
    size = [1.0, 0.8]
    gt = np.array([[2.2, 1.0, 0, *size],     # A, inside (just)
                   [-3.0, 1.0, 0, *size],    # B, outside
                   [1.8, -1.0, 0, *size]])   # C, outside (just)
    boxes = np.array([[-3.0, -1.5, 0, *size],  # 0.95: matches nothing, outside
                      [1.9, 1.0, 0, *size],    # 0.9: on A (IoU 0.56 / 1.04), centre outside
                      [-3.0, 1.0, 0, *size],   # 0.8: on B
                      [2.1, -1.0, 0, *size],   # 0.7: on C (IoU 0.56 / 1.04), centre inside
                      [3.5, -1.0, 0, *size]])  # 0.6: matches nothing, inside
    assert box_iou(boxes[1:2], gt[:1])[0, 0] == pytest.approx(0.56 / 1.04)
    frame = Frame(boxes, np.array([0.95, 0.9, 0.8, 0.7, 0.6]), gt)
    # the full grid: FP, TP, TP, TP, FP over 3 cars -> the envelope is 3/4 at each recall step
    assert average_precision([frame], 0.5).ap == pytest.approx(3 / 4)
    # the region (COCO's rule): only A counts; the boxes on B and C are not counted, nor the
    # unmatched one outside: TP (the box on A, centre outside), FP (inside) -> AP 1
    inside = region_frame(frame, mask, GRID)
    assert list(inside.gt_ignore) == [False, True, True]
    assert list(inside.pred_outside) == [True, True, True, False, False]
    scores, tp = match_frame(inside, 0.5)
    assert list(scores) == [0.9, 0.6] and list(tp) == [True, False]
    res = average_precision([inside], 0.5)
    assert (res.ap, res.n_gt, res.n_pred, res.n_tp) == (pytest.approx(1.0), 1, 2, 1)
    # the hard cut keeps A and the two boxes centred inside, neither on A: AP 0
    cut = filter_frame(frame, mask, GRID)
    assert cut.gt.tolist() == gt[:1].tolist() and list(cut.scores) == [0.7, 0.6]
    assert average_precision([cut], 0.5).ap == 0.0
    # at IoU 0.7 the boxes on A and C miss: the one outside is not counted, the one inside
    # (on C) is then a false positive
    assert average_precision([inside], 0.7).ap == 0.0
    assert match_frame(inside, 0.7)[0].tolist() == [0.7, 0.6]
    # an all-true mask ignores nothing
    everywhere = region_frame(frame, np.ones((1, 1), bool), GRID)
    assert not everywhere.gt_ignore.any() and not everywhere.pred_outside.any()
    with pytest.raises(ValueError, match="gt_ignore"):
        Frame(boxes, frame.scores, gt, gt_ignore=np.zeros(2, bool))
