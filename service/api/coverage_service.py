"""Garments, cell backgrounds and coverage: their files, the segmenter, and the work behind
the routes of ``service.api.routes.coverage`` (API.md, "Perception and decision", "Garments").

A garment is registered with an image of it manually flattened in its goal pose: its
mask is the goal of the IoU and its pixel count the cov_max of eq. (7). A cell's
background is the empty table, which makes the segmentation a comparison with that
reference. Images and masks are PNG files under ``data_dir`` (``garments/ID/flat.png``,
``garments/ID/goal.png``, ``backgrounds/CELL-N.png``), written through a temporary file
and a rename; the database holds their paths. Everything is checked before anything is
written, so a refused request stores nothing. Stored PNGs are decoded once and cached by
path and modification time.

The segmenter the settings select is built once, when the app starts
(``Segmentation.from_settings``); a SAM that cannot run leaves the service up and the
coverage endpoints answering 503 with the reason.
"""

from __future__ import annotations

import hashlib
import logging
import re
import time
import uuid
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from fastapi.concurrency import run_in_threadpool
from PIL import Image
from sqlalchemy.orm import Session, sessionmaker

from service.api.deps import in_transaction
from service.api.problems import Problem
from service.api.schemas import GarmentCreated, GarmentOut
from service.api.storage import write_atomic
from service.coverage import (
    CoverageInputError,
    SamUnavailableError,
    coverage_px,
    iou,
    iou_normalized,
    make_segmenter,
    ncov,
)
from service.coverage.sam import Segmenter
from service.db import store
from service.db.models import CellBackground, Garment
from service.imageio import encode_png
from service.settings import Settings
from sis_contract.api import CoverageOut

log = logging.getLogger("sis.api")

CELL_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")

Sessions = sessionmaker[Session]


# --- the segmenter -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Segmentation:
    """The segmenter the settings select, or why it cannot run."""

    segmenter: Segmenter | None
    error: str | None = None

    @classmethod
    def from_settings(cls, settings: Settings) -> Segmentation:
        try:
            segmenter = make_segmenter(
                settings.segmentation, settings.sam_checkpoint, settings.sam_model_type
            )
        except SamUnavailableError as exc:
            log.error("segmentation not available: %s", exc)
            return cls(None, str(exc))
        return cls(segmenter)

    async def __call__(self, image: np.ndarray, background: np.ndarray | None) -> np.ndarray:
        """The garment mask of ``image`` (in the thread pool); 503 without a segmenter, 422
        for an image it cannot use."""
        if self.segmenter is None:
            raise Problem(
                503,
                "Segmentation not available",
                self.error or "no segmenter",
                "segmentation-not-available",
            )
        try:
            return await run_in_threadpool(self.segmenter, image, background)
        except CoverageInputError as exc:
            raise Problem(422, "Unusable image", str(exc), "unusable-image") from None


# --- files ---------------------------------------------------------------------------------------


def check_cell(cell: str) -> str:
    """``cell`` if it can name a background file; else the 422 problem."""
    if not CELL_PATTERN.match(cell):
        raise Problem(
            422,
            "Invalid request",
            f"cell {cell!r} must be 1-100 letters, digits, '_', '.' or '-', starting with a letter or digit",
            "invalid-request",
        )
    return cell


@lru_cache(maxsize=8)
def _decode_stored(path: str, mtime_ns: int, gray: bool) -> np.ndarray:
    """Decoded stored PNG, cached by path and modification time: decoding a 4096×2168
    reference costs more than segmenting the observation."""
    with Image.open(path) as image:
        array = np.asarray(image.convert("L" if gray else "RGB"))
    array.flags.writeable = False
    return array


def read_png(path: Path, what: str, gray: bool = False) -> np.ndarray:
    """A stored image; a missing or unreadable file is the service's fault, said plainly."""
    try:
        return _decode_stored(str(path), path.stat().st_mtime_ns, gray)
    except (OSError, ValueError) as exc:
        raise Problem(
            500,
            "Stored file unreadable",
            f"the {what} at {path} cannot be read ({exc}); register it again",
            "stored-file-unreadable",
        ) from None


