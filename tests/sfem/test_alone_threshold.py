"""SCD2 alone (the Ab-SI ablation, ``sis-no-seams``) decodes at its card's
``alone_crossing_threshold``; with SCD1 beside it, at its ``crossing_threshold``."""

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
    real = pipeline.models["scd2"].detect

    def spy(seam_map, alone=False):
        calls.append(alone)
        return real(seam_map, alone)

    pipeline.models["scd2"].detect = spy
    pipeline.detect(image())
    only = pipeline.detect(image(), crossings_only=True)
    assert calls == [False, True]
    assert only.segments == []
