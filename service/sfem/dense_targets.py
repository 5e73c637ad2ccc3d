"""The training samples of a dense SFEM model and their targets on the output grid.

- **Split**: validation holds out whole garments (every image whose name shares the garment
  prefix before the first ``-``), so that renders of one state never sit on both sides.
- **Draws**: DATASET.md folders, each drawn from with its weight (``weights``: a lab's few
  photos beside thousands of simulated scenes); without weights every image is one draw an
  epoch (``epoch_draws``).
- **Samples**: the letterbox to ``imgsz`` composed with the geometric augmentation
  (``data.sample_geometry``) and a random ``crop`` × ``crop`` window near the garment,
  warped in one step; the labels follow the same map from their endpoints. The network is
  fully convolutional, so it serves the full ``imgsz`` input it never saw whole.
- **Targets**: seams drawn as lines ``line_width_px`` wide into one map per seam type on
  the output grid; crossings as Gaussians of σ = ``crossing_sigma_px`` with exactly 1 at
  the nearest cell (CenterNet's focal loss needs it); with ``garment`` (the default for
  SLE+SCD1), the dataset's garment mask, area-averaged onto the output grid.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from service.sfem.data import Augmentation, Sample, photometric, sample_geometry, source_image
from service.sfem.dense_config import DenseTrainConfig
from service.sfem.geometry import SegmentLabel, clip_segment, transform_segment
from service.sfem.runtime import warp_image
from service.sfem.vocabulary import CROSSING_TYPES, SEAM_TYPES


def garment_of(sample: Sample) -> str:
    return sample.name.split("-", 1)[0]


def split_by_garment(samples: list[Sample], fraction: float) -> tuple[list[Sample], list[Sample]]:
    """Hold out every ⌈1/fraction⌉-th garment (by sorted name): stable across resumes."""
    garments = sorted({garment_of(s) for s in samples})
    if len(garments) < 2:
        raise ValueError("need images of at least 2 garments to hold some out for validation")
    every = max(2, round(1 / fraction))
    held = {g for i, g in enumerate(garments) if i % every == every - 1} or {garments[-1]}
    return [s for s in samples if garment_of(s) not in held], [
        s for s in samples if garment_of(s) in held
    ]


def seam_targets(
    segments: list[SegmentLabel], matrix: np.ndarray, size: int, stride: int, width_px: float
) -> np.ndarray:
    """(T, size/stride, size/stride) float32 line maps of the moved segments."""
    cells = size // stride
    maps = np.zeros((len(SEAM_TYPES), cells, cells), dtype=np.uint8)
    thickness = max(1, round(width_px / stride))
    shift = 4
    for seg in segments:
        moved = clip_segment(transform_segment(seg, matrix), size, size)
        if moved is None:
            continue
        t = SEAM_TYPES.index(moved.type)
        p1 = (moved.x1 / stride - 0.5, moved.y1 / stride - 0.5)
        p2 = (moved.x2 / stride - 0.5, moved.y2 / stride - 0.5)
        cv2.line(
            maps[t],
            tuple(round(v * (1 << shift)) for v in p1),
            tuple(round(v * (1 << shift)) for v in p2),
            1,
            thickness,
            cv2.LINE_8,
            shift,
        )
    return maps.astype(np.float32)


def crossing_targets(
    crossings: np.ndarray, matrix: np.ndarray, size: int, stride: int, sigma_px: float
) -> np.ndarray:
    """(C, cells, cells) Gaussian heatmaps, exactly 1 at the cell nearest each crossing."""
    cells = size // stride
    heat = np.zeros((len(CROSSING_TYPES), cells, cells), dtype=np.float32)
    sigma = max(sigma_px / stride, 0.8)
    grid = np.arange(cells, dtype=np.float32)
    for cls, cx, cy, *_ in np.asarray(crossings).reshape(-1, 5):
        x, y, _ = matrix @ np.array([cx, cy, 1.0])
        gx, gy = x / stride - 0.5, y / stride - 0.5
        ix, iy = round(gx), round(gy)
        if not (0 <= ix < cells and 0 <= iy < cells):
            continue
        g = np.exp(-((grid[None, :] - ix) ** 2 + (grid[:, None] - iy) ** 2) / (2 * sigma**2))
        np.maximum(heat[int(cls)], g, out=heat[int(cls)])
    return heat


def garment_target(sample: Sample, matrix: np.ndarray, size: int, stride: int) -> np.ndarray:
    """(1, size/stride, size/stride) float32: the moved garment mask, area-averaged."""
    if sample.mask_path is None:
        raise ValueError(
            f"{sample.name} has no garment mask (DATASET.md masks/): train with --no-garment "
            "or use a dataset with masks"
        )
    mask = cv2.imread(str(sample.mask_path), cv2.IMREAD_GRAYSCALE)
    if mask is None or mask.shape != (sample.height, sample.width):
        raise ValueError(f"{sample.name}: unreadable garment mask {sample.mask_path}")
    moved = cv2.warpAffine(
        (mask > 127).astype(np.float32), matrix[:2], (size, size), flags=cv2.INTER_LINEAR
    )
    cells = size // stride
    return cv2.resize(moved, (cells, cells), interpolation=cv2.INTER_AREA)[None]


class DenseDataset:
    """(image (3, S, S) float32, {"seams", "crossings"}) samples; random per (seed, epoch, index)."""

    def __init__(
        self,
        samples: list[Sample],
        config: DenseTrainConfig,
        train: bool,
    ):
        self.samples = samples
        self.config = config
        self.train = train
        self.size = config.crop if train else config.imgsz
        self.augmentation = Augmentation() if train else Augmentation.none()
        self.epoch = 0
        self.seam_map_dir = Path(config.seam_map_dir) if config.seam_map_dir else None

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.samples)

    def image_of(self, sample: Sample) -> np.ndarray:
        if self.config.task == "scd2":
            return source_image(sample, "scd2", self.seam_map_dir)
        return source_image(sample, "sle")

    def matrix_of(self, sample: Sample, rng: np.random.Generator) -> np.ndarray:
        cfg = self.config
        m = sample_geometry(rng, sample.width, sample.height, cfg.imgsz, self.augmentation)
        if not self.train or cfg.crop >= cfg.imgsz:
            return m
        # A window near the garment (its labels' centre) half of the time, anywhere otherwise:
        # windows of bare table, its edges and the floor teach what is not a seam.
        points = [(s.x1, s.y1) for s in sample.segments] + [(s.x2, s.y2) for s in sample.segments]
        points += [(c[1], c[2]) for c in sample.crossings]
        if points and rng.random() < 0.5:
            centre = (m @ np.array([*np.mean(points, axis=0), 1.0]))[:2]
            centre = centre + rng.normal(0, cfg.crop / 6, 2)
        else:
            centre = rng.uniform(cfg.crop / 2, cfg.imgsz - cfg.crop / 2, 2)
        ox, oy = np.clip(centre - cfg.crop / 2, 0, cfg.imgsz - cfg.crop)
        # Whole strides, so the output grid of the window lines up with the full input's.
        stride = cfg.stride
        ox, oy = stride * round(ox / stride), stride * round(oy / stride)
        return np.array([[1, 0, -ox], [0, 1, -oy], [0, 0, 1]], dtype=np.float64) @ m

    def __getitem__(self, index: int):
        """Draw ``index`` of the epoch: the sample at ``index % len``, augmented its own way."""
        cfg = self.config
        sample = self.samples[index % len(self.samples)]
        rng = np.random.default_rng((cfg.seed, self.epoch, index))
        matrix = self.matrix_of(sample, rng)
        image = warp_image(self.image_of(sample), matrix, self.size)
        if self.train:
            image = photometric(rng, image, self.augmentation)
        targets = {
            "crossings": crossing_targets(
                sample.crossings, matrix, self.size, cfg.stride, cfg.crossing_sigma_px
            )
        }
        if cfg.task == "sle+scd1":
            targets["seams"] = seam_targets(
                sample.segments, matrix, self.size, cfg.stride, cfg.line_width_px
            )
        if cfg.dense_config.garment:
            targets["garment"] = garment_target(sample, matrix, self.size, cfg.stride)
        return image.transpose(2, 0, 1).astype(np.float32) / 255.0, targets


def epoch_draws(
    folder_of: list[int], weights: list[float], draws: int, rng: np.random.Generator
) -> list[int]:
    """``draws`` indices into the training samples, folder ``f`` drawn ``weights[f]`` of the
    time, its images alike; with replacement, each draw ``j`` of sample ``i`` is the index
    ``i + j·len`` so that ``DenseDataset`` augments every draw its own way."""
    folder_of_arr = np.asarray(folder_of)
    counts = np.bincount(folder_of_arr, minlength=len(weights))
    share = np.array([weights[f] for f in folder_of_arr], dtype=np.float64)
    share /= counts[folder_of_arr]
    chosen = rng.choice(len(folder_of), size=draws, p=share / share.sum())
    return [int(i) + len(folder_of) * j for j, i in enumerate(chosen)]


def crossing_box_side(samples: list[Sample], scale: float) -> float:
    sides = [max(c[3], c[4]) * scale for s in samples for c in s.crossings]
    return float(np.median(sides)) if sides else 24.0
