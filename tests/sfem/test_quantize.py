"""``sis quantize``: the 8-bit copy of a dense folder's network, recorded and served."""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from service.api.perception import pipeline_from_settings
from service.cli import main
from service.settings import Settings
from service.sfem.dataset import load_dataset
from service.sfem.dense import DenseConfig, DenseModelCard, DenseSeamNet
from service.sfem.dense_infer import DenseDetector
from service.sfem.export import export_folder
from service.sfem.loading import load_detector
from service.sfem.quantize import INT8_FILE, MAX_PROB_DIFF, QuantizationError, quantize_folder
from service.sfem.runtime import ModelLoadError
from service.sfem.vocabulary import CROSSING_TYPES, SEAM_TYPES

sys.path.insert(0, str(Path(__file__).parent))
from test_data_sfem import write_tiny_dataset

torch.set_num_threads(1)


def make_folder(folder: Path, task: str = "sle+scd1") -> Path:
    torch.manual_seed(0)
    seams = len(SEAM_TYPES) if task == "sle+scd1" else 0
    config = DenseConfig(base_channels=4, seam_types=seams, garment=task == "sle+scd1")
    card = DenseModelCard(
        imgsz=64,
        lambda_thres=0.8,
        task=task,
        seam_types=list(SEAM_TYPES) if seams else [],
        crossing_types=list(CROSSING_TYPES),
        config=config,
        seam_threshold=0.5,
    )
    export_folder(DenseSeamNet(config).eval(), folder, card)
    return folder


@pytest.fixture(scope="module")
def calib(tmp_path_factory) -> Path:
    return write_tiny_dataset(
        tmp_path_factory.mktemp("calib") / "data", count=6, size=(64, 64), masks=True
    )


def images_of(data: Path) -> list[np.ndarray]:
    out = []
    for item in load_dataset(data):
        with Image.open(item.image_path) as im:
            out.append(np.asarray(im.convert("RGB")))
    return out


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_quantize_writes_the_int8_network_and_records_it_in_the_card(tmp_path, calib):
    folder = make_folder(tmp_path / "sle")
    assert main(["quantize", str(folder), "--calib", str(calib), "--n", "4"]) == 0
    card = DenseModelCard.load(folder)
    assert card.int8_file == INT8_FILE and (folder / INT8_FILE).is_file()
    assert card.files_sha256[INT8_FILE] == sha256(folder / INT8_FILE)
    assert card.int8["calibration_images"] == 4
    assert card.int8["calibration_data"] == str(calib)
    assert card.int8["float_sha256"] == card.files_sha256["model.onnx"]
    assert 0 <= card.int8["p999_abs_prob_diff"] <= card.int8["max_abs_prob_diff"]
    assert card.int8["p999_abs_prob_diff"] <= MAX_PROB_DIFF
    # the int8 file is smaller than the float one (8-bit weights)
    assert (folder / INT8_FILE).stat().st_size < (folder / "model.onnx").stat().st_size


def test_the_int8_network_is_served_when_asked_and_follows_the_float_one(tmp_path, calib):
    folder = make_folder(tmp_path / "sle")
    quantize_folder(folder, images_of(calib), str(calib))
    int8 = DenseDetector(folder, backend="onnx", precision="int8")
    exact = DenseDetector(folder, backend="onnx")
    assert int8.onnx_file.name == INT8_FILE and exact.onnx_file.name == "model.onnx"
    image = images_of(calib)[0]
    a, b = int8.maps(image), exact.maps(image)
    for u, v in zip(a[:3], b[:3], strict=True):
        prob_u, prob_v = 1 / (1 + np.exp(-u)), 1 / (1 + np.exp(-v))
        assert prob_u.shape == prob_v.shape
        assert np.abs(prob_u - prob_v).max() <= 0.5
    # the settings choose: float unless told int8
    settings = Settings(data_dir=tmp_path, sle_model=str(folder), scd1_model=str(folder))
    pipeline = pipeline_from_settings(settings.model_copy(update={"scd2_model": None}))
    assert pipeline.models["sle"].onnx_file.name == "model.onnx"
    int8_settings = settings.model_copy(update={"scd2_model": None, "sfem_precision": "int8"})
    assert pipeline_from_settings(int8_settings).models["sle"].onnx_file.name == INT8_FILE
    assert load_detector(folder, precision="int8").onnx_file.name == INT8_FILE


def test_a_folder_without_int8_is_served_in_float(tmp_path):
    folder = make_folder(tmp_path / "sle")
    assert DenseDetector(folder, backend="onnx").onnx_file.name == "model.onnx"


def test_a_card_naming_a_missing_int8_file_is_a_load_error(tmp_path, calib):
    folder = make_folder(tmp_path / "sle")
    quantize_folder(folder, images_of(calib)[:2], str(calib))
    (folder / INT8_FILE).unlink()
    with pytest.raises(ModelLoadError, match="not found"):
        DenseDetector(folder, backend="onnx", precision="int8")
    DenseDetector(folder, backend="onnx")  # the float network still loads


