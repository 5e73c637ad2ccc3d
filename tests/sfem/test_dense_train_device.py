"""``sis train-sfem --device``, and drawing from several data folders by weight."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from service.cli import main
from service.sfem.dense_config import DenseTrainConfig
from service.sfem.dense_targets import epoch_draws
from service.sfem.dense_train import train_dense
from service.sfem.device import resolve_device

sys.path.insert(0, str(Path(__file__).parent))
from test_data_sfem import write_tiny_dataset
from test_dense_sfem import quiet_train, tiny


@pytest.fixture
def no_cuda(monkeypatch):
    """This machine as one without CUDA, whatever it has."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("device")
    return write_tiny_dataset(root / "data", count=6, size=(64, 64), masks=True)


def test_device_names(no_cuda):
    assert resolve_device("auto") == torch.device("cpu")
    assert resolve_device("cpu") == torch.device("cpu")
    for name in ("cuda", "cuda:1"):
        with pytest.raises(ValueError, match=f"--device {name}: CUDA is not available"):
            resolve_device(name)
    for name in ("tpu", "mps", "cuda:x"):
        with pytest.raises(ValueError, match="unknown device"):
            resolve_device(name)


def test_cuda_without_cuda_says_so_in_one_line_and_writes_nothing(no_cuda, data, tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train-sfem", "sle+scd1", "--data", str(data), "--out", str(out), "--device", "cuda"]
    assert main([*argv, "--imgsz", "64", "--crop", "64", "--epochs", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "CUDA is not available on this machine" in err
    assert not out.exists()


def test_auto_trains_on_the_cpu_and_the_card_says_so(no_cuda, data, tmp_path):
    card = quiet_train(tiny(data, tmp_path, epochs=1, device="auto"))
    assert card.metrics["device"] == "cpu" and card.metrics["precision"] == "float32"
    speed = card.metrics["validation"]["images_per_second"]
    assert speed is not None and speed > 0
    weights = torch.load(tmp_path / "checkpoint.pt", weights_only=True)["model"]
    assert all(v.device.type == "cpu" for v in weights.values())


def test_draws_follow_the_folder_weights_whatever_the_folder_sizes():
    folder_of = [0] * 5 + [1] * 95  # 5 photos of a lab beside 95 simulated scenes
    draws = epoch_draws(folder_of, [3.0, 1.0], 8000, np.random.default_rng(0))
    picked = np.array([folder_of[i % 100] for i in draws])
    assert abs((picked == 0).mean() - 0.75) < 0.02
    # within a folder its images alike: each photo about 15 % of the draws
    photos = np.bincount([i % 100 for i in draws if i % 100 < 5], minlength=5) / len(draws)
    assert np.all(np.abs(photos - 0.15) < 0.02)
    assert len(set(draws)) == len(draws)  # every draw augmented its own way


def test_training_draws_from_two_folders_by_weight(data, tmp_path):
    other = write_tiny_dataset(tmp_path / "other", count=4, size=(64, 64), masks=True, seed=3)
    config = tiny(data, tmp_path / "run", epochs=1, samples_per_epoch=12)
    config = config.model_copy(update={"data": [str(data), str(other)], "weights": [1.0, 2.0]})
    card = quiet_train(DenseTrainConfig.model_validate(config.model_dump()))
    assert card.metrics["data_weights"] == {str(data): 1.0, str(other): 2.0}
    assert card.train_images + card.val_images == 10


def test_weights_must_match_the_folders(data, tmp_path, capsys):
    with pytest.raises(ValueError, match="1 weights for 2 data folders"):
        DenseTrainConfig(data=[str(data), str(data)], out=str(tmp_path), weights=[1.0])
    argv = ["train-sfem", "sle+scd1", "--data", str(data), str(data), "--out", str(tmp_path)]
    assert main([*argv, "--weights", "1", "-2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "weights must be positive" in err


def test_a_weighted_folder_left_without_training_images_is_refused(data, tmp_path):
    # img01 alone: a garment the split holds out for validation (every second at 0.5)
    held = write_tiny_dataset(tmp_path / "held", count=2, size=(64, 64), masks=True)
    (held / "labels" / "img00.json").unlink()
    fields = tiny(data, tmp_path / "run", val_fraction=0.5).model_dump()
    config = DenseTrainConfig.model_validate(
        {**fields, "data": [str(data), str(held)], "weights": [1.0, 1.0]}
    )
    with pytest.raises(ValueError, match="no training images left"):
        train_dense(config)