def write_png(path: Path, array: np.ndarray) -> None:
    """Write through a temporary file and rename, so a reader never sees half a PNG."""
    write_atomic(path, encode_png(array), f"the image {path.name}")


def background(session: Session, settings: Settings, cell: str | None) -> np.ndarray | None:
    """The stored empty table of ``cell``, or None (no cell named, or none stored)."""
    if cell is None:
        return None
    row = store.get_background(session, check_cell(cell))
    if row is None:
        return None
    return read_png(settings.data_dir / row.image_path, f"background of cell {cell!r}")


def check_same_size(image: np.ndarray, width: int, height: int, what: str) -> None:
    if image.shape[:2] != (height, width):
        raise Problem(
            422,
            "Resolution mismatch",
            f"the image is {image.shape[1]}×{image.shape[0]} but the {what} is {width}×{height}: "
            "both must come from the same camera at the same resolution",
            "resolution-mismatch",
        )


def _pixel_hash(image: np.ndarray) -> str:
    return hashlib.sha256(f"{image.shape}|{image.dtype}".encode() + image.tobytes()).hexdigest()


def _registered_twin(
    session: Session, settings: Settings, name: str, image: np.ndarray
) -> Garment | None:
    """The first garment registered under ``name`` with the same image (by pixel hash)."""
    digest = None
    for garment in store.garments_named(session, name):
        if (garment.width, garment.height) != (image.shape[1], image.shape[0]):
            continue
        digest = digest or _pixel_hash(image)
        stored = read_png(settings.data_dir / garment.flat_image_path, "flat image")
        if _pixel_hash(stored) == digest:
            return garment
    return None


# --- garments ------------------------------------------------------------------------------------


async def register_garment(
    sessions: Sessions,
    settings: Settings,
    segmentation: Segmentation,
    image: np.ndarray,
    name: str,
    category: str,
    cell: str | None,
) -> tuple[GarmentCreated, bool]:
    """Register a garment from its flat image; returns (the garment, created). The same
    name with the same image (pixel hash) returns the first registration, not created."""

    def lookup(session: Session) -> tuple[Garment | None, np.ndarray | None]:
        twin = _registered_twin(session, settings, name, image)
        return twin, None if twin is not None else background(session, settings, cell)

    twin, cell_background = await in_transaction(sessions, lookup)
    if twin is not None:
        created = GarmentCreated(
            id=twin.id, cov_max_px=twin.cov_max_px, width=twin.width, height=twin.height
        )
        return created, False
    if cell_background is not None:
        check_same_size(
            image, cell_background.shape[1], cell_background.shape[0], f"cell {cell}'s background"
        )
    goal = await segmentation(image, cell_background)
    cov_max = coverage_px(goal)
    if cov_max == 0:
        raise Problem(
            422,
            "No garment found",
            "no garment was found in the flat image; check the lighting, or post the cell's "
            "empty-table background first and name the cell",
            "no-garment-found",
        )
    garment_id = uuid.uuid4().hex
    folder = Path("garments") / garment_id
    flat_path, goal_path = folder / "flat.png", folder / "goal.png"

    def write_files() -> None:
        write_png(settings.data_dir / flat_path, image)
        write_png(settings.data_dir / goal_path, goal.astype(np.uint8) * 255)

    height, width = image.shape[:2]
    try:
        await run_in_threadpool(write_files)
        await in_transaction(
            sessions,
            lambda session: store.create_garment(
                session,
                garment_id=garment_id,
                name=name,
                category=category,
                cov_max_px=cov_max,
                width=width,
                height=height,
                flat_image_path=flat_path.as_posix(),
                goal_mask_path=goal_path.as_posix(),
            ),
        )
    except BaseException:
        for path in (flat_path, goal_path):
            (settings.data_dir / path).unlink(missing_ok=True)
        raise
    return GarmentCreated(id=garment_id, cov_max_px=cov_max, width=width, height=height), True


