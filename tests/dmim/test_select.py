"""DMIM selection rules (service/dmim/select.py) on hand-made candidates."""

from __future__ import annotations

import numpy as np
import pytest

from service.dmim.matrix import MatrixEntry
from service.dmim.select import (
    MIN_PAIR_SEPARATION_PX,
    Candidate,
    NoCandidatePair,
    candidates_from,
    default_order,
    present_cssts,
    select_pair,
    select_random,
    select_ucb,
)
from service.dmim.types import UnknownTypeError, all_cssts, canonical_csst
from sis_contract.candidates import CrossingCandidate, SegmentCandidate


def c(t, x, y, i=0):
    return Candidate(t, float(x), float(y), "crossing", i)


def test_grasp_points_are_midpoints_and_box_centres():
    cands = candidates_from(
        [SegmentCandidate("inward", None, 0.0, 0.0, 10.0, 20.0)],
        [CrossingCandidate("neck_point", 5.0, 6.0, 4.0, 4.0)],
    )
    assert [(k.dm_type, k.x, k.y) for k in cands] == [
        ("dotted", 5.0, 10.0),
        ("neck_point", 5.0, 6.0),
    ]


def test_unknown_type_is_refused():
    with pytest.raises(UnknownTypeError, match="unknown seam type 'zipper'"):
        SegmentCandidate("zipper", None, 0.0, 0.0, 1.0, 1.0)
    with pytest.raises(UnknownTypeError, match="unknown crossing type 'solid'"):
        CrossingCandidate("solid", 0.0, 0.0)
    with pytest.raises(UnknownTypeError, match="unknown orientation 'sideways'"):
        SegmentCandidate("solid", "sideways", 0.0, 0.0, 1.0, 1.0)


def test_a_candidate_off_the_image_plane_is_refused():
    with pytest.raises(ValueError, match="x2 must be a finite number"):
        SegmentCandidate("solid", None, 0.0, 0.0, float("nan"), 1.0)
    with pytest.raises(ValueError, match="y must be a finite number"):
        CrossingCandidate("shoulder", 0.0, float("inf"))


def test_same_type_pair_needs_two():
    assert present_cssts([c("shoulder", 0, 0), c("solid", 5, 5)]) == [("shoulder", "solid")]
    assert ("shoulder", "shoulder") in present_cssts([c("shoulder", 0, 0), c("shoulder", 5, 5)])
    with pytest.raises(NoCandidatePair):
        select_pair([c("shoulder", 0, 0)], [])


def test_default_order_is_documented_and_complete():
    order = default_order()
    assert order[:3] == [
        ("shoulder", "shoulder"),
        ("bottom_hem", "bottom_hem"),
        ("neck_point", "neck_point"),
    ]
    assert sorted(order) == sorted(all_cssts()) and len(order) == 21


def test_ties_go_to_more_trials_then_default_order():
    cands = [
        c("shoulder", 0, 0),
        c("shoulder", 100, 0),
        c("bottom_hem", 0, 500),
        c("bottom_hem", 100, 500),
    ]
    same = [
        MatrixEntry(("bottom_hem", "bottom_hem"), 0.7, 3),
        MatrixEntry(("shoulder", "shoulder"), 0.7, 3),
    ]
    assert select_pair(cands, same).csst == ("shoulder", "shoulder")
    more = [
        MatrixEntry(("bottom_hem", "bottom_hem"), 0.7, 4),
        MatrixEntry(("shoulder", "shoulder"), 0.7, 3),
    ]
    assert select_pair(cands, more).csst == ("bottom_hem", "bottom_hem")


def test_most_distant_pair_and_left_has_smaller_x():
    cands = [
        c("solid", 50, 50, 0),
        c("solid", 90, 10, 1),
        c("solid", 0, 100, 2),
        c("solid", 60, 60, 3),
    ]
    s = select_pair(cands, [])
    assert (s.left.x, s.left.y) == (0.0, 100.0) and (s.right.x, s.right.y) == (90.0, 10.0)


