"""Serving: the letterbox, loading a folder by its card, the SeamPipeline built from settings."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from service.api.perception import pipeline_from_settings
from service.settings import Settings
from service.sfem.dense_infer import DenseDetector
from service.sfem.loading import load_detector
from service.sfem.merge import merge_crossings
from service.sfem.pipeline import ModelsNotLoaded, SeamPipeline, detections_to_crossings
from service.sfem.runtime import InvalidImage, Letterbox, ModelLoadError, to_input
from service.sfem.vocabulary import CROSSING_TYPES, ORIENTATIONS, SEAM_TYPES

sys.path.insert(0, str(Path(__file__).parent))
from test_data_sfem import tiny_models

torch.set_num_threads(1)
IMAGE = np.random.default_rng(0).integers(0, 255, (100, 200, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> Path:
    return tiny_models(tmp_path_factory)


def test_letterbox_of_a_known_size():
    box = Letterbox.fit(200, 100, 64)
    assert (box.scale, box.pad_x, box.pad_y) == (0.32, 0.0, 16.0)
    x, same = to_input(IMAGE, 64)
    assert same == box and x.shape == (1, 3, 64, 64) and x.dtype == np.float32
    assert np.allclose(x[0, :, :15], 114 / 255) and np.allclose(x[0, :, 49:], 114 / 255)
    # input (35.2, 28.8), size (16, 8) is the original box centre (110, 40), size (50, 25)
    np.testing.assert_allclose(
        box.to_original(np.array([[35.2, 28.8, 16, 8]]))[0], [110, 40, 50, 25]
    )


def test_onnx_and_torch_backends_agree(models: Path):
    onnx = DenseDetector(models / "sle", backend="onnx", threads=1)
    eager = DenseDetector(models / "sle", backend="torch")
    for a, b in zip(onnx.maps(IMAGE)[:3], eager.maps(IMAGE)[:3], strict=True):
        np.testing.assert_allclose(a, b, atol=1e-4)


def test_pipeline_from_settings(models: Path):
    settings = Settings(models_dir=models, sle_model="sle", scd1_model="scd1", scd2_model="scd2")
    pipeline = pipeline_from_settings(settings)
    assert pipeline.loaded == {k: str(models / k) for k in ("sle", "scd1", "scd2")}
    assert pipeline.served["sle"] == {"file": "model.onnx", "precision": "float", "probe": None}
    result = pipeline.detect(IMAGE)
    assert result.seam_map.shape == IMAGE.shape and not np.array_equal(result.seam_map, IMAGE)
    assert result.garment is not None
    assert result.segments and set(result.segments[0]) == {
        "type",
        "orientation",
        "x1",
        "y1",
        "x2",
        "y2",
        "confidence",
    }
    assert all(
        s["type"] in SEAM_TYPES and s["orientation"] in ORIENTATIONS for s in result.segments
    )
    per_type = {t: sum(c["type"] == t for c in result.crossings) for t in CROSSING_TYPES}
    assert all(n <= 2 for n in per_type.values()) and sum(per_type.values()) > 0
    assert {"sle", "seam_map", "scd1", "scd2", "total"} <= set(result.timing_ms)
    assert all(set(c) == {"type", "x", "y", "w", "h", "confidence"} for c in result.crossings)
    ab_si = pipeline.detect(IMAGE, crossings_only=True)
    scd2_alone = merge_crossings(
        detections_to_crossings(pipeline.model("scd2").detect(ab_si.seam_map, alone=True))
    )
    assert ab_si.segments == [] and ab_si.crossings == scd2_alone
    assert "scd1" not in ab_si.timing_ms


def test_one_folder_as_sle_and_scd1_runs_once(models: Path):
    settings = Settings(models_dir=models, sle_model="sle", scd1_model="sle", scd2_model="scd2")
    pipeline = pipeline_from_settings(settings)
    assert pipeline.models["sle"] is pipeline.models["scd1"]
    result = pipeline.detect(IMAGE)
    assert "scd1" not in result.timing_ms  # its crossings come from the SLE's one pass
    analysed = pipeline.model("sle").analyse(IMAGE)
    scd2 = pipeline.model("scd2").detect(result.seam_map)
    assert result.crossings == merge_crossings(
        detections_to_crossings(analysed.crossings),
        detections_to_crossings([d for d in scd2 if analysed.on_garment(d.cx, d.cy)]),
    )


def test_missing_models_are_named(models: Path):
    empty = SeamPipeline()
    assert empty.loaded == {"sle": None, "scd1": None, "scd2": None}
    with pytest.raises(ModelsNotLoaded, match="sle, scd1, scd2"):
        empty.detect(IMAGE)
    partial = SeamPipeline(sle=load_detector(models / "sle"), scd2=load_detector(models / "scd2"))
    with pytest.raises(ModelsNotLoaded, match=r"scd1 \(set SIS_SCD1_MODEL\)"):
        partial.detect(IMAGE)
    assert partial.detect(IMAGE, crossings_only=True).segments == []
    with pytest.raises(ModelLoadError, match=r"settings\.scd1_model: model folder not found"):
        pipeline_from_settings(Settings(models_dir=models, scd1_model="nope"))
    with pytest.raises(ModelLoadError, match=r"sle model .* is a scd2 model"):
        SeamPipeline(sle=load_detector(models / "scd2"))
    with pytest.raises(ModelLoadError, match=r"scd2 model .* is a sle\+scd1 model"):
        SeamPipeline(scd2=load_detector(models / "sle"))


def test_a_folder_is_loaded_by_its_card_format(models: Path, tmp_path: Path):
    retired = tmp_path / "box"
    shutil.copytree(models / "scd2", retired)
    card = json.loads((retired / "card.json").read_text())
    (retired / "card.json").write_text(json.dumps({**card, "format": "sis-detector"}))
    with pytest.raises(ModelLoadError, match="'sis-detector': the box formulation is retired"):
        load_detector(retired)
    (retired / "card.json").write_text(json.dumps({**card, "format": "yolo"}))
    with pytest.raises(ModelLoadError, match="unknown card format 'yolo'; expected sis-dense"):
        load_detector(retired)
    (retired / "card.json").write_text("[1, 2]")
    with pytest.raises(ModelLoadError, match=r"invalid model card .*: no 'format'"):
        load_detector(retired)
    (retired / "card.json").unlink()
    with pytest.raises(ModelLoadError, match=r"no card.json in"):
        load_detector(retired)
    with pytest.raises(ModelLoadError, match="model folder not found"):
        load_detector(tmp_path / "nope")


def test_broken_model_folders(models: Path, tmp_path: Path):
    broken = tmp_path / "broken"
    shutil.copytree(models / "scd2", broken)
    (broken / "model.onnx").write_bytes(b"not an onnx file")
    with pytest.raises(ModelLoadError, match="cannot load ONNX model"):
        DenseDetector(broken, backend="onnx")
    (broken / "checkpoint.pt").write_bytes(b"\x80\x02truncated")
    with pytest.raises(ModelLoadError, match="cannot load checkpoint"):
        DenseDetector(broken, backend="torch")
    torch.save({"model": {}}, broken / "checkpoint.pt")
    with pytest.raises(ModelLoadError, match="not a version 1 dense checkpoint"):
        DenseDetector(broken, backend="torch")
    with pytest.raises(ValueError, match="unknown backend 'tensorrt'"):
        DenseDetector(broken, backend="tensorrt")  # type: ignore[arg-type]
    (broken / "model.onnx").unlink()
    with pytest.raises(ModelLoadError, match="ONNX model not found"):
        DenseDetector(broken, backend="onnx")
    card = json.loads((broken / "card.json").read_text())
    (broken / "card.json").write_text(json.dumps({**card, "imgsz": "big"}))
    with pytest.raises(ModelLoadError, match="invalid model card"):
        load_detector(broken)


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.zeros((10, 10), np.uint8), r"shape \(H, W, 3\)"),
        (np.zeros((10, 10, 4), np.uint8), r"shape \(H, W, 3\)"),
        (np.zeros((10, 10, 3), np.uint16), "8-bit"),
        (np.zeros((0, 10, 3), np.uint8), "empty image"),
        ([[1, 2, 3]], "numpy array"),
    ],
)
def test_invalid_images_are_refused(models: Path, image, message: str):
    pipeline = SeamPipeline(sle=load_detector(models / "sle"), scd2=load_detector(models / "scd2"))
    with pytest.raises(InvalidImage, match=message):
        pipeline.detect(image, crossings_only=True)


def test_a_one_pixel_image_is_detected(models: Path):
    pipeline = SeamPipeline(sle=load_detector(models / "sle"), scd2=load_detector(models / "scd2"))
    result = pipeline.detect(np.zeros((1, 1, 3), np.uint8), crossings_only=True)
    assert result.seam_map.shape == (1, 1, 3)
