"""Evaluating the served SFEM on a DATASET.md folder: the paper's metrics, with a baseline.

Run as served (``SeamPipeline``): the SLE's segments, SCD1's crossings on the image and
SCD2's on the seam-map drawn from the SLE's own segments, merged. Reported:

- **seam-line IoU** (paper: 0.734 on real photos, 20-px lines at 1280): lines
  ``20 · W / 1280`` px thick, so 10 px at 640; the mean per-image IoU.
- **the outline baseline**: the garment's outline (the labelled mask's contour, simplified
  as the labels are) drawn as if it were all seams, with no detector at all. A seam
  detector that does not beat it has learnt the silhouette, not the seams.
- **crossing precision and recall** by type and overall (paper: 0.915 / 0.878, merged
  SCD1 + SCD2), a match within the same radius as the line thickness; SCD1 alone and SCD2
  alone (what the Ab-SI ablation, ``sis-no-seams``, is offered) by type too.
- **seam-line IoU per seam type**: both sides restricted to one type, over the images where
  that type is labelled or predicted.
- **mAP@0.5 per class** of the 16 oriented classes: the predicted segments classed by
  Algorithm 1 in model-input pixels against the ground-truth boxes (``segment_boxes``).
- **garment IoU** of a model with a garment head (the gate of its detections): its map at
  0.5 against the labelled mask, on the model's output grid.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from PIL import Image
from pydantic import BaseModel, Field
from tqdm import tqdm

from service.sfem.cpu import cpu_description
from service.sfem.dataset import load_dataset
from service.sfem.geometry import SegmentLabel, segment_boxes, segment_to_box, simplify_polyline
from service.sfem.merge import merge_crossings
from service.sfem.metrics import (
    average_precision,
    match_boxes,
    match_crossings,
    precision_recall,
    seam_line_iou,
)
from service.sfem.pipeline import SeamPipeline, detections_to_crossings
from service.sfem.runtime import Letterbox
from service.sfem.vocabulary import CROSSING_TYPES, NUM_SLE_CLASSES, SEAM_TYPES, sle_class_name


class ClassAP(BaseModel):
    name: str
    ap50: float | None = Field(description="None when the class has no ground truth")
    ground_truth: int
    predictions: int


class CrossingScore(BaseModel):
    type: str
    ground_truth: int
    precision: float | None
    recall: float | None


class SeamTypeScore(BaseModel):
    type: str
    images: int = Field(description="Images where the type is labelled or predicted")
    seam_line_iou: float | None


class PipelineReport(BaseModel):
    """``sis evaluate-sfem`` of a served pipeline on one dataset."""

    format: Literal["sis-sfem-evaluation"] = "sis-sfem-evaluation"
    version: Literal[1] = 1
    models: dict[str, str | None]
    dataset: str
    categories: list[str]
    images: int
    line_thickness_px: float = Field(description="At the dataset's resolution")
    seam_line_iou: float | None
    outline_baseline_iou: float | None = Field(description="The garment outline as 'seams'")
    crossing_precision: float | None = Field(description="Merged SCD1 + SCD2")
    crossing_recall: float | None
    crossing_by_type: list[CrossingScore]
    scd1_precision: float | None
    scd1_recall: float | None
    scd1_by_type: list[CrossingScore] = Field(default_factory=list)
    scd2_precision: float | None = None
    scd2_recall: float | None = None
    scd2_by_type: list[CrossingScore] = Field(
        default_factory=list, description="SCD2 alone on the seam-map: the Ab-SI candidates"
    )
    scd2_per_image: float | None = Field(None, description="SCD2's crossings per image")
    seam_by_type: list[SeamTypeScore] = Field(default_factory=list)
    measured_on: str = Field("", description="The CPU (model, instruction sets) it ran on")
    networks: dict = Field(default_factory=dict, description="What each role served")
    map50: float | None
    per_class: list[ClassAP]
    garment_iou: float | None = Field(None, description="The garment head's map vs the mask")
    seconds_per_image: float
    created_at: datetime = Field(default_factory=lambda: datetime.now(UTC))


def outline_segments(mask: np.ndarray, max_deviation_px: float) -> list[SegmentLabel]:
    """The mask's outer contours as straight segments (typed 'solid'; only their place counts)."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = []
    for c in contours:
        pts = c[:, 0, :].astype(np.float64) + 0.5
        if len(pts) < 3:
            continue
        pts = np.vstack([pts, pts[:1]])
        out += [SegmentLabel("solid", *e) for e in simplify_polyline(pts, max_deviation_px)]
    return out


