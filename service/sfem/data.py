"""Training data for the SFEM detectors: DATASET.md folders → augmented images and targets.

Every sample is drawn through one affine map: the letterbox to ``imgsz`` composed with
the geometric augmentation (horizontal/vertical flips, 90° turns, a small arbitrary
rotation, scale and translation). The image is warped with that map and the labels
follow it from their *endpoints*: seam segments are moved with
``geometry.transform_segment``, clipped to the input, and recategorised with Algorithm 1
(``segment_to_box``), never by patching classes (paper, Sec. IV-A-1, "data augmentation
with recategorization"). Crossing boxes move with their centre; their size is the
bounding box of the moved corners. Photometric augmentation (brightness, contrast, hue,
saturation, blur, noise) follows on the warped image.

Tasks: ``sle`` learns the 16 oriented seam classes from the segments (λ_thres is in
model-input pixels); ``scd1`` the 3 crossing types on the image; ``scd2`` the same
crossings on the seam-map (``seam_map.draw_seam_map``). As the paper trains SCD2 on the
images "overlaid with the seam lines extracted by the trained SLE", ``write_sle_seam_maps``
draws an SLE's predictions into a folder that the dataset then reads; without an SLE the
seam-map is drawn from the ground-truth segments of each image before augmentation.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError
from pydantic import BaseModel, Field
from tqdm import tqdm

from service.sfem.dataset import load_dataset
from service.sfem.geometry import SegmentLabel, clip_segment, segment_to_box, transform_segment
from service.sfem.inference import detections_to_segments, warp_image
from service.sfem.seam_map import draw_seam_map
from service.sfem.vocabulary import CROSSING_TYPES, NUM_SLE_CLASSES, sle_class_name
from sis_contract.files import atomic_write_bytes

Task = Literal["sle", "scd1", "scd2"]
TASKS: tuple[Task, ...] = ("sle", "scd1", "scd2")

# TTFNet's Gaussian: σ = α·side/6 with α = 0.54, so the 1-σ ellipse covers about half the box.
GAUSSIAN_ALPHA = 0.54
MIN_SIGMA_CELLS = 0.8


def class_names(task: Task) -> list[str]:
    if task == "sle":
        return [sle_class_name(i) for i in range(NUM_SLE_CLASSES)]
    return list(CROSSING_TYPES)


class Augmentation(BaseModel):
    """Ranges of the random augmentation; ``Augmentation.none()`` is the plain letterbox."""

    hflip: float = Field(0.5, ge=0, le=1, description="Probability of a left-right flip")
    vflip: float = Field(0.5, ge=0, le=1, description="Probability of a top-bottom flip")
    rot90: bool = Field(True, description="Turn by a random multiple of 90°")
    rotate_deg: float = Field(10.0, ge=0, description="Extra rotation drawn in ±this")
    scale: tuple[float, float] = Field((0.75, 1.25), description="Zoom range")
    translate: float = Field(0.1, ge=0, description="Shift in ±this fraction of imgsz")
    brightness: float = Field(0.15, ge=0, description="Added brightness in ±this × 255")
    contrast: float = Field(0.2, ge=0, description="Contrast factor in 1 ± this")
    hue_deg: float = Field(4.0, ge=0, description="Hue shift in ±this degrees")
    saturation: float = Field(0.3, ge=0, description="Saturation factor in 1 ± this")
    blur: float = Field(0.2, ge=0, le=1, description="Probability of a 3×3 or 5×5 Gaussian blur")
    noise: float = Field(0.02, ge=0, description="Gaussian noise σ up to this × 255")

    @classmethod
    def none(cls) -> Augmentation:
        return cls(
            hflip=0,
            vflip=0,
            rot90=False,
            rotate_deg=0,
            scale=(1, 1),
            translate=0,
            brightness=0,
            contrast=0,
            hue_deg=0,
            saturation=0,
            blur=0,
            noise=0,
        )


def sample_geometry(
    rng: np.random.Generator, width: int, height: int, imgsz: int, aug: Augmentation
) -> np.ndarray:
    """3×3 map original → input: centre, flip, rotate, scale to fit, move to the canvas centre.

    With ``Augmentation.none()`` this is exactly the letterbox of ``inference.Letterbox``.
    The fit scale uses max(W, H), which a quarter turn leaves unchanged, so a turned image
    still fits the square input.
    """
    fx = -1.0 if rng.random() < aug.hflip else 1.0
    fy = -1.0 if rng.random() < aug.vflip else 1.0
    angle = math.radians(
        (90.0 * int(rng.integers(4)) if aug.rot90 else 0.0)
        + rng.uniform(-aug.rotate_deg, aug.rotate_deg)
    )
    s = imgsz / max(width, height) * rng.uniform(*aug.scale)
    tx, ty = rng.uniform(-aug.translate, aug.translate, size=2) * imgsz
    centre = np.array([[1, 0, -width / 2], [0, 1, -height / 2], [0, 0, 1]], dtype=np.float64)
    flip = np.diag([fx, fy, 1.0])
    c, si = math.cos(angle), math.sin(angle)
    # Exact zeros for quarter turns keep flattened labels exactly axis-aligned.
    c, si = (0.0 if abs(c) < 1e-12 else c), (0.0 if abs(si) < 1e-12 else si)
    rotate_scale = np.array([[s * c, -s * si, 0], [s * si, s * c, 0], [0, 0, 1]])
    place = np.array([[1, 0, imgsz / 2 + tx], [0, 1, imgsz / 2 + ty], [0, 0, 1]])
    return place @ rotate_scale @ flip @ centre


def photometric(rng: np.random.Generator, image: np.ndarray, aug: Augmentation) -> np.ndarray:
    """Brightness, contrast, hue/saturation, blur and noise on an RGB uint8 image."""
    if aug.hue_deg > 0 or aug.saturation > 0:
        hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV).astype(np.float32)
        # OpenCV's 8-bit hue runs 0..180 (2° per step).
        hsv[..., 0] = (hsv[..., 0] + rng.uniform(-aug.hue_deg, aug.hue_deg) / 2) % 180
        hsv[..., 1] *= rng.uniform(1 - aug.saturation, 1 + aug.saturation)
        image = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB)
    out: np.ndarray = image.astype(np.float32)
    if aug.contrast > 0:
        mean = out.mean()
        out = (out - mean) * rng.uniform(1 - aug.contrast, 1 + aug.contrast) + mean
    if aug.brightness > 0:
        out += rng.uniform(-aug.brightness, aug.brightness) * 255
    if rng.random() < aug.blur:
        k = int(rng.choice([3, 5]))
        out = cv2.GaussianBlur(out, (k, k), 0)
    if aug.noise > 0:
        out += rng.normal(0, rng.uniform(0, aug.noise) * 255, out.shape).astype(np.float32)
    return np.clip(out, 0, 255).astype(np.uint8)


def transform_crossing(box: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """[cls, cx, cy, w, h] → the same crossing under ``matrix`` (bounding box of the corners)."""
    _, cx, cy, w, h = box
    dx, dy = w / 2, h / 2
    corners = np.array(
        [
            [cx - dx, cy - dy, 1],
            [cx + dx, cy - dy, 1],
            [cx + dx, cy + dy, 1],
            [cx - dx, cy + dy, 1],
            [cx, cy, 1],
        ]
    )
    moved = corners @ matrix.T
    lo, hi = moved[:4, :2].min(axis=0), moved[:4, :2].max(axis=0)
    return np.array([box[0], moved[4, 0], moved[4, 1], hi[0] - lo[0], hi[1] - lo[1]])


def segment_targets(
    segments: list[SegmentLabel], matrix: np.ndarray, imgsz: int, lambda_thres: float
) -> np.ndarray:
    """(N, 5) SLE boxes in input pixels: move, clip, recategorise by Algorithm 1."""
    rows = []
    for seg in segments:
        moved = clip_segment(transform_segment(seg, matrix), imgsz, imgsz)
        box = None if moved is None else segment_to_box(moved, lambda_thres)
        if box is not None:
            rows.append([box.cls, box.cx, box.cy, box.w, box.h])
    return np.array(rows, dtype=np.float64).reshape(-1, 5)


def crossing_targets(crossings: np.ndarray, matrix: np.ndarray, imgsz: int) -> np.ndarray:
    """(N, 5) crossing boxes in input pixels; those whose centre leaves the input are dropped."""
    rows = [transform_crossing(b, matrix) for b in crossings]
    out = np.array(rows, dtype=np.float64).reshape(-1, 5)
    inside = (out[:, 1] >= 0) & (out[:, 1] < imgsz) & (out[:, 2] >= 0) & (out[:, 2] < imgsz)
    return out[inside]


def make_targets(
    boxes: np.ndarray, num_classes: int, imgsz: int, stride: int
) -> dict[str, np.ndarray]:
    """CenterNet targets of (N, 5) boxes ``cls, cx, cy, w, h`` in input pixels.

    ``heatmap`` (C, H, W): an elliptic Gaussian per object on its class, exactly 1 at the
    centre cell, overlapping objects merged by maximum; ``size`` (2, H, W): log of the box
    size in strides; ``offset`` (2, H, W): centre position inside its cell; ``mask``
    (1, H, W): 1 at centre cells, where size and offset are learnt.
    """
    cells = imgsz // stride
    heatmap = np.zeros((num_classes, cells, cells), dtype=np.float32)
    size = np.zeros((2, cells, cells), dtype=np.float32)
    offset = np.zeros((2, cells, cells), dtype=np.float32)
    mask = np.zeros((1, cells, cells), dtype=np.float32)
    grid = np.arange(cells, dtype=np.float32)
    for cls, cx, cy, w, h in boxes:
        gx, gy = cx / stride, cy / stride
        ix, iy = int(gx), int(gy)
        if not (0 <= ix < cells and 0 <= iy < cells):
            continue
        sx = max(GAUSSIAN_ALPHA * w / stride / 6, MIN_SIGMA_CELLS)
        sy = max(GAUSSIAN_ALPHA * h / stride / 6, MIN_SIGMA_CELLS)
        gauss = np.exp(
            -((grid[None, :] - ix) ** 2) / (2 * sx**2) - ((grid[:, None] - iy) ** 2) / (2 * sy**2)
        )
        c = int(cls)
        np.maximum(heatmap[c], gauss, out=heatmap[c])
        size[:, iy, ix] = np.log(max(w, 1.0) / stride), np.log(max(h, 1.0) / stride)
        offset[:, iy, ix] = gx - ix, gy - iy
        mask[0, iy, ix] = 1.0
    return {"heatmap": heatmap, "size": size, "offset": offset, "mask": mask}


def read_rgb(path: Path) -> np.ndarray:
    """An image file as RGB uint8 (H, W, 3), with a clear error naming the file."""
    try:
        with Image.open(path) as img:
            return np.asarray(img.convert("RGB"))
    except (OSError, UnidentifiedImageError) as exc:
        raise ValueError(f"cannot read image {path}: {exc}") from exc


@dataclass(frozen=True)
class Sample:
    """One labelled image of a dataset, as the detectors' training reads it."""

    name: str
    image_path: Path
    width: int
    height: int
    segments: list[SegmentLabel]
    crossings: np.ndarray  # (N, 5) cls, cx, cy, w, h in original pixels
    mask_path: Path | None = None  # the garment mask (DATASET.md ``masks/``), when there is one


