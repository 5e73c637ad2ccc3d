"""Training data for the SFEM networks: DATASET.md folders → samples, their geometry and
augmentation.

Every sample is drawn through one affine map: the letterbox to ``imgsz`` composed with
the geometric augmentation (horizontal/vertical flips, 90° turns, a small arbitrary
rotation, scale and translation). The image is warped with that map and the labels
follow it from their *endpoints* (``geometry.transform_segment``; the training targets are
drawn from the moved labels), never by patching classes (paper,
Sec. IV-A-1, "data augmentation with recategorization"). Photometric augmentation
(brightness, contrast, hue, saturation, blur, noise) follows on the warped image.

SCD2 looks at the seam-map (``seam_map.draw_seam_map``). As the paper trains SCD2 on the
images "overlaid with the seam lines extracted by the trained SLE",
``write_sle_seam_maps`` draws an SLE's predictions into a folder that training then
reads; without an SLE the seam-map is drawn from the ground-truth segments of each image
before augmentation.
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
from service.sfem.geometry import SegmentLabel
from service.sfem.seam_map import draw_seam_map
from service.sfem.vocabulary import CROSSING_TYPES
from sis_contract.files import atomic_write_bytes

Task = Literal["sle", "scd1", "scd2"]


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

    With ``Augmentation.none()`` this is exactly the letterbox of ``runtime.Letterbox``.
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


def write_sle_seam_maps(sle_folder: Path, samples: list[Sample], out_dir: Path) -> Path:
    """Draw a trained SLE's predicted segments on every image: SCD2's training input."""
    from service.sfem.loading import load_detector

    sle = load_detector(sle_folder)
    if sle.task != "sle+scd1":
        raise ValueError(f"--sle {sle_folder} is a {sle.task} model, not an SLE")
    out_dir.mkdir(parents=True, exist_ok=True)
    for sample in tqdm(samples, desc="seam-maps from the SLE", unit="image"):
        path = out_dir / f"{sample.name}.png"
        if path.exists():  # a rerun after an interruption goes on where it stopped
            continue
        image = read_rgb(sample.image_path)
        segments = [seg for seg, _, _ in sle.analyse(image).segments]
        png = io.BytesIO()
        Image.fromarray(draw_seam_map(image, segments)).save(png, format="PNG")
        atomic_write_bytes(path, png.getvalue())
    return out_dir
