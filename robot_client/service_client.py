"""The robot's HTTP client for the SIS service (the v1 contract of docs/API.md).

One ``ServiceClient`` per run: it sends the camera image (PNG) to ``POST /v1/grasp`` and
``POST /v1/coverage``, or ground-truth candidates as the JSON body of ``/v1/grasp``, and
writes trials, steps and closes. It adds the ``X-API-Key`` header and applies per-request
timeouts.

Errors follow one contract, read from the problem+json ``type`` of the answer (its last
path segment, as ``service.api.problems`` writes it), never from the status alone:

- transient (``TRANSIENT_PROBLEMS``: the database or the data folder unavailable, the
  connection pool busy, a write that raced another on the same record), a transport
  error, a 408 or 429, and any other 5xx: retried (tenacity) with full-jitter exponential
  backoff, or after the answer's ``Retry-After`` (capped, plus jitter) when it has one;
  after the retries ``ServiceUnreachable``, whose ``retry_after`` says when to try again
  (the outbox keeps a write);
- ``detector-not-available``: ``NoDetector`` at once (only this one: a 503 of another type
  is not a missing detector);
- anything else (a 4xx, ``segmentation-not-available``): ``ServiceRejected`` at once, with
  the problem's detail: the same request again would get the same answer.

Every call is safe to repeat, since the service's writes are idempotent (a client-chosen
trial id, the same step index and body, a close).
"""

from __future__ import annotations

import io
import json
import random
import time
from collections.abc import Callable
from datetime import UTC, datetime
from email.utils import parsedate_to_datetime
from typing import Any, TypeVar
from urllib.parse import quote

import httpx
import numpy as np
from pydantic import BaseModel, ValidationError
from tenacity import (
    RetryCallState,
    Retrying,
    retry_if_exception_type,
    stop_after_attempt,
    wait_random_exponential,
)

from sis_contract.api import CoverageOut, GraspResponse, Point, StepCreate, TrialClose
from sis_contract.api import RobotTrialCreate as TrialCreate
from sis_contract.api import TrialCreated as Created
from sis_contract.files import describe_validation_error
from sis_contract.policies import Outcome
from sis_contract.reach import CellReach

# The bodies are the contract's (sis_contract.api); the robot side's names for them.
PixelPoint = Point
GraspDecision = GraspResponse
Coverage = CoverageOut
StepRecord = StepCreate

__all__ = [
    "Coverage",
    "Created",
    "GraspDecision",
    "NoDetector",
    "Outcome",
    "PixelPoint",
    "ServiceClient",
    "ServiceError",
    "ServiceRejected",
    "ServiceUnreachable",
    "StepRecord",
    "TrialClose",
    "TrialCreate",
    "classify",
    "decode_png_mask",
    "encode_png",
    "problem_type",
    "retry_after_s",
]

M = TypeVar("M", bound=BaseModel)

# Problem types (the last segment of the problem's ``type`` URI) that a later attempt of
# the same request may get past: nothing was stored, and the service says "retry".
TRANSIENT_PROBLEMS = frozenset(
    {
        "database-unavailable",
        "storage-unavailable",
        "service-busy",
        "write-conflict",
        "request-timeout",
    }
)
NO_DETECTOR_PROBLEM = "detector-not-available"
NO_CANDIDATE_PAIR_PROBLEM = "no-candidate-pair"  # /v1/grasp's 422: nothing to grasp
# 5xx problem types that say the service is set up without something: retrying won't help.
PERMANENT_5XX_PROBLEMS = frozenset({NO_DETECTOR_PROBLEM, "segmentation-not-available"})


class ServiceError(RuntimeError):
    """Base of the client's errors; ``status`` is the HTTP status when there was one,
    ``problem_type`` the problem's type (its last path segment), ``retry_after`` the
    seconds the service asked to wait before trying again."""

    def __init__(
        self,
        message: str,
        status: int | None = None,
        problem: dict | None = None,
        retry_after: float | None = None,
    ) -> None:
        super().__init__(message)
        self.status = status
        self.problem = problem or {}
        self.problem_type = problem_type(self.problem)
        self.retry_after = retry_after


