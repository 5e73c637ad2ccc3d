"""The detector network: shapes at both strides, size, head initialisation, loss, card."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from service.sfem.network import (
    HEATMAP_PRIOR,
    DetectorConfig,
    ModelCard,
    SeamDetector,
    detection_loss,
    focal_loss,
    parameter_count,
)

torch.set_num_threads(1)
TINY = {"base_channels": 4, "head_channels": 8}


@pytest.mark.parametrize(("stride", "cells"), [(8, 8), (4, 16)])
def test_output_shape_at_each_stride(stride: int, cells: int):
    model = SeamDetector(DetectorConfig(num_classes=16, stride=stride, depth=2, **TINY)).eval()
    out = model(torch.rand(2, 3, 64, 64))
    assert out.shape == (2, 16 + 4, cells, cells)


def test_non_square_input_and_bad_size():
    model = SeamDetector(DetectorConfig(num_classes=3, **TINY)).eval()
    assert model(torch.rand(1, 3, 64, 96)).shape == (1, 7, 8, 12)
    with pytest.raises(ValueError, match="multiples of 32"):
        model(torch.rand(1, 3, 64, 70))


def test_default_size_is_the_measured_prototype():
    """docs/perception.md: the 1.57 M-parameter box detector; width and depth change it."""
    default = parameter_count(SeamDetector(DetectorConfig(num_classes=16)))
    assert 1.4e6 < default < 1.8e6
    wider = parameter_count(SeamDetector(DetectorConfig(num_classes=16, base_channels=32)))
    deeper = parameter_count(SeamDetector(DetectorConfig(num_classes=16, depth=2)))
    assert wider > 3 * default and deeper > default


def test_heatmap_starts_at_the_prior():
    model = SeamDetector(DetectorConfig(num_classes=3, **TINY))
    assert torch.sigmoid(model.heatmap[-1].bias).allclose(torch.tensor(HEATMAP_PRIOR))


def test_focal_loss_prefers_the_right_heatmap():
    target = torch.zeros(1, 2, 4, 4)
    target[0, 1, 2, 2] = 1.0
    target[0, 1, 2, 3] = 0.5
    right = torch.full_like(target, -8.0)
    right[0, 1, 2, 2] = 8.0
    wrong = torch.full_like(target, -8.0)
    wrong[0, 0, 0, 0] = 8.0
    assert focal_loss(right, target) < 1e-3 < focal_loss(wrong, target)


def test_detection_loss_terms_vanish_on_the_targets():
    targets = {
        "heatmap": torch.zeros(1, 3, 4, 4),
        "size": torch.zeros(1, 2, 4, 4),
        "offset": torch.zeros(1, 2, 4, 4),
        "mask": torch.zeros(1, 1, 4, 4),
    }
    targets["heatmap"][0, 0, 1, 1] = 1
    targets["mask"][0, 0, 1, 1] = 1
    targets["size"][0, :, 1, 1] = torch.tensor([0.5, 1.5])
    targets["offset"][0, :, 1, 1] = torch.tensor([0.25, 0.75])
    head = torch.cat([targets["heatmap"] * 20 - 10, targets["size"], targets["offset"]], dim=1)
    losses = detection_loss(head.requires_grad_(), targets)
    assert losses["size"] == 0 and losses["offset"] == 0 and losses["heatmap"] < 1e-3
    off = head.detach().clone()
    off[0, 3, 1, 1] += 1.0  # size w wrong by 1 at the centre; elsewhere is not supervised
    off[0, 4, 0, 0] += 5.0
    # L1 summed over (w, h), averaged over objects
    assert detection_loss(off, targets)["size"] == pytest.approx(1.0)
    losses["loss"].backward()


def test_model_card_round_trip_and_errors(tmp_path: Path):
    card = ModelCard(
        task="scd1",
        class_names=["shoulder", "bottom_hem", "neck_point"],
        config=DetectorConfig(num_classes=3),
        imgsz=640,
        lambda_thres=8,
    )
    card.save(tmp_path)
    assert ModelCard.load(tmp_path) == card and card.version == 1
    with pytest.raises(ValueError, match="2 class names for 3 classes"):
        ModelCard(**{**card.model_dump(), "class_names": ["shoulder", "bottom_hem"]})
    with pytest.raises(FileNotFoundError, match="model card not found"):
        ModelCard.load(tmp_path / "missing")
    (tmp_path / "card.json").write_text('{"format": "sis-detector", "version": 2}')
    with pytest.raises(ValueError, match="invalid model card"):
        ModelCard.load(tmp_path)
    (tmp_path / "card.json").write_text('{"task": "sle"')
    with pytest.raises(ValueError, match="invalid model card"):
        ModelCard.load(tmp_path)
