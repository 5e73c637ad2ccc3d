"""Importers from the annotation tools people label seams with, into the SFEM dataset format.

CVAT ("CVAT for images 1.1" XML) and LabelMe (one JSON file per image) both describe a
seam as a polyline and a seam crossing as a point or a box. Polylines are cut into
straight segments within a maximum deviation (``geometry.simplify_polyline``) and clipped
to the image; points become crossing boxes of a fixed size, boxes keep their size.
Label names are mapped to seam and crossing types through a configurable table
(``DEFAULT_LABEL_MAP``; the label sets to load into the tools are ``docs/labels/``).

The garment mask the SLE's garment head trains on (``masks/NAME.png``) comes from the
polygons labelled ``garment`` when an image has any (their union), else, when asked
(``ImportOptions.coverage_masks``), from the coverage segmentation
(``service.coverage.segmentation``) with the cell's empty table as its reference when one
is given. Each image's ``meta.mask_source`` says which (``polygon`` or ``coverage``), so a
dataset can be told apart from one labelled by hand. Malformed input is refused with the
file and the line (CVAT) or the shape index (LabelMe) in the message.
"""

from __future__ import annotations

import base64
import binascii
import io
import json
import math
import os
import re
import shutil
import tempfile
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any
from xml.parsers import expat

import cv2
import numpy as np
from PIL import Image
from tqdm import tqdm

from service.coverage.segmentation import CoverageInputError, segment_garment
from service.sfem.dataset import (
    CrossingItem,
    DatasetInfo,
    ImageLabels,
    SegmentItem,
    write_dataset_info,
    write_labels,
)
from service.sfem.geometry import clip_segment, polyline_segments
from service.sfem.vocabulary import CROSSING_TYPES, SEAM_TYPES

# The label of a polygon outlining the garment: its mask, not a seam.
GARMENT = "garment"

# Label names as annotators tend to write them (after lower-casing and turning spaces and
# hyphens into underscores) -> our seam or crossing type, or the garment.
DEFAULT_LABEL_MAP: dict[str, str] = {
    **{name: name for name in (*SEAM_TYPES, *CROSSING_TYPES, GARMENT)},
    "tshirt": GARMENT,
    "t_shirt": GARMENT,
    "shirt": GARMENT,
    "cloth": GARMENT,
    "solid_seam": "solid",
    "dotted_seam": "dotted",
    "dashed": "dotted",
    "inward_seam": "inward",
    "neckline_seam": "neckline",
    "neck": "neckline",
    "collar": "neckline",
    "shoulder_point": "shoulder",
    "hem": "bottom_hem",
    "bottom": "bottom_hem",
    "hem_point": "bottom_hem",
    "neckpoint": "neck_point",
}


class AnnotationError(ValueError):
    """Input an importer cannot use; the message says which file and where in it."""


@dataclass(frozen=True)
class ImportOptions:
    """How annotations become labels."""

    label_map: Mapping[str, str] = field(default_factory=lambda: dict(DEFAULT_LABEL_MAP))
    max_deviation_px: float = 2.0  # a polyline's vertices stay this close to its segments
    point_box_px: float = 32.0  # side of the crossing box given to a point annotation
    skip_unknown: bool = False  # False: a label outside label_map is an error
    # An image without a garment polygon: its mask from the coverage segmentation...
    coverage_masks: bool = False
    # ...against this picture of the cell's empty table (same camera and size), if given.
    background: Path | None = None

    def __post_init__(self) -> None:
        known = {*SEAM_TYPES, *CROSSING_TYPES, GARMENT}
        bad = {k: v for k, v in self.label_map.items() if v not in known}
        if bad:
            raise ValueError(
                f"label map targets must be seam or crossing types or {GARMENT!r}, got {bad}"
            )
        if not (self.max_deviation_px >= 0 and self.point_box_px > 0):
            raise ValueError("max_deviation_px must be >= 0 and point_box_px > 0")


@dataclass
class ImportReport:
    images: int = 0
    segments: int = 0
    crossings: int = 0
    masks: Counter = field(default_factory=Counter)  # garment masks by source
    skipped: Counter = field(default_factory=Counter)  # what was left out, and how often


