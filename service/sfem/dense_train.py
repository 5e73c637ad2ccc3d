"""Training a dense SFEM model (``dense.py``): the SLE+SCD1 network or SCD2, resumable.

- **Data**: DATASET.md folders, each drawn from with its weight (``weights``: a lab's
  few photos beside thousands of simulated scenes); without weights every image is one
  draw an epoch. Validation holds out whole garments (every image whose name shares the
  garment prefix before the first ``-``), so that renders of one state never sit on both
  sides.
- **Device**: the CPU or CUDA (``device.py``), mixed precision on CUDA; the files written
  are the same either way, and the card records the device and the training speed.
- **Samples**: the letterbox to ``imgsz`` composed with the geometric augmentation
  (``data.sample_geometry``) and a random ``crop`` × ``crop`` window near the garment,
  warped in one step; the labels follow the same map from their endpoints. The network is
  fully convolutional, so it serves the full ``imgsz`` input it never saw whole.
- **Targets**: seams drawn as lines ``line_width_px`` wide into one map per seam type on
  the output grid; crossings as Gaussians of σ = ``crossing_sigma_px`` with exactly 1 at
  the nearest cell (CenterNet's focal loss needs it); with ``garment`` (the default for
  SLE+SCD1), the dataset's garment mask, area-averaged onto the output grid.
- **Every epoch**: the validation loss and the metrics the card reports (seam-line IoU
  with lines 20 px at 1280, i.e. 10 px at 640; crossing precision and recall within the
  same radius), ``last.pt`` with everything ``--resume`` needs, and, when the validation
  score improves, the servable folder: ``checkpoint.pt``, ``model.onnx`` checked against
  torch, ``card.json``. An interrupted run (Ctrl-C, a crash, a time budget) leaves the best
  folder so far behind and resumes from ``last.pt``.
"""

from __future__ import annotations

import io
import json
import math
import time
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import torch
from pydantic import BaseModel, Field, model_validator
from torch.utils.data import DataLoader
from tqdm import tqdm

from service.sfem.cards import file_sha256
from service.sfem.data import (
    Augmentation,
    Sample,
    photometric,
    read_samples,
    sample_geometry,
    source_image,
)
from service.sfem.dense import (
    DENSE_CHECKPOINT_VERSION,
    DenseConfig,
    DenseModelCard,
    DenseSeamNet,
    dense_loss,
    parameter_count,
)
from service.sfem.dense_decode import Decoding, decode_maps, sigmoid
from service.sfem.device import Precision, device_name, resolve_device
from service.sfem.geometry import SegmentLabel, clip_segment, transform_segment
from service.sfem.metrics import match_crossings, precision_recall, seam_line_iou
from service.sfem.runtime import warp_image
from service.sfem.vocabulary import CROSSING_TYPES, SEAM_TYPES
from sis_contract.files import atomic_write_bytes

ONNX_ATOL = 1e-3
INPUT_NAME = "images"


class ExportMismatch(RuntimeError):
    """onnxruntime's output of an exported model differs from torch's."""


