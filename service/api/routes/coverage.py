"""Garments, cell backgrounds and coverage (API.md, "Perception and decision", "Garments").

A garment is registered with an image of it manually flattened in its goal pose: its
mask is the goal of the IoU and its pixel count the cov_max of eq. (7). A cell's
background is the empty table, which makes the segmentation a comparison with that
reference. Images and masks are PNG files under ``data_dir`` (``garments/ID/flat.png``,
``garments/ID/goal.png``, ``backgrounds/CELL-N.png``); the database holds their paths.
Everything is checked before anything is written, so a refused request stores nothing.
"""

from __future__ import annotations

import hashlib
import re
import time
import uuid
from datetime import datetime
from functools import lru_cache
from pathlib import Path

import numpy as np
from fastapi import APIRouter, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from PIL import Image
from pydantic import BaseModel

from service.api.deps import ReadRole, SessionDep, WriteRole, in_session, transactional
from service.api.perception import read_image_form
from service.api.problems import Problem
from service.api.schemas import UtcDatetime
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
from service.db import store
from service.db.models import CellBackground, Garment
from service.imageio import encode_png
from service.settings import Settings
from sis_contract.api import CoverageOut

router = APIRouter(tags=["garments and coverage"])

CELL_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
TEXT_LIMIT = 200


class GarmentCreated(BaseModel):
    id: str
    cov_max_px: int
    width: int
    height: int


class GarmentOut(BaseModel):
    id: str
    name: str
    category: str
    cov_max_px: int
    width: int
    height: int
    created_at: UtcDatetime


class BackgroundOut(BaseModel):
    cell: str
    width: int
    height: int
    updated_at: datetime


# --- helpers -------------------------------------------------------------------------------------


def _segmenter(request: Request):
    """The segmenter the settings select, built at first use and kept on the app."""
    segmenter = getattr(request.app.state, "segmenter", None)
    if segmenter is None:
        settings: Settings = request.app.state.settings
        try:
            segmenter = make_segmenter(
                settings.segmentation, settings.sam_checkpoint, settings.sam_model_type
            )
        except SamUnavailableError as exc:
            raise Problem(
                503, "Segmentation not available", str(exc), "segmentation-not-available"
            ) from None
        request.app.state.segmenter = segmenter
    return segmenter


async def _segment(request: Request, image: np.ndarray, background: np.ndarray | None):
    segmenter = _segmenter(request)
    try:
        return await run_in_threadpool(segmenter, image, background)
    except CoverageInputError as exc:
        raise Problem(422, "Unusable image", str(exc), "unusable-image") from None


def _text(values: dict, name: str, required: bool) -> str | None:
    value = values.get(name)
    if value is None or value == "":
        if required:
            raise Problem(
                422, "Invalid request", f"form field {name!r} is required", "invalid-request"
            )
        return None
    if len(value) > TEXT_LIMIT:
        raise Problem(
            422,
            "Invalid request",
            f"form field {name!r} is longer than {TEXT_LIMIT} characters",
            "invalid-request",
        )
    return value


def _check_cell(cell: str) -> str:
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


def _read_png(path: Path, what: str, gray: bool = False) -> np.ndarray:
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


def _write_png(path: Path, array: np.ndarray) -> None:
    """Write through a temporary file and rename, so a reader never sees half a PNG."""
    write_atomic(path, encode_png(array), f"the image {path.name}")


def _background(session, settings: Settings, cell: str | None) -> np.ndarray | None:
    if cell is None:
        return None
    row = store.get_background(session, _check_cell(cell))
    if row is None:
        return None
    return _read_png(settings.data_dir / row.image_path, f"background of cell {cell!r}")


def _check_same_size(image: np.ndarray, width: int, height: int, what: str) -> None:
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


def _registered_twin(session, settings: Settings, name: str, image: np.ndarray) -> Garment | None:
    """The first garment registered under ``name`` with the same image (by pixel hash)."""
    digest = None
    for garment in store.garments_named(session, name):
        if (garment.width, garment.height) != (image.shape[1], image.shape[0]):
            continue
        digest = digest or _pixel_hash(image)
        stored = _read_png(settings.data_dir / garment.flat_image_path, "flat image")
        if _pixel_hash(stored) == digest:
            return garment
    return None


def _garment_out(g: Garment) -> GarmentOut:
    return GarmentOut(
        id=g.id,
        name=g.name,
        category=g.category,
        cov_max_px=g.cov_max_px,
        width=g.width,
        height=g.height,
        created_at=g.created_at,
    )


# --- routes --------------------------------------------------------------------------------------


