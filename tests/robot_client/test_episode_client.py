"""The service client: what it sends, how it retries, and the errors it gives."""

from __future__ import annotations

import io
import json
import socket
import threading

import httpx
import numpy as np
import pytest
from PIL import Image

from robot_client.service_client import (
    NoDetector,
    ServiceClient,
    ServiceError,
    ServiceRejected,
    ServiceUnreachable,
    StepRecord,
    TrialCreate,
    decode_png_mask,
    encode_png,
)

GRASP = {
    "left": {"x": 10.0, "y": 20.0},
    "right": {"x": 50.0, "y": 22.0},
    "csst": ["shoulder", "dotted"],
    "score": 0.8,
    "trials": 4,
    "policy": "sis",
    "matrix_version": 3,
    "candidates": {"segments": [], "crossings": []},
    "timing_ms": {"total": 1.0},
}


def make_client(handler, **kwargs) -> ServiceClient:
    kwargs.setdefault("backoff_s", 0.0)
    return ServiceClient("http://sis.test/", transport=httpx.MockTransport(handler), **kwargs)


def problem(status: int, kind: str, detail: str = "", retry_after: str | None = None):
    """An answer shaped as ``service.api.problems`` writes it."""
    headers = {"content-type": "application/problem+json"}
    if retry_after is not None:
        headers["retry-after"] = retry_after
    body = {
        "type": f"https://sis.invalid/problems/{kind}",
        "title": kind.replace("-", " ").capitalize(),
        "status": status,
        "detail": detail or kind,
    }
    return httpx.Response(status, json=body, headers=headers)


def test_grasp_sends_a_png_with_the_form_fields_and_the_key():
    seen = {}

    def handler(request: httpx.Request) -> httpx.Response:
        seen["key"] = request.headers.get("x-api-key")
        seen["type"] = request.headers["content-type"]
        seen["body"] = request.content
        return httpx.Response(200, json=GRASP)

    image = np.zeros((6, 9, 3), np.uint8)
    image[2, 3] = (255, 0, 0)
    with make_client(handler, api_key="robot-key") as client:
        decision = client.grasp(image, policy="sis-no-seams", cell="lab", garment_id="g1")
    assert decision.left.x == 10 and decision.csst == ("shoulder", "dotted")
    assert seen["key"] == "robot-key"
    assert seen["type"].startswith("multipart/form-data")
    body = seen["body"]
    assert b'name="policy"\r\n\r\nsis-no-seams' in body and b'name="garment_id"\r\n\r\ng1' in body
    png = body[body.index(b"\x89PNG") :]
    decoded = np.asarray(Image.open(io.BytesIO(png)))
    np.testing.assert_array_equal(decoded, image)


def test_grasp_candidates_is_a_json_body():
    seen = {}

    def handler(request: httpx.Request) -> httpx.Response:
        seen["json"] = json.loads(request.content)
        return httpx.Response(200, json=GRASP)

    candidates = {
        "segments": [],
        "crossings": [{"type": "shoulder", "x": 1, "y": 2, "w": 3, "h": 4}],
    }
    with make_client(handler) as client:
        client.grasp_candidates(candidates, policy="sis", cell="sim")
    assert seen["json"] == {"candidates": candidates, "policy": "sis", "cell": "sim"}


def test_detector_not_available_means_no_detector_and_is_not_retried():
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request.url.path)
        return problem(503, "detector-not-available", "set SIS_SLE_MODEL")

    with make_client(handler) as client, pytest.raises(NoDetector, match="set SIS_SLE_MODEL"):
        client.grasp(np.zeros((4, 4, 3), np.uint8))
    assert calls == ["/v1/grasp"]


@pytest.mark.parametrize("kind", ["database-unavailable", "storage-unavailable", "service-busy"])
def test_a_503_of_another_type_on_grasp_is_retried_and_never_no_detector(kind):
    answers = iter([problem(503, kind, retry_after="2"), httpx.Response(200, json=GRASP)])
    waits = []
    with make_client(lambda request: next(answers), sleep=waits.append) as client:
        assert client.grasp(np.zeros((4, 4, 3), np.uint8)).csst == ("shoulder", "dotted")
    assert waits == [2.0]  # the answer's Retry-After (no jitter with backoff_s=0)

    def down(request: httpx.Request) -> httpx.Response:
        return problem(503, kind, "nothing was stored: retry later", retry_after="5")

    with (
        make_client(down, retries=2, sleep=waits.append) as client,
        pytest.raises(ServiceUnreachable, match=r"retry later \(after 3 attempts\)") as info,
    ):
        client.grasp(np.zeros((4, 4, 3), np.uint8))
    assert not isinstance(info.value, NoDetector)
    assert info.value.problem_type == kind and info.value.retry_after == 5.0


