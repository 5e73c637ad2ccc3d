"""POST /v1/grasp: a grasp pair from an image (SFEM → DMIM) or from given candidates (DMIM only)."""

from __future__ import annotations

import time

import numpy as np
from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from service.api.deps import WriteRole, in_session
from service.api.perception import detect_for_policy, read_image_form
from service.api.problems import Problem
from service.api.schemas import SEED_MAX, GraspRequest, GraspResponse, Point
from service.db import store
from service.dmim.select import NoCandidatePair, candidates_from, select_pair, select_random

router = APIRouter(tags=["perception and decision"])


def _validation_problem(exc: ValidationError) -> Problem:
    errors = [
        {"loc": ".".join(str(p) for p in e["loc"]), "msg": e["msg"], "type": e["type"]}
        for e in exc.errors()
    ]
    detail = "; ".join(f"{e['loc']}: {e['msg']}" for e in errors[:5])
    if any(e["type"] == "json_invalid" for e in errors):
        return Problem(
            400,
            "Malformed JSON",
            "the request body is not valid JSON",
            "malformed-json",
            errors=errors,
        )
    return Problem(422, "Invalid request", detail, "invalid-request", errors=errors)


def decide(
    session, policy: str, candidates: dict, seed: int | None, attribution: str
) -> tuple[dict, dict]:
    """Run DMIM on candidates for a policy; returns the response fields and the timing."""
    t0 = time.perf_counter()
    sources = ["human"] if policy == "sis-init" else None
    matrix = store.matrix_entries(session, attribution, sources)
    version = store.matrix_version(session)
    segments = [] if policy == "sis-no-seams" else candidates["segments"]
    pool = candidates_from(segments, candidates["crossings"])
    try:
        if policy == "random":
            selection = select_random(pool, matrix, np.random.default_rng(seed))
        else:
            selection = select_pair(pool, matrix)
    except NoCandidatePair as exc:
        raise Problem(422, "No candidate pair", str(exc), "no-candidate-pair") from None
    fields = {
        "left": Point(x=selection.left.x, y=selection.left.y),
        "right": Point(x=selection.right.x, y=selection.right.y),
        "csst": selection.csst,
        "score": selection.score,
        "trials": selection.trials,
        "policy": policy,
        "matrix_version": version,
    }
    return fields, {"dmim": (time.perf_counter() - t0) * 1000.0}


@router.post(
    "/v1/grasp",
    response_model=GraspResponse,
    dependencies=[WriteRole],
    openapi_extra={
        "requestBody": {
            "content": {
                "multipart/form-data": {
                    "schema": {
                        "type": "object",
                        "required": ["image"],
                        "properties": {
                            "image": {"type": "string", "format": "binary"},
                            "policy": {"type": "string", "default": "sis"},
                            "cell": {"type": "string"},
                            "garment_id": {"type": "string"},
                        },
                    }
                },
                "application/json": {"schema": GraspRequest.model_json_schema()},
            }
        }
    },
)
async def grasp(request: Request) -> GraspResponse:
    """A grasp pair: SFEM on the image, then DMIM; or DMIM alone on JSON ``candidates`` (at
    most 256 segments and 256 crossings). Parsing, detection and selection run in the
    thread pool."""
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    start = time.perf_counter()
    if content_type == "application/json":
        raw = await request.body()
        try:
            body = await run_in_threadpool(GraspRequest.model_validate_json, raw)
        except ValidationError as exc:
            raise _validation_problem(exc) from None
        candidates = body.candidates.model_dump()
        policy, seed, timing = body.policy, body.seed, {}
    elif content_type == "multipart/form-data":
        image, form = await read_image_form(
            request, extra_fields=("policy", "cell", "garment_id", "seed")
        )
        policy = form.get("policy") or "sis"
        if policy not in ("sis", "sis-init", "sis-no-seams", "random"):
            raise Problem(
                422,
                "Invalid request",
                f"unknown policy {policy!r}; use sis, sis-init, sis-no-seams or random",
                "invalid-request",
            )
        seed = _int_or_none(form.get("seed"))
        candidates, timing = await detect_for_policy(request, image, policy)
    else:
        raise Problem(
            415,
            "Unsupported media type",
            "send multipart/form-data with an 'image' field, or application/json with 'candidates'",
            "unsupported-media-type",
        )
    attribution = request.app.state.settings.default_attribution
    fields, decision_timing = await in_session(
        request, lambda session: decide(session, policy, candidates, seed, attribution)
    )
    request.app.state.metrics.grasps.labels(policy).inc()
    timing = {**timing, **decision_timing, "total": (time.perf_counter() - start) * 1000.0}
    return GraspResponse(**fields, candidates=candidates, timing_ms=timing)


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
