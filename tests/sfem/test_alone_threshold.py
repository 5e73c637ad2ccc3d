"""SCD2 alone (the Ab-SI ablation, ``sis-no-seams``) decodes at its card's
``alone_crossing_threshold``; with SCD1 beside it, at its ``crossing_threshold``. Alone,
its crossings down to the card's ``alone_floor_threshold`` are a second tier
(``SeamResult.fallback_crossings``)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from service.sfem.cards import DenseModelCard
from service.sfem.dense_infer import DenseDetector
from service.sfem.pipeline import SeamPipeline

sys.path.insert(0, str(Path(__file__).parent))
from test_quantize import make_folder

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def scd2(tmp_path_factory) -> Path:
    folder = make_folder(tmp_path_factory.mktemp("scd2") / "scd2", task="scd2")
    card = DenseModelCard.load(folder)
    card.crossing_threshold = 0.99  # nothing of an untrained network's heatmaps reaches it
    card.alone_crossing_threshold = 0.01  # every peak does
    card.save(folder)
    return folder


def image() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)


def test_alone_decodes_at_the_alone_threshold(scd2):
    detector = DenseDetector(scd2, backend="onnx")
    assert detector.detect(image()) == []
    alone = detector.detect(image(), alone=True)
    assert alone and all(d.score >= 0.01 for d in alone)


def test_without_an_alone_threshold_alone_changes_nothing(scd2, tmp_path):
    import shutil

    folder = tmp_path / "plain"
    shutil.copytree(scd2, folder)
    card = DenseModelCard.load(folder)
    card.alone_crossing_threshold = None
    card.crossing_threshold = 0.01
    card.save(folder)
    detector = DenseDetector(folder, backend="onnx")
    a, b = detector.detect(image()), detector.detect(image(), alone=True)
    assert [(d.cx, d.cy, d.score) for d in a] == [(d.cx, d.cy, d.score) for d in b]


def test_the_pipeline_uses_it_only_for_crossings_only(scd2, tmp_path):
    sle = DenseDetector(make_folder(tmp_path / "sle"), backend="onnx")
    pipeline = SeamPipeline(sle=sle, scd1=sle, scd2=DenseDetector(scd2, backend="onnx"))
    calls = []
    scd2_detector = pipeline.models["scd2"]
    real, real_alone = scd2_detector.detect, scd2_detector.detect_alone

    def spy(seam_map, alone=False):
        calls.append(("detect", alone))
        return real(seam_map, alone)

    def spy_alone(seam_map):
        calls.append(("detect_alone",))
        return real_alone(seam_map)

    scd2_detector.detect, scd2_detector.detect_alone = spy, spy_alone
    full = pipeline.detect(image())
    only = pipeline.detect(image(), crossings_only=True)
    assert calls == [("detect", False), ("detect_alone",)]
    assert only.segments == []
    assert full.fallback_crossings == []


def with_floor(scd2: Path, tmp_path: Path, floor: float | None) -> Path:
    import shutil

    folder = tmp_path / f"floor-{floor}"
    shutil.copytree(scd2, folder)
    card = DenseModelCard.load(folder)
    card.alone_crossing_threshold = 0.5
    card.alone_floor_threshold = floor
    card.save(folder)
    return folder


def test_detect_alone_gives_the_alone_crossings_and_those_down_to_the_floor(scd2, tmp_path):
    detector = DenseDetector(with_floor(scd2, tmp_path, 0.01), backend="onnx")
    first, floor = detector.detect_alone(image())
    key = [(d.cls, d.cx, d.cy, d.score) for d in first]
    assert key == [(d.cls, d.cx, d.cy, d.score) for d in detector.detect(image(), alone=True)]
    assert len(floor) > len(first) and all(d.score >= 0.01 for d in floor)
    assert any(d.score < 0.5 for d in floor)
    plain = DenseDetector(with_floor(scd2, tmp_path, None), backend="onnx")
    assert plain.detect_alone(image())[1] == []


def test_the_fallback_tier_is_merged_per_type_and_only_for_crossings_only(scd2, tmp_path):
    sle = DenseDetector(make_folder(tmp_path / "sle"), backend="onnx")
    scd2_detector = DenseDetector(with_floor(scd2, tmp_path, 0.01), backend="onnx")
    pipeline = SeamPipeline(sle=sle, scd1=sle, scd2=scd2_detector, fallback_per_type=3)
    only = pipeline.detect(image(), crossings_only=True)
    assert only.fallback_crossings
    counts: dict[str, int] = {}
    for c in only.fallback_crossings:
        counts[c["type"]] = counts.get(c["type"], 0) + 1
        assert c["confidence"] >= 0.01
    assert max(counts.values()) <= 3
    assert len(only.fallback_crossings) > len(only.crossings)
    assert pipeline.detect(image()).fallback_crossings == []
