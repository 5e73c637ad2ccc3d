"""The SFEM pipeline behind the service: /v1/seams, /v1/grasp and /readyz with real models."""

from __future__ import annotations

import io
import sys
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from service.api.app import create_app
from service.settings import Settings

sys.path.insert(0, str(Path(__file__).parent))
from test_data_sfem import tiny_models


def png(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return buffer.getvalue()


def garment_on_table() -> np.ndarray:
    """A textured garment-coloured patch on a plain table: /v1/grasp places its points on
    cloth the coverage segmentation finds, so the image must show some."""
    rng = np.random.default_rng(0)
    image = np.full((96, 128, 3), 200, dtype=np.uint8)
    cloth = np.array([40, 60, 140]) + rng.integers(-10, 10, (64, 80, 3))
    image[16:80, 24:104] = np.clip(cloth, 0, 255).astype(np.uint8)
    return image


IMAGE = garment_on_table()


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    models = tiny_models(tmp_path_factory)
    settings = Settings(
        data_dir=tmp_path_factory.mktemp("var"),
        models_dir=models,
        sle_model="sle",
        scd1_model="scd1",
        scd2_model="scd2",
        onnx_threads=1,
    )
    with TestClient(create_app(settings)) as client:
        yield client


def test_readyz_names_the_loaded_models(client: TestClient):
    body = client.get("/readyz").json()
    assert set(body["models"]) == {"sle", "scd1", "scd2"} and all(body["models"].values())


def test_seams_in_image_pixels(client: TestClient):
    response = client.post("/v1/seams", files={"image": ("a.png", png(IMAGE), "image/png")})
    assert response.status_code == 200, response.text
    body = response.json()
    assert (body["width"], body["height"]) == (128, 96)
    assert body["segments"] and body["crossings"]
    per_type = {}
    for c in body["crossings"]:
        per_type[c["type"]] = per_type.get(c["type"], 0) + 1
    assert max(per_type.values()) <= 2
    seam_map = client.post(
        "/v1/seams?format=png", files={"image": ("a.png", png(IMAGE), "image/png")}
    )
    assert seam_map.headers["content-type"] == "image/png"
    assert np.asarray(Image.open(io.BytesIO(seam_map.content))).shape == IMAGE.shape


@pytest.mark.parametrize("policy", ["sis", "sis-no-seams"])
def test_grasp_from_an_image(client: TestClient, policy: str):
    files = {"image": ("a.png", png(IMAGE), "image/png")}
    response = client.post("/v1/grasp", files=files, data={"policy": policy})
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["left"]["x"] <= body["right"]["x"]
    if policy == "sis-no-seams":
        assert body["candidates"]["segments"] == []
    # the candidates can be sent back as a JSON body: the items have the API's exact shape
    again = client.post("/v1/grasp", json={"candidates": body["candidates"], "policy": policy})
    assert again.status_code == 200, again.text


def test_unusable_images_are_4xx(client: TestClient):
    for data in (b"", b"not an image", png(IMAGE)[:60]):
        response = client.post("/v1/seams", files={"image": ("a.png", data, "image/png")})
        assert 400 <= response.status_code < 500, response.text
        assert response.headers["content-type"].startswith("application/problem+json")
    assert client.get("/healthz").status_code == 200