def normalise_label(label: str) -> str:
    return re.sub(r"[\s\-]+", "_", label.strip().lower())


# ---------------------------------------------------------------------------------------
# Shared: turning shapes into labels, writing the dataset.


class _ItemBuilder:
    """Collects one image's segments and crossings, checking labels against the map."""

    def __init__(self, options: ImportOptions, report: ImportReport, width: int, height: int):
        self.options, self.report = options, report
        self.width, self.height = width, height
        self.segments: list[SegmentItem] = []
        self.crossings: list[CrossingItem] = []
        self.garment_polygons: list[np.ndarray] = []

    def is_garment(self, label: str) -> bool:
        return self.options.label_map.get(normalise_label(label)) == GARMENT

    def garment(self, points: np.ndarray, where: str) -> None:
        """A polygon outlining the garment (or one part of it): filled into the mask."""
        if len(points) < 3:
            raise AnnotationError(f"{where}: a garment polygon needs at least 3 points")
        self.garment_polygons.append(points)

    def garment_mask(self) -> np.ndarray | None:
        """(H, W) uint8 0/255: the union of the garment polygons; None without any."""
        if not self.garment_polygons:
            return None
        mask = np.zeros((self.height, self.width), np.uint8)
        shift = 4  # sub-pixel vertices
        polygons = [np.round(p * (1 << shift)).astype(np.int32) for p in self.garment_polygons]
        cv2.fillPoly(mask, polygons, 255, cv2.LINE_8, shift)
        return mask

    def _target(self, label: str, where: str, wanted: tuple[str, ...], shape: str) -> str | None:
        target = self.options.label_map.get(normalise_label(label))
        if target is None:
            if self.options.skip_unknown:
                self.report.skipped[f"label {label!r}"] += 1
                return None
            raise AnnotationError(
                f"{where}: label {label!r} is not in the label map "
                f"(known: {', '.join(sorted(self.options.label_map))})"
            )
        if target == GARMENT:
            raise AnnotationError(
                f"{where}: a {shape} labelled {label!r} ({GARMENT}): outline the garment with "
                "a polygon"
            )
        if target not in wanted:
            kind = "seam" if wanted == SEAM_TYPES else "crossing"
            raise AnnotationError(
                f"{where}: a {shape} labelled {label!r} ({target}) must name a {kind} type"
            )
        return target

    def seam(self, label: str, points: np.ndarray, where: str, closed: bool = False) -> None:
        type = self._target(label, where, SEAM_TYPES, "polyline")
        if type is None:
            return
        if len(points) < 2:
            raise AnnotationError(f"{where}: a seam polyline needs at least 2 points")
        if closed:
            points = np.vstack([points, points[:1]])
        for seg in polyline_segments(type, points, self.options.max_deviation_px):
            clipped = clip_segment(seg, self.width, self.height)
            if clipped is None:
                self.report.skipped["segment outside the image"] += 1
                continue
            self.segments.append(SegmentItem.from_label(clipped))

    def crossing(
        self, label: str, x: float, y: float, w: float | None, h: float | None, where: str
    ) -> None:
        type = self._target(label, where, CROSSING_TYPES, "point or box")
        if type is None:
            return
        if w is None or h is None:
            w = h = self.options.point_box_px
        if not (w > 0 and h > 0):
            raise AnnotationError(f"{where}: a crossing box needs a positive size, got {w}x{h}")
        if not (0 <= x <= self.width and 0 <= y <= self.height):
            self.report.skipped["crossing outside the image"] += 1
            return
        self.crossings.append(CrossingItem(type=type, x=x, y=y, w=w, h=h))


