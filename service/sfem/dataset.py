"""The SFEM dataset format (docs/DATASET.md, version 1): reading, writing, checks, YOLO export.

The models of the files are the contract's (``sis_contract.dataset``), shared with the
simulator's writer.

A dataset is one folder with ``dataset.json``, ``images/NAME.png|jpg``,
``labels/NAME.json`` and optional ``masks/NAME.png``. Segments are stored as straight
endpoints and crossings as centre + size boxes; the SLE's orientation subclass and box
are derived by Algorithm 1 (``service.sfem.geometry.segment_to_box``) when the data is
used, which is what ``export_yolo`` does for tools that read YOLO text labels.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Literal

import numpy as np
from PIL import Image
from pydantic import BaseModel, ConfigDict, Field
from tqdm import tqdm

from service.sfem.geometry import segment_to_box
from service.sfem.vocabulary import NUM_SLE_CLASSES, sle_class_name
from sis_contract.dataset import (
    DATASET_FORMAT,
    DATASET_VERSION,
    IMAGE_SUFFIXES,
    CrossingItem,
    DatasetError,
    DatasetInfo,
    ImageLabels,
    SegmentItem,
    read_dataset_info,
    read_labels,
)
from sis_contract.files import atomic_write_text

__all__ = [
    "DATASET_FORMAT",
    "DATASET_VERSION",
    "IMAGE_SUFFIXES",
    "CrossingItem",
    "Dataset",
    "DatasetError",
    "DatasetInfo",
    "DatasetItem",
    "ImageLabels",
    "SegmentItem",
    "YoloExport",
    "atomic_write_text",
    "export_yolo",
    "label_files",
    "load_dataset",
    "read_dataset_info",
    "read_labels",
    "validate_dataset",
    "write_dataset_info",
    "write_labels",
    "yolo_lines",
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class YoloExport(_Strict):
    """``OUT/export.json``: what ``export_yolo`` wrote, and from what."""

    format: Literal["sis-yolo-export"] = "sis-yolo-export"
    version: Literal[1] = 1
    source: str
    lambda_thres: float
    images: int
    segments: int
    boxes: int
    dropped: int = Field(description="segments dropped by Algorithm 1 (both sides < λ_thres)")
    per_class: dict[str, int]
    class_names: list[str]


@dataclass(frozen=True)
class DatasetItem:
    """One labelled image of a loaded dataset, with absolute paths."""

    name: str
    labels_path: Path
    image_path: Path
    mask_path: Path | None
    labels: ImageLabels


@dataclass(frozen=True)
class Dataset:
    """A loaded dataset: ``dataset.json`` and every ``labels/*.json``, sorted by name."""

    root: Path
    info: DatasetInfo
    items: tuple[DatasetItem, ...]

    def __iter__(self) -> Iterator[DatasetItem]:
        return iter(self.items)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> DatasetItem:
        return self.items[index]


# ---------------------------------------------------------------------------------------
# Reading


def label_files(root: str | os.PathLike) -> list[Path]:
    """The dataset's ``labels/*.json`` files, sorted by name."""
    return sorted((Path(root) / "labels").glob("*.json"))


def load_dataset(root: str | os.PathLike) -> Dataset:
    """Read a dataset folder; raises ``DatasetError`` naming the first unreadable file.

    Only the JSON files are read here; ``validate_dataset`` also opens images and masks.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(root, "not a dataset folder")
    info = read_dataset_info(root)
    if not (root / "labels").is_dir():
        raise DatasetError(root / "labels", "folder missing")
    items = []
    for path in label_files(root):
        labels = read_labels(path)
        items.append(
            DatasetItem(
                name=path.stem,
                labels_path=path,
                image_path=root / labels.image,
                mask_path=root / labels.mask if labels.mask else None,
                labels=labels,
            )
        )
    return Dataset(root=root, info=info, items=tuple(items))


# ---------------------------------------------------------------------------------------
# Writing


def _check_name(name: str) -> None:
    if not name or name.startswith(".") or any(c in name for c in "/\\\0"):
        raise ValueError(f"invalid item name {name!r}: a plain file name without folders")


def write_labels(root: str | os.PathLike, name: str, labels: ImageLabels) -> Path:
    """Write ``labels/NAME.json`` atomically; returns its path."""
    _check_name(name)
    path = Path(root) / "labels" / f"{name}.json"
    atomic_write_text(path, labels.model_dump_json(indent=1) + "\n")
    return path


def write_dataset_info(root: str | os.PathLike, info: DatasetInfo) -> Path:
    """Write ``dataset.json`` atomically; returns its path."""
    path = Path(root) / "dataset.json"
    atomic_write_text(path, info.model_dump_json(indent=1) + "\n")
    return path


# ---------------------------------------------------------------------------------------
# Checking


def _image_problems(
    where: str, path: Path, width: int, height: int, what: str
) -> tuple[list[str], Image.Image | None]:
    """Problems of an image or mask file, and the decoded picture when it has none."""
    if not path.is_file():
        return [f"{where}: {what} file {path.name} missing"], None
    try:
        with Image.open(path) as image:
            image.load()  # decodes the pixels, so a truncated file is caught here
    except (OSError, ValueError, Image.DecompressionBombError) as exc:
        return [f"{where}: {what} {path.name} cannot be read ({exc})"], None
    if image.size != (width, height):
        return [
            f"{where}: {what} {path.name} is {image.size[0]}x{image.size[1]}, "
            f"labels say {width}x{height}"
        ], None
    return [], image


def _label_problems(root: Path, path: Path) -> list[str]:
    where = f"labels/{path.name}"
    try:
        labels = read_labels(path)
    except DatasetError as exc:
        return [f"{where}: {exc.detail}"]
    problems = []
    image_rel = PurePosixPath(labels.image)
    if image_rel.parent != PurePosixPath("images") or image_rel.stem != path.stem:
        problems.append(f"{where}: image should be images/{path.stem}.png|jpg, got {labels.image}")
    if image_rel.suffix.lower() not in IMAGE_SUFFIXES:
        problems.append(f"{where}: image {labels.image} is not a .png or .jpg file")
    found, _ = _image_problems(where, root / labels.image, labels.width, labels.height, "image")
    problems += found

    w, h = labels.width, labels.height
    for i, seg in enumerate(labels.segments):
        for x, y in ((seg.x1, seg.y1), (seg.x2, seg.y2)):
            if not (0 <= x <= w and 0 <= y <= h):
                problems.append(
                    f"{where}: segments[{i}]: endpoint ({x:g}, {y:g}) outside the {w}x{h} image"
                )
        if seg.x1 == seg.x2 and seg.y1 == seg.y2:
            problems.append(f"{where}: segments[{i}]: zero length")
    for i, crossing in enumerate(labels.crossings):
        if not (0 <= crossing.x <= w and 0 <= crossing.y <= h):
            problems.append(
                f"{where}: crossings[{i}]: centre ({crossing.x:g}, {crossing.y:g}) "
                f"outside the {w}x{h} image"
            )

    if labels.mask is not None:
        found, mask = _image_problems(where, root / labels.mask, w, h, "mask")
        problems += found
        if mask is not None:
            if mask.mode not in ("L", "1"):
                problems.append(
                    f"{where}: mask {labels.mask} is mode {mask.mode}, expected 8-bit L"
                )
            else:
                values = np.unique(np.asarray(mask.convert("L")))
                if not set(values.tolist()) <= {0, 255}:
                    problems.append(f"{where}: mask {labels.mask} has values other than 0 and 255")
    return problems


def validate_dataset(root: str | os.PathLike, progress: bool = False) -> list[str]:
    """Every problem found in a dataset folder, as readable lines; empty when it is sound.

    Checks: ``dataset.json`` (fields and the image count), each label file (JSON, fields,
    known types), its image (present, readable by PIL, of the stated size), segment
    endpoints and crossing centres inside the image, zero-length segments, the mask
    (present, readable, same size, 8-bit with only 0 and 255), and images without labels.
    """
    root = Path(root)
    if not root.is_dir():
        return [f"{root}: not a folder"]
    problems: list[str] = []
    try:
        info: DatasetInfo | None = read_dataset_info(root)
    except DatasetError as exc:
        problems.append(f"dataset.json: {exc.detail}")
        info = None
    if not (root / "labels").is_dir():
        return [*problems, "labels/: folder missing"]

    files = label_files(root)
    for path in tqdm(files, desc="validate", unit="image", disable=not progress):
        problems += _label_problems(root, path)

    labelled = {path.stem for path in files}
    images_dir = root / "images"
    if images_dir.is_dir():
        for image in sorted(images_dir.iterdir()):
            if image.suffix.lower() in IMAGE_SUFFIXES and image.stem not in labelled:
                problems.append(f"images/{image.name}: no labels/{image.stem}.json")
    if info is not None and info.images != len(files):
        problems.append(f"dataset.json: images is {info.images} but labels/ holds {len(files)}")
    return problems


# ---------------------------------------------------------------------------------------
# YOLO export


def yolo_lines(labels: ImageLabels, lambda_thres: float) -> tuple[list[str], list[int], int]:
    """YOLO text lines ``class cx cy w h`` (normalised) of one image's segments.

    Boxes come from Algorithm 1 and are clipped to the image, because normalised YOLO
    coordinates must lie in [0, 1] (ŵ = int(h/2) of a vertical segment near the border
    can reach past it). Returns the lines, their classes, and how many segments
    Algorithm 1 dropped.
    """
    lines, classes, dropped = [], [], 0
    w_img, h_img = labels.width, labels.height
    for item in labels.segments:
        box = segment_to_box(item.to_label(), lambda_thres)
        if box is None:
            dropped += 1
            continue
        left = max(box.cx - box.w / 2, 0.0)
        right = min(box.cx + box.w / 2, w_img)
        top = max(box.cy - box.h / 2, 0.0)
        bottom = min(box.cy + box.h / 2, h_img)
        values = (
            (left + right) / 2 / w_img,
            (top + bottom) / 2 / h_img,
            (right - left) / w_img,
            (bottom - top) / h_img,
        )
        lines.append(f"{box.cls} " + " ".join(f"{v:.6f}" for v in values))
        classes.append(box.cls)
    return lines, classes, dropped


def export_yolo(
    root: str | os.PathLike,
    out: str | os.PathLike,
    lambda_thres: float,
    progress: bool = False,
) -> YoloExport:
    """Write ``OUT/labels/NAME.txt`` per image, ``OUT/classes.txt`` and ``OUT/export.json``.

    Class = type index × 4 + orientation index (``service.sfem.vocabulary``), boxes by
    Algorithm 1 with ``lambda_thres``; an image whose segments are all dropped gets an
    empty file (a YOLO background image).
    """
    if not (math.isfinite(lambda_thres) and lambda_thres > 0):
        raise ValueError(f"lambda_thres must be a positive number of pixels, got {lambda_thres}")
    dataset = load_dataset(root)
    out = Path(out)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    names = [sle_class_name(cls) for cls in range(NUM_SLE_CLASSES)]
    per_class = dict.fromkeys(names, 0)
    segments = boxes = dropped = 0
    for item in tqdm(dataset, desc="export-yolo", unit="image", disable=not progress):
        lines, classes, n_dropped = yolo_lines(item.labels, lambda_thres)
        atomic_write_text(out / "labels" / f"{item.name}.txt", "".join(f"{x}\n" for x in lines))
        segments += len(item.labels.segments)
        boxes += len(lines)
        dropped += n_dropped
        for cls in classes:
            per_class[names[cls]] += 1
    atomic_write_text(out / "classes.txt", "".join(f"{name}\n" for name in names))
    manifest = YoloExport(
        source=str(dataset.root.resolve()),
        lambda_thres=lambda_thres,
        images=len(dataset),
        segments=segments,
        boxes=boxes,
        dropped=dropped,
        per_class=per_class,
        class_names=names,
    )
    atomic_write_text(out / "export.json", manifest.model_dump_json(indent=1) + "\n")
    return manifest
