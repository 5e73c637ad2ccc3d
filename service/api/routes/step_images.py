"""The images of a trial's steps: what the camera saw, its seam-map, and their thumbnails.

The robot (or the demonstration page) posts a step first, then its camera image and,
optionally, the seam-map drawn from it. The uploads are checked like every image the
service takes (``service.imageio.decode_rgb``), kept as sent, and shrunk into JPEG
thumbnails for the dashboard. Everything lives under ``data_dir/trials/TRIAL_ID/``: the
files of step N are ``step-N-KIND.EXT`` and a ``step-N.json`` manifest (``StepImages``)
that names them; the manifest is written last, so a reader never finds a half-stored step.
"""

from __future__ import annotations

import io
import re
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from fastapi import APIRouter, Request, Response, status
from fastapi import Path as PathParam
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse
from PIL import Image
from pydantic import BaseModel, Field, ValidationError

from service.api.deps import ReadRole, SessionDep, WriteRole, in_session, transactional
from service.api.perception import read_image_form
from service.api.problems import Problem
from service.api.schemas import UtcDatetime
from service.api.storage import write_atomic
from service.db import store
from service.settings import Settings

router = APIRouter(prefix="/v1/trials", tags=["step images"])

ImageKind = Literal["image", "seam_map", "thumbnail", "seam_map_thumbnail"]
MANIFEST_VERSION = 1
THUMBNAIL_SIDE = 320
THUMBNAIL_QUALITY = 85
# Trial ids are uuid hex or client-chosen [A-Za-z0-9_-]{8,36}; checked again before they
# become a folder name, so no id can reach outside data_dir/trials.
_SAFE_ID = re.compile(r"^[A-Za-z0-9_-]{1,36}$")
_EXTENSIONS = {"PNG": ("png", "image/png"), "JPEG": ("jpg", "image/jpeg")}


class StoredImage(BaseModel):
    file: str = Field(description="File name inside the trial's folder")
    media_type: str
    width: int
    height: int


class StepImages(BaseModel):
    """The manifest of one step's images (``step-N.json``)."""

    version: Literal[1] = MANIFEST_VERSION
    trial_id: str
    index: int
    files: dict[ImageKind, StoredImage]
    updated_at: UtcDatetime


def trial_folder(settings: Settings, trial_id: str) -> Path:
    if not _SAFE_ID.match(trial_id):
        raise Problem(404, "Not found", f"unknown trial {trial_id!r}", "not-found")
    return settings.data_dir / "trials" / trial_id


def _manifest_path(folder: Path, index: int) -> Path:
    return folder / f"step-{index}.json"


def _write_atomic(path: Path, data: bytes) -> None:
    """Write through a temporary file and rename, so a reader never sees half a file."""
    write_atomic(path, data, f"the step image {path.name}")


def read_manifest(folder: Path, trial_id: str, index: int) -> StepImages | None:
    path = _manifest_path(folder, index)
    if not path.exists():
        return None
    try:
        return StepImages.model_validate_json(path.read_bytes())
    except (OSError, ValidationError) as exc:
        raise Problem(
            500,
            "Stored file unreadable",
            f"the image manifest of step {index} of trial {trial_id!r} at {path} cannot be read "
            f"({exc.__class__.__name__}); post the step's images again",
            "stored-file-unreadable",
        ) from None


def thumbnail_jpeg(data: bytes) -> tuple[bytes, int, int]:
    """A JPEG no larger than THUMBNAIL_SIDE on its longer side, and its size."""
    with Image.open(io.BytesIO(data)) as image:
        thumb = image.convert("RGB")
        thumb.thumbnail((THUMBNAIL_SIDE, THUMBNAIL_SIDE), Image.Resampling.LANCZOS)
    buffer = io.BytesIO()
    thumb.save(buffer, format="JPEG", quality=THUMBNAIL_QUALITY)
    return buffer.getvalue(), thumb.width, thumb.height


async def _checked_upload(request: Request, field: str) -> tuple[bytes, str, int, int]:
    """The bytes of one image field as sent, its format and size, after decode_rgb's checks.

    ``read_image_form`` parses the form first, with its limits on files and fields; the
    form is cached on the request, so the upload is then read again from its start."""
    image, _ = await read_image_form(request, field=field)
    upload = (await request.form())[field]
    await upload.seek(0)
    data = await upload.read()
    fmt = await run_in_threadpool(_format_of, data)
    return data, fmt, image.shape[1], image.shape[0]


def _format_of(data: bytes) -> str:
    with Image.open(io.BytesIO(data)) as opened:
        return opened.format


def _step_exists(session, trial_id: str, index: int) -> None:
    trial = store.get_trial(session, trial_id)
    if not any(s.index == index for s in trial.steps):
        raise Problem(
            404,
            "Not found",
            f"trial {trial_id!r} has no step {index}; post the step before its images",
            "not-found",
        )