class _DatasetWriter:
    """Writes a new dataset folder: into a hidden staging folder beside ``out``, renamed
    to ``out`` only when every image imported, so a failed import leaves nothing behind.
    """

    def __init__(self, out: Path, created_by: str, report: ImportReport, options: ImportOptions):
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise AnnotationError(f"{out}: exists and is not an empty folder")
        self.background = _read_background(options.background)
        self.coverage_masks = options.coverage_masks or options.background is not None
        out.parent.mkdir(parents=True, exist_ok=True)
        self.out, self.created_by, self.report = out, created_by, report
        self.staging = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.import-"))
        self.names: set[str] = set()

    def __enter__(self) -> _DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            return
        info = DatasetInfo(name=self.out.name, created_by=self.created_by, images=len(self.names))
        write_dataset_info(self.staging, info)
        if self.out.exists():
            self.out.rmdir()
        os.replace(self.staging, self.out)

    def add(
        self, name: str, image: Image.Image, source: Path | bytes, item: _ItemBuilder, meta: dict
    ) -> None:
        if name in self.names:
            raise AnnotationError(f"two images both become item {name!r}")
        self.names.add(name)
        images_dir = self.staging / "images"
        images_dir.mkdir(exist_ok=True)
        # PNG and JPEG files are kept byte for byte; anything else is stored as PNG.
        suffix = {"PNG": ".png", "JPEG": ".jpg"}.get(image.format or "")
        if suffix is None:
            suffix = ".png"
            keep = image if image.mode in ("L", "RGB", "RGBA") else image.convert("RGB")
            keep.save(images_dir / f"{name}.png")
        elif isinstance(source, bytes):
            (images_dir / f"{name}{suffix}").write_bytes(source)
        else:
            shutil.copyfile(source, images_dir / f"{name}{suffix}")
        mask, mask_source = item.garment_mask(), "polygon"
        if mask is None and self.coverage_masks:
            mask, mask_source = self._coverage_mask(image, name), "coverage"
        if mask is not None:
            (self.staging / "masks").mkdir(exist_ok=True)
            Image.fromarray(mask).save(self.staging / "masks" / f"{name}.png")
            meta = {**meta, "mask_source": mask_source}
            if mask_source == "coverage":
                meta["mask_background"] = "reference" if self.background is not None else "none"
            self.report.masks[mask_source] += 1
        labels = ImageLabels(
            image=f"images/{name}{suffix}",
            width=item.width,
            height=item.height,
            segments=item.segments,
            crossings=item.crossings,
            mask=f"masks/{name}.png" if mask is not None else None,
            meta=meta,
        )
        write_labels(self.staging, name, labels)
        self.report.images += 1
        self.report.segments += len(item.segments)
        self.report.crossings += len(item.crossings)

    def _coverage_mask(self, image: Image.Image, name: str) -> np.ndarray:
        """The coverage segmentation's garment mask of an image, 0/255."""
        rgb = np.asarray(image.convert("RGB"))
        try:
            garment = segment_garment(rgb, self.background)
        except CoverageInputError as exc:
            raise AnnotationError(f"{name}: coverage mask: {exc}") from None
        return garment.astype(np.uint8) * 255


def _read_background(path: Path | None) -> np.ndarray | None:
    if path is None:
        return None
    try:
        with Image.open(path) as image:
            return np.asarray(image.convert("RGB"))
    except FileNotFoundError:
        raise AnnotationError(f"--background {path}: not found") from None
    except (OSError, ValueError, Image.DecompressionBombError) as exc:
        raise AnnotationError(f"--background {path}: cannot be read ({exc})") from None


def _item_name(relative: str) -> str:
    """A flat, safe item name from an image path such as ``shirts/a 1.png``."""
    parts = PurePosixPath(relative.replace("\\", "/")).with_suffix("").parts
    name = "__".join(re.sub(r"[^A-Za-z0-9._-]+", "_", p) for p in parts if p not in ("", "."))
    return name.lstrip(".") or "image"


def _open_image(source: Path | bytes, where: str, width: int, height: int) -> Image.Image:
    try:
        # load() decodes the pixels, so the picture stays usable once the file is closed
        with Image.open(io.BytesIO(source) if isinstance(source, bytes) else source) as image:
            image.load()
    except FileNotFoundError:
        shown = "(inline bytes)" if isinstance(source, bytes) else str(source)
        raise AnnotationError(f"{where}: image {shown} not found") from None
    except (OSError, ValueError, Image.DecompressionBombError) as exc:
        raise AnnotationError(f"{where}: image cannot be read ({exc})") from None
    if image.size != (width, height):
        raise AnnotationError(
            f"{where}: image is {image.size[0]}x{image.size[1]} but the annotation says "
            f"{width}x{height}"
        )
    return image