def read_samples(data_dir: Path) -> list[Sample]:
    """Every image of a DATASET.md folder with its labels."""
    samples = []
    for item in load_dataset(data_dir):
        labels = item.labels
        crossings = np.array(
            [[CROSSING_TYPES.index(c.type), c.x, c.y, c.w, c.h] for c in labels.crossings],
            dtype=np.float64,
        ).reshape(-1, 5)
        samples.append(
            Sample(
                item.name,
                item.image_path,
                labels.width,
                labels.height,
                labels.segment_labels(),
                crossings,
                item.mask_path,
            )
        )
    if not samples:
        raise ValueError(f"dataset {data_dir} has no images")
    return samples


def source_image(sample: Sample, task: Task, seam_map_dir: Path | None = None) -> np.ndarray:
    """The picture the task's network sees, before the letterbox.

    The image itself for ``sle`` and ``scd1``; for ``scd2`` the seam-map read from
    ``seam_map_dir`` (an SLE's, see ``write_sle_seam_maps``) or, without one, drawn from the
    image's ground-truth segments.
    """
    if task == "scd2" and seam_map_dir is not None:
        image = read_rgb(seam_map_dir / f"{sample.name}.png")
    else:
        image = read_rgb(sample.image_path)
    if image.shape[:2] != (sample.height, sample.width):
        raise ValueError(
            f"{sample.name}: image is {image.shape[1]}x{image.shape[0]} but its labels say "
            f"{sample.width}x{sample.height}"
        )
    if task == "scd2" and seam_map_dir is None:
        image = draw_seam_map(image, sample.segments)
    return image


