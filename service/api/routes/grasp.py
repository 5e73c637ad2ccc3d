"""POST /v1/grasp: a grasp pair from an image (SFEM → DMIM) or from given candidates (DMIM only).

The route parses the request, reads the cell's stored inputs and calls the grasp service
(``service.grasp.service``), whose refusals it answers as problems (``refused``).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError
from starlette.datastructures import FormData

from service.api.coverage_service import background as cell_background
from service.api.deps import WriteRole, in_session
from service.api.forms import UPLOAD_REFUSALS, image_field, refusals, text_field
from service.api.perception import decode_upload, detect_for_policy, read_upload, text_fields
from service.api.problems import Problem, validation_problem
from service.api.routes.reach import stored_reach
from service.api.schemas import SEED_MAX, Candidates, GraspRequest, GraspResponse
from service.coverage.segmentation import CoverageInputError
from service.db import store
from service.dmim.select import NoCandidatePair
from service.grasp.candidates import Offered, offered
from service.grasp.service import Choice, candidates_on_cloth, choose, mask_decision
from service.imageio import DecodedImage
from sis_contract.policies import MASK_POLICIES, SERVED_POLICIES

router = APIRouter(tags=["perception and decision"])

GRASP_FORM = {
    "type": "object",
    "required": ["image"],
    "properties": {
        "image": image_field("The camera image the pair is chosen on"),
        "policy": {
            "type": "string",
            "enum": list(SERVED_POLICIES),
            "default": "sis",
            "description": "The policy that chooses the pair (docs/API.md, policies)",
        },
        "cell": text_field(
            "The robot cell whose empty-table background the mask baselines segment against "
            "(1-100 letters, digits, '_', '.', '-'); empty: none",
            max_length=100,
        ),
        "garment_id": text_field(
            "A registered garment's id (GET /v1/garments); an unknown id is a 404; empty: none",
            max_length=36,
        ),
        "seed": text_field(
            f"Seed of the random policies, an integer in 0..{SEED_MAX}; empty: a random draw",
            pattern=r"^[0-9]*$",
        ),
        "candidates": text_field(
            "JSON candidates (as the JSON body's) to choose among instead of the detectors' "
            "(a seam policy on ground-truth seams): placed on this image's cloth like "
            "detections; empty: the detectors run"
        ),
    },
}
GRASP_REFUSALS = {
    404: "not-found (an unknown garment_id)",
    415: "unsupported-media-type (neither multipart/form-data nor application/json)",
    422: "no-candidate-pair (no two candidates far enough apart), invalid-request (an "
    "unknown policy, a bad seed or candidates body)",
    503: "detector-not-available, segmentation-not-available",
}


def refused(exc: Exception) -> Problem:
    """The answer to a decision the grasp service refused: no pair, or an unusable image."""
    if isinstance(exc, NoCandidatePair):
        return Problem(422, "No candidate pair", str(exc), "no-candidate-pair")
    return Problem(422, "Unusable image", str(exc), "unusable-image")


def answer(
    choice: Choice,
    candidates: Offered | None,
    timing: dict[str, float],
    start: float,
    orientation: int | None,
) -> GraspResponse:
    """The response of a choice: the candidates it was made among (none for a mask
    baseline), the timing of each stage and of the whole request."""
    fields = dict(vars(choice))  # the response's fields a choice fills
    stages = fields.pop("timing_ms")
    among = fields.pop("among") or candidates
    return GraspResponse(
        **fields,
        candidates={} if among is None else among.as_json(),
        timing_ms={**timing, **stages, "total": (time.perf_counter() - start) * 1000.0},
        exif_orientation=orientation,
    )


@router.post(
    "/v1/grasp",
    response_model=GraspResponse,
    dependencies=[WriteRole],
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "multipart/form-data": {"schema": GRASP_FORM},
                "application/json": {"schema": GraspRequest.model_json_schema()},
            },
        }
    },
    responses=refusals(UPLOAD_REFUSALS, GRASP_REFUSALS),
)
async def grasp(request: Request) -> GraspResponse:
    """A grasp pair: SFEM on the image, then DMIM; or DMIM alone on JSON ``candidates`` (at
    most 256 segments and 256 crossings). The mask baselines (``mask-random``,
    ``mask-farthest``) take the image and no detector: the pair is chosen on the garment
    mask. Parsing, detection and selection run in the thread pool."""
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    start = time.perf_counter()
    policy: str
    if content_type == "application/json":
        raw = await request.body()
        try:
            body = await run_in_threadpool(GraspRequest.model_validate_json, raw)
        except ValidationError as exc:
            raise validation_problem(exc.errors()) from None
        candidates = offered(**body.candidates.model_dump())
        policy, seed, garment_id, cell = body.policy, body.seed, body.garment_id, body.cell
        orientation = None
        timing: dict[str, float] = {}
        maps: tuple | None = None
        pixels: np.ndarray | None = None  # no image: the points are the candidates' own
        if policy in MASK_POLICIES:
            raise Problem(
                422,
                "Invalid request",
                f"policy {policy!r} chooses on the garment mask: send the image "
                "(multipart/form-data), not candidates",
                "invalid-request",
            )
    elif content_type == "multipart/form-data":
        data, form = await read_upload(request)
        # One trip through the thread pool for the CPU part: decoding, the checks of the
        # fields, detection and the garment map's work, in the order a refusal is chosen.
        policy, seed, cell, garment_id, decoded, detected = await run_in_threadpool(
            analyse_upload, request, data, form
        )
        orientation, pixels = decoded.orientation, decoded.pixels
        if detected is None:  # a mask policy: no detector, no matrix, the garment mask alone
            settings = request.app.state.settings

            def mask_inputs(session) -> tuple:
                known_garment(session, garment_id)
                return (
                    cell_background(session, settings, cell),
                    store.matrix_version(session),
                    stored_reach(session, cell),
                )

            background, version, reach = await in_session(request, mask_inputs)
            try:
                choice = await run_in_threadpool(
                    mask_decision, settings, policy, pixels, background, seed, reach, version
                )
            except (NoCandidatePair, CoverageInputError) as exc:
                raise refused(exc) from None
            request.app.state.metrics.grasps.labels(policy).inc()
            return answer(choice, None, {}, start, orientation)
        candidates, timing, maps = detected
    else:
        raise Problem(
            415,
            "Unsupported media type",
            "send multipart/form-data with an 'image' field, or application/json with 'candidates'",
            "unsupported-media-type",
        )
    settings = request.app.state.settings

    def choose_in_session(session) -> Choice:
        # the stored inputs, then the array work in the same worker thread
        known_garment(session, garment_id)
        reach = stored_reach(session, cell)
        background = None if pixels is None else cell_background(session, settings, cell)
        return choose(session, settings, policy, candidates, seed, pixels, background, reach, maps)

    try:
        choice = await in_session(request, choose_in_session)
    except (NoCandidatePair, CoverageInputError) as exc:
        raise refused(exc) from None
    request.app.state.metrics.grasps.labels(policy).inc()
    return answer(choice, candidates, timing, start, orientation)


def known_garment(session, garment_id: str | None) -> None:
    """A named garment must be registered: an unknown id is the 404 every endpoint answers."""
    if garment_id is not None:
        store.get_garment(session, garment_id)


def analyse_upload(
    request: Request, data: bytes, form: FormData
) -> tuple[str, int | None, str | None, str | None, DecodedImage, Any]:
    """The CPU part of an image request, in a worker thread: the image decoded, the form's
    fields checked (policy, seed, cell, garment_id), and for a detector policy the typed
    candidates, the timing and the maps the points are placed on
    (``service.grasp.service.candidates_on_cloth``); None in their place for a mask policy."""
    settings = request.app.state.settings
    decoded = decode_upload(data, settings.max_image_pixels)
    values = text_fields(form, ("policy", "cell", "garment_id", "seed", "candidates"))
    policy = values["policy"] or "sis"
    if policy not in SERVED_POLICIES:
        raise Problem(
            422,
            "Invalid request",
            f"unknown policy {policy!r}; use {', '.join(SERVED_POLICIES)}",
            "invalid-request",
        )
    seed = _int_or_none(values["seed"])
    cell = values["cell"] or None
    garment_id = values["garment_id"] or None
    if policy in MASK_POLICIES:
        if values["candidates"]:
            raise Problem(
                422,
                "Invalid request",
                f"policy {policy!r} chooses on the garment mask: leave out candidates",
                "invalid-request",
            )
        return policy, seed, cell, garment_id, decoded, None
    if values["candidates"]:  # given candidates (ground-truth seams), placed on this image
        try:
            given = Candidates.model_validate_json(values["candidates"])
        except ValidationError as exc:
            raise validation_problem(exc.errors()) from None
        return policy, seed, cell, garment_id, decoded, (offered(**given.model_dump()), {}, None)
    detected, timing, garment = detect_for_policy(request, decoded.pixels, policy)
    candidates, maps = candidates_on_cloth(settings, detected, garment)
    return policy, seed, cell, garment_id, decoded, (candidates, timing, maps)


def _int_or_none(value: str | None) -> int | None:
    if value in (None, ""):
        return None
    try:
        seed = int(value)
    except ValueError:
        raise Problem(
            422, "Invalid request", f"seed must be an integer, got {value!r}", "invalid-request"
        ) from None
    if not 0 <= seed <= SEED_MAX:
        raise Problem(
            422, "Invalid request", f"seed must be in 0..{SEED_MAX}, got {seed}", "invalid-request"
        )
    return seed
