"""Segmentation on synthetic scenes with known masks, with and without a table reference.

Thresholds: a perfect mask loses about 1 % IoU to boundary resampling and the blur at the
polygon's corners on this 320×240 frame (0.99 measured on the plain scene), so 0.97 is
the bar where nothing but the boundary should differ. A cast shadow at 30 % darkening is
beyond what the shadow term tolerates in full (80 % of the table's lightness), so its
soft inner edge sticks to the garment: 0.95. A garment 11 ΔE from the table, same hue,
darker: 0.90 with a reference; without one this case fails (docs/coverage.md), and the
no-reference close-colour test uses a 13 ΔE hue shift instead.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from service.coverage import CoverageInputError, SegmentationParams, segment_garment
from tests.coverage.scenes import HEIGHT, WIDTH, dress, garment_mask, mask_iou, table

MASK = garment_mask()

SCENES = {
    # name: (table kwargs, garment kwargs, IoU bar with reference, IoU bar without)
    "textured_garment": ({}, {}, 0.97, 0.97),
    "folds": ({}, {"folds": 4}, 0.97, 0.97),
    "shadow_on_table": ({}, {"shadow": 0.3}, 0.95, 0.95),
    "table_texture_uneven_light": ({"texture": 0.05, "light_gradient": 0.3}, {}, 0.97, 0.97),
    "close_colour_hue": ({}, {"colour": (200, 180, 150), "texture": 0.03}, 0.97, 0.95),
    "white_on_light_table": ({}, {"colour": (240, 240, 238), "texture": 0.03}, 0.97, 0.97),
}


@pytest.mark.parametrize("name", sorted(SCENES))
def test_mask_iou_on_synthetic_scene(name: str) -> None:
    table_kwargs, garment_kwargs, bar_ref, bar_free = SCENES[name]
    background = table(**table_kwargs)
    image = dress(background, MASK, **garment_kwargs)
    with_ref = mask_iou(segment_garment(image, background), MASK)
    without = mask_iou(segment_garment(image), MASK)
    assert with_ref >= bar_ref, f"{name}: IoU {with_ref:.3f} with the table reference"
    assert without >= bar_free, f"{name}: IoU {without:.3f} without a reference"


def test_same_hue_darker_garment_needs_the_reference() -> None:
    background = table()
    image = dress(background, MASK, colour=(185, 170, 150), texture=0.03)
    assert mask_iou(segment_garment(image, background), MASK) >= 0.90


def _jpeg_frame(linear: np.ndarray, noise_seed: int, quality: int) -> np.ndarray:
    """One camera frame of the scene ``linear``: its own sensor noise, then JPEG (4:2:0)."""
    rng = np.random.default_rng(noise_seed)
    frame = np.clip(linear + rng.normal(0, 1.0, linear.shape), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", frame[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()


def test_dark_red_garment_on_wood_with_a_soft_shadow_under_coarse_jpeg() -> None:
    # A maroon shirt on a smooth wood table, a soft cast shadow (30 %) and contact darkening,
    # both frames JPEG quality 46: the unchanged table decodes to the same pixels in both,
    # while the shadowed blocks carry a chroma error of their own that once read as the
    # garment's tint (IoU 0.92 with that floor at chroma_soft_delta alone).
    rng = np.random.default_rng(0)
    grain = cv2.GaussianBlur(
        rng.normal(0, 1, (HEIGHT, WIDTH)).astype(np.float32), (0, 0), sigmaX=30, sigmaY=1.5
    )
    ys, xs = np.mgrid[0:HEIGHT, 0:WIDTH]
    light = 1 - 0.15 * (((xs - 150) / WIDTH) ** 2 + ((ys - 110) / HEIGHT) ** 2)
    wood = np.array([222, 205, 176], np.float32) * (1 + 0.01 * grain / grain.std())[..., None]
    empty = wood * light[..., None]
    cast = cv2.GaussianBlur(np.roll(MASK, (8, 6), axis=(0, 1)).astype(np.float32), (0, 0), 10)
    contact = cv2.GaussianBlur(MASK.astype(np.float32), (0, 0), 2)
    knit = cv2.GaussianBlur(rng.normal(0, 1, (HEIGHT, WIDTH)).astype(np.float32), (0, 0), 1)
    fabric = np.array([120, 28, 26], np.float32) * (1 + 0.06 * knit / knit.std())[..., None]
    scene = np.where(
        MASK[..., None],
        fabric * light[..., None],
        empty * (1 - 0.3 * cast - 0.25 * contact)[..., None],
    )
    image = _jpeg_frame(cv2.GaussianBlur(scene, (0, 0), 0.8), 1, 46)
    background = _jpeg_frame(empty, 2, 46)
    assert mask_iou(segment_garment(image, background), MASK) >= 0.95


def test_mask_has_the_image_size_when_working_resolution_is_lower() -> None:
    background = table()
    image = dress(background, MASK)
    params = SegmentationParams(work_size=160)
    mask = segment_garment(image, background, params)
    assert mask.shape == MASK.shape and mask.dtype == bool
    assert mask_iou(mask, MASK) >= 0.95


def test_empty_table_gives_an_empty_or_tiny_mask() -> None:
    background = table(texture=0.05, light_gradient=0.3)
    assert segment_garment(background.copy(), background).sum() < 0.001 * MASK.size


def test_large_hole_is_kept_and_small_hole_filled() -> None:
    background = table()
    mask = MASK.copy()
    mask[110:150, 140:180] = False  # 1600 px, ~9 % of the garment: the table seen through
    mask[170:173, 120:123] = False  # 9 px: a print that matches the table
    image = dress(background, mask)
    got = segment_garment(image, background)
    assert not got[120:140, 150:170].any()
    assert got[171, 121]


def test_deterministic() -> None:
    image = dress(table(texture=0.05), MASK, folds=3)
    assert np.array_equal(segment_garment(image), segment_garment(image))


@pytest.mark.parametrize(
    ("image", "message"),
    [
        ("not an array", "numpy array"),
        (np.zeros((40, 40, 3), np.float32), "uint8"),
        (np.zeros((40, 40), np.uint8), r"\(H, W, 3\)"),
        (np.zeros((40, 40, 4), np.uint8), r"\(H, W, 3\)"),
        (np.zeros((4, 40, 3), np.uint8), "too small"),
    ],
)
def test_bad_image_is_refused(image: object, message: str) -> None:
    with pytest.raises(CoverageInputError, match=message):
        segment_garment(image)  # type: ignore[arg-type]


def test_background_of_another_resolution_is_refused() -> None:
    image = dress(table(), MASK)
    with pytest.raises(CoverageInputError, match="same camera"):
        segment_garment(image, image[:-10])
    assert issubclass(CoverageInputError, ValueError)


def test_bad_params_are_refused() -> None:
    with pytest.raises(ValueError, match="min_delta"):
        SegmentationParams(min_delta=20, max_delta=10)