def evaluate_pipeline(
    pipeline: SeamPipeline, data_dir: Path, limit: int | None = None, progress: bool = True
) -> PipelineReport:
    import time

    dataset = load_dataset(data_dir)
    items = list(dataset)[:limit] if limit else list(dataset)
    if not items:
        raise ValueError(f"dataset {data_dir} has no images")
    sle = pipeline.model("sle")
    imgsz = sle.card.imgsz
    lam = sle.card.lambda_thres
    ious, baseline, garment_ious = [], [], []
    merged_counts = {t: np.zeros(3, dtype=int) for t in range(len(CROSSING_TYPES))}
    scd1_counts = np.zeros(3, dtype=int)
    scd1_typed = {t: np.zeros(3, dtype=int) for t in range(len(CROSSING_TYPES))}
    scd2_typed = {t: np.zeros(3, dtype=int) for t in range(len(CROSSING_TYPES))}
    scd2_found = 0
    type_ious: dict[str, list[float]] = {t: [] for t in SEAM_TYPES}
    gt_per_type = np.zeros(len(CROSSING_TYPES), dtype=int)
    matched, gt_per_class = [], np.zeros(NUM_SLE_CLASSES, dtype=int)
    categories: set[str] = set()
    thickness = 0.0
    started = time.perf_counter()
    for item in tqdm(items, desc="evaluating the SFEM", unit="image", disable=not progress):
        labels = item.labels
        categories.add(str(labels.meta.get("category", "?")))
        with Image.open(item.image_path) as im:
            image = np.asarray(im.convert("RGB"))
        w, h = labels.width, labels.height
        thickness = 20 * max(w, h) / 1280
        gt_segments = labels.segment_labels()
        result = pipeline.detect(image)
        predicted = [
            SegmentLabel(s["type"], s["x1"], s["y1"], s["x2"], s["y2"]) for s in result.segments
        ]
        iou = seam_line_iou(predicted, gt_segments, w, h, thickness)
        if iou is not None:
            ious.append(iou)
        for t in SEAM_TYPES:
            typed = seam_line_iou(
                [g for g in predicted if g.type == t],
                [g for g in gt_segments if g.type == t],
                w,
                h,
                thickness,
            )
            if typed is not None:
                type_ious[t].append(typed)
        mask = None
        if item.mask_path is not None and item.mask_path.exists():
            with Image.open(item.mask_path) as im:
                mask = np.asarray(im.convert("L")) > 127
            b = seam_line_iou(
                outline_segments(mask, 3.0 * max(w, h) / 640), gt_segments, w, h, thickness
            )
            if b is not None:
                baseline.append(b)
        gt_c = np.array(
            [[CROSSING_TYPES.index(c.type), c.x, c.y] for c in labels.crossings]
        ).reshape(-1, 3)
        gt_per_type += np.bincount(gt_c[:, 0].astype(int), minlength=len(CROSSING_TYPES))
        rows = np.array(
            [
                [CROSSING_TYPES.index(c["type"]), c["confidence"], c["x"], c["y"]]
                for c in result.crossings
            ]
        ).reshape(-1, 4)
        for k in range(len(CROSSING_TYPES)):
            merged_counts[k] += match_crossings(
                rows[rows[:, 0] == k], gt_c[gt_c[:, 0] == k], thickness
            )
        # SCD1 alone, on the image
        scd1 = pipeline.models["scd1"]
        if scd1 is not None:
            analysed = scd1.analyse(image)
            found = analysed.crossings
            if analysed.garment_prob is not None and mask is not None:
                garment_ious.append(grid_iou(analysed.garment_prob >= 0.5, mask, analysed))
            c1 = detections_to_crossings(found)
            c1 = merge_crossings(c1, per_type=pipeline.crossings_per_type)
            rows1 = np.array(
                [[CROSSING_TYPES.index(c["type"]), c["confidence"], c["x"], c["y"]] for c in c1]
            ).reshape(-1, 4)
            scd1_counts += match_crossings(rows1, gt_c, thickness)
            count_by_type(scd1_typed, rows1, gt_c, thickness)
        # SCD2 alone, on the seam-map: the candidates of the Ab-SI ablation
        if pipeline.models["scd2"] is not None:
            c2 = pipeline.detect(image, crossings_only=True).crossings
            scd2_found += len(c2)
            rows2 = np.array(
                [[CROSSING_TYPES.index(c["type"]), c["confidence"], c["x"], c["y"]] for c in c2]
            ).reshape(-1, 4)
            count_by_type(scd2_typed, rows2, gt_c, thickness)
        # mAP@0.5 in model-input pixels, Algorithm 1 on both sides
        box = Letterbox.fit(w, h, imgsz)
        gt_boxes = segment_boxes(gt_segments, box.matrix, imgsz, lam)
        gt_per_class += np.bincount(gt_boxes[:, 0].astype(int), minlength=NUM_SLE_CLASSES)
        pred_rows = []
        for s in result.segments:
            seg = SegmentLabel(
                s["type"],
                s["x1"] * box.scale + box.pad_x,
                s["y1"] * box.scale + box.pad_y,
                s["x2"] * box.scale + box.pad_x,
                s["y2"] * box.scale + box.pad_y,
            )
            ob = segment_to_box(seg, lam)
            if ob is not None:
                pred_rows.append([ob.cls, s["confidence"], ob.cx, ob.cy, ob.w, ob.h])
        matched.append(match_boxes(np.array(pred_rows).reshape(-1, 6), gt_boxes))
    seconds = (time.perf_counter() - started) / len(items)
    all_matched = np.concatenate(matched) if matched else np.zeros((0, 3))
    per_class = []
    for c in range(NUM_SLE_CLASSES):
        rows_c = all_matched[all_matched[:, 0] == c]
        ap = (
            average_precision(rows_c[:, 1], rows_c[:, 2], gt_per_class[c])
            if gt_per_class[c]
            else None
        )
        per_class.append(
            ClassAP(
                name=sle_class_name(c),
                ap50=ap,
                ground_truth=int(gt_per_class[c]),
                predictions=len(rows_c),
            )
        )
    aps = [c.ap50 for c in per_class if c.ap50 is not None]
    total = np.sum(list(merged_counts.values()), axis=0)
    precision, recall = precision_recall(*total.tolist())
    p1, r1 = precision_recall(*scd1_counts.tolist())
    by_type = scores_by_type(merged_counts, gt_per_type)
    p2, r2 = precision_recall(*np.sum(list(scd2_typed.values()), axis=0).tolist())
    has_scd2 = pipeline.models["scd2"] is not None
    return PipelineReport(
        models={k: (str(v.folder) if v is not None else None) for k, v in pipeline.models.items()},
        dataset=str(data_dir),
        categories=sorted(categories),
        images=len(items),
        line_thickness_px=thickness,
        seam_line_iou=float(np.mean(ious)) if ious else None,
        outline_baseline_iou=float(np.mean(baseline)) if baseline else None,
        crossing_precision=precision,
        crossing_recall=recall,
        crossing_by_type=by_type,
        scd1_precision=p1,
        scd1_recall=r1,
        scd1_by_type=scores_by_type(scd1_typed, gt_per_type),
        scd2_precision=p2 if has_scd2 else None,
        scd2_recall=r2 if has_scd2 else None,
        scd2_by_type=scores_by_type(scd2_typed, gt_per_type) if has_scd2 else [],
        scd2_per_image=scd2_found / len(items) if has_scd2 else None,
        seam_by_type=[
            SeamTypeScore(
                type=t,
                images=len(v),
                seam_line_iou=float(np.mean(v)) if v else None,
            )
            for t, v in type_ious.items()
        ],
        measured_on=cpu_description(),
        networks=pipeline.served,
        map50=float(np.mean(aps)) if aps else None,
        per_class=per_class,
        garment_iou=float(np.mean(garment_ious)) if garment_ious else None,
        seconds_per_image=seconds,
    )


