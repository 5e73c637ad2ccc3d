"""Validating a dense model during training: the loss and the card's metrics each epoch
(seam-line IoU with lines 20 px at 1280, i.e. 10 px at 640; crossing precision and recall
within the same radius), and the decoding thresholds of the best weights."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch
from pydantic import BaseModel, Field
from torch.utils.data import DataLoader

from service.sfem.cards import DenseModelCard
from service.sfem.data import Augmentation, Sample, sample_geometry
from service.sfem.dense import DenseSeamNet, dense_loss
from service.sfem.dense_config import DenseTrainConfig
from service.sfem.dense_decode import Decoding, decode_maps, sigmoid
from service.sfem.dense_targets import DenseDataset
from service.sfem.geometry import clip_segment, transform_segment
from service.sfem.metrics import match_crossings, precision_recall, seam_line_iou


class EpochLog(BaseModel):
    epoch: int
    train_loss: float
    val_loss: float
    seam_line_iou: float | None = None
    crossing_precision: float | None = None
    crossing_recall: float | None = None
    garment_iou: float | None = None
    score: float
    predictions: int
    seconds: float
    images_per_second: float | None = Field(None, description="Training draws per second")


def val_score(iou: float | None, precision: float | None, recall: float | None, task: str) -> float:
    f1 = (
        2 * precision * recall / (precision + recall)
        if precision is not None and recall is not None and precision + recall > 0
        else 0.0
    )
    if task == "scd2":
        return f1
    return (iou or 0.0) + 0.5 * f1


@torch.no_grad()
def validate(
    model: DenseSeamNet, dataset: DenseDataset, config: DenseTrainConfig, card: DenseModelCard
) -> dict:
    """Validation loss over the whole set; decoded metrics over the first images."""
    model.eval()
    loader = DataLoader(dataset, batch_size=config.batch, shuffle=False, num_workers=0)
    total, count = 0.0, 0
    ious: list[float] = []
    counts = np.zeros(3, dtype=int)
    predictions = 0
    thickness = 20 * config.imgsz / 1280
    seen = 0
    garment_ious: list[float] = []
    device = next(model.parameters()).device
    for images, targets in loader:
        outputs = tuple(o.cpu() for o in model(images.to(device)))
        seams, crossings = outputs[0], outputs[1]
        loss, _ = dense_loss(outputs, targets)
        total += float(loss) * len(images)
        count += len(images)
        for b in range(len(images)):
            if seen >= config.val_metric_images:
                break
            sample = dataset.samples[seen]
            seen += 1
            matrix = sample_geometry(
                np.random.default_rng(0),
                sample.width,
                sample.height,
                config.imgsz,
                Augmentation.none(),
            )
            garment = outputs[2][b].numpy() if len(outputs) > 2 else None
            if garment is not None:
                target = targets["garment"][b, 0].numpy() > 0.5
                pred = sigmoid(garment[0]) >= 0.5
                union = (pred | target).sum()
                if union:
                    garment_ious.append(float((pred & target).sum() / union))
            segs, rows, _ = decode_maps(
                seams[b].numpy(), crossings[b].numpy(), garment, Decoding.of(card)
            )
            if seams.shape[1]:
                predictions += len(segs)
                gt = [
                    m
                    for s in sample.segments
                    if (m := clip_segment(transform_segment(s, matrix), config.imgsz, config.imgsz))
                ]
                iou = seam_line_iou([s for s, _ in segs], gt, config.imgsz, config.imgsz, thickness)
                if iou is not None:
                    ious.append(iou)
            predictions += len(rows)
            gt_c = np.array(
                [[c[0], *(matrix @ np.array([c[1], c[2], 1.0]))[:2]] for c in sample.crossings]
            ).reshape(-1, 3)
            counts += match_crossings(rows[:, :4], gt_c, thickness)
    precision, recall = precision_recall(*counts.tolist())
    iou = float(np.mean(ious)) if ious else None
    return {
        "val_loss": total / max(count, 1),
        "seam_line_iou": iou,
        "crossing_precision": precision,
        "crossing_recall": recall,
        "garment_iou": float(np.mean(garment_ious)) if garment_ious else None,
        "score": val_score(iou, precision, recall, config.task),
        "predictions": predictions,
    }


SEAM_THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7)
CROSSING_THRESHOLDS = (0.1, 0.15, 0.2, 0.3, 0.4)


@torch.no_grad()
def tune_thresholds(
    model: DenseSeamNet, card: DenseModelCard, val_samples: list[Sample], config: DenseTrainConfig
) -> dict:
    """Pick the seam and crossing thresholds that score best on the validation garments.

    The raw maps of up to ``config.val_metric_images`` validation images are computed once;
    every seam threshold in ``SEAM_THRESHOLDS`` is scored by the seam-line IoU, every crossing
    threshold in ``CROSSING_THRESHOLDS`` by the crossing F1 (lines and radius 20 px at 1280).
    ``card`` gets the winners; the sweep is returned for the record.
    """
    model.eval()
    dataset = DenseDataset(val_samples[: config.val_metric_images], config, train=False)
    thickness = 20 * config.imgsz / 1280
    cached = []
    for i in range(len(dataset)):
        image, _ = dataset[i]
        outputs = model(torch.from_numpy(image)[None])
        seams, crossings = outputs[0], outputs[1]
        garment = outputs[2][0].numpy() if len(outputs) > 2 else None
        sample = dataset.samples[i]
        matrix = sample_geometry(
            np.random.default_rng(0), sample.width, sample.height, config.imgsz, Augmentation.none()
        )
        gt = [
            m
            for s in sample.segments
            if (m := clip_segment(transform_segment(s, matrix), config.imgsz, config.imgsz))
        ]
        gt_c = np.array(
            [[c[0], *(matrix @ np.array([c[1], c[2], 1.0]))[:2]] for c in sample.crossings]
        ).reshape(-1, 3)
        cached.append((seams[0].numpy(), crossings[0].numpy(), gt, gt_c, garment))
    sweep: dict = {"seam": {}, "crossing": {}}
    decoding = Decoding.of(card)
    if card.config.seam_types:
        for t in SEAM_THRESHOLDS:
            ious = []
            at_t = replace(decoding, seam_threshold=t)
            for seams, _, gt, _, garment in cached:
                segs, _, _ = decode_maps(seams, None, garment, at_t)
                iou = seam_line_iou([s for s, _ in segs], gt, config.imgsz, config.imgsz, thickness)
                if iou is not None:
                    ious.append(iou)
            sweep["seam"][str(t)] = float(np.mean(ious)) if ious else 0.0
        card.seam_threshold = float(max(SEAM_THRESHOLDS, key=lambda t: sweep["seam"][str(t)]))
    for t in CROSSING_THRESHOLDS:
        counts = np.zeros(3, dtype=int)
        at_t = replace(decoding, crossing_threshold=t)
        for _, crossings, _, gt_c, garment in cached:
            _, rows, _ = decode_maps(None, crossings, garment, at_t)
            counts += match_crossings(rows[:, :4], gt_c, thickness)
        precision, recall = precision_recall(*counts.tolist())
        sweep["crossing"][str(t)] = val_score(None, precision, recall, "scd2")
    card.crossing_threshold = float(
        max(CROSSING_THRESHOLDS, key=lambda t: sweep["crossing"][str(t)])
    )
    return sweep