def test_equal_distances_pick_the_first_pair_in_candidate_order():
    cands = [
        c("solid", 0, 0, 0),
        c("solid", 100, 0, 1),
        c("solid", 0, 100, 2),
        c("solid", 100, 100, 3),
    ]
    s = select_pair(cands, [])
    assert {s.left.index, s.right.index} == {0, 3}


def test_cross_type_pair_is_one_of_each():
    cands = [c("shoulder", 0, 0), c("shoulder", 1000, 0), c("neckline", 500, 10)]
    s = select_pair(cands, [MatrixEntry(("shoulder", "neckline"), 0.9, 1)])
    assert s.csst == ("shoulder", "neckline")
    assert {s.left.dm_type, s.right.dm_type} == {"shoulder", "neckline"}


def test_random_is_seeded_and_uses_distinct_candidates():
    cands = [c("solid", 100 * i, 100 * i, i) for i in range(5)]
    a = select_random(cands, [], np.random.default_rng(1))
    b = select_random(cands, [], np.random.default_rng(1))
    assert (a.left, a.right) == (b.left, b.right) and a.left != a.right
    with pytest.raises(NoCandidatePair):
        select_random(cands[:1], [], np.random.default_rng(1))


def test_canonical_csst_is_unordered():
    assert (
        canonical_csst("dotted", "shoulder")
        == canonical_csst("shoulder", "inward")
        == ("shoulder", "dotted")
    )


# --- the minimum pair separation --------------------------------------------------------

SELECTORS = {
    "sis": lambda cands, matrix: select_pair(cands, matrix),
    "sis-ucb": lambda cands, matrix: select_ucb(cands, matrix),
    "random": lambda cands, matrix: select_random(cands, matrix, np.random.default_rng(7)),
}


def distance(s) -> float:
    return float(np.hypot(s.left.x - s.right.x, s.left.y - s.right.y))


@pytest.mark.parametrize("policy", SELECTORS)
def test_no_policy_returns_a_pair_closer_than_the_minimum(policy):
    rng = np.random.default_rng(11)
    types = ["shoulder", "bottom_hem", "neck_point", "solid", "dotted", "neckline"]
    matrix = [MatrixEntry(k, float(rng.uniform()), int(rng.integers(1, 5))) for k in all_cssts()]
    answered = refused = 0
    for _ in range(300):
        n = int(rng.integers(2, 9))
        # clustered candidates, as from one crumpled garment: many pairs too close
        centre = rng.uniform(100, 540, 2)
        xy = centre + rng.normal(0, 40, (n, 2))
        cands = [c(str(rng.choice(types)), x, y, i) for i, (x, y) in enumerate(xy)]
        try:
            s = SELECTORS[policy](cands, matrix)
        except NoCandidatePair as exc:
            refused += 1
            assert "px apart" in str(exc) or "need two" in str(exc)
            continue
        answered += 1
        assert distance(s) >= MIN_PAIR_SEPARATION_PX
    assert answered > 50 and refused > 0  # both cases were met


def test_two_detections_of_one_shoulder_are_not_a_pair_the_next_csst_is_chosen():
    # two boxes of one shoulder 40 px apart, a bottom hem far away; shoulder x shoulder
    # scores best, but its only pair is too close: shoulder x bottom hem, the next one
    cands = [c("shoulder", 300, 200, 0), c("shoulder", 330, 226, 1), c("bottom_hem", 320, 500, 2)]
    matrix = [
        MatrixEntry(("shoulder", "shoulder"), 0.9, 4),
        MatrixEntry(("shoulder", "bottom_hem"), 0.6, 2),
    ]
    for select in (select_pair, select_ucb):
        s = select(cands, matrix)
        assert s.csst == ("shoulder", "bottom_hem")
        assert distance(s) >= MIN_PAIR_SEPARATION_PX
        assert {s.left.index, s.right.index} & {0, 1} and 2 in {s.left.index, s.right.index}
    # the shoulder the farther from the hem is taken
    s = select_pair(cands, matrix)
    assert {s.left.index, s.right.index} == {0, 2}