@router.post(
    "/{trial_id}/steps/{index}/images",
    status_code=status.HTTP_201_CREATED,
    response_model=StepImages,
    dependencies=[WriteRole],
)
async def upload_step_images(
    trial_id: str,
    request: Request,
    response: Response,
    index: int = PathParam(ge=1, le=1000),
) -> StepImages:
    """Store a step's camera image (multipart ``image``) and optional ``seam_map`` (the same
    size), with JPEG thumbnails. 201 the first time, 200 when it replaces earlier images."""
    settings: Settings = request.app.state.settings
    await in_session(request, lambda session: _step_exists(session, trial_id, index))
    image = await _checked_upload(request, "image")
    seam_map = None
    if (await request.form()).get("seam_map") is not None:
        seam_map = await _checked_upload(request, "seam_map")
    if seam_map is not None and seam_map[2:] != image[2:]:
        raise Problem(
            422,
            "Resolution mismatch",
            f"the seam_map is {seam_map[2]}×{seam_map[3]} but the image is {image[2]}×{image[3]}: "
            "send the seam-map drawn on this image, at its size",
            "resolution-mismatch",
        )
    folder = trial_folder(settings, trial_id)
    manifest, replaced = await run_in_threadpool(
        _store_step_images, folder, trial_id, index, image, seam_map
    )
    if replaced:
        response.status_code = status.HTTP_200_OK
    return manifest


def _store_step_images(
    folder: Path, trial_id: str, index: int, image: tuple, seam_map: tuple | None
) -> tuple[StepImages, bool]:
    """Write the uploads, their thumbnails and, last, the manifest (in a worker thread)."""
    replaced = _manifest_path(folder, index).exists()
    files: dict[str, StoredImage] = {}
    for kind, upload in (("image", image), ("seam_map", seam_map)):
        if upload is None:
            continue
        data, fmt, width, height = upload
        extension, media_type = _EXTENSIONS[fmt]
        name = f"step-{index}-{kind}.{extension}"
        _write_atomic(folder / name, data)
        files[kind] = StoredImage(file=name, media_type=media_type, width=width, height=height)
        thumb, thumb_width, thumb_height = thumbnail_jpeg(data)
        thumb_kind = "thumbnail" if kind == "image" else "seam_map_thumbnail"
        thumb_name = f"step-{index}-{thumb_kind}.jpg"
        _write_atomic(folder / thumb_name, thumb)
        files[thumb_kind] = StoredImage(
            file=thumb_name, media_type="image/jpeg", width=thumb_width, height=thumb_height
        )
    manifest = StepImages(trial_id=trial_id, index=index, files=files, updated_at=datetime.now(UTC))
    _write_atomic(_manifest_path(folder, index), manifest.model_dump_json(indent=2).encode())
    for stale in folder.glob(f"step-{index}-*"):
        if stale.name not in {f.file for f in files.values()}:
            stale.unlink(missing_ok=True)
    return manifest, replaced


@router.get("/{trial_id}/images", response_model=list[StepImages], dependencies=[ReadRole])
@transactional
def list_step_images(trial_id: str, request: Request, session: SessionDep) -> list[StepImages]:
    """The image manifests of every step of a trial that has images, by step index."""
    trial = store.get_trial(session, trial_id)
    folder = trial_folder(request.app.state.settings, trial_id)
    manifests = (read_manifest(folder, trial_id, s.index) for s in trial.steps)
    return sorted((m for m in manifests if m is not None), key=lambda m: m.index)


@router.get(
    "/{trial_id}/steps/{index}/images/{kind}",
    dependencies=[ReadRole],
    responses={200: {"content": {"image/png": {}, "image/jpeg": {}}}},
)
@transactional
def get_step_image(
    trial_id: str,
    kind: ImageKind,
    request: Request,
    session: SessionDep,
    index: int = PathParam(ge=1, le=1000),
) -> FileResponse:
    """One stored image of a step: ``image``, ``seam_map``, ``thumbnail`` or ``seam_map_thumbnail``."""
    _step_exists(session, trial_id, index)
    folder = trial_folder(request.app.state.settings, trial_id)
    manifest = read_manifest(folder, trial_id, index)
    stored = manifest.files.get(kind) if manifest is not None else None
    if stored is None:
        raise Problem(
            404, "Not found", f"step {index} of trial {trial_id!r} has no {kind}", "not-found"
        )
    path = folder / stored.file
    if not path.is_file():
        raise Problem(
            500,
            "Stored file unreadable",
            f"the {kind} of step {index} of trial {trial_id!r} is missing at {path}; "
            "post the step's images again",
            "stored-file-unreadable",
        )
    # Images of a step change only when posted again; the manifest's time is their version.
    return FileResponse(
        path,
        media_type=stored.media_type,
        headers={"Cache-Control": "private, max-age=60"},
    )