# ---------------------------------------------------------------------------------------
# CVAT for images 1.1


@dataclass
class _XmlElement:
    tag: str
    attrs: dict[str, str]
    line: int
    children: list[_XmlElement] = field(default_factory=list)
    text: str = ""


def _parse_xml(path: Path) -> _XmlElement:
    """A small element tree that remembers each element's line (ElementTree does not)."""
    parser = expat.ParserCreate()
    stack: list[_XmlElement] = []
    roots: list[_XmlElement] = []

    def start(tag: str, attrs: dict[str, str]) -> None:
        element = _XmlElement(tag, attrs, parser.CurrentLineNumber)
        (stack[-1].children if stack else roots).append(element)
        stack.append(element)

    def end(tag: str) -> None:
        stack.pop()

    def text(data: str) -> None:
        if stack:
            stack[-1].text += data

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = text
    try:
        with path.open("rb") as handle:
            parser.ParseFile(handle)
    except FileNotFoundError:
        raise AnnotationError(f"{path}: file not found") from None
    except expat.ExpatError as exc:
        raise AnnotationError(
            f"{path}:{exc.lineno}: malformed XML ({expat.ErrorString(exc.code)})"
        ) from None
    return roots[0]


def _attr(element: _XmlElement, name: str, where: str, convert: Callable[[str], Any] = str) -> Any:
    if name not in element.attrs:
        raise AnnotationError(f"{where}: <{element.tag}> has no {name!r} attribute")
    raw = element.attrs[name]
    try:
        value = convert(raw)
    except ValueError:
        raise AnnotationError(f"{where}: <{element.tag}> {name}={raw!r} is not valid") from None
    if isinstance(value, float) and not math.isfinite(value):
        raise AnnotationError(f"{where}: <{element.tag}> {name}={raw!r} is not finite")
    return value


def _cvat_points(element: _XmlElement, where: str) -> np.ndarray:
    raw = _attr(element, "points", where)
    try:
        points = [tuple(float(v) for v in pair.split(",")) for pair in raw.split(";") if pair]
    except ValueError:
        points = []
    if not points or any(len(p) != 2 for p in points) or not np.all(np.isfinite(points)):
        raise AnnotationError(f"{where}: points={raw!r} is not 'x,y;x,y;...'")
    return np.array(points, dtype=float)


def _positive_int(raw: str) -> int:
    value = int(raw)
    if value <= 0:
        raise ValueError(raw)
    return value


def _rotated_box_bounds(
    x0: float, y0: float, x1: float, y1: float, degrees: float
) -> tuple[float, float, float, float]:
    """Centre and axis-aligned size of a CVAT box rotated about its centre."""
    cx, cy, w, h = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
    c, s = abs(math.cos(math.radians(degrees))), abs(math.sin(math.radians(degrees)))
    return cx, cy, w * c + h * s, w * s + h * c


def import_cvat(
    xml_path: str | Path,
    images_dir: str | Path,
    out_dir: str | Path,
    options: ImportOptions | None = None,
    progress: bool = False,
) -> ImportReport:
    """Import a "CVAT for images 1.1" export into a new dataset folder ``out_dir``.

    ``<polyline>`` and ``<polygon>`` (closed) become seam segments, a ``<polygon>``
    labelled ``garment`` the garment mask; ``<points>`` (each point) and ``<box>`` become
    crossings. Image files are looked up as
    ``images_dir / name``. Other shapes (ellipses, cuboids, masks, skeletons, tags) are
    counted in ``report.skipped``.
    """
    options = options or ImportOptions()
    xml_path, images_dir, out_dir = Path(xml_path), Path(images_dir), Path(out_dir)
    root = _parse_xml(xml_path)
    if root.tag != "annotations":
        raise AnnotationError(f"{xml_path}:{root.line}: root is <{root.tag}>, not <annotations>")
    for child in root.children:
        if child.tag == "version" and not child.text.strip().startswith("1."):
            raise AnnotationError(
                f"{xml_path}:{child.line}: CVAT XML version {child.text.strip()!r}, expected 1.x"
            )
        if child.tag == "track":
            raise AnnotationError(
                f"{xml_path}:{child.line}: this is a 'CVAT for video' export (<track>); "
                "export the task as 'CVAT for images 1.1'"
            )
    images = [child for child in root.children if child.tag == "image"]
    if not images:
        raise AnnotationError(f"{xml_path}: no <image> elements")

    report = ImportReport()
    with _DatasetWriter(out_dir, f"import-cvat {xml_path.name}", report, options) as writer:
        for element in tqdm(images, desc="import-cvat", unit="image", disable=not progress):
            _import_cvat_image(element, xml_path, images_dir, options, report, writer)
    return report