class ServiceUnreachable(ServiceError):
    """No usable answer after the retries: no connection, a timeout, or a transient problem
    (the service's database or storage unavailable, busy, a write race). Try again later."""


class ServiceRejected(ServiceError):
    """The service refused the request for good; the message carries its problem detail."""


class NoDetector(ServiceError):
    """The service answered ``detector-not-available``: it has no seam detector loaded."""


def problem_type(problem: dict) -> str | None:
    """The last path segment of a problem's ``type`` (None for none or ``about:blank``)."""
    kind = problem.get("type")
    if not isinstance(kind, str) or not kind or kind == "about:blank":
        return None
    return kind.rstrip("/").rsplit("/", 1)[-1]


def retry_after_s(response: httpx.Response) -> float | None:
    """The ``Retry-After`` header in seconds (delay-seconds or an HTTP date), if usable."""
    value = response.headers.get("retry-after")
    if value is None:
        return None
    value = value.strip()
    if value.isdigit():
        return float(value)
    try:
        when = parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return max(0.0, (when - datetime.now(UTC)).total_seconds())


def classify(method: str, path: str, response: httpx.Response) -> ServiceError:
    """The error a non-2xx answer means under the contract of the module docstring."""
    problem = _problem(response)
    detail = problem.get("detail") or problem.get("title") or response.text[:200]
    message = f"{method} {path} answered {response.status_code}: {detail}"
    status, kind, wait = response.status_code, problem_type(problem), retry_after_s(response)
    if kind == NO_DETECTOR_PROBLEM:
        return NoDetector(message, status, problem, wait)
    transient = (
        kind in TRANSIENT_PROBLEMS
        or status in (408, 429)
        or (status >= 500 and kind not in PERMANENT_5XX_PROBLEMS)
    )
    if transient:
        return ServiceUnreachable(message, status, problem, wait)
    return ServiceRejected(message, status, problem, wait)