def test_an_unknown_precision_is_refused(tmp_path):
    folder = make_folder(tmp_path / "sle")
    with pytest.raises(ValueError, match="precision"):
        DenseDetector(folder, backend="onnx", precision="fp16")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        Settings(data_dir=tmp_path, sfem_precision="fp16")


def test_scd2_is_calibrated_on_seam_maps_of_an_sle(tmp_path, calib):
    sle = make_folder(tmp_path / "sle")
    scd2 = make_folder(tmp_path / "scd2", task="scd2")
    images = images_of(calib)
    with pytest.raises(QuantizationError, match="seam-maps"):
        quantize_folder(scd2, images, str(calib))
    assert not (scd2 / INT8_FILE).exists()
    detector = DenseDetector(sle, backend="onnx", precision="float")
    card = quantize_folder(scd2, images, str(calib), sle=detector)
    assert card.int8["calibrated_on"] == "seam-maps drawn by the SLE"
    assert card.int8["agreement_iou"] is None  # no seam head to compare
    assert main(["quantize", str(scd2), "--calib", str(calib), "--sle", str(sle)]) == 0


def test_export_removes_a_stale_int8_copy(tmp_path, calib):
    folder = make_folder(tmp_path / "sle")
    quantize_folder(folder, images_of(calib)[:2], str(calib))
    card = DenseModelCard.load(folder)
    export_folder(DenseSeamNet(card.config).eval(), folder, card)
    card = DenseModelCard.load(folder)
    assert card.int8_file is None and card.int8 is None
    assert not (folder / INT8_FILE).exists() and INT8_FILE not in card.files_sha256


def test_quantize_refuses_bad_input_and_changes_nothing(tmp_path, calib, capsys):
    folder = make_folder(tmp_path / "sle")
    before = (folder / "card.json").read_bytes()
    assert main(["quantize", str(tmp_path / "nothing"), "--calib", str(calib)]) == 2
    assert "not a dense model folder" in capsys.readouterr().err
    assert main(["quantize", str(folder), "--calib", str(tmp_path / "missing")]) == 2
    assert "--calib" in capsys.readouterr().err
    empty = tmp_path / "empty"
    shutil.copytree(calib, empty)
    for sub in ("images", "labels", "masks"):
        for p in (empty / sub).iterdir():
            p.unlink()
    assert main(["quantize", str(folder), "--calib", str(empty)]) == 2
    assert "no images" in capsys.readouterr().err
    broken = tmp_path / "broken"
    shutil.copytree(calib, broken)
    next((broken / "images").iterdir()).write_bytes(b"not an image")
    assert main(["quantize", str(folder), "--calib", str(broken)]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert main(["quantize", str(folder), "--calib", str(calib), "--n", "0"]) == 2
    assert "--n" in capsys.readouterr().err
    (folder / "model.onnx").unlink()
    with pytest.raises(QuantizationError, match="export the folder first"):
        quantize_folder(folder, images_of(calib), str(calib))
    assert (folder / "card.json").read_bytes() == before and not (folder / INT8_FILE).exists()


def test_the_heads_last_convolutions_stay_in_float(tmp_path, calib):
    import onnx

    def producers(folder: Path) -> set[str]:
        model = onnx.load(str(folder / INT8_FILE))
        outputs = {o.name for o in model.graph.output}
        return {n.op_type for n in model.graph.node if outputs.intersection(n.output)}

    kept = make_folder(tmp_path / "kept")
    quantize_folder(kept, images_of(calib)[:2], str(calib))
    assert producers(kept) == {"Conv"}  # the logits leave a float convolution
    assert "kept in float" in DenseModelCard.load(kept).int8["method"]
    every = make_folder(tmp_path / "every")
    quantize_folder(every, images_of(calib)[:2], str(calib), keep_outputs_float=False)
    assert producers(every) == {"DequantizeLinear"}  # quantized, then dequantized


def test_an_int8_network_that_leaves_the_float_one_is_refused_and_nothing_is_written(
    tmp_path, calib, monkeypatch
):
    import service.sfem.quantize as quantize

    folder = make_folder(tmp_path / "sle")
    before = json.loads((folder / "card.json").read_text())
    monkeypatch.setattr(quantize, "MAX_PROB_DIFF", 0.0)  # any difference at all is too much
    with pytest.raises(QuantizationError, match="thousandth of an output's cells"):
        quantize_folder(folder, images_of(calib), str(calib))
    assert not (folder / INT8_FILE).exists()
    assert json.loads((folder / "card.json").read_text()) == before


def test_an_unknown_weight_scheme_is_refused_and_nothing_is_written(tmp_path, calib):
    folder = make_folder(tmp_path / "sle")
    card_before = (folder / "card.json").read_bytes()
    with pytest.raises(QuantizationError, match="unknown weight scheme 's4'"):
        quantize_folder(folder, images_of(calib)[:2], str(calib), scheme="s4")
    assert not (folder / INT8_FILE).exists()
    assert (folder / "card.json").read_bytes() == card_before