@router.post(
    "/v1/garments",
    status_code=status.HTTP_201_CREATED,
    response_model=GarmentCreated,
    dependencies=[WriteRole],
)
async def create_garment(request: Request, response: Response) -> GarmentCreated:
    """Register a garment from its flattened reference image (multipart ``flat_image``,
    ``name``, ``category``, optional ``cell`` whose background is used). Idempotent: the
    same name with the same image (pixel hash) answers 200 with the first registration's id."""
    settings: Settings = request.app.state.settings
    image, values = await read_image_form(
        request, field="flat_image", extra_fields=("name", "category", "cell")
    )
    name = _text(values, "name", required=True)
    category = _text(values, "category", required=True)
    cell = _text(values, "cell", required=False)

    def lookup(session) -> tuple[Garment | None, np.ndarray | None]:
        twin = _registered_twin(session, settings, name, image)
        return twin, None if twin is not None else _background(session, settings, cell)

    twin, background = await in_session(request, lookup)
    if twin is not None:
        response.status_code = status.HTTP_200_OK
        return GarmentCreated(
            id=twin.id, cov_max_px=twin.cov_max_px, width=twin.width, height=twin.height
        )
    if background is not None:
        _check_same_size(
            image, background.shape[1], background.shape[0], f"cell {cell}'s background"
        )
    goal = await _segment(request, image, background)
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
        _write_png(settings.data_dir / flat_path, image)
        _write_png(settings.data_dir / goal_path, goal.astype(np.uint8) * 255)

    height, width = image.shape[:2]
    try:
        await run_in_threadpool(write_files)
        await in_session(
            request,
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
    return GarmentCreated(id=garment_id, cov_max_px=cov_max, width=width, height=height)


@router.get("/v1/garments", response_model=list[GarmentOut], dependencies=[ReadRole])
@transactional
def list_garments(session: SessionDep) -> list[GarmentOut]:
    return [_garment_out(g) for g in store.list_garments(session)]


@router.post(
    "/v1/cells/{cell}/background",
    status_code=status.HTTP_201_CREATED,
    response_model=BackgroundOut,
    dependencies=[WriteRole],
)
async def set_background(cell: str, request: Request, response: Response) -> BackgroundOut:
    """Store the empty table of ``cell`` (multipart ``image``); it replaces an earlier one."""
    settings: Settings = request.app.state.settings
    _check_cell(cell)
    image, _ = await read_image_form(request)
    # A new file per upload: the row keeps pointing at a whole image until the new one is in.
    path = Path("backgrounds") / f"{cell}-{uuid.uuid4().hex[:12]}.png"

    def save(session) -> tuple[CellBackground, bool]:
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
        await run_in_threadpool(_write_png, settings.data_dir / path, image)
        row, existed = await in_session(request, save)
    except BaseException:
        (settings.data_dir / path).unlink(missing_ok=True)
        raise
    if existed:
        response.status_code = status.HTTP_200_OK
    return BackgroundOut(cell=cell, width=row.width, height=row.height, updated_at=row.updated_at)


@router.post("/v1/coverage", dependencies=[WriteRole])
async def coverage(request: Request, format: str = Query("json", pattern="^(json|png)$")):
    """coverage_px, ncov (eq. 7) and IoU with the garment's goal mask of an image
    (multipart ``image``, optional ``garment_id`` and ``cell``); ``?format=png`` returns
    the garment mask (0 background, 255 garment)."""
    settings: Settings = request.app.state.settings
    started = time.perf_counter()
    image, values = await read_image_form(request, extra_fields=("garment_id", "cell"))
    decoded = time.perf_counter()
    garment_id = _text(values, "garment_id", required=False)
    cell = _text(values, "cell", required=False)

    def lookup(session) -> tuple[Garment | None, np.ndarray | None]:
        garment = store.get_garment(session, garment_id) if garment_id else None
        if garment is not None:
            _check_same_size(
                image, garment.width, garment.height, f"garment {garment_id}'s reference"
            )
        return garment, _background(session, settings, cell)

    garment, background = await in_session(request, lookup)
    if background is not None:
        _check_same_size(
            image, background.shape[1], background.shape[0], f"cell {cell}'s background"
        )
    mask = await _segment(request, image, background)
    segmented = time.perf_counter()
    if format == "png":
        png = await run_in_threadpool(encode_png, mask.astype(np.uint8) * 255)
        return Response(png, media_type="image/png")

    def metrics() -> tuple:
        cov = coverage_px(mask)
        if garment is None:
            return cov, None, None, None
        goal = _read_png(settings.data_dir / garment.goal_mask_path, "goal mask", gray=True) > 127
        _check_same_size(image, goal.shape[1], goal.shape[0], "stored goal mask")
        return cov, ncov(cov, garment.cov_max_px), iou(mask, goal), iou_normalized(mask, goal)

    cov, ncov_value, iou_value, iou_norm = await run_in_threadpool(metrics)
    finished = time.perf_counter()
    return CoverageOut(
        coverage_px=cov,
        reference="none" if background is None else "background",
        ncov=ncov_value,
        iou=iou_value,
        iou_normalized=iou_norm,
        width=image.shape[1],
        height=image.shape[0],
        timing_ms={
            "decode": round((decoded - started) * 1000, 2),
            "segment": round((segmented - decoded) * 1000, 2),
            "metrics": round((finished - segmented) * 1000, 2),
        },
    )