class DenseTrainConfig(BaseModel):
    """Everything a dense training run depends on; kept in ``last.pt`` and the card."""

    task: Literal["sle+scd1", "scd2"] = "sle+scd1"
    data: list[str] = Field(min_length=1, description="DATASET.md folders")
    weights: list[float] | None = Field(
        None, description="Share of the draws from each data folder (relative, one per folder)"
    )
    samples_per_epoch: int | None = Field(
        None, ge=1, description="Training draws an epoch (default: the training images)"
    )
    device: str = Field("auto", description="auto (CUDA when present), cpu, cuda or cuda:N")
    out: str
    imgsz: int = Field(640, ge=64, description="Served input size (multiple of 32)")
    crop: int = Field(384, ge=64, description="Training window (multiple of 32)")
    batch: int = Field(8, ge=1)
    epochs: int = Field(30, ge=1)
    lr: float = Field(2e-3, gt=0)
    weight_decay: float = Field(1e-4, ge=0)
    seed: int = 0
    val_fraction: float = Field(0.1, gt=0, lt=1, description="Share of garments held out")
    val_metric_images: int = Field(48, ge=1, description="Validation images decoded per epoch")
    max_minutes: float | None = Field(None, gt=0, description="Stop after this training time")
    threads: int = Field(2, ge=1)
    base_channels: int = Field(16, ge=4)
    stride: Literal[2, 4] = 4
    line_width_px: float = Field(6.0, gt=0, description="Seam target width, input px")
    crossing_sigma_px: float = Field(6.0, gt=0, description="Crossing Gaussian σ, input px")
    lambda_thres: float = Field(8.0, gt=0, description="Algorithm 1's λ at 640 (scaled)")
    seam_map_dir: str | None = Field(None, description="SCD2: SLE seam-maps (default: GT)")
    garment: bool = Field(True, description="SLE+SCD1: a garment head, trained on the masks")
    init: str | None = Field(
        None, description="Start from this model folder's weights (fine-tuning), a new schedule"
    )
    data_command: str = ""
    train_command: str = ""

    @model_validator(mode="after")
    def _one_weight_per_folder(self) -> DenseTrainConfig:
        if self.weights is not None:
            if len(self.weights) != len(self.data):
                raise ValueError(
                    f"{len(self.weights)} weights for {len(self.data)} data folders: give one "
                    "weight per folder"
                )
            if not all(w > 0 for w in self.weights):
                raise ValueError(f"weights must be positive, got {self.weights}")
        return self

    @property
    def dense_config(self) -> DenseConfig:
        return DenseConfig(
            base_channels=self.base_channels,
            stride=self.stride,
            seam_types=len(SEAM_TYPES) if self.task == "sle+scd1" else 0,
            crossing_types=len(CROSSING_TYPES),
            garment=self.garment and self.task == "sle+scd1",
        )

    @property
    def lambda_input(self) -> float:
        """λ in this model's input pixels: 8 at 640, scaled with the input size."""
        return self.lambda_thres * self.imgsz / 640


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


# --- targets ---------------------------------------------------------------------------------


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


# --- export ----------------------------------------------------------------------------------


