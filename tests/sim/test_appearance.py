"""Table clutter (at the edges, against the garment) and the ranges a look is drawn within."""

from dataclasses import replace

import numpy as np
import pytest

from robot_client.sim.appearance import DEFAULT_RANGES, TABLE_TEXEL_M, sample_appearance
from robot_client.sim.appearance.clutter import (
    TableTexture,
    add_clutter,
    add_objects_against_garment,
)
from robot_client.sim.appearance.ranges import FabricRanges, LensRanges, LightRanges, TableRanges
from robot_client.sim.garments import GarmentSpec, build_garment

R = DEFAULT_RANGES


def _against_garment(tex: np.ndarray, seed: int) -> None:
    add_objects_against_garment(
        TableTexture(tex, (-1.0, -1.0), TABLE_TEXEL_M),
        np.random.default_rng(seed),
        (0.0, 0.0),
        R.against_garment,
        R.clutter.cable_px,
        R.tangle,
    )


def _painted(seed: int, centre=(0.0, 0.0)) -> np.ndarray:
    origin = (-1.0, -1.0)
    size = round(2.0 / TABLE_TEXEL_M) + 1
    tex = np.full((size, size, 3), 0.8, np.float32)
    add_clutter(
        TableTexture(tex, origin, TABLE_TEXEL_M), np.random.default_rng(seed), centre, R.clutter
    )
    return np.abs(tex - 0.8).max(axis=2) > 1e-3


def _distances(size: int, centre=(0.0, 0.0)) -> np.ndarray:
    ys, xs = np.mgrid[0:size, 0:size]
    x = -1.0 + xs * TABLE_TEXEL_M - centre[0]
    y = -1.0 + ys * TABLE_TEXEL_M - centre[1]
    return np.hypot(x, y)


def test_clutter_stays_out_of_the_garments_disc():
    painted_any = 0
    for seed in range(12):
        painted = _painted(seed, centre=(0.1, -0.05))
        d = _distances(painted.shape[0], centre=(0.1, -0.05))
        painted_any += bool(painted.any())
        # Shadows blur a few texels inward; the objects themselves stay outside 0.42 m.
        assert not painted[d < 0.38].any(), seed
    assert painted_any >= 6  # three tables in four carry clutter


def test_clutter_is_deterministic_for_a_seed():
    assert np.array_equal(_painted(3), _painted(3))
    assert not np.array_equal(_painted(3), _painted(4))


def test_some_tables_have_a_dark_object_against_the_garment():
    size = round(2.0 / TABLE_TEXEL_M) + 1
    d = _distances(size)
    near = 0
    for seed in range(20):
        tex = np.full((size, size, 3), 0.8, np.float32)
        _against_garment(tex, seed)
        painted = np.abs(tex - 0.8).max(axis=2) > 1e-3
        if painted.any():
            near += 1
            # It reaches into the garment's disc, and it is dark (a power strip, a cable).
            dark = tex.max(axis=2) < 0.3
            assert (dark & (d < 0.42)).any(), seed
            assert dark.sum() > 0.3 * painted.sum(), seed
    assert 3 <= near <= 14  # two tables in five


def test_some_objects_against_the_garment_have_a_tangle_of_light_cables():
    size = round(2.0 / TABLE_TEXEL_M) + 1
    d = _distances(size)
    tangles = objects = 0
    for seed in range(40):
        tex = np.full((size, size, 3), 0.5, np.float32)  # a darker table than the cables
        _against_garment(tex, seed)
        objects += bool((tex.max(axis=2) < 0.3).any())
        light = tex.min(axis=2) > 0.52
        if light.any():
            tangles += 1
            # Thin cables, not a slab: spread over several centimetres near the garment.
            ys, xs = np.nonzero(light)
            assert np.ptp(xs) * TABLE_TEXEL_M > 0.05 or np.ptp(ys) * TABLE_TEXEL_M > 0.05, seed
            assert d[light].min() < 0.9, seed
            assert (tex[light].min(axis=1) > 0.84).any(), seed  # the white plug
    assert 0 < tangles < objects  # half of the objects, not all


def test_sample_appearance_draws_within_the_ranges_it_is_given():
    mesh = build_garment(GarmentSpec.for_kind("tshirt", edge_length_m=0.08))
    always = replace(
        R,
        lens=LensRanges(jpeg_p=1.0, jpeg_quality=(60, 60)),
        light=LightRanges(ambient=(0.5, 0.5)),
    )
    never = replace(R, lens=LensRanges(jpeg_p=0.0))
    for seed in range(3):
        look = sample_appearance(mesh, np.random.default_rng(seed), (0.0, 0.0), always)
        assert look.lens.jpeg_quality == 60  # a count includes both of its ends
        assert look.light.ambient == 0.5
        look = sample_appearance(mesh, np.random.default_rng(seed), (0.0, 0.0), never)
        assert look.lens.jpeg_quality is None


def test_a_weight_list_that_does_not_match_the_kinds_is_refused():
    with pytest.raises(ValueError, match="print_weights needs one weight per kind"):
        FabricRanges(print_weights=(0.5, 0.5))
    with pytest.raises(ValueError, match="brightness_sd needs one value per kind"):
        TableRanges(brightness_sd=(0.05,))
