"""POST /v1/garments, GET /v1/garments, POST /v1/coverage, POST /v1/cells/{cell}/background."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from service.api.app import create_app
from service.api.routes import coverage as coverage_routes
from tests.coverage.scenes import dress, garment_mask, mask_iou, table

BACKGROUND = table(texture=0.03)
FLAT = dress(BACKGROUND, garment_mask(), folds=2)
CRUMPLED = dress(BACKGROUND, garment_mask(offset=(25, 10), scale=0.8), folds=3)


@pytest.fixture
def app_client(backend):
    """The service with the coverage routes, on each database backend."""
    app = create_app(backend.settings())
    if not any(getattr(r, "path", "") == "/v1/coverage" for r in app.routes):
        app.include_router(coverage_routes.router)
    with TestClient(app, raise_server_exceptions=False) as client:
        yield client, backend.data_dir


def png(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


def stored_files(data_dir: Path) -> list[Path]:
    return sorted(p for p in data_dir.rglob("*.png"))


def post_garment(client, image: np.ndarray = FLAT, **fields):
    data = {"name": "T-1", "category": "tshirt", **fields}
    return client.post(
        "/v1/garments", data=data, files={"flat_image": ("flat.png", png(image), "image/png")}
    )


def post_coverage(client, image: np.ndarray, query: str = "", **fields):
    return client.post(
        f"/v1/coverage{query}", data=fields, files={"image": ("obs.png", png(image), "image/png")}
    )


def test_garment_then_coverage_gives_ncov_and_iou(app_client) -> None:
    client, data_dir = app_client
    r = post_garment(client)
    assert r.status_code == 201, r.text
    garment = r.json()
    assert garment["cov_max_px"] == pytest.approx(garment_mask().sum(), rel=0.03)
    assert len(stored_files(data_dir)) == 2  # flat image and goal mask

    same = post_coverage(client, FLAT, garment_id=garment["id"]).json()
    assert same["ncov"] == pytest.approx(1.0, abs=0.01)
    assert same["iou"] == pytest.approx(1.0)

    moved = post_coverage(client, CRUMPLED, garment_id=garment["id"]).json()
    assert moved["ncov"] == pytest.approx(0.64, abs=0.04)  # 0.8² of the area
    assert moved["iou"] < 0.6
    assert moved["iou_normalized"] > 0.9

    listed = client.get("/v1/garments").json()
    assert [g["id"] for g in listed] == [garment["id"]]
    assert listed[0]["name"] == "T-1" and listed[0]["width"] == FLAT.shape[1]


def test_coverage_without_garment_has_null_ncov_and_iou(app_client) -> None:
    client, _ = app_client
    body = post_coverage(client, FLAT).json()
    assert body["coverage_px"] > 0 and body["ncov"] is None and body["iou"] is None


def test_coverage_png_is_the_mask(app_client) -> None:
    client, _ = app_client
    r = post_coverage(client, FLAT, query="?format=png")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    mask = np.asarray(Image.open(io.BytesIO(r.content)))
    assert mask.shape == FLAT.shape[:2] and set(np.unique(mask)) <= {0, 255}
    assert mask_iou(mask == 255, garment_mask()) > 0.97


def test_background_is_used_for_the_cell(app_client) -> None:
    client, data_dir = app_client
    r = client.post(
        "/v1/cells/cell-a/background", files={"image": ("bg.png", png(BACKGROUND), "image/png")}
    )
    assert r.status_code == 201, r.text
    assert r.json()["width"] == BACKGROUND.shape[1]
    again = client.post(
        "/v1/cells/cell-a/background", files={"image": ("bg.png", png(BACKGROUND), "image/png")}
    )
    assert again.status_code == 200
    assert len(stored_files(data_dir)) == 2  # one file per upload; the row names the newest
    # An empty table against its own reference: nothing is garment.
    empty = post_coverage(client, BACKGROUND, cell="cell-a").json()
    assert empty["reference"] == "background"
    assert post_coverage(client, FLAT, cell="cell-b").json()["reference"] == "none"
    assert empty["coverage_px"] < 0.001 * BACKGROUND.shape[0] * BACKGROUND.shape[1]
    assert post_coverage(client, FLAT, cell="cell-a").json()["coverage_px"] > 0


def assert_problem(r, status: int) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    assert body["status"] == status and body["detail"]
    return body


def test_not_an_image_is_refused_and_nothing_stored(app_client) -> None:
    client, data_dir = app_client
    r = client.post(
        "/v1/garments",
        data={"name": "x", "category": "tshirt"},
        files={"flat_image": ("a.png", b"hello, not a png", "image/png")},
    )
    assert_problem(r, 415)
    r = client.post("/v1/coverage", files={"image": ("a.txt", b"plain text", "text/plain")})
    assert_problem(r, 415)
    assert stored_files(data_dir) == [] and client.get("/v1/garments").json() == []


def test_truncated_png_is_refused_and_nothing_stored(app_client) -> None:
    client, data_dir = app_client
    data = png(FLAT)
    r = client.post(
        "/v1/garments",
        data={"name": "x", "category": "tshirt"},
        files={"flat_image": ("a.png", data[: len(data) // 2], "image/png")},
    )
    assert_problem(r, 422)
    r = client.post(
        "/v1/cells/cell-a/background",
        files={"image": ("a.png", data[: len(data) // 2], "image/png")},
    )
    assert_problem(r, 422)
    assert stored_files(data_dir) == []


def test_resolution_mismatch_is_refused(app_client) -> None:
    client, _ = app_client
    garment = post_garment(client).json()
    body = assert_problem(post_coverage(client, FLAT[:-16], garment_id=garment["id"]), 422)
    assert "same camera" in body["detail"]
    client.post(
        "/v1/cells/cell-a/background", files={"image": ("bg.png", png(BACKGROUND), "image/png")}
    )
    assert_problem(post_coverage(client, FLAT[:, :-16], cell="cell-a"), 422)
    before = len(client.get("/v1/garments").json())
    assert_problem(post_garment(client, FLAT[:-16], cell="cell-a"), 422)
    assert len(client.get("/v1/garments").json()) == before


def test_unknown_garment_is_404(app_client) -> None:
    client, _ = app_client
    assert_problem(post_coverage(client, FLAT, garment_id="no-such-garment"), 404)


def test_missing_fields_and_bad_cell_are_refused(app_client) -> None:
    client, data_dir = app_client
    r = client.post("/v1/garments", files={"flat_image": ("f.png", png(FLAT), "image/png")})
    assert "name" in assert_problem(r, 422)["detail"]
    assert_problem(client.post("/v1/coverage", data={"garment_id": "x"}), 422)
    r = client.post("/v1/cells/..%2Fetc/background", files={"image": ("b.png", png(BACKGROUND))})
    assert r.status_code in (404, 422)
    assert stored_files(data_dir) == []


def test_flat_image_without_a_garment_is_refused(app_client) -> None:
    client, data_dir = app_client
    client.post(
        "/v1/cells/cell-a/background", files={"image": ("bg.png", png(BACKGROUND), "image/png")}
    )
    body = assert_problem(post_garment(client, BACKGROUND, cell="cell-a"), 422)
    assert "no garment" in body["detail"]
    assert len(stored_files(data_dir)) == 1  # the background only


def test_sam_selected_without_checkpoint_is_503(backend) -> None:
    app = create_app(backend.settings(segmentation="sam"))
    if not any(getattr(r, "path", "") == "/v1/coverage" for r in app.routes):
        app.include_router(coverage_routes.router)
    with TestClient(app, raise_server_exceptions=False) as client:
        body = assert_problem(post_coverage(client, FLAT), 503)
        assert "sam_checkpoint" in body["detail"]


def test_the_segmenter_is_built_once_when_the_app_starts(backend, monkeypatch) -> None:
    from service.api import coverage_service

    built = []

    def counting(*args):
        built.append(args)
        return make_segmenter(*args)

    make_segmenter = coverage_service.make_segmenter
    monkeypatch.setattr(coverage_service, "make_segmenter", counting)
    app = create_app(backend.settings())
    assert built == []
    with TestClient(app, raise_server_exceptions=False) as client:
        assert built == [("auto", None, "vit_b")]
        for _ in range(2):
            assert post_coverage(client, FLAT).status_code == 200
    assert len(built) == 1


def test_goal_mask_lost_from_disk_is_a_clear_500(app_client) -> None:
    client, data_dir = app_client
    garment = post_garment(client).json()
    (data_dir / "garments" / garment["id"] / "goal.png").unlink()
    body = assert_problem(post_coverage(client, FLAT, garment_id=garment["id"]), 500)
    assert "goal mask" in body["detail"] and "register it again" in body["detail"]