def export_onnx(model: DenseSeamNet, path: Path, imgsz: int, atol: float = ONNX_ATOL) -> float:
    """Export for a (1, C, imgsz, imgsz) input; returns max |onnxruntime − torch| (checked)."""
    import onnxruntime as ort

    model = model.cpu().eval()
    channels = model.config.in_channels
    example = torch.rand(1, channels, imgsz, imgsz, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        expected = [t.numpy() for t in model(example)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            model,
            (example,),
            input_names=[INPUT_NAME],
            output_names=["seams", "crossings", "garment"][: len(expected)],
            dynamo=True,
            verbose=False,
        )
    tmp = path.with_name(f".{path.name}.tmp")
    program.save(str(tmp))
    session = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
    got = session.run(None, {INPUT_NAME: example.numpy()})
    diff = max(
        (float(np.abs(g - e).max()) for g, e in zip(got, expected, strict=True) if e.size),
        default=0.0,
    )
    if not diff <= atol:
        tmp.unlink(missing_ok=True)
        raise ExportMismatch(f"{path}: onnxruntime differs from torch by {diff:.3g} (> {atol:g})")
    tmp.replace(path)
    return diff


def cpu_state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The model's weights on the CPU: a checkpoint loads alike wherever it was trained."""
    return {k: v.detach().cpu() for k, v in model.state_dict().items()}


def save_torch(obj: dict, path: Path) -> None:
    """``torch.save`` through the contract's atomic write: a crash leaves the old file."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def export_folder(model: DenseSeamNet, folder: Path, card: DenseModelCard) -> DenseModelCard:
    """Write ``checkpoint.pt``, ``model.onnx`` (checked) and ``card.json`` with file hashes;
    an 8-bit copy of earlier weights (``quantize.py``) is removed, not left stale."""
    folder.mkdir(parents=True, exist_ok=True)
    weights = cpu_state(model)
    model = DenseSeamNet(model.config)  # a CPU copy: the trained model stays on its device
    model.load_state_dict(weights)
    save_torch(
        {
            "version": DENSE_CHECKPOINT_VERSION,
            "model": weights,
            "config": model.config.model_dump(),
        },
        folder / card.checkpoint_file,
    )
    card.onnx_max_abs_diff = export_onnx(model, folder / card.onnx_file, card.imgsz)
    if card.int8_file is not None:  # an 8-bit copy of the old weights: stale now
        (folder / card.int8_file).unlink(missing_ok=True)
    card.int8_file = card.int8 = None
    card.files_sha256 = {
        name: file_sha256(folder / name) for name in (card.onnx_file, card.checkpoint_file)
    }
    card.save(folder)
    return card


# --- validation ------------------------------------------------------------------------------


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


def crossing_box_side(samples: list[Sample], scale: float) -> float:
    sides = [max(c[3], c[4]) * scale for s in samples for c in s.crossings]
    return float(np.median(sides)) if sides else 24.0


# --- the loop --------------------------------------------------------------------------------


def load_initial_weights(model: DenseSeamNet, folder: Path, config: DenseTrainConfig) -> dict:
    """Load a trained model folder's ``checkpoint.pt`` into ``model`` (``--init``).

    The network must be the same (task, width, stride, heads), with one exception: an SCD2
    run may start from an SLE+SCD1 folder of the same width and stride. The seam-map is
    the camera image with the seam lines drawn on it, so the encoder–decoder and the
    crossing head of SCD1 are a start that already finds crossings; its seam and garment
    heads, which SCD2 has not, are left out. Returns what the card records of the starting
    model: its folder, checkpoint hash, how it was trained and which weights it gave.
    """
    card_path = folder / "card.json"
    if not card_path.exists():
        raise FileNotFoundError(f"--init: {card_path} not found: give a trained model folder")
    base = DenseModelCard.load(folder)
    transfer = config.task == "scd2" and base.task == "sle+scd1"
    if base.task != config.task and not transfer:
        raise ValueError(f"--init: {folder} is a {base.task} model, this run trains {config.task}")
    shared = ("base_channels", "stride", "head_channels", "in_channels", "crossing_types")
    mismatch = (
        any(getattr(base.config, k) != getattr(config.dense_config, k) for k in shared)
        if transfer
        else base.config != config.dense_config
    )
    if mismatch:
        raise ValueError(
            f"--init: {folder}'s network {base.config.model_dump()} differs from this run's "
            f"{config.dense_config.model_dump()} (match --base-channels and the heads)"
        )
    checkpoint = folder / base.checkpoint_file
    state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    if state.get("version") != DENSE_CHECKPOINT_VERSION:
        raise ValueError(
            f"--init: {checkpoint} is not a version {DENSE_CHECKPOINT_VERSION} checkpoint"
        )
    weights = state["model"]
    if transfer:
        own = model.state_dict()
        weights = {k: v for k, v in weights.items() if k in own}
        missing = sorted(set(own) - set(weights))
        if missing:
            raise ValueError(f"--init: {folder} lacks {missing[:3]} of this run's network")
        left_out = sorted({k.split(".")[0] for k in state["model"] if k not in own})
        print(f"--init: SCD2 from the SLE+SCD1 {folder}, without its {', '.join(left_out)}")
    model.load_state_dict(weights)
    print(f"--init: starting from {folder} (best epoch {base.best_epoch} of its run)")
    return {
        "folder": str(folder),
        "checkpoint_sha256": file_sha256(checkpoint),
        "dataset": base.dataset,
        "data_command": base.data_command,
        "train_command": base.train_command,
        "train_images": base.train_images,
        "epochs": base.epochs,
        "train_seconds": base.train_seconds,
        "best_val_score": base.best_val_score,
        "init_from": base.init_from,
        "task": base.task,
        "weights": "encoder-decoder and crossing head" if transfer else "all",
    }


def train_dense(config: DenseTrainConfig, resume: bool = False) -> DenseModelCard:
    """Train (or resume) a dense model into ``config.out``; returns the best folder's card."""
    for name in ("imgsz", "crop"):
        if getattr(config, name) % 32:
            raise ValueError(f"{name} must be a multiple of 32, got {getattr(config, name)}")
    device = resolve_device(config.device)
    precision = Precision.of(device)
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    samples: list[Sample] = []
    folder_index: dict[int, int] = {}  # id(sample) -> its data folder
    for f, folder in enumerate(config.data):
        read = read_samples(Path(folder))
        folder_index.update((id(s), f) for s in read)
        samples += read
    if config.dense_config.garment:
        unmasked = [s.name for s in samples if s.mask_path is None]
        if unmasked:
            raise ValueError(
                f"the garment head needs the garment masks (DATASET.md masks/), but {len(unmasked)} "
                f"image(s) have none (first: {unmasked[0]}): use a dataset with masks or "
                "--no-garment"
            )
    train_samples, val_samples = split_by_garment(samples, config.val_fraction)
    folder_of = [folder_index[id(s)] for s in train_samples]
    if config.weights is not None:
        empty = [config.data[f] for f in range(len(config.data)) if f not in folder_of]
        if empty:
            raise ValueError(
                f"{empty[0]} has no training images left once the validation garments are "
                "held out: give it more images or lower --val-fraction"
            )
    draws = config.samples_per_epoch or len(train_samples)
    model = DenseSeamNet(config.dense_config).to(device)
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=config.lr, weight_decay=config.weight_decay
    )
    scaler = precision.scaler()
    steps_per_epoch = math.ceil(draws / config.batch)
    total_steps = steps_per_epoch * config.epochs
    warmup = min(200, total_steps // 10 + 1)

    def lr_factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / max(1, total_steps - warmup))
        return 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * progress))

    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lr_factor)
    start_epoch, log, train_seconds, best = 0, [], 0.0, None
    last = out / "last.pt"
    if resume and last.exists():
        state = torch.load(last, map_location="cpu", weights_only=False)
        if state.get("version") != DENSE_CHECKPOINT_VERSION:
            raise ValueError(f"{last} is not a version {DENSE_CHECKPOINT_VERSION} dense checkpoint")
        before = DenseTrainConfig.model_validate(state["config"])
        for key in ("task", "imgsz", "base_channels", "stride", "garment"):
            if getattr(before, key) != getattr(config, key):
                raise ValueError(
                    f"--resume: {key} was {getattr(before, key)!r}, now {getattr(config, key)!r}"
                )
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])  # onto the parameters' device
        scheduler.load_state_dict(state["scheduler"])
        start_epoch = state["epoch"] + 1
        log = [EpochLog.model_validate(e) for e in state["log"]]
        train_seconds = state["train_seconds"]
        best = state["best"]
    elif resume:
        print(f"--resume: no {last} yet, starting afresh")
    init_from = (
        load_initial_weights(model, Path(config.init), config)
        if config.init is not None and start_epoch == 0
        else (state["init_from"] if start_epoch and "init_from" in state else None)
    )
    scale = config.imgsz / max(max(s.width, s.height) for s in samples)
    card = DenseModelCard(
        task=config.task,
        seam_types=list(SEAM_TYPES) if config.task == "sle+scd1" else [],
        crossing_types=list(CROSSING_TYPES),
        config=config.dense_config,
        imgsz=config.imgsz,
        lambda_thres=config.lambda_input,
        min_segment_px=config.lambda_input,
        crossing_box_px=crossing_box_side(samples, scale),
        seam_map_source=(
            None if config.task != "scd2" else (config.seam_map_dir or "ground_truth")
        ),
        dataset=", ".join(config.data),
        data_command=config.data_command,
        train_command=config.train_command,
        seed=config.seed,
        train_images=len(train_samples),
        val_images=len(val_samples),
        threads=config.threads,
        init_from=init_from,
    )
    card.metrics["device"] = device_name(device)
    card.metrics["precision"] = precision.name
    if config.weights is not None:
        card.metrics["data_weights"] = dict(zip(config.data, config.weights, strict=True))
    train_set = DenseDataset(train_samples, config, train=True)
    val_set = DenseDataset(val_samples, config, train=False)
    print(
        f"dense {config.task}: {parameter_count(model) / 1e6:.2f} M parameters, "
        f"{len(train_samples)} training and {len(val_samples)} validation images "
        f"({len({garment_of(s) for s in val_samples})} held-out garments), "
        f"{config.crop}² crops, serving at {config.imgsz}²; {draws} draws an epoch on "
        f"{device_name(device)}, {precision.name}"
    )

    def save_last(epoch: int) -> None:
        save_torch(
            {
                "version": DENSE_CHECKPOINT_VERSION,
                "config": config.model_dump(),
                "model": cpu_state(model),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "epoch": epoch,
                "log": [e.model_dump() for e in log],
                "train_seconds": train_seconds,
                "best": best,
                "init_from": init_from,
            },
            last,
        )

    def write_log() -> None:
        from service.sfem.dataset import atomic_write_text

        atomic_write_text(
            out / "train_log.json", json.dumps([e.model_dump() for e in log], indent=1)
        )

    epoch = start_epoch
    try:
        for epoch in range(start_epoch, config.epochs):
            if config.max_minutes is not None and train_seconds >= config.max_minutes * 60:
                print(f"time budget of {config.max_minutes} min reached after {epoch} epochs")
                break
            started = time.perf_counter()
            model.train()
            train_set.set_epoch(epoch)
            generator = torch.Generator().manual_seed(config.seed * 1000 + epoch)
            order = (
                {"shuffle": True, "generator": generator}
                if config.weights is None and config.samples_per_epoch is None
                else {
                    "sampler": epoch_draws(
                        folder_of,
                        config.weights or [1.0] * len(config.data),
                        draws,
                        np.random.default_rng((config.seed, epoch, 1)),
                    )
                }
            )
            loader = DataLoader(
                train_set,
                batch_size=config.batch,
                num_workers=1,
                persistent_workers=False,
                pin_memory=device.type == "cuda",
                drop_last=draws > config.batch,
                **order,
            )
            running, n, seen = 0.0, 0, 0
            bar = tqdm(loader, desc=f"epoch {epoch + 1}/{config.epochs}", unit="batch", leave=False)
            for images, targets in bar:
                images = images.to(device, non_blocking=True)
                targets = {k: v.to(device, non_blocking=True) for k, v in targets.items()}
                with precision.autocast():
                    outputs = model(images)
                # The loss in float32: the focal loss's logs of small probabilities.
                loss, _ = dense_loss(tuple(o.float() for o in outputs), targets)
                optimizer.zero_grad(set_to_none=True)
                scaler.scale(loss).backward()
                scaler.unscale_(optimizer)
                torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
                scaler.step(optimizer)
                scaler.update()
                scheduler.step()
                running += float(loss.detach())
                n += 1
                seen += len(images)
                bar.set_postfix(loss=f"{running / n:.3f}")
            train_time = time.perf_counter() - started
            metrics = validate(model, val_set, config, card)
            seconds = time.perf_counter() - started
            train_seconds += seconds
            entry = EpochLog(
                epoch=epoch + 1,
                train_loss=running / max(n, 1),
                seconds=seconds,
                images_per_second=seen / train_time if train_time > 0 else None,
                **metrics,
            )
            log.append(entry)
            improved = best is None or entry.score > best
            if improved:
                best = entry.score
                card.epochs = epoch + 1
                card.best_epoch = epoch + 1
                card.best_val_score = entry.score
                card.train_seconds = train_seconds
                card.metrics["validation"] = entry.model_dump()
                export_folder(model, out, card)
            save_last(epoch)
            write_log()
            iou = "-" if entry.seam_line_iou is None else f"{entry.seam_line_iou:.3f}"
            p = "-" if entry.crossing_precision is None else f"{entry.crossing_precision:.2f}"
            r = "-" if entry.crossing_recall is None else f"{entry.crossing_recall:.2f}"
            print(
                f"epoch {epoch + 1}: train {entry.train_loss:.3f}, val {entry.val_loss:.3f}, "
                f"line IoU {iou}, crossings P {p} R {r}, {entry.predictions} predictions, "
                f"{seconds:.0f} s, {entry.images_per_second or 0:.1f} training images/s"
                f"{' (best, exported)' if improved else ''}",
                flush=True,
            )
    except KeyboardInterrupt:
        print("interrupted: the best model so far is in", out)
        raise
    finally:
        if log:
            # The card of the folder as it stands, with the whole curve for the record.
            try:
                saved = DenseModelCard.load(out)
                saved.metrics["curve"] = [e.model_dump() for e in log]
                saved.metrics["epochs_run"] = len(log)
                saved.metrics["train_seconds_total"] = train_seconds
                saved.save(out)
            except (FileNotFoundError, ValueError):
                pass
    final = DenseModelCard.load(out)
    if log:
        # The decoding thresholds of the best weights, chosen on the validation garments.
        best_model = DenseSeamNet(final.config)
        best_model.load_state_dict(
            torch.load(out / final.checkpoint_file, map_location="cpu", weights_only=True)["model"]
        )
        final.metrics["threshold_sweep"] = tune_thresholds(best_model, final, val_samples, config)
        final.save(out)
    last_entry = log[-1] if log else None
    if last_entry is not None and last_entry.predictions == 0:
        warnings.warn(
            f"the trained model predicts nothing on {min(len(val_samples), config.val_metric_images)} "
            "validation images: train longer or on more data before serving it",
            stacklevel=2,
        )
    return final