def _import_cvat_image(
    element: _XmlElement,
    xml_path: Path,
    images_dir: Path,
    options: ImportOptions,
    report: ImportReport,
    writer: _DatasetWriter,
) -> None:
    where = f"{xml_path}:{element.line}"
    name = _attr(element, "name", where)
    width = _attr(element, "width", where, _positive_int)
    height = _attr(element, "height", where, _positive_int)
    item = _ItemBuilder(options, report, width, height)
    for shape in element.children:
        at = f"{xml_path}:{shape.line}"
        if shape.tag == "polygon" and item.is_garment(_attr(shape, "label", at)):
            item.garment(_cvat_points(shape, at), at)
        elif shape.tag in ("polyline", "polygon"):
            label = _attr(shape, "label", at)
            item.seam(label, _cvat_points(shape, at), at, closed=shape.tag == "polygon")
        elif shape.tag == "points":
            label = _attr(shape, "label", at)
            for x, y in _cvat_points(shape, at):
                item.crossing(label, x, y, None, None, at)
        elif shape.tag == "box":
            label = _attr(shape, "label", at)
            x0, y0, x1, y1 = (_attr(shape, k, at, float) for k in ("xtl", "ytl", "xbr", "ybr"))
            rotation = _attr(shape, "rotation", at, float) if "rotation" in shape.attrs else 0
            cx, cy, w, h = _rotated_box_bounds(x0, y0, x1, y1, rotation)
            item.crossing(label, cx, cy, w, h, at)
        else:
            report.skipped[f"<{shape.tag}>"] += 1
    source = images_dir / name
    image = _open_image(source, where, width, height)
    meta = {"source": "cvat", "source_image": name}
    writer.add(_item_name(name), image, source, item, meta)


# ---------------------------------------------------------------------------------------
# LabelMe

_LABELME_SEAM_SHAPES = ("line", "linestrip", "polyline")


def _labelme_points(shape: dict, where: str) -> np.ndarray:
    raw = shape.get("points")
    try:
        points = np.array(raw, dtype=float)
    except (TypeError, ValueError):
        points = np.zeros((0, 3))
    if points.ndim != 2 or points.shape[1] != 2 or len(points) == 0:
        raise AnnotationError(f"{where}: points must be a list of [x, y] pairs, got {raw!r}")
    if not np.all(np.isfinite(points)):
        raise AnnotationError(f"{where}: points must be finite")
    return points


