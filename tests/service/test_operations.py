"""Operations and security: keys and roles, request ids, health, readiness, metrics."""

from __future__ import annotations

import pytest

from service.api.security import InsecureBindError, check_bind, parse_keys

KEYS = ["robot:robot-secret-1", "viewer:viewer-secret-1", "admin:admin-secret-1"]


def test_write_needs_a_key_when_keys_are_set(make_client):
    client = make_client(api_keys=KEYS)
    body = {"source": "robot", "policy": "sis"}
    r = client.post("/v1/trials", json=body)
    assert r.status_code == 401 and r.headers["content-type"].startswith("application/problem+json")
    assert (
        client.post("/v1/trials", json=body, headers={"X-API-Key": "wrong-key-123"}).status_code
        == 401
    )
    assert (
        client.post("/v1/trials", json=body, headers={"X-API-Key": "viewer-secret-1"}).status_code
        == 403
    )
    assert (
        client.post("/v1/trials", json=body, headers={"X-API-Key": "robot-secret-1"}).status_code
        == 201
    )
    assert (
        client.post("/v1/trials", json=body, headers={"X-API-Key": "admin-secret-1"}).status_code
        == 201
    )
    assert client.get("/v1/trials").status_code == 401
    assert len(client.get("/v1/trials", headers={"X-API-Key": "viewer-secret-1"}).json()) == 2
    assert client.get("/healthz").status_code == 200


def test_no_keys_means_open_on_loopback(client):
    assert client.post("/v1/trials", json={"source": "robot", "policy": "sis"}).status_code == 201


def test_bind_check():
    check_bind("127.0.0.1", [])
    check_bind("::1", [])
    check_bind("localhost", [])
    with pytest.raises(InsecureBindError, match="SIS_API_KEYS"):
        check_bind("0.0.0.0", [])
    check_bind("0.0.0.0", parse_keys(["robot:long-enough-key"]))


def test_bad_key_configuration():
    with pytest.raises(ValueError, match="role"):
        parse_keys(["boss:long-enough-key"])
    with pytest.raises(ValueError, match="8 characters"):
        parse_keys(["short"])


def test_request_id_on_every_response(client):
    r = client.get("/healthz")
    assert len(r.headers["x-request-id"]) == 32
    r = client.get("/v1/trials/missing", headers={"X-Request-ID": "abc-123"})
    assert r.headers["x-request-id"] == "abc-123" and r.json()["request_id"] == "abc-123"
    assert (
        client.get("/healthz", headers={"X-Request-ID": "bad id!"}).headers["x-request-id"]
        != "bad id!"
    )


def test_readyz_reports_database_and_models(client):
    body = client.get("/readyz").json()
    assert body["status"] == "ready"
    assert body["database"]["revision"] == body["database"]["head"]
    assert body["models"] == {"sle": None, "scd1": None, "scd2": None} and body["detector"] is False


def test_metrics_count_requests(client):
    client.get("/healthz")
    client.get("/v1/trials/nope")
    text = client.get("/metrics").text
    assert 'sis_http_requests_total{method="GET",route="/healthz",status="200"} 1.0' in text
    assert 'route="/v1/trials/{trial_id}",status="404"' in text


def test_unknown_path_is_a_problem(client):
    r = client.get("/v1/nothing-here")
    assert r.status_code == 404 and r.headers["content-type"].startswith("application/problem+json")


def test_openapi_lists_the_contract(client):
    paths = client.get("/openapi.json").json()["paths"]
    for path in (
        "/v1/grasp",
        "/v1/seams",
        "/v1/trials",
        "/v1/trials/{trial_id}/steps",
        "/v1/trials/{trial_id}/close",
        "/v1/decision-matrix",
        "/v1/decision-matrix/history",
        "/v1/stats/steps",
        "/v1/stats/compare",
        "/healthz",
        "/readyz",
        "/metrics",
    ):
        assert path in paths, path


def test_a_broken_model_folder_is_reported_not_fatal(make_client, tmp_path):
    broken = tmp_path / "broken-sle"
    broken.mkdir()
    (broken / "card.json").write_text("{not json")
    client = make_client(sle_model=str(broken))
    ready = client.get("/readyz")
    assert ready.status_code == 503
    assert "broken-sle" in ready.json()["models_error"]
    import io

    import numpy as np
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.zeros((64, 64, 3), np.uint8)).save(buffer, format="PNG")
    r = client.post("/v1/grasp", files={"image": ("a.png", buffer.getvalue(), "image/png")})
    assert r.status_code == 503 and "failed to load" in r.json()["detail"]
    assert client.get("/healthz").status_code == 200


def test_a_dead_database_connection_is_a_503_problem(client):
    """The database going away mid-service: a clear 503, and the service stays up."""
    from sqlalchemy.orm import sessionmaker

    from service.db.engine import make_engine

    dead = make_engine("postgresql://postgres@127.0.0.1:1/test")
    client.app.state.sessionmaker = sessionmaker(dead)
    r = client.post("/v1/trials", json={"source": "robot", "policy": "sis"})
    assert r.status_code == 503
    assert r.headers["content-type"].startswith("application/problem+json")
    assert r.headers["retry-after"] == "5"
    assert "nothing was stored" in r.json()["detail"]
    assert client.get("/v1/decision-matrix").status_code == 503
    assert client.get("/healthz").status_code == 200
    dead.dispose()


def test_a_race_on_the_same_step_is_a_409_not_a_500(client, monkeypatch):
    from sqlalchemy.exc import IntegrityError

    from service.db import store

    trial_id = client.post("/v1/trials", json={"source": "robot", "policy": "sis"}).json()["id"]

    def racing(session, tid, body):
        raise IntegrityError("INSERT INTO steps", {}, Exception("UNIQUE constraint failed"))

    monkeypatch.setattr(store, "add_step", racing)
    r = client.post(
        f"/v1/trials/{trial_id}/steps",
        json={
            "index": 1,
            "csst": ["solid", "solid"],
            "left": {"x": 1, "y": 1},
            "right": {"x": 2, "y": 2},
            "ncov": 0.5,
        },
    )
    assert r.status_code == 409 and "retry" in r.json()["detail"]
    # a type of its own, so that a client retries it (a step that differs is "conflict")
    assert r.json()["type"].endswith("/write-conflict") and r.headers["retry-after"] == "1"
