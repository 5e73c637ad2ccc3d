"""The start-up probe (``service/sfem/probe.py``): a served network that leaves its float
twin on the CPU the service starts on is not served, and the shipped ones pass on this CPU."""

from __future__ import annotations

import logging
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from service.resources import models_dir
from service.sfem.cards import DenseModelCard, file_sha256
from service.sfem.cpu import cpu_description
from service.sfem.dense_infer import DenseDetector
from service.sfem.probe import PROBE_IMAGE, PROBE_OUTPUTS, probe_difference, probe_input
from service.sfem.quantize import INT8_FILE, MAX_PROB_DIFF, quantize_folder
from service.sfem.runtime import ModelLoadError

sys.path.insert(0, str(Path(__file__).parent))
from test_data_sfem import write_tiny_dataset
from test_quantize import images_of, make_folder

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def calib(tmp_path_factory) -> Path:
    return write_tiny_dataset(
        tmp_path_factory.mktemp("calib") / "data", count=4, size=(64, 64), masks=True
    )


@pytest.fixture(scope="module")
def quantized_once(tmp_path_factory, calib) -> Path:
    folder = make_folder(tmp_path_factory.mktemp("quantized") / "sle")
    quantize_folder(folder, images_of(calib), str(calib))
    return folder


@pytest.fixture()
def quantized(tmp_path, quantized_once) -> Path:
    """A fresh copy of one exported and quantized folder, for a test to alter."""
    return Path(shutil.copytree(quantized_once, tmp_path / "sle"))


def test_quantize_records_the_probe_with_the_float_outputs(quantized):
    card = DenseModelCard.load(quantized)
    assert card.probe is not None and card.probe["tolerance"] == MAX_PROB_DIFF
    for name in (PROBE_IMAGE, PROBE_OUTPUTS):
        assert card.files_sha256[name] == file_sha256(quantized / name)
    x = probe_input(quantized)
    assert x.shape == (1, 3, card.imgsz, card.imgsz) and 0.0 <= x.min() <= x.max() <= 1.0
    exact = DenseDetector(quantized, backend="onnx", precision="float")
    # the float network reproduces its own recording (float16 storage aside)
    assert probe_difference(quantized, card, exact._run) < 2e-3
    assert exact.served["precision"] == "float" and exact.served["probe"] < 2e-3


def test_an_int8_network_that_agrees_with_its_float_twin_is_served(quantized):
    detector = DenseDetector(quantized, backend="onnx", precision="int8")
    assert detector.onnx_file.name == INT8_FILE
    assert detector.served["precision"] == "int8" and detector.served["file"] == INT8_FILE
    assert detector.served["probe"] <= detector.served["tolerance"]


def test_an_int8_network_that_disagrees_is_not_served_and_the_log_says_so(
    tmp_path, quantized, calib, caplog
):
    # Another network's 8-bit file in this folder's place: it answers unlike the float twin.
    torch.manual_seed(1)
    other = make_folder(tmp_path / "other")
    with torch.no_grad():
        from service.sfem.dense import DenseSeamNet
        from service.sfem.export import export_folder

        card = DenseModelCard.load(other)
        net = DenseSeamNet(card.config).eval()
        for head in (net.sle_head, net.scd_head, net.garment_head):
            head[1].bias.add_(6.0)  # every logit up by 6: probabilities near 1
        export_folder(net, other, card)
    quantize_folder(other, images_of(calib), str(calib))
    shutil.copyfile(other / INT8_FILE, quantized / INT8_FILE)
    card = DenseModelCard.load(quantized)
    card.files_sha256[INT8_FILE] = file_sha256(quantized / INT8_FILE)
    card.save(quantized)

    with caplog.at_level(logging.WARNING, logger="service.sfem.dense_infer"):
        detector = DenseDetector(quantized, backend="onnx", precision="int8")
    assert detector.onnx_file.name == "model.onnx"
    served = detector.served
    assert served["precision"] == "float" and served["file"] == "model.onnx"
    assert served["int8_refused"]["probe"] > served["tolerance"]
    assert served["probe"] <= served["tolerance"]
    lines = [r.getMessage() for r in caplog.records if r.name == "service.sfem.dense_infer"]
    assert len(lines) == 1 and "serving the float network" in lines[0]


def test_altered_probe_files_are_a_load_error(quantized):
    path = quantized / PROBE_OUTPUTS
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ModelLoadError, match="sha256"):
        DenseDetector(quantized, backend="onnx", precision="float")


def test_a_float_network_that_leaves_its_recording_is_refused(quantized):
    # The recording of another network: even the float network does not reproduce it.
    with np.load(quantized / PROBE_OUTPUTS) as recorded:
        arrays = [recorded[k] for k in sorted(recorded.files, key=lambda n: int(n.split("_")[1]))]
    np.savez_compressed(quantized / PROBE_OUTPUTS, *[1.0 - a for a in arrays])
    card = DenseModelCard.load(quantized)
    card.files_sha256[PROBE_OUTPUTS] = file_sha256(quantized / PROBE_OUTPUTS)
    card.save(quantized)
    with pytest.raises(ModelLoadError, match="float network"):
        DenseDetector(quantized, backend="onnx", precision="int8")


@pytest.mark.parametrize("name", ["sle_scd1", "scd2"])
@pytest.mark.parametrize("precision", ["int8", "float"])
def test_the_shipped_networks_pass_their_probe_on_this_cpu(name, precision):
    folder = models_dir() / name
    detector = DenseDetector(folder, backend="onnx", precision=precision)
    served = detector.served
    assert served["precision"] == precision, f"{name} {precision} on {cpu_description()}"
    assert served["probe"] <= served["tolerance"]
    assert "int8_refused" not in served


def test_cpu_description_names_the_instruction_sets():
    info = "processor\t: 0\nmodel name\t: Some CPU\nflags\t\t: fpu sse2 avx2 fma avx512f\n"
    line = cpu_description(info)
    assert line.startswith("Some CPU; avx2 fma avx512f; no ")
    assert "avx512_vnni" in line.split("; no ")[1]
