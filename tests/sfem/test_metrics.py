"""The detection metrics on hand-made predictions, against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from service.sfem.geometry import SegmentLabel
from service.sfem.metrics import (
    average_precision,
    box_iou_matrix,
    line_mask,
    match_boxes,
    match_crossings,
    precision_recall,
    seam_line_iou,
)

LINE = SegmentLabel("solid", 10, 50, 110, 50)


def test_thick_line_mask_has_flat_ends_and_exact_area():
    mask = line_mask([LINE], 200, 100, thickness=20)
    # pixel centres x + 0.5 in [10, 110] → 100 columns; y + 0.5 in [40, 60] → 20 rows
    assert mask.sum() == 2000
    assert mask[40:60, 10:110].all() and not mask[39].any() and not mask[:, 110].any()


def test_seam_line_iou_by_hand():
    shifted = SegmentLabel("solid", 10, 60, 110, 60)
    half = SegmentLabel("dotted", 10, 50, 60, 50)
    assert seam_line_iou([LINE], [LINE], 200, 100) == 1.0
    assert seam_line_iou([shifted], [LINE], 200, 100) == pytest.approx(1000 / 3000)
    assert seam_line_iou([half], [LINE], 200, 100) == pytest.approx(1000 / 2000)
    assert seam_line_iou([], [LINE], 200, 100) == 0.0
    assert seam_line_iou([], [], 200, 100) is None
    # a line with thickness 10 instead: 100 × 10 px, the shifted one does not touch it
    assert seam_line_iou([shifted], [LINE], 200, 100, thickness=10) == 0.0


def test_crossing_matching_by_hand():
    gt = np.array([[0, 100, 100], [0, 200, 100], [1, 50, 300]])
    predicted = np.array(
        [
            [0, 0.9, 105, 100],  # TP: 5 px from the first shoulder
            [0, 0.8, 110, 100],  # FP: that shoulder is taken, the other is 90 px away
            [1, 0.7, 50, 330],  # FP: 30 px > 20 px
            [2, 0.6, 200, 100],  # FP: right place, wrong type
        ]
    )
    tp, fp, fn = match_crossings(predicted, gt, distance_px=20)
    assert (tp, fp, fn) == (1, 3, 2)
    assert precision_recall(tp, fp, fn) == (0.25, pytest.approx(1 / 3))
    assert precision_recall(0, 0, 0) == (None, None)


def test_crossing_matching_takes_the_nearest():
    gt = np.array([[0, 100, 100], [0, 115, 100]])
    # the first prediction is 8 px from one and 7 px from the other: it takes the nearer,
    # which leaves the first for the second prediction
    predicted = np.array([[0, 0.9, 108, 100], [0, 0.5, 92, 100]])
    assert match_crossings(predicted, gt, distance_px=10) == (2, 0, 0)


def test_box_matching_and_iou_by_hand():
    gt = np.array([[0, 50, 50, 20, 20]])
    iou = box_iou_matrix(np.array([[52, 50, 20, 20]]), gt[:, 1:])
    assert iou[0, 0] == pytest.approx(360 / 440)
    predicted = np.array(
        [
            [0, 0.6, 50, 50, 20, 20],  # a duplicate, less confident: FP
            [0, 0.9, 52, 50, 20, 20],  # TP, IoU 0.818
            [1, 0.8, 50, 50, 20, 20],  # wrong class: FP
            [0, 0.7, 70, 50, 20, 20],  # IoU 0: FP
        ]
    )
    out = match_boxes(predicted, gt)
    np.testing.assert_allclose(out, [[0, 0.9, 1], [1, 0.8, 0], [0, 0.7, 0], [0, 0.6, 0]])


def test_average_precision_by_hand():
    # recall 1/3, 1/3, 2/3, 2/3 with precision 1, 1/2, 2/3, 1/2: envelope 1, 2/3, 2/3, 1/2
    ap = average_precision(np.array([0.9, 0.8, 0.7, 0.6]), np.array([1, 0, 1, 0]), 3)
    assert ap == pytest.approx(1 / 3 * 1 + 1 / 3 * 2 / 3)
    assert average_precision(np.array([0.5, 0.4]), np.array([1, 1]), 2) == pytest.approx(1.0)
    assert average_precision(np.array([]), np.array([]), 2) == 0.0
    with pytest.raises(ValueError, match="at least one ground-truth"):
        average_precision(np.array([0.5]), np.array([1]), 0)
