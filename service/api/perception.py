"""Image uploads and the SFEM pipeline as the routes use them.

The pipeline is built from the settings once in the app's lifespan
(``pipeline_from_settings``, kept in ``app.state.pipeline``); without a model for a step
the image endpoints answer 503 with the setting to fix. Detection is CPU-bound and runs in
the thread pool so the event loop keeps serving.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from fastapi import Request
from fastapi.concurrency import run_in_threadpool
from starlette.datastructures import FormData, UploadFile
from starlette.exceptions import HTTPException
from starlette.formparsers import MultiPartException

from service.api.problems import Problem
from service.imageio import DecodedImage, ImageError, decode_image

if TYPE_CHECKING:
    from service.settings import Settings
    from service.sfem.pipeline import SeamDetector, SeamPipeline


def pipeline_from_settings(settings: Settings) -> SeamPipeline:
    """The pipeline of ``settings.sle_model``, ``scd1_model`` and ``scd2_model`` (those that
    are set) on ``settings.sfem_provider``; on CUDA a folder serves its float network, and
    SLE and SCD1 naming one folder share one session."""
    from service.sfem.loading import load_detector
    from service.sfem.pipeline import SeamPipeline
    from service.sfem.runtime import CPU_PROVIDER, ModelLoadError, onnx_providers

    providers = onnx_providers(settings.sfem_provider)
    precision = settings.sfem_precision if providers[0] == CPU_PROVIDER else "float"
    folders = {
        "sle": settings.sle_model,
        "scd1": settings.scd1_model,
        "scd2": settings.scd2_model,
    }
    models: dict[str, SeamDetector | None] = {}
    loaded: dict[Path, SeamDetector] = {}
    for name, folder in folders.items():
        path = settings.model_path(folder)
        if path is None:
            models[name] = None
            continue
        try:
            key = path.resolve()
            if key not in loaded:
                loaded[key] = load_detector(path, settings.onnx_threads, precision, providers)
            models[name] = loaded[key]
        except ModelLoadError as exc:
            raise ModelLoadError(f"settings.{name}_model: {exc}") from exc
    return SeamPipeline(
        models["sle"],
        models["scd1"],
        models["scd2"],
        crossings_per_type=settings.crossings_per_type,
    )


async def read_upload(request: Request, field: str = "image") -> tuple[bytes, FormData]:
    """The bytes of a multipart upload's image ``field`` and the parsed form; nothing decoded."""
    try:
        form = await request.form(max_files=4, max_fields=32)
    except MultiPartException as exc:
        raise Problem(400, "Malformed multipart body", str(exc), "malformed-multipart") from None
    except HTTPException as exc:  # Starlette's own refusals (too many files or fields)
        if exc.status_code in (408, 413):  # the body's time-out or size limit
            raise
        raise Problem(
            400, "Malformed multipart body", str(exc.detail), "malformed-multipart"
        ) from None
    upload = form.get(field)
    if not isinstance(upload, UploadFile):
        raise Problem(
            422,
            "Invalid request",
            f"multipart field {field!r} with an image file is required",
            "invalid-request",
        )
    return await upload.read(), form


def decode_upload(data: bytes, max_pixels: int) -> DecodedImage:
    """The upright RGB image of uploaded bytes and the EXIF orientation applied
    (``imageio.decode_image``); a refusal is a Problem. CPU work: call it in the thread pool."""
    try:
        return decode_image(data, max_pixels)
    except ImageError as exc:
        raise Problem(exc.status, "Unusable image", str(exc), "unusable-image") from None


def text_fields(form: FormData, names: tuple[str, ...]) -> dict[str, str | None]:
    """The text fields ``names`` of a form (None where absent); a file or a NUL is refused."""
    values = {}
    for name in names:
        value = form.get(name)
        if isinstance(value, UploadFile):
            raise Problem(
                422,
                "Invalid request",
                f"field {name!r} must be text, not a file",
                "invalid-request",
            )
        if value is not None and "\x00" in value:
            raise Problem(
                422,
                "Invalid request",
                f"field {name!r} contains a NUL character",
                "invalid-request",
            )
        values[name] = value
    return values


async def read_image_form(
    request: Request, field: str = "image", extra_fields: tuple[str, ...] = ()
) -> tuple[DecodedImage, dict[str, str | None]]:
    """The decoded image of a multipart upload and its extra text fields."""
    data, form = await read_upload(request, field)
    # decoding a large image takes a while: off the event loop
    image = await run_in_threadpool(
        decode_upload, data, request.app.state.settings.max_image_pixels
    )
    return image, text_fields(form, extra_fields)


def _pipeline(request: Request):
    pipeline = request.app.state.pipeline
    if pipeline is None and request.app.state.pipeline_error:
        raise Problem(
            503,
            "Detector not available",
            f"the seam detectors failed to load: {request.app.state.pipeline_error}",
            "detector-not-available",
        )
    if pipeline is None:
        raise Problem(
            503,
            "Detector not available",
            "no seam detector is installed: set SIS_SLE_MODEL, SIS_SCD1_MODEL and SIS_SCD2_MODEL "
            "to trained model folders (see models/), or POST /v1/grasp with a JSON 'candidates' body",
            "detector-not-available",
        )
    return pipeline


def detect_now(request: Request, image, crossings_only: bool = False):
    """``SeamPipeline.detect`` on the image, in the calling thread (a worker thread: the
    detectors are CPU-bound); a missing model is a 503, an unreadable array a 422."""
    from service.sfem.pipeline import ModelsNotLoaded
    from service.sfem.runtime import InvalidImage

    pipeline = _pipeline(request)
    try:
        return pipeline.detect(image, crossings_only)
    except ModelsNotLoaded as exc:
        raise Problem(503, "Detector not available", str(exc), "detector-not-available") from None
    except InvalidImage as exc:
        raise Problem(422, "Unusable image", str(exc), "unusable-image") from None


async def detect(request: Request, image, crossings_only: bool = False):
    """``detect_now`` in the thread pool, so the event loop keeps serving."""
    return await run_in_threadpool(detect_now, request, image, crossings_only)


def detect_for_policy(request: Request, image, policy: str) -> tuple[dict, dict, Any]:
    """The candidates, the timing and the garment map (``sfem.garment``, or None) of an
    image, in the calling thread (``detect_now``)."""
    result = detect_now(request, image, crossings_only=policy == "sis-no-seams")
    candidates = {
        "segments": result.segments,
        "crossings": result.crossings,
        "fallback_crossings": result.fallback_crossings,
    }
    return candidates, dict(result.timing_ms), result.garment