def test_the_most_distant_pair_of_the_csst_is_kept_when_far_enough():
    cands = [c("shoulder", 100, 100, 0), c("shoulder", 130, 100, 1), c("shoulder", 400, 120, 2)]
    s = select_pair(cands, [MatrixEntry(("shoulder", "shoulder"), 0.8, 3)])
    assert s.csst == ("shoulder", "shoulder") and {s.left.index, s.right.index} == {0, 2}


def test_the_minimum_is_exact_at_its_boundary():
    at = [c("solid", 0, 0, 0), c("solid", MIN_PAIR_SEPARATION_PX, 0, 1)]
    assert distance(select_pair(at, [])) == MIN_PAIR_SEPARATION_PX
    under = [c("solid", 0, 0, 0), c("solid", MIN_PAIR_SEPARATION_PX - 0.5, 0, 1)]
    with pytest.raises(NoCandidatePair, match="no pair of them is 64 px apart"):
        select_pair(under, [])


def test_random_draws_only_among_pairs_far_enough_apart():
    # 0 and 1 are one feature seen twice; every draw pairs 2 with one of them
    cands = [c("solid", 100, 100, 0), c("shoulder", 120, 110, 1), c("dotted", 500, 400, 2)]
    seen = set()
    for seed in range(40):
        s = select_random(cands, [], np.random.default_rng(seed))
        seen.add(frozenset((s.left.index, s.right.index)))
    assert seen == {frozenset((0, 2)), frozenset((1, 2))}


@pytest.mark.parametrize("policy", SELECTORS)
def test_no_pair_far_enough_apart_is_no_candidate_pair(policy):
    close = [c("shoulder", 200, 200, 0), c("shoulder", 220, 210, 1), c("solid", 210, 240, 2)]
    with pytest.raises(NoCandidatePair, match=r"3 candidate\(s\), but no pair of them is 64 px"):
        SELECTORS[policy](close, [])


@pytest.mark.parametrize("policy", SELECTORS)
def test_too_few_candidates_is_still_the_existing_error(policy):
    with pytest.raises(NoCandidatePair, match=r"1 candidate\(s\), need two"):
        SELECTORS[policy]([c("shoulder", 0, 0)], [])


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_a_bad_minimum_is_refused(bad):
    cands = [c("solid", 0, 0, 0), c("solid", 100, 0, 1)]
    with pytest.raises(ValueError, match="minimum pair separation"):
        select_pair(cands, [], min_separation_px=bad)
    with pytest.raises(ValueError, match="minimum pair separation"):
        select_random(cands, [], np.random.default_rng(0), min_separation_px=bad)


def test_each_policy_selects_by_its_own_rule():
    from service.dmim.policies import matrix_sources, uses_seam_lines
    from service.dmim.select import select_for_policy

    assert matrix_sources("sis-init") == ["human"]
    assert [matrix_sources(p) for p in ("sis", "sis-no-seams", "sis-ucb", "random")] == [None] * 4
    assert not uses_seam_lines("sis-no-seams")
    assert all(uses_seam_lines(p) for p in ("sis", "sis-init", "sis-ucb", "random"))
    pool = [c("shoulder", 0, 0, 0), c("shoulder", 300, 0, 1), c("neck_point", 150, 100, 2)]
    # U scores shoulder-neck_point best and has never tried shoulder-shoulder
    matrix = [MatrixEntry(("shoulder", "neck_point"), 0.9, 10)]
    for policy in ("sis", "sis-init", "sis-no-seams"):
        assert select_for_policy(policy, pool, matrix).csst == ("shoulder", "neck_point")
    assert select_for_policy("sis-ucb", pool, matrix).csst == (
        "shoulder",
        "shoulder",
    )  # untried first
    draws = {select_for_policy("random", pool, matrix, seed=s).csst for s in range(20)}
    assert draws == {("shoulder", "shoulder"), ("shoulder", "neck_point")}
    assert select_for_policy("random", pool, matrix, seed=3) == select_for_policy(
        "random", pool, matrix, seed=3
    )
