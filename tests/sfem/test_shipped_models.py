"""The detectors shipped in models/: intact files, loaded by default, working end to end."""

from __future__ import annotations

import hashlib
import io
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from service.api.app import create_app
from service.api.perception import pipeline_from_settings
from service.grasp.candidates import placement_maps
from service.grasp.field import grasp_fields
from service.resources import models_dir
from service.settings import Settings
from service.sfem.dense import DenseModelCard
from service.sfem.dense_infer import DenseDetector

SHIPPED = ("sle_scd1", "scd2")
DATA = Path(__file__).resolve().parents[1] / "data"
SIM_IMAGE = DATA / "sim" / "tshirt-test-g00003-1-0.png"  # held-out sim garment (tests/data/sim)
REAL_IMAGE = DATA / "real" / "sis-cover-table-crop.png"
MAX_FILE_BYTES = 20 * 1024 * 1024


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def shipped_env(monkeypatch):
    """The settings as a fresh install has them: no SIS_*_MODEL in the environment."""
    for name in ("SIS_SLE_MODEL", "SIS_SCD1_MODEL", "SIS_SCD2_MODEL", "SIS_MODELS_DIR"):
        monkeypatch.delenv(name, raising=False)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_file_matches_its_card(name):
    folder = models_dir() / name
    card = DenseModelCard.load(folder)
    # the float network, its torch weights and the 8-bit network served on the CPU
    assert card.int8_file is not None and card.int8 is not None
    probe = {"probe.png", "probe-float.npz"}
    assert set(card.files_sha256) == {card.onnx_file, card.checkpoint_file, card.int8_file} | probe
    assert card.probe is not None and card.int8["scheme"] == "s8-reduced"
    assert card.int8["float_sha256"] == card.files_sha256[card.onnx_file]
    for file, digest in card.files_sha256.items():
        path = folder / file
        assert path.stat().st_size <= MAX_FILE_BYTES, f"{path} is over 20 MB"
        assert sha256(path) == digest, f"{path} differs from its card"
    assert card.train_images >= 1000 and card.data_command and card.train_command
    assert card.metrics.get("validation"), "the card must carry its validation figures"


def test_the_defaults_load_the_shipped_models_sharing_one_network(shipped_env, tmp_path):
    settings = Settings(data_dir=tmp_path)
    pipeline = pipeline_from_settings(settings)
    sle, scd1, scd2 = (pipeline.models[k] for k in ("sle", "scd1", "scd2"))
    assert isinstance(sle, DenseDetector) and sle.folder == models_dir() / "sle_scd1"
    assert scd1 is sle  # one forward pass serves the SLE and SCD1 heads
    assert isinstance(scd2, DenseDetector) and scd2.task == "scd2"
    for detector in (sle, scd2):  # the float networks by default: one answer on every CPU
        assert detector.onnx_file == detector.folder / detector.card.onnx_file
        assert detector.served["precision"] == "float"
        assert detector.served["probe"] <= detector.served["tolerance"]


def test_a_model_folder_given_by_setting_overrides_the_shipped_one(shipped_env, tmp_path):
    with pytest.raises(Exception, match="model folder not found"):
        pipeline_from_settings(Settings(data_dir=tmp_path, scd2_model=str(tmp_path / "nope")))


@pytest.mark.parametrize("image_path", [SIM_IMAGE, REAL_IMAGE], ids=["sim", "real"])
def test_one_image_through_the_whole_pipeline(shipped_env, tmp_path, image_path):
    image = np.asarray(Image.open(image_path).convert("RGB"))
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    with TestClient(create_app(Settings(data_dir=tmp_path))) as client:
        ready = client.get("/readyz")
        assert ready.status_code == 200
        for role in ("sle", "scd1", "scd2"):  # what each role runs, and its probe on this CPU
            served = ready.json()["networks"][role]
            assert served["file"] == "model.onnx" and served["precision"] == "float"
            assert served["probe"] <= served["tolerance"]
        seams = client.post("/v1/seams", files={"image": ("x.png", buf.getvalue(), "image/png")})
        assert seams.status_code == 200, seams.text
        body = seams.json()
        assert body["segments"]
        if image_path == SIM_IMAGE:  # a held-out simulated garment: its crossings are found
            assert body["crossings"]
        else:  # the real photo: whatever crossings are found lie in the image
            h, w = np.asarray(Image.open(image_path)).shape[:2]
            for c in body["crossings"]:
                assert 0 <= c["x"] < w and 0 <= c["y"] < h
        grasp = client.post("/v1/grasp", files={"image": ("x.png", buf.getvalue(), "image/png")})
        assert grasp.status_code == 200, grasp.text
        pair = grasp.json()
        h, w = image.shape[:2]
        for point in (pair["left"], pair["right"]):
            assert 0 <= point["x"] < w and 0 <= point["y"] < h
        assert pair["left"] != pair["right"]
        # Both points were placed on cloth a gripper can close on: on one of the grasp
        # fields /v1/grasp tries, neither point would move again.
        assert set(pair["moved_px"]) == {"left", "right"}
        settings = Settings(data_dir=tmp_path)
        garment = pipeline_from_settings(settings).detect(image).garment
        maps = placement_maps(
            garment.at(settings.grasp_garment_threshold), settings.grasp_place_threshold
        )
        points = [(p["x"], p["y"]) for p in (pair["left"], pair["right"])]
        assert any(
            np.allclose(field.place(points)[1], 0.0)
            for field in grasp_fields(settings, image, None, None, maps)
            if not field.empty
        )