def test_retry_after_is_capped_and_jittered_and_plain_backoff_is_full_jitter():
    waits = []

    def down(request: httpx.Request) -> httpx.Response:
        return problem(503, "database-unavailable", retry_after="600")

    with (
        make_client(down, retries=3, backoff_s=0.5, max_retry_after_s=4.0, sleep=waits.append) as c,
        pytest.raises(ServiceUnreachable),
    ):
        c.get_trial("t1")
    assert len(waits) == 3 and all(4.0 <= w <= 4.5 for w in waits)
    assert len(set(waits)) > 1  # jitter: replicas of the robot do not come back in step

    waits.clear()

    def refused(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused")

    with (
        make_client(refused, retries=40, backoff_s=0.5, max_backoff_s=8.0, sleep=waits.append) as c,
        pytest.raises(ServiceUnreachable),
    ):
        c.get_trial("t1")
    # each wait is drawn from 0..min(8, 0.5 * 2**n): full jitter, exponential, capped
    assert all(0 <= w <= min(8.0, 0.5 * 2**n) for n, w in enumerate(waits, start=1))
    assert max(waits) > 4.0 and len(set(waits)) == len(waits)


def test_retry_after_as_an_http_date_is_honoured():
    from datetime import UTC, datetime, timedelta
    from email.utils import format_datetime

    when = format_datetime(datetime.now(UTC) + timedelta(seconds=30), usegmt=True)
    answers = iter(
        [problem(503, "database-unavailable", retry_after=when), httpx.Response(200, json=GRASP)]
    )
    waits = []
    with make_client(lambda request: next(answers), sleep=waits.append) as client:
        client.grasp_candidates({"segments": [], "crossings": []})
    assert len(waits) == 1 and 25.0 <= waits[0] <= 30.0


def test_a_write_race_409_is_retried_and_a_differing_step_409_is_not():
    answers = iter(
        [
            problem(409, "write-conflict", "a concurrent request wrote the same record", "1"),
            httpx.Response(201, json={"index": 2}),
        ]
    )
    waits = []
    with make_client(lambda request: next(answers), sleep=waits.append) as client:
        assert client.post_step("t1", StepRecord(index=2, outcome="motion_failure")) == 201
    assert waits == [1.0]

    calls = []

    def differs(request: httpx.Request) -> httpx.Response:
        calls.append(1)
        return problem(409, "conflict", "step 2 is stored with another body")

    with make_client(differs) as client, pytest.raises(ServiceRejected, match="another body"):
        client.post_step("t1", StepRecord(index=2, outcome="motion_failure"))
    assert len(calls) == 1


def test_a_service_without_segmentation_is_rejected_at_once():
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(1)
        return problem(503, "segmentation-not-available", "install the sam extra")

    with make_client(handler) as client, pytest.raises(ServiceRejected, match="sam extra"):
        client.coverage(np.zeros((4, 4, 3), np.uint8))
    assert len(calls) == 1


def test_a_4xx_is_rejected_with_the_problem_detail_at_once():
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(1)
        return httpx.Response(
            409,
            json={
                "type": "about:blank",
                "title": "Conflict",
                "status": 409,
                "detail": "step 2 differs",
            },
            headers={"content-type": "application/problem+json"},
        )

    with make_client(handler) as client, pytest.raises(ServiceRejected) as info:
        client.post_step("t1", StepRecord(index=2, outcome="motion_failure"))
    assert info.value.status == 409 and "step 2 differs" in str(info.value)
    assert len(calls) == 1


def test_transport_errors_and_5xx_are_retried_then_reported():
    answers = iter(
        [
            httpx.ConnectError("refused"),
            httpx.Response(502, text="bad gateway"),
            httpx.Response(201, json={"id": "abc12345"}),
        ]
    )

    def handler(request: httpx.Request) -> httpx.Response:
        answer = next(answers)
        if isinstance(answer, Exception):
            raise answer
        return answer

    with make_client(handler, retries=2) as client:
        assert client.create_trial(TrialCreate(id="abc12345", policy="sis")) == "abc12345"

    def always_down(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused")

    with (
        make_client(always_down, retries=1) as client,
        pytest.raises(ServiceUnreachable, match=r"connection refused .*after 2 attempts"),
    ):
        client.get_trial("abc12345")


def test_a_silent_service_times_out(tmp_path):
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    accepted = []
    stop = threading.Event()

    def accept() -> None:
        while not stop.is_set():
            try:
                server.settimeout(0.1)
                conn, _ = server.accept()
                accepted.append(conn)  # read nothing, answer nothing
            except TimeoutError:
                continue

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{server.getsockname()[1]}"
    try:
        with (
            ServiceClient(url, timeout_s=0.2, retries=1, backoff_s=0.0) as client,
            pytest.raises(ServiceUnreachable, match="ReadTimeout"),
        ):
            client.get_trial("abc12345")
    finally:
        stop.set()
        thread.join()
        for conn in accepted:
            conn.close()
        server.close()
    assert len(accepted) == 2


def test_a_dead_port_is_unreachable():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with (
        ServiceClient(f"http://127.0.0.1:{port}", retries=0) as client,
        pytest.raises(ServiceUnreachable, match="ConnectError"),
    ):
        client.coverage(np.zeros((4, 4, 3), np.uint8))


def test_png_helpers():
    mask = np.zeros((5, 7), np.uint8)
    mask[1:3, 2:6] = 255
    buffer = io.BytesIO()
    Image.fromarray(mask).save(buffer, format="PNG")
    decoded = decode_png_mask(buffer.getvalue())
    assert decoded.dtype == bool and decoded.sum() == 8
    with pytest.raises(ValueError, match="uint8"):
        encode_png(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(Exception, match="not a readable image"):
        decode_png_mask(b"<html>oops</html>")


def test_an_answer_of_another_shape_is_a_clear_error():
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(200, text="<html>a login page</html>")

    with (
        make_client(handler) as client,
        pytest.raises(
            ServiceError, match=r"answer to POST /v1/coverage is not what the API promises"
        ),
    ):
        client.coverage(np.zeros((4, 4, 3), np.uint8))

    def no_id(request: httpx.Request) -> httpx.Response:
        return httpx.Response(201, json={"trial": "x"})

    with make_client(no_id) as client, pytest.raises(ServiceError, match="id: Field required"):
        client.create_trial(TrialCreate(policy="sis"))