def _labelme_shape(shape: Any, item: _ItemBuilder, where: str) -> None:
    if not isinstance(shape, dict):
        raise AnnotationError(f"{where}: a shape must be an object")
    label = shape.get("label")
    if not isinstance(label, str):
        raise AnnotationError(f"{where}: shape has no 'label' string")
    # LabelMe writes null for polygons in old files
    kind = shape.get("shape_type") or "polygon"
    points = _labelme_points(shape, where)
    if kind in _LABELME_SEAM_SHAPES:
        item.seam(label, points, where)
    elif kind == "polygon":
        target = item.options.label_map.get(normalise_label(label))
        if target == GARMENT:
            item.garment(points, where)
        elif target in CROSSING_TYPES:  # a crossing outlined as a polygon: its bounds
            lo, hi = points.min(axis=0), points.max(axis=0)
            (cx, cy), (w, h) = (lo + hi) / 2, hi - lo
            item.crossing(label, cx, cy, w, h, where)
        else:
            item.seam(label, points, where, closed=True)
    elif kind == "point":
        item.crossing(label, points[0, 0], points[0, 1], None, None, where)
    elif kind == "rectangle":
        if len(points) != 2:
            raise AnnotationError(f"{where}: a rectangle needs 2 corner points")
        lo, hi = points.min(axis=0), points.max(axis=0)
        (cx, cy), (w, h) = (lo + hi) / 2, hi - lo
        item.crossing(label, cx, cy, w, h, where)
    elif kind == "circle":
        if len(points) != 2:
            raise AnnotationError(f"{where}: a circle needs its centre and a point on it")
        radius = float(np.linalg.norm(points[1] - points[0]))
        item.crossing(label, points[0, 0], points[0, 1], 2 * radius, 2 * radius, where)
    else:
        item.report.skipped[f"shape_type {kind!r}"] += 1


def import_labelme(
    labelme_dir: str | Path,
    out_dir: str | Path,
    options: ImportOptions | None = None,
    progress: bool = False,
) -> ImportReport:
    """Import a folder of LabelMe JSON files into a new dataset folder ``out_dir``.

    Shapes of type line, linestrip (and polyline) become seam segments, polygon a closed
    seam (a crossing's bounds when its label names a crossing type, the garment mask when
    it is labelled ``garment``); point, rectangle
    and circle become crossings. The image is ``imageData`` (base64) when present,
    otherwise ``imagePath`` relative to the JSON file.
    """
    options = options or ImportOptions()
    labelme_dir, out_dir = Path(labelme_dir), Path(out_dir)
    if not labelme_dir.is_dir():
        raise AnnotationError(f"{labelme_dir}: not a folder")
    files = sorted(labelme_dir.glob("*.json"))
    if not files:
        raise AnnotationError(f"{labelme_dir}: no LabelMe .json files")

    report = ImportReport()
    with _DatasetWriter(out_dir, f"import-labelme {labelme_dir.name}", report, options) as writer:
        for path in tqdm(files, desc="import-labelme", unit="image", disable=not progress):
            _import_labelme_file(path, options, report, writer)
    return report


def _labelme_size(doc: dict, path: Path) -> tuple[int, int]:
    try:
        return _positive_int(str(doc["imageWidth"])), _positive_int(str(doc["imageHeight"]))
    except (KeyError, ValueError):
        raise AnnotationError(
            f"{path}: imageWidth and imageHeight must be positive integers"
        ) from None


def _import_labelme_file(
    path: Path, options: ImportOptions, report: ImportReport, writer: _DatasetWriter
) -> None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise AnnotationError(
            f"{path}:{exc.lineno}: not valid JSON (column {exc.colno}: {exc.msg})"
        ) from None
    except UnicodeDecodeError as exc:
        raise AnnotationError(f"{path}: not UTF-8 text ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("shapes"), list):
        raise AnnotationError(f"{path}: not a LabelMe file (no 'shapes' list)")
    width, height = _labelme_size(doc, path)
    item = _ItemBuilder(options, report, width, height)
    for index, shape in enumerate(doc["shapes"]):
        _labelme_shape(shape, item, f"{path}: shapes[{index}]")

    source: Path | bytes
    if doc.get("imageData"):
        try:
            source = base64.b64decode(doc["imageData"], validate=True)
        except (binascii.Error, TypeError, ValueError):
            raise AnnotationError(f"{path}: imageData is not valid base64") from None
        where = f"{path}: imageData"
    elif isinstance(doc.get("imagePath"), str) and doc["imagePath"]:
        source = path.parent / doc["imagePath"].replace("\\", "/")
        where = f"{path}: imagePath {doc['imagePath']!r}"
    else:
        raise AnnotationError(f"{path}: neither imageData nor imagePath is given")
    image = _open_image(source, where, width, height)
    meta = {"source": "labelme", "source_file": path.name}
    writer.add(_item_name(path.name), image, source, item, meta)
