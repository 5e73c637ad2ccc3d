"""The batched decoding: every piece's confidence and every gate share as the per-segment
definition (``np.linspace`` along the segment, each point rounded to its grid cell) gives."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from service.sfem.dense_decode import (
    GATE_ON_FRACTION,
    decode_seams,
    garment_gate_map,
    gate_by_garment,
    linspace_many,
    sigmoid,
)

TYPES = ["solid", "dotted", "inward", "neckline"]
STRIDE = 4


def test_linspace_many_is_numpys_linspace_bit_for_bit():
    rng = np.random.default_rng(0)
    starts = rng.uniform(-500, 500, 3000)
    scale = rng.choice([0.0, 1e-300, 1e-12, 1.0, 100.0, -300.0], 3000)
    stops = starts + scale * rng.uniform(0, 1, 3000)
    counts = rng.integers(2, 120, 3000)
    expected = np.concatenate(
        [np.linspace(a, b, n) for a, b, n in zip(starts, stops, counts, strict=True)]
    )
    got = linspace_many(starts, stops, counts)
    assert got.dtype == np.float64
    assert np.array_equal(got.view(np.int64), expected.view(np.int64))
    assert linspace_many([], [], []).shape == (0,)


def cells(values: np.ndarray, size: int) -> np.ndarray:
    return np.clip((values / STRIDE - 0.5).round().astype(int), 0, size - 1)


def smooth_maps(rng, channels: int, size: int) -> np.ndarray:
    noise = rng.normal(0, 1, (channels, size, size))
    return gaussian_filter(noise, sigma=(0, 2.5, 2.5)) * 25


@pytest.mark.parametrize("seed", range(6))
def test_each_piece_scores_the_mean_probability_along_it(seed):
    rng = np.random.default_rng(seed)
    prob = sigmoid(smooth_maps(rng, 4, 96))
    found = decode_seams(prob, TYPES, STRIDE, 0.5, 4.0, 6.4)
    assert found
    scores = [score for _, score in found]
    assert scores == sorted(scores, reverse=True)
    for seg, score in found:
        length = np.hypot(seg.x2 - seg.x1, seg.y2 - seg.y1)
        assert length >= 6.4
        n = max(2, int(length / STRIDE) + 1)
        cx = cells(np.linspace(seg.x1, seg.x2, n), 96)
        cy = cells(np.linspace(seg.y1, seg.y2, n), 96)
        assert score == float(prob[TYPES.index(seg.type), cy, cx].mean())


@pytest.mark.parametrize("seed", range(6))
def test_the_gate_keeps_the_segments_mostly_on_the_garment(seed):
    rng = np.random.default_rng(seed)
    prob = sigmoid(smooth_maps(rng, 4, 96))
    segments = decode_seams(prob, TYPES, STRIDE, 0.5, 4.0, 0.0)
    gate = garment_gate_map(smooth_maps(rng, 1, 96), 0.5)
    rows = np.zeros((0, 6))
    kept, _ = gate_by_garment(segments, rows, gate, STRIDE)
    expected = []
    for seg, score in segments:
        n = max(2, int(np.hypot(seg.x2 - seg.x1, seg.y2 - seg.y1) / STRIDE) + 1)
        on = gate[
            cells(np.linspace(seg.y1, seg.y2, n), 96), cells(np.linspace(seg.x1, seg.x2, n), 96)
        ]
        if on.mean() >= GATE_ON_FRACTION:
            expected.append((seg, score))
    assert kept == expected
    assert 0 < len(kept) < len(segments)  # the gate decides here, both ways
