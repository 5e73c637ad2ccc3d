"""The detectors' training data: letterbox, augmentation with recategorisation, targets."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from service.sfem.data import (
    Augmentation,
    SeamDataset,
    class_names,
    crossing_targets,
    make_targets,
    photometric,
    read_samples,
    sample_geometry,
    segment_targets,
)
from service.sfem.dataset import (
    CrossingItem,
    DatasetInfo,
    ImageLabels,
    SegmentItem,
    write_dataset_info,
    write_labels,
)
from service.sfem.geometry import SegmentLabel
from service.sfem.inference import Letterbox, warp_image
from service.sfem.network import DetectorConfig, SeamDetector
from service.sfem.seam_map import SEAM_COLOURS
from service.sfem.train import save_model_folder
from service.sfem.vocabulary import sle_class

# Per image: one long solid seam, one dotted seam and a shoulder crossing where they meet.
LINE_COLOURS = {"solid": (20, 20, 20), "dotted": (240, 240, 240)}


def write_tiny_dataset(
    root: Path,
    count: int = 6,
    size: tuple[int, int] = (64, 48),
    seed: int = 0,
    masks: bool = False,
):
    """A DATASET.md folder of ``count`` small images with drawn seams and their labels;
    with ``masks``, a garment mask each: a disc of radius 16 px around the seams' corner."""
    rng = np.random.default_rng(seed)
    width, height = size
    (root / "images").mkdir(parents=True, exist_ok=True)
    if masks:
        (root / "masks").mkdir(exist_ok=True)
    for i in range(count):
        image = np.full((height, width, 3), 128, np.uint8)
        image[:] = rng.integers(90, 170, size=3, dtype=np.uint8)
        x0, y0 = rng.uniform(12, width - 12), rng.uniform(12, height - 12)
        solid = (x0 - rng.uniform(8, 12), y0 - rng.uniform(8, 12), x0, y0)
        dotted = (x0, y0, x0 + rng.uniform(8, 12), y0 - rng.uniform(8, 12))
        for type, (x1, y1, x2, y2) in (("solid", solid), ("dotted", dotted)):
            p1, p2 = (round(x1), round(y1)), (round(x2), round(y2))
            cv2.line(image, p1, p2, LINE_COLOURS[type], 2)
        name = f"img{i:02d}"
        Image.fromarray(image).save(root / "images" / f"{name}.png")
        if masks:
            mask = np.zeros((height, width), np.uint8)
            cv2.circle(mask, (round(x0), round(y0)), 16, 255, -1)
            Image.fromarray(mask).save(root / "masks" / f"{name}.png")
        labels = ImageLabels(
            image=f"images/{name}.png",
            mask=f"masks/{name}.png" if masks else None,
            width=width,
            height=height,
            segments=[
                SegmentItem(type="solid", x1=solid[0], y1=solid[1], x2=solid[2], y2=solid[3]),
                SegmentItem(type="dotted", x1=dotted[0], y1=dotted[1], x2=dotted[2], y2=dotted[3]),
            ],
            crossings=[CrossingItem(type="shoulder", x=x0, y=y0, w=8, h=8)],
        )
        write_labels(root, name, labels)
    write_dataset_info(root, DatasetInfo(name="tiny", created_by="tests", images=count))
    return root


_TINY_MODELS: dict[str, Path] = {}