def encode_png(image: np.ndarray | bytes) -> bytes:
    """An RGB (H, W, 3) uint8 image as PNG bytes; bytes are passed through as they are."""
    if isinstance(image, bytes | bytearray):
        return bytes(image)
    from PIL import Image

    array = np.asarray(image)
    if array.dtype != np.uint8 or array.ndim not in (2, 3):
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {array.dtype} {array.shape}")
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def decode_png_mask(data: bytes) -> np.ndarray:
    """A garment mask PNG (0 background, 255 garment) as a boolean (H, W) array."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as image:
            return np.asarray(image.convert("L")) > 127
    except (UnidentifiedImageError, OSError) as exc:
        raise ServiceError(f"the service's garment mask is not a readable image: {exc}") from exc


class ServiceClient:
    """Typed calls of the service's v1 API over one ``httpx.Client``."""

    def __init__(
        self,
        base_url: str,
        api_key: str | None = None,
        timeout_s: float = 30.0,
        retries: int = 3,
        backoff_s: float = 0.5,
        max_backoff_s: float = 8.0,
        max_retry_after_s: float = 60.0,
        transport: httpx.BaseTransport | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        headers = {"X-API-Key": api_key} if api_key else {}
        self.base_url = base_url.rstrip("/")
        self.retries = max(0, int(retries))
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.max_retry_after_s = max_retry_after_s
        self._sleep = sleep
        self._backoff = wait_random_exponential(multiplier=backoff_s, max=max_backoff_s)
        self._http = httpx.Client(
            base_url=self.base_url,
            headers=headers,
            timeout=httpx.Timeout(timeout_s, connect=min(timeout_s, 5.0)),
            transport=transport,
        )

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> ServiceClient:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # --- transport -------------------------------------------------------------------
    def wait_s(self, error: ServiceError, attempt: int = 1) -> float:
        """How long to wait before trying again after ``error`` (the ``attempt``-th failure):
        its ``Retry-After`` (at most ``max_retry_after_s``) plus up to ``backoff_s`` of
        jitter, or else full-jitter exponential backoff."""
        if error.retry_after is not None:
            return min(error.retry_after, self.max_retry_after_s) + random.uniform(
                0.0, self.backoff_s
            )
        state = RetryCallState(Retrying(), None, (), {})
        state.attempt_number = attempt
        return self._backoff(state)

    def _wait(self, state: RetryCallState) -> float:
        error = state.outcome.exception() if state.outcome is not None else None
        if isinstance(error, ServiceError):
            return self.wait_s(error, state.attempt_number)
        return self._backoff(state)

    def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        """One request with retries; returns a 2xx response or raises a ``ServiceError``.

        Every call of this client is safe to repeat (reads, and the service's idempotent
        writes), so transport errors and transient problems are retried (module docstring).
        """
        retrying = Retrying(
            stop=stop_after_attempt(self.retries + 1),
            wait=self._wait,
            retry=retry_if_exception_type(ServiceUnreachable),
            sleep=self._sleep,
            reraise=True,
        )
        try:
            return retrying(self._attempt, method, path, **kwargs)
        except ServiceUnreachable as exc:
            attempts = retrying.statistics.get("attempt_number", self.retries + 1)
            raise ServiceUnreachable(
                f"{exc} (after {attempts} attempts)", exc.status, exc.problem, exc.retry_after
            ) from exc

    def _attempt(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        try:
            response = self._http.request(method, path, **kwargs)
        except httpx.TransportError as exc:
            raise ServiceUnreachable(
                f"{method} {path} to {self.base_url} failed: {type(exc).__name__}: {exc}"
            ) from exc
        if response.is_success:
            return response
        raise classify(method, path, response)

    # --- perception and decision -----------------------------------------------------
    def grasp(
        self,
        image: np.ndarray | bytes,
        policy: str = "sis",
        cell: str | None = None,
        garment_id: str | None = None,
        seed: int | None = None,
        candidates: dict | None = None,
    ) -> GraspDecision:
        """``POST /v1/grasp`` with the image; raises ``NoDetector`` when the service has no
        detector (``detector-not-available``), and only then. ``seed`` makes a random
        policy's choice repeatable; ``candidates`` (the grasp API's shapes: ground-truth
        seams) are chosen among instead of the detectors', placed on the image's cloth."""
        form = {
            k: v for k, v in (("policy", policy), ("cell", cell), ("garment_id", garment_id)) if v
        }
        if seed is not None:
            form["seed"] = str(seed)
        if candidates is not None:
            form["candidates"] = json.dumps(candidates)
        files = {"image": ("image.png", encode_png(image), "image/png")}
        response = self._request("POST", "/v1/grasp", data=form, files=files)
        return _answer(GraspDecision, response)

    def grasp_candidates(
        self,
        candidates: dict,
        policy: str = "sis",
        cell: str | None = None,
        garment_id: str | None = None,
        seed: int | None = None,
    ) -> GraspDecision:
        """``POST /v1/grasp`` with a JSON ``candidates`` body (no image)."""
        body: dict[str, Any] = {"candidates": candidates, "policy": policy}
        body.update({k: v for k, v in (("cell", cell), ("garment_id", garment_id)) if v})
        if seed is not None:
            body["seed"] = seed
        response = self._request("POST", "/v1/grasp", json=body)
        return _answer(GraspDecision, response)

    def coverage(
        self, image: np.ndarray | bytes, garment_id: str | None = None, cell: str | None = None
    ) -> Coverage:
        """``POST /v1/coverage``; with ``cell``, the service uses that cell's empty-table image
        as the segmentation reference when it has one."""
        form = {k: v for k, v in (("garment_id", garment_id), ("cell", cell)) if v}
        files = {"image": ("image.png", encode_png(image), "image/png")}
        response = self._request("POST", "/v1/coverage", data=form, files=files)
        return _answer(Coverage, response)

    def garment_mask(self, image: np.ndarray | bytes, cell: str | None = None) -> np.ndarray:
        """``POST /v1/coverage?format=png``: where the garment is, as a boolean (H, W) mask."""
        files = {"image": ("image.png", encode_png(image), "image/png")}
        form = {"cell": cell} if cell else {}
        response = self._request(
            "POST", "/v1/coverage", params={"format": "png"}, data=form, files=files
        )
        return decode_png_mask(response.content)

    # --- garments ---------------------------------------------------------------------
    def register_garment(
        self, name: str, category: str, flat_image: np.ndarray | bytes, cell: str | None = None
    ) -> str:
        """``POST /v1/garments`` with the flattened garment in its goal pose; returns its id."""
        files = {"flat_image": ("flat.png", encode_png(flat_image), "image/png")}
        data = {"name": name, "category": category, **({"cell": cell} if cell else {})}
        return _answer(Created, self._request("POST", "/v1/garments", data=data, files=files)).id

    def garment_ids(self) -> set[str]:
        """The ids of the garments the service has registered (``GET /v1/garments``)."""
        return {str(g["id"]) for g in self._request("GET", "/v1/garments").json()}

    def set_background(self, cell: str, image: np.ndarray | bytes) -> dict:
        """``POST /v1/cells/{cell}/background`` with the cell's empty table (same camera and
        resolution as its captures); replaces an earlier one. Returns the stored record."""
        files = {"image": ("background.png", encode_png(image), "image/png")}
        response = self._request(
            "POST", f"/v1/cells/{quote(cell, safe='')}/background", files=files
        )
        return response.json()

    def seam_map(self, image: np.ndarray | bytes) -> bytes:
        """``POST /v1/seams?format=png``: the seam-map the detectors draw of ``image``."""
        files = {"image": ("image.png", encode_png(image), "image/png")}
        return self._request("POST", "/v1/seams", params={"format": "png"}, files=files).content

    def set_reach(self, cell: str, reach: CellReach) -> CellReach:
        """``PUT /v1/cells/{cell}/reach``: where the cell's arms can grasp; replaces an
        earlier one. Returns the stored reach."""
        response = self._request(
            "PUT",
            f"/v1/cells/{quote(cell, safe='')}/reach",
            content=reach.model_dump_json(),
            headers={"content-type": "application/json"},
        )
        return _answer(CellReach, response)

    # --- trials ----------------------------------------------------------------------
    def create_trial(self, body: TrialCreate) -> str:
        response = self._request("POST", "/v1/trials", json=body.model_dump())
        return _answer(Created, response).id

    def post_step(self, trial_id: str, step: StepRecord) -> int:
        """Write one step; 201 when new, 200 when the same step was already stored."""
        body = step.model_dump(exclude_none=True)
        response = self._request("POST", f"/v1/trials/{trial_id}/steps", json=body)
        return response.status_code

    def upload_step_image(
        self,
        trial_id: str,
        index: int,
        image: np.ndarray | bytes,
        seam_map: np.ndarray | bytes | None = None,
    ) -> None:
        """``POST /v1/trials/{id}/steps/{index}/images``: the camera image of a stored step
        and, optionally, its seam-map."""
        files = {"image": ("image.png", encode_png(image), "image/png")}
        if seam_map is not None:
            files["seam_map"] = ("seam_map.png", encode_png(seam_map), "image/png")
        self._request("POST", f"/v1/trials/{trial_id}/steps/{index}/images", files=files)

    def close_trial(self, trial_id: str, body: TrialClose) -> dict:
        response = self._request("POST", f"/v1/trials/{trial_id}/close", json=body.model_dump())
        return response.json()

    def get_trial(self, trial_id: str) -> dict:
        return self._request("GET", f"/v1/trials/{trial_id}").json()

    def decision_matrix(self, **params: str) -> dict:
        """``GET /v1/decision-matrix`` with its query (``sources``, ``policies``, ``cell``...)."""
        return self._request("GET", "/v1/decision-matrix", params=params).json()


def _answer(model: type[M], response: httpx.Response) -> M:
    """The response body as ``model``; a body of another shape is a clear ``ServiceError``."""
    where = f"{response.request.method} {response.request.url.path}"
    try:
        return model.model_validate_json(response.content)
    except ValidationError as exc:
        detail = describe_validation_error(exc, limit=1, top="body")
        raise ServiceError(
            f"the answer to {where} is not what the API promises ({detail}); "
            "is the URL that of a SIS service of API v1?",
            response.status_code,
        ) from exc


def _problem(response: httpx.Response) -> dict:
    try:
        body = response.json()
    except ValueError:
        return {}
    return body if isinstance(body, dict) else {}