class SeamDataset:
    """A map-style dataset of (image (3, S, S) float32 in [0, 1], targets) for one task.

    Randomness comes from (seed, epoch, index), so a run is reproducible with any number
    of DataLoader workers; call ``set_epoch`` before each epoch.
    """

    def __init__(
        self,
        samples: list[Sample],
        task: Task,
        imgsz: int,
        stride: int,
        lambda_thres: float,
        augmentation: Augmentation | None = None,
        seam_map_dir: Path | None = None,
        seed: int = 0,
    ):
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; expected one of {', '.join(TASKS)}")
        if imgsz % 32:
            raise ValueError(f"imgsz must be a multiple of 32, got {imgsz}")
        self.samples = samples
        self.task = task
        self.imgsz = imgsz
        self.stride = stride
        self.lambda_thres = lambda_thres
        self.augmentation = augmentation or Augmentation.none()
        self.seam_map_dir = seam_map_dir
        self.num_classes = len(class_names(task))
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.samples)

    def source_image(self, sample: Sample) -> np.ndarray:
        return source_image(sample, self.task, self.seam_map_dir)

    def boxes(self, sample: Sample, matrix: np.ndarray) -> np.ndarray:
        if self.task == "sle":
            return segment_targets(sample.segments, matrix, self.imgsz, self.lambda_thres)
        return crossing_targets(sample.crossings, matrix, self.imgsz)

    def __getitem__(self, index: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        sample = self.samples[index]
        rng = np.random.default_rng((self.seed, self.epoch, index))
        matrix = sample_geometry(rng, sample.width, sample.height, self.imgsz, self.augmentation)
        image = photometric(
            rng, warp_image(self.source_image(sample), matrix, self.imgsz), self.augmentation
        )
        targets = make_targets(
            self.boxes(sample, matrix), self.num_classes, self.imgsz, self.stride
        )
        return image.transpose(2, 0, 1).astype(np.float32) / 255.0, targets


def write_sle_seam_maps(sle_folder: Path, samples: list[Sample], out_dir: Path) -> Path:
    """Draw a trained SLE's predicted segments on every image: SCD2's training input."""
    from service.sfem.dense_infer import load_detector

    sle = load_detector(sle_folder)
    if sle.task not in ("sle", "sle+scd1"):
        raise ValueError(f"--sle {sle_folder} is a {sle.task} model, not an SLE")
    out_dir.mkdir(parents=True, exist_ok=True)
    for sample in tqdm(samples, desc="seam-maps from the SLE", unit="image"):
        path = out_dir / f"{sample.name}.png"
        if path.exists():  # a rerun after an interruption goes on where it stopped
            continue
        image = read_rgb(sample.image_path)
        if hasattr(sle, "analyse"):
            segments = [seg for seg, _, _ in sle.analyse(image).segments]
        else:
            segments = [seg for seg, _, _ in detections_to_segments(sle.detect(image))]
        png = io.BytesIO()
        Image.fromarray(draw_seam_map(image, segments)).save(png, format="PNG")
        atomic_write_bytes(path, png.getvalue())
    return out_dir