def count_by_type(
    counts: dict[int, np.ndarray], rows: np.ndarray, gt: np.ndarray, radius: float
) -> None:
    """Add each crossing type's (tp, fp, fn) of ``rows`` (type, confidence, x, y) against
    ``gt`` (type, x, y) to ``counts``."""
    for t in counts:
        counts[t] += match_crossings(rows[rows[:, 0] == t], gt[gt[:, 0] == t], radius)


def scores_by_type(counts: dict[int, np.ndarray], gt_per_type: np.ndarray) -> list[CrossingScore]:
    out = []
    for t, name in enumerate(CROSSING_TYPES):
        p, r = precision_recall(*counts[t].tolist())
        out.append(
            CrossingScore(type=name, ground_truth=int(gt_per_type[t]), precision=p, recall=r)
        )
    return out


def grid_iou(predicted: np.ndarray, mask: np.ndarray, analysed) -> float:
    """IoU of a (h, w) output-grid map with an original-size mask moved onto that grid."""
    h, w = predicted.shape
    box = analysed.letterbox
    size = h * analysed.stride
    moved = cv2.warpAffine(mask.astype(np.float32), box.matrix[:2], (size, size))
    target = cv2.resize(moved, (w, h), interpolation=cv2.INTER_AREA) >= 0.5
    union = (predicted | target).sum()
    return float((predicted & target).sum() / union) if union else 1.0
