"""The SFEM's detection metrics (paper, Sec. V-B-1), as ``dense_eval`` and the training's
validation compute them.

- **Seam-line IoU**, the paper's SLE metric: predicted and ground-truth segments are drawn
  as thick lines and the two masks compared. A pixel is on a line when its centre projects
  inside the segment and lies within half the thickness of it (flat ends, so that
  hand-made cases have exact areas).
- **Crossing precision and recall**: a predicted crossing is a true positive when an
  unmatched ground-truth crossing of the same type has its centre within ``distance_px``
  of the prediction's centre; predictions are matched greedily from the most confident,
  to the nearest candidate. Counts are summed over all images before dividing.
- **mAP@0.5 per class**: all-point interpolated average precision with box IoU ≥ 0.5.
"""

from __future__ import annotations

import math

import numpy as np

from service.sfem.geometry import SegmentLabel

LINE_THICKNESS_PX = 20
CROSSING_DISTANCE_PX = 20.0
AP_IOU = 0.5


# --- seam-line IoU -------------------------------------------------------------------------------


def line_mask(
    segments: list[SegmentLabel], width: int, height: int, thickness: float = LINE_THICKNESS_PX
) -> np.ndarray:
    """(H, W) bool mask of the segments drawn ``thickness`` px thick with flat ends."""
    mask = np.zeros((height, width), dtype=bool)
    half = thickness / 2
    for seg in segments:
        x0 = max(0, math.floor(min(seg.x1, seg.x2) - half))
        x1 = min(width, math.ceil(max(seg.x1, seg.x2) + half) + 1)
        y0 = max(0, math.floor(min(seg.y1, seg.y2) - half))
        y1 = min(height, math.ceil(max(seg.y1, seg.y2) + half) + 1)
        if x0 >= x1 or y0 >= y1:
            continue
        px = np.arange(x0, x1) + 0.5
        py = (np.arange(y0, y1) + 0.5)[:, None]
        dx, dy = seg.x2 - seg.x1, seg.y2 - seg.y1
        length_sq = dx * dx + dy * dy
        if length_sq == 0:
            continue
        t = ((px - seg.x1) * dx + (py - seg.y1) * dy) / length_sq
        distance = np.abs((px - seg.x1) * dy - (py - seg.y1) * dx) / math.sqrt(length_sq)
        mask[y0:y1, x0:x1] |= (t >= 0) & (t <= 1) & (distance <= half)
    return mask


def seam_line_iou(
    predicted: list[SegmentLabel],
    ground_truth: list[SegmentLabel],
    width: int,
    height: int,
    thickness: float = LINE_THICKNESS_PX,
) -> float | None:
    """IoU of the two thick-line masks of one image; None when both are empty."""
    a = line_mask(predicted, width, height, thickness)
    b = line_mask(ground_truth, width, height, thickness)
    union = np.count_nonzero(a | b)
    return None if union == 0 else np.count_nonzero(a & b) / union


# --- crossing precision and recall ------------------------------------------------------------


def match_crossings(
    predicted: np.ndarray, ground_truth: np.ndarray, distance_px: float = CROSSING_DISTANCE_PX
) -> tuple[int, int, int]:
    """(TP, FP, FN) of one image. ``predicted`` (N, 4) ``cls, score, x, y``; ``ground_truth``
    (M, 3) ``cls, x, y``."""
    predicted = np.asarray(predicted, dtype=np.float64).reshape(-1, 4)
    ground_truth = np.asarray(ground_truth, dtype=np.float64).reshape(-1, 3)
    used = np.zeros(len(ground_truth), dtype=bool)
    tp = 0
    for cls, _, x, y in predicted[np.argsort(-predicted[:, 1], kind="stable")]:
        distance = np.hypot(ground_truth[:, 1] - x, ground_truth[:, 2] - y)
        candidates = (ground_truth[:, 0] == cls) & ~used & (distance <= distance_px)
        if candidates.any():
            used[np.flatnonzero(candidates)[np.argmin(distance[candidates])]] = True
            tp += 1
    return tp, len(predicted) - tp, len(ground_truth) - tp


def precision_recall(tp: int, fp: int, fn: int) -> tuple[float | None, float | None]:
    precision = tp / (tp + fp) if tp + fp else None
    recall = tp / (tp + fn) if tp + fn else None
    return precision, recall


# --- mAP@0.5 ---------------------------------------------------------------------------------------


def box_iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of (N, 4) against (M, 4) centre-size boxes."""
    a1, a2 = a[:, None, :2] - a[:, None, 2:] / 2, a[:, None, :2] + a[:, None, 2:] / 2
    b1, b2 = b[None, :, :2] - b[None, :, 2:] / 2, b[None, :, :2] + b[None, :, 2:] / 2
    inter = np.clip(np.minimum(a2, b2) - np.maximum(a1, b1), 0, None).prod(axis=2)
    union = a[:, None, 2:].prod(axis=2) + b[None, :, 2:].prod(axis=2) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def match_boxes(
    predicted: np.ndarray, ground_truth: np.ndarray, iou_threshold: float = AP_IOU
) -> np.ndarray:
    """For (N, 6) ``cls, score, cx, cy, w, h`` predictions against (M, 5) ``cls, cx, cy, w, h``
    ground truth of one image: (N, 3) rows ``cls, score, is_tp``, greedy by score, each
    ground-truth box matched at most once to the best-overlapping prediction of its class."""
    predicted = np.asarray(predicted, dtype=np.float64).reshape(-1, 6)
    ground_truth = np.asarray(ground_truth, dtype=np.float64).reshape(-1, 5)
    order = np.argsort(-predicted[:, 1], kind="stable")
    predicted = predicted[order]
    iou = box_iou_matrix(predicted[:, 2:6], ground_truth[:, 1:5])
    used = np.zeros(len(ground_truth), dtype=bool)
    out = np.zeros((len(predicted), 3))
    for i, row in enumerate(predicted):
        candidates = np.where((ground_truth[:, 0] == row[0]) & ~used, iou[i], -1.0)
        j = int(np.argmax(candidates)) if len(candidates) else -1
        hit = j >= 0 and candidates[j] >= iou_threshold
        if hit:
            used[j] = True
        out[i] = row[0], row[1], float(hit)
    return out


def average_precision(scores: np.ndarray, is_tp: np.ndarray, num_ground_truth: int) -> float:
    """All-point interpolated AP: area under the precision envelope over recall."""
    if num_ground_truth == 0:
        raise ValueError("average precision needs at least one ground-truth object")
    order = np.argsort(-np.asarray(scores), kind="stable")
    hits = np.asarray(is_tp, dtype=np.float64)[order]
    tp = np.cumsum(hits)
    fp = np.cumsum(1 - hits)
    recall = np.concatenate([[0.0], tp / num_ground_truth])
    precision = np.concatenate([[1.0], tp / np.maximum(tp + fp, 1e-12)])
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    return float(np.sum((recall[1:] - recall[:-1]) * envelope[1:]))
