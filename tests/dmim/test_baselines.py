"""The mask baselines and the exploring DMIM variant (service/dmim/baselines.py, select.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.dmim.baselines import farthest_contour_pair, mask_pair, random_mask_pair
from service.dmim.matrix import MatrixEntry
from service.dmim.policies import BASELINE_POLICIES, DMIM_POLICIES, teaches_matrix
from service.dmim.select import UCB_C, Candidate, NoCandidatePair, select_ucb, ucb_ranked


def rectangle(h=40, w=60, top=10, left=20, width=30, height=15) -> np.ndarray:
    mask = np.zeros((h, w), bool)
    mask[top : top + height, left : left + width] = True
    return mask


def test_the_farthest_contour_pair_is_the_rectangles_diagonal():
    pair = farthest_contour_pair(rectangle())
    d = math.dist(pair.left, pair.right)
    assert d == pytest.approx(math.hypot(29, 14))
    assert pair.left[0] == 20 and pair.right[0] == 49  # opposite corners, left first


def test_the_farthest_pair_is_on_the_largest_component():
    mask = rectangle()
    mask[0:2, 0:2] = True  # a speck far from the garment
    pair = farthest_contour_pair(mask)
    assert pair.left[0] >= 20 and pair.right[0] <= 49


def test_the_random_mask_pair_is_two_garment_pixels_and_repeats_with_its_seed():
    mask = rectangle()
    a = random_mask_pair(mask, np.random.default_rng(5))
    assert a == random_mask_pair(mask, np.random.default_rng(5))
    assert a.left != a.right
    for x, y in (a.left, a.right):
        assert mask[int(y), int(x)]
    assert a.left <= a.right
    assert a != mask_pair("mask-random", mask, 6)


def test_an_empty_or_single_pixel_mask_has_no_pair():
    empty = np.zeros((10, 10), bool)
    with pytest.raises(NoCandidatePair):
        farthest_contour_pair(empty)
    with pytest.raises(NoCandidatePair):
        random_mask_pair(empty, np.random.default_rng(0))
    one = empty.copy()
    one[4, 4] = True
    with pytest.raises(NoCandidatePair):
        random_mask_pair(one, np.random.default_rng(0))
    with pytest.raises(ValueError, match="not a mask baseline"):
        mask_pair("sis", one, None)


def test_baselines_never_teach_and_sis_ucb_does():
    assert "sis-ucb" in DMIM_POLICIES and teaches_matrix("robot", "sis-ucb")
    for policy in ("random", "mask-random", "mask-farthest"):
        assert policy in BASELINE_POLICIES and not teaches_matrix("robot", policy)


def cand(t, x, y):
    return Candidate(t, float(x), float(y), "crossing", 0)


SHOULDERS_AND_HEMS = [cand("shoulder", 0, 0), cand("shoulder", 500, 0),
                      cand("bottom_hem", 0, 900), cand("bottom_hem", 600, 900)]  # fmt: skip


def test_ucb_tries_an_untried_csst_before_a_well_scored_one():
    matrix = [MatrixEntry(("shoulder", "shoulder"), 0.9, 10)]
    choice = select_ucb(SHOULDERS_AND_HEMS, matrix)
    assert choice.csst == ("bottom_hem", "bottom_hem")  # untried: first in the default order
    assert choice.trials == 0 and choice.score is None


def test_ucb_prefers_a_little_tried_csst_to_a_mediocre_well_tried_one():
    matrix = [
        MatrixEntry(("shoulder", "shoulder"), 0.70, 40),
        MatrixEntry(("bottom_hem", "bottom_hem"), 0.65, 2),
        MatrixEntry(("shoulder", "bottom_hem"), 0.50, 40),
    ]
    rows = ucb_ranked([("shoulder", "shoulder"), ("bottom_hem", "bottom_hem"),
                       ("shoulder", "bottom_hem")], matrix)  # fmt: skip
    n = 82
    assert rows[0][0] == ("bottom_hem", "bottom_hem")
    assert rows[0][1] == pytest.approx(0.65 + UCB_C * math.sqrt(math.log(n) / 2))
    assert rows[1][1] == pytest.approx(0.70 + UCB_C * math.sqrt(math.log(n) / 40))
    choice = select_ucb(SHOULDERS_AND_HEMS, matrix)
    assert choice.csst == ("bottom_hem", "bottom_hem") and choice.trials == 2
    assert {choice.left.x, choice.right.x} == {0.0, 600.0}  # its most distant pair


def test_ucb_with_every_csst_well_tried_is_greedy():
    matrix = [
        MatrixEntry(("shoulder", "shoulder"), 0.9, 1000),
        MatrixEntry(("bottom_hem", "bottom_hem"), 0.6, 1000),
        MatrixEntry(("shoulder", "bottom_hem"), 0.5, 1000),
    ]
    assert select_ucb(SHOULDERS_AND_HEMS, matrix).csst == ("shoulder", "shoulder")
    with pytest.raises(NoCandidatePair):
        select_ucb([cand("shoulder", 0, 0)], matrix)
