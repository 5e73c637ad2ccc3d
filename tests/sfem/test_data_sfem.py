"""The detectors' training data: letterbox, augmentation with recategorisation, seam-maps;
and the tiny datasets and model folders other tests build on."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from service.sfem.cards import DenseConfig, DenseModelCard
from service.sfem.data import Augmentation, photometric, read_samples, sample_geometry, source_image
from service.sfem.dataset import (
    CrossingItem,
    DatasetInfo,
    ImageLabels,
    SegmentItem,
    write_dataset_info,
    write_labels,
)
from service.sfem.dense import DenseSeamNet
from service.sfem.export import export_folder
from service.sfem.geometry import SegmentLabel, segment_boxes
from service.sfem.runtime import Letterbox, warp_image
from service.sfem.seam_map import SEAM_COLOURS
from service.sfem.vocabulary import CROSSING_TYPES, SEAM_TYPES, sle_class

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


def tiny_dense_folder(folder: Path, task: str, seed: int) -> Path:
    """A random-weight 64 px dense model folder of ``task``, exported as training does.

    Its thresholds are the lowest a card takes and its garment head is sure of cloth
    everywhere, so that every peak is a crossing, nearly every cell a seam and the whole
    image garment: the decoders, the gate and the placement on cloth run on all of it.
    """
    torch.manual_seed(seed)
    sle = task == "sle+scd1"
    config = DenseConfig(
        base_channels=4, head_channels=8, seam_types=len(SEAM_TYPES) if sle else 0, garment=sle
    )
    card = DenseModelCard(
        task=task,
        seam_types=list(SEAM_TYPES) if sle else [],
        crossing_types=list(CROSSING_TYPES),
        config=config,
        imgsz=64,
        lambda_thres=4.0,
        min_segment_px=4.0,
        seam_threshold=0.01,
        crossing_threshold=0.01,
    )
    net = DenseSeamNet(config).eval()
    if net.garment_head is not None:
        with torch.no_grad():
            net.garment_head[-1].bias.fill_(12.0)
    export_folder(net, folder, card)
    return folder


def tiny_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Random-weight 64 px dense model folders, exported once per session: ``sle``, ``scd1``
    (a copy of ``sle`` in a folder of its own, so that SCD1 runs on its own) and ``scd2``."""
    if "root" in _TINY_MODELS:
        return _TINY_MODELS["root"]
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("models")
    tiny_dense_folder(root / "sle", "sle+scd1", 0)
    shutil.copytree(root / "sle", root / "scd1")
    tiny_dense_folder(root / "scd2", "scd2", 1)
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
    (row,) = segment_boxes([down], flip, 64, lambda_thres=4)
    assert int(row[0]) == sle_class("solid", "up_diagonal")
    np.testing.assert_allclose(row[1:], [44, 20, 20, 20])
    # a quarter turn makes a horizontal seam vertical, with ŵ = int(h/2) from Algorithm 1
    horizontal = SegmentLabel("dotted", 10, 32, 50, 33)
    quarter = np.array([[0.0, 1, 0], [-1, 0, 64], [0, 0, 1]])
    (row,) = segment_boxes([horizontal], quarter, 64, lambda_thres=4)
    assert int(row[0]) == sle_class("dotted", "vertical")
    np.testing.assert_allclose(row[1:], [32.5, 34, 20, 40])


def test_segments_are_clipped_and_dropped_outside():
    inside_part = SegmentLabel("solid", -20, 10, 20, 10)
    outside = SegmentLabel("solid", -30, 5, -10, 5)
    rows = segment_boxes([inside_part, outside], np.eye(3), 64, lambda_thres=4)
    assert len(rows) == 1
    np.testing.assert_allclose(rows[0, 1:], [10, 10, 20, 10])  # [0, 20] after clipping


def test_photometric_none_is_identity_and_full_changes_pixels():
    image = np.random.default_rng(1).integers(0, 255, (32, 32, 3), dtype=np.uint8)
    rng = np.random.default_rng(2)
    assert np.array_equal(photometric(rng, image, Augmentation.none()), image)
    out = photometric(rng, image, Augmentation(blur=1.0))
    assert out.shape == image.shape and out.dtype == np.uint8 and not np.array_equal(out, image)


def test_augmented_image_and_labels_move_together(tiny: Path):
    """Wherever the geometry puts the dark solid seam, its moved box centre is on it."""
    samples = read_samples(tiny)
    aug = Augmentation(brightness=0, contrast=0, hue_deg=0, saturation=0, blur=0, noise=0)
    checked = 0
    for epoch in range(4):
        for index, sample in enumerate(samples):
            rng = np.random.default_rng((3, epoch, index))
            matrix = sample_geometry(rng, sample.width, sample.height, 128, aug)
            image = warp_image(source_image(sample, "sle"), matrix, 128)
            rows = segment_boxes(sample.segments[:1], matrix, 128, 4)
            if not len(rows):
                continue
            x, y = int(rows[0, 1]), int(rows[0, 2])
            assert image[y - 1 : y + 2, x - 1 : x + 2].min() < 60  # on the dark line
            checked += 1
    assert checked >= 12


def test_scd2_sees_the_ground_truth_seam_map(tiny: Path):
    samples = read_samples(tiny)
    seam_map = source_image(samples[0], "scd2")
    assert (seam_map.reshape(-1, 3) == SEAM_COLOURS["solid"]).all(axis=1).any()
    assert (
        not (source_image(samples[0], "sle").reshape(-1, 3) == SEAM_COLOURS["solid"])
        .all(axis=1)
        .any()
    )


def test_bad_inputs_are_named(tiny: Path):
    samples = read_samples(tiny)
    (tiny / "images" / "img00.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(ValueError, match=r"cannot read image .*img00\.png"):
        source_image(samples[0], "sle")
    Image.new("RGB", (10, 10)).save(tiny / "images" / "img01.png")
    with pytest.raises(ValueError, match="img01: image is 10x10 but its labels say 64x48"):
        source_image(samples[1], "sle")
