"""ASGI middleware: request ids, the upload size limit, the body time-out and Prometheus metrics.

A body sent slower than promised (a ``Content-Length`` longer than what arrives) is given
``body_timeout_s`` between two of its parts, then answered 408; a NUL character in the
path or the query is refused with 422 before any route sees it (PostgreSQL cannot store
one, and no identifier or filter has one).
"""

from __future__ import annotations

import asyncio
import json
import re
import time
import uuid
from urllib.parse import unquote_to_bytes

from prometheus_client import CollectorRegistry, Counter, Histogram
from starlette.exceptions import HTTPException

_REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,128}$")


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "sis_http_requests_total",
            "HTTP requests",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "sis_http_request_seconds",
            "HTTP request latency",
            ["method", "route"],
            registry=self.registry,
        )
        self.trials_closed = Counter(
            "sis_trials_closed_total",
            "Trials closed",
            ["source", "counted"],
            registry=self.registry,
        )
        self.grasps = Counter(
            "sis_grasp_selections_total", "Grasp pairs selected", ["policy"], registry=self.registry
        )


class RequestContextMiddleware:
    """Gives every request an id (echoed from X-Request-ID or new), enforces the body limit,
    and counts requests by route template."""

    def __init__(
        self, app, max_body_bytes: int, metrics: Metrics, body_timeout_s: float = 30.0
    ) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.metrics = metrics
        self.body_timeout_s = body_timeout_s

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        incoming = headers.get("x-request-id", "")
        request_id = incoming if _REQUEST_ID.match(incoming) else uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = request_id
        start = time.perf_counter()
        status_holder = {"status": 500}

        async def send_with_id(message):
            if message["type"] == "http.response.start":
                status_holder["status"] = message["status"]
                message.setdefault("headers", [])
                message["headers"] = [*message["headers"], (b"x-request-id", request_id.encode())]
            await send(message)

        declared = headers.get("content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_body_bytes:
            await self._too_large(scope, send_with_id, request_id)
            self._count(scope, status_holder["status"], start)
            return

        if "\x00" in scope.get("path", "") or b"\x00" in unquote_to_bytes(
            scope.get("query_string", b"")
        ):
            await self._problem(
                scope,
                send_with_id,
                request_id,
                422,
                "Invalid request",
                "the path or the query contains a NUL character",
                "invalid-request",
            )
            self._count(scope, status_holder["status"], start)
            return

        received = 0
        body_done = False

        async def limited_receive():
            nonlocal received, body_done
            if body_done:  # after the body: waiting for a disconnect may take any time
                return await receive()
            try:
                message = await asyncio.wait_for(receive(), self.body_timeout_s)
            except TimeoutError:
                raise _BodyTimeout(self.body_timeout_s) from None
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_body_bytes:
                    raise _BodyTooLarge(self.max_body_bytes)
                body_done = not message.get("more_body", False)
            else:
                body_done = True
            return message

        try:
            await self.app(scope, limited_receive, send_with_id)
        except _BodyTooLarge:
            await self._too_large(scope, send_with_id, request_id)
        except _BodyTimeout as exc:
            await self._problem(
                scope,
                send_with_id,
                request_id,
                408,
                "Request timeout",
                exc.detail,
                "request-timeout",
            )
        finally:
            self._count(scope, status_holder["status"], start)

    async def _too_large(self, scope, send, request_id: str) -> None:
        await self._problem(
            scope,
            send,
            request_id,
            413,
            "Payload too large",
            f"the request body exceeds the limit of {self.max_body_bytes} bytes (SIS_MAX_UPLOAD_BYTES)",
            "payload-too-large",
        )

    async def _problem(
        self, scope, send, request_id: str, status: int, title: str, detail: str, kind: str
    ) -> None:
        body = json.dumps(
            {
                "type": f"https://sis.invalid/problems/{kind}",
                "title": title,
                "status": status,
                "detail": detail,
                "instance": scope.get("path", ""),
                "request_id": request_id,
            }
        ).encode()
        headers = [
            (b"content-type", b"application/problem+json"),
            (b"content-length", str(len(body)).encode()),
        ]
        if status == 408:
            headers.append((b"connection", b"close"))
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": body})

    def _count(self, scope, status: int, start: float) -> None:
        route = scope.get("route")
        path = getattr(route, "path", None) or "unmatched"
        method = scope.get("method", "")
        self.metrics.requests.labels(method, path, str(status)).inc()
        self.metrics.latency.labels(method, path).observe(time.perf_counter() - start)


class _BodyTooLarge(HTTPException):
    """Raised from ``receive``: FastAPI passes an HTTPException on, where it would turn any
    other error of the body into a 400."""

    def __init__(self, limit: int) -> None:
        super().__init__(
            413, f"the request body exceeds the limit of {limit} bytes (SIS_MAX_UPLOAD_BYTES)"
        )


class _BodyTimeout(HTTPException):
    def __init__(self, seconds: float) -> None:
        super().__init__(
            408,
            f"the request body did not arrive: nothing for {seconds:g} s "
            "(a Content-Length longer than the body sent?)",
        )