def tiny_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Random-weight 64 px sle, scd1 and scd2 model folders, exported once per session.

    Their card's score threshold is 0, so that every decoded peak is a detection.
    """
    if "root" in _TINY_MODELS:
        return _TINY_MODELS["root"]
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("models")
    for seed, (task, num_classes) in enumerate((("sle", 16), ("scd1", 3), ("scd2", 3))):
        torch.manual_seed(seed)
        model = SeamDetector(
            DetectorConfig(num_classes=num_classes, base_channels=4, head_channels=8)
        )
        save_model_folder(model, root / task, task, 64, 4.0, score_threshold=0.0)
    _TINY_MODELS["root"] = root
    return root


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    return write_tiny_dataset(tmp_path / "tiny")


def test_no_augmentation_is_the_letterbox():
    rng = np.random.default_rng(0)
    matrix = sample_geometry(rng, 64, 48, 128, Augmentation.none())
    np.testing.assert_allclose(matrix, Letterbox.fit(64, 48, 128).matrix)
    # 64×48 into 128: scale 2, the 96 px high image padded by 16 above and below.
    np.testing.assert_allclose(Letterbox.fit(64, 48, 128).matrix[:2], [[2, 0, 0], [0, 2, 16]])


def test_hflip_recategorises_from_the_endpoints():
    down = SegmentLabel("solid", 10, 10, 30, 30)  # top-left → bottom-right
    flip = np.array([[-1.0, 0, 64], [0, 1, 0], [0, 0, 1]])
    (row,) = segment_targets([down], flip, 64, lambda_thres=4)
    assert int(row[0]) == sle_class("solid", "up_diagonal")
    np.testing.assert_allclose(row[1:], [44, 20, 20, 20])
    # a quarter turn makes a horizontal seam vertical, with ŵ = int(h/2) from Algorithm 1
    horizontal = SegmentLabel("dotted", 10, 32, 50, 33)
    quarter = np.array([[0.0, 1, 0], [-1, 0, 64], [0, 0, 1]])
    (row,) = segment_targets([horizontal], quarter, 64, lambda_thres=4)
    assert int(row[0]) == sle_class("dotted", "vertical")
    np.testing.assert_allclose(row[1:], [32.5, 34, 20, 40])


def test_segments_are_clipped_and_dropped_outside():
    inside_part = SegmentLabel("solid", -20, 10, 20, 10)
    outside = SegmentLabel("solid", -30, 5, -10, 5)
    rows = segment_targets([inside_part, outside], np.eye(3), 64, lambda_thres=4)
    assert len(rows) == 1
    np.testing.assert_allclose(rows[0, 1:], [10, 10, 20, 10])  # [0, 20] after clipping


def test_crossings_follow_the_map_and_leave_with_their_centre():
    boxes = np.array([[1, 10, 20, 4, 6], [2, 60, 60, 4, 4]], dtype=float)
    quarter = np.array([[0.0, 1, 0], [-1, 0, 64], [0, 0, 1]])
    moved = crossing_targets(boxes, quarter, 64)
    np.testing.assert_allclose(moved, [[1, 20, 54, 6, 4], [2, 60, 4, 4, 4]])
    shifted = crossing_targets(boxes, np.array([[1.0, 0, 10], [0, 1, 0], [0, 0, 1]]), 64)
    assert shifted[:, 0].tolist() == [1]


def test_make_targets_of_a_known_box():
    targets = make_targets(np.array([[2, 37.0, 21.0, 64.0, 160.0]]), 3, 256, 8)
    heat = targets["heatmap"]
    assert heat.shape == (3, 32, 32)
    assert heat[2, 2, 4] == 1.0 and heat[2].max() == 1.0 and heat[:2].max() == 0.0
    assert targets["mask"].sum() == 1 and targets["mask"][0, 2, 4] == 1
    np.testing.assert_allclose(targets["offset"][:, 2, 4], [37 / 8 - 4, 21 / 8 - 2])
    np.testing.assert_allclose(targets["size"][:, 2, 4], [np.log(8), np.log(20)], rtol=1e-6)
    # the Gaussian is elliptic: σ = 0.54·side/6 cells, at least 0.8, wider along y here
    np.testing.assert_allclose(heat[2, 3, 4], np.exp(-1 / (2 * (0.54 * 20 / 6) ** 2)), rtol=1e-6)
    np.testing.assert_allclose(heat[2, 2, 5], np.exp(-1 / (2 * 0.8**2)), rtol=1e-6)


def test_photometric_none_is_identity_and_full_changes_pixels():
    image = np.random.default_rng(1).integers(0, 255, (32, 32, 3), dtype=np.uint8)
    rng = np.random.default_rng(2)
    assert np.array_equal(photometric(rng, image, Augmentation.none()), image)
    out = photometric(rng, image, Augmentation(blur=1.0))
    assert out.shape == image.shape and out.dtype == np.uint8 and not np.array_equal(out, image)


def test_augmented_image_and_labels_move_together(tiny: Path):
    """Wherever the geometry puts the dark solid seam, its target box centre is on it."""
    samples = read_samples(tiny)
    aug = Augmentation(brightness=0, contrast=0, hue_deg=0, saturation=0, blur=0, noise=0)
    data = SeamDataset(samples, "sle", 128, 8, lambda_thres=4, augmentation=aug, seed=3)
    checked = 0
    for epoch in range(4):
        data.set_epoch(epoch)
        for index, sample in enumerate(samples):
            rng = np.random.default_rng((3, epoch, index))
            matrix = sample_geometry(rng, sample.width, sample.height, 128, aug)
            image = warp_image(data.source_image(sample), matrix, 128)
            rows = segment_targets(sample.segments[:1], matrix, 128, 4)
            if not len(rows):
                continue
            x, y = int(rows[0, 1]), int(rows[0, 2])
            assert image[y - 1 : y + 2, x - 1 : x + 2].min() < 60  # on the dark line
            checked += 1
            tensor, targets = data[index]
            assert tensor.shape == (3, 128, 128) and targets["heatmap"].shape == (16, 16, 16)
    assert checked >= 12


def test_scd2_sees_the_ground_truth_seam_map(tiny: Path):
    samples = read_samples(tiny)
    data = SeamDataset(samples, "scd2", 64, 8, lambda_thres=4)
    seam_map = data.source_image(samples[0])
    assert (seam_map.reshape(-1, 3) == SEAM_COLOURS["solid"]).all(axis=1).any()
    _, targets = data[0]
    assert targets["heatmap"].shape == (3, 8, 8) and targets["mask"].sum() == 1
    assert class_names("scd2") == ["shoulder", "bottom_hem", "neck_point"]


def test_bad_inputs_are_named(tiny: Path):
    samples = read_samples(tiny)
    with pytest.raises(ValueError, match="unknown task"):
        SeamDataset(samples, "scd3", 64, 8, lambda_thres=4)
    with pytest.raises(ValueError, match="multiple of 32"):
        SeamDataset(samples, "sle", 100, 8, lambda_thres=4)
    (tiny / "images" / "img00.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    data = SeamDataset(samples, "sle", 64, 8, lambda_thres=4)
    with pytest.raises(ValueError, match=r"cannot read image .*img00\.png"):
        data[0]
    Image.new("RGB", (10, 10)).save(tiny / "images" / "img01.png")
    with pytest.raises(ValueError, match="img01: image is 10x10 but its labels say 64x48"):
        data[1]