def garments(session: Session) -> list[GarmentOut]:
    """Every registered garment, oldest first."""
    return [
        GarmentOut(
            id=g.id,
            name=g.name,
            category=g.category,
            cov_max_px=g.cov_max_px,
            width=g.width,
            height=g.height,
            created_at=g.created_at,
        )
        for g in store.list_garments(session)
    ]


# --- cell backgrounds ----------------------------------------------------------------------------


async def store_background(
    sessions: Sessions, settings: Settings, cell: str, image: np.ndarray
) -> tuple[CellBackground, bool]:
    """Store the empty table of ``cell``; returns (its row, whether one existed before)."""
    check_cell(cell)
    # A new file per upload: the row keeps pointing at a whole image until the new one is in.
    path = Path("backgrounds") / f"{cell}-{uuid.uuid4().hex[:12]}.png"

    def save(session: Session) -> tuple[CellBackground, bool]:
        existed = store.get_background(session, cell) is not None
        row = store.set_background(
            session,
            cell=cell,
            image_path=path.as_posix(),
            width=image.shape[1],
            height=image.shape[0],
        )
        return row, existed

    try:
        await run_in_threadpool(write_png, settings.data_dir / path, image)
        return await in_transaction(sessions, save)
    except BaseException:
        (settings.data_dir / path).unlink(missing_ok=True)
        raise


# --- coverage ------------------------------------------------------------------------------------


async def coverage(
    sessions: Sessions,
    settings: Settings,
    segmentation: Segmentation,
    image: np.ndarray,
    garment_id: str | None,
    cell: str | None,
    as_png: bool = False,
    decode_ms: float = 0.0,
) -> CoverageOut | bytes:
    """coverage_px, ncov (eq. 7) and IoU with the goal mask of garment ``garment_id`` of an
    image, segmented against the background of ``cell``; with ``as_png`` the PNG of the
    garment mask (0 background, 255 garment) instead. ``decode_ms`` is the time the
    caller took to decode the image, reported in ``timing_ms``."""

    def lookup(session: Session) -> tuple[Garment | None, np.ndarray | None]:
        garment = store.get_garment(session, garment_id) if garment_id else None
        if garment is not None:
            check_same_size(
                image, garment.width, garment.height, f"garment {garment_id}'s reference"
            )
        return garment, background(session, settings, cell)

    started = time.perf_counter()
    garment, cell_background = await in_transaction(sessions, lookup)
    if cell_background is not None:
        check_same_size(
            image, cell_background.shape[1], cell_background.shape[0], f"cell {cell}'s background"
        )
    mask = await segmentation(image, cell_background)
    segmented = time.perf_counter()
    if as_png:
        return await run_in_threadpool(encode_png, mask.astype(np.uint8) * 255)

    def metrics() -> tuple[int, float | None, float | None, float | None]:
        cov = coverage_px(mask)
        if garment is None:
            return cov, None, None, None
        goal = read_png(settings.data_dir / garment.goal_mask_path, "goal mask", gray=True) > 127
        check_same_size(image, goal.shape[1], goal.shape[0], "stored goal mask")
        return cov, ncov(cov, garment.cov_max_px), iou(mask, goal), iou_normalized(mask, goal)

    cov, ncov_value, iou_value, iou_norm = await run_in_threadpool(metrics)
    finished = time.perf_counter()
    return CoverageOut(
        coverage_px=cov,
        reference="none" if cell_background is None else "background",
        ncov=ncov_value,
        iou=iou_value,
        iou_normalized=iou_norm,
        width=image.shape[1],
        height=image.shape[0],
        timing_ms={
            "decode": round(decode_ms, 2),
            "segment": round((segmented - started) * 1000, 2),
            "metrics": round((finished - segmented) * 1000, 2),
        },
    )
