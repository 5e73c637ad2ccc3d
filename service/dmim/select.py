"""Grasp-pair selection from seam candidates with the decision matrix (paper, Sec. IV-B).

Candidates are the SLE's seam line segments (grasp point: the segment's midpoint) and the
SCDs' crossings (grasp point: the centre of the box), each mapped to one of the six
decision-matrix types. Selection:

1. The CSSTs present: a pair of different types needs one candidate of each, a same-type
   pair needs two candidates of that type.
2. The CSST with the highest u_kl. A CSST with no counted trial ranks below every scored
   one. Ties between equal scores go to the CSST with more trials (M_kl), then to the
   default order below; unscored CSSTs follow in the default order.
3. Within the chosen CSST, the most distant pair of candidates (paper: "the most distant
   candidate pair"); among equally distant pairs, the one found first in candidate order.
4. ``left`` is the point with the smaller x (then the smaller y).

A pair closer than ``MIN_PAIR_SEPARATION_PX`` is not a candidate pair: the two arms
cannot grasp that close together (the cell refuses tool points under 80 mm apart), and two
detections that close are one seam feature seen twice (two boxes of one crossing that
survived the merge). Every policy keeps to it: a CSST whose candidates hold no pair that
far apart is passed over for the next CSST in the ranking, so step 3's most distant pair
is always at least that far apart; the random baseline draws among such pairs only. With
no such pair anywhere the answer is ``NoCandidatePair``, as with too few candidates.

Given ``executable`` (the request's cell registered its reach: ``sis_contract.reach``),
every selector keeps to the pairs the cell can execute: step 3 takes the most distant
executable pair, a CSST with none is passed over, the random baseline draws among them.

``sis-ucb`` (an exploring variant, beyond the paper) replaces step 2's u_kl by an upper
confidence bound, u_kl + c·sqrt(ln N / M_kl), with N the counted trials of the present
CSSTs together and ``c = UCB_C``: a present CSST with no counted trial comes first (in the
default order), and one with few trials is tried before a mediocre well-tried one. Steps
3 and 4 are as above.

Default order (used for ties and for CSSTs nobody has tried yet): the same-type crossing
pairs first — shoulder–shoulder, bottom_hem–bottom_hem, neck_point–neck_point, the pairs
the paper's demonstrations found best — then every other CSST row by row in the matrix's
type order.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from service.dmim.matrix import MatrixEntry
from service.dmim.types import CROSSING_TYPES, DM_INDEX, DM_TYPES, Csst, all_cssts, dm_type
from sis_contract.candidates import CrossingCandidate, SegmentCandidate

MIN_PAIR_SEPARATION_PX = 64.0
"""The closest two grasp points of a pair may be, in image pixels. The cell's arms keep
80 mm apart (``robot_client.safety.SafetyLimits.min_separation_m``); on the simulated
cell's 640 px camera a table millimetre is 0.42 to 0.63 px (far to near edge), so 64 px is
at least 100 mm anywhere on its table: the 80 mm and room for the approach. A camera of
another resolution or field of view needs its own value (a 128 px image of the same view:
12.8 px); the selectors read this name at each call."""

UCB_C = 0.2
"""The exploration weight of ``sis-ucb``: u_kl is a mean ncov (0..1), so a CSST tried once
among ten trials gets a bonus of 0.3, one tried five times 0.14."""


Executable = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Which pairs the cell can execute: (N, 2) and (M, 2) image points → (N, M) bool
(``sis_contract.reach.CellReach.executable``); a selector given one keeps to its pairs."""


class NoCandidatePair(ValueError):
    """Fewer than two usable candidates: no grasp pair can be chosen."""


@dataclass(frozen=True)
class Candidate:
    dm_type: str
    x: float
    y: float
    kind: str  # "segment" or "crossing"
    index: int  # position in the request's list of that kind


@dataclass(frozen=True)
class Selection:
    left: Candidate
    right: Candidate
    csst: Csst
    score: float | None
    trials: int


def default_order() -> list[Csst]:
    same_crossings = [(t, t) for t in CROSSING_TYPES]
    return same_crossings + [c for c in all_cssts() if c not in same_crossings]


_DEFAULT_RANK = {c: i for i, c in enumerate(default_order())}


def candidates_from(
    segments: Sequence[SegmentCandidate], crossings: Sequence[CrossingCandidate]
) -> list[Candidate]:
    """The grasp candidates of the SFEM's segments and crossings (``sis_contract.candidates``):
    each one's grasp point (a segment's midpoint, a crossing's box centre) and its
    decision-matrix type (``inward`` counts as ``dotted``)."""
    out: list[Candidate] = []
    for i, s in enumerate(segments):
        x, y = s.point
        out.append(Candidate(dm_type(s.type), x, y, "segment", i))
    for i, c in enumerate(crossings):
        x, y = c.point
        out.append(Candidate(dm_type(c.type), x, y, "crossing", i))
    return out


def present_cssts(candidates: list[Candidate]) -> list[Csst]:
    counts = {t: 0 for t in DM_TYPES}
    for c in candidates:
        counts[c.dm_type] += 1
    return [
        (k, l)
        for k, l in all_cssts()
        if (k == l and counts[k] >= 2) or (k != l and counts[k] >= 1 and counts[l] >= 1)
    ]


def rank_cssts(
    present: list[Csst], matrix: list[MatrixEntry]
) -> list[tuple[Csst, float | None, int]]:
    """Present CSSTs, best first, with their (score, trials)."""
    scored = {e.csst: e for e in matrix if e.trials > 0}

    def key(csst: Csst) -> tuple:
        entry = scored.get(csst)
        if entry is None:
            return (1, 0.0, 0, _DEFAULT_RANK[csst])
        return (0, -entry.score, -entry.trials, _DEFAULT_RANK[csst])

    ranked = sorted(present, key=key)
    return [
        (c, scored[c].score if c in scored else None, scored[c].trials if c in scored else 0)
        for c in ranked
    ]


def _check_separation(min_separation_px: float | None) -> float:
    """The minimum to use: the given one, checked, or ``MIN_PAIR_SEPARATION_PX`` (read at
    the call, so that a deployment or a test with another camera can set it)."""
    value = float(MIN_PAIR_SEPARATION_PX if min_separation_px is None else min_separation_px)
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(
            f"the minimum pair separation must be a finite number of pixels >= 0, got {min_separation_px!r}"
        )
    return value


def most_distant_pair(
    a: list[Candidate],
    b: list[Candidate],
    same: bool,
    min_separation_px: float | None = 0.0,
    executable: Executable | None = None,
) -> tuple[Candidate, Candidate] | None:
    """The most distant pair with one point from ``a`` and one from ``b`` (and, given
    ``executable``, one the cell can execute); None when no such pair is at least
    ``min_separation_px`` apart (or there is no pair)."""
    min_separation_px = _check_separation(min_separation_px)
    if not a or not b:
        return None
    pa = np.array([[c.x, c.y] for c in a])
    pb = np.array([[c.x, c.y] for c in b])
    d2 = ((pa[:, None, :] - pb[None, :, :]) ** 2).sum(axis=2)
    if same:
        d2 = np.triu(d2, k=1) + np.tril(np.full_like(d2, -1.0))  # each unordered pair once
    if executable is not None:
        d2 = np.where(executable(pa, pb), d2, -1.0)
    i, j = np.unravel_index(int(np.argmax(d2)), d2.shape)  # argmax: first maximum in order
    if d2[i, j] < 0 or d2[i, j] < min_separation_px**2:
        return None
    return a[i], b[j]


def _no_pair(
    candidates: list[Candidate], too_close: bool, min_separation_px: float, reach: bool = False
) -> str:
    """Why no pair: too few candidates, or (``too_close``) every pair closer than the minimum
    (or, with ``reach``, outside what the cell can execute)."""
    if not too_close:
        return (
            f"no candidate pair: {len(candidates)} candidate(s), need two (two of one type "
            "for a same-type pair)"
        )
    executable = " and within the cell's reach" if reach else ""
    return (
        f"no candidate pair: {len(candidates)} candidate(s), but no pair of them is "
        f"{min_separation_px:g} px apart (the closest two grasp points may be){executable}"
    )


def _first_separated(
    ranked: list[tuple[Csst, float | None, int]],
    candidates: list[Candidate],
    min_separation_px: float,
    executable: Executable | None = None,
) -> Selection:
    """The first CSST of ``ranked`` with a pair far enough apart (and executable), and its
    most distant such pair."""
    for csst, score, trials in ranked:
        group_k = [c for c in candidates if c.dm_type == csst[0]]
        group_l = [c for c in candidates if c.dm_type == csst[1]]
        same = csst[0] == csst[1]
        pair = most_distant_pair(group_k, group_l, same, min_separation_px, executable)
        if pair is not None:
            left, right = order_left_right(*pair)
            return Selection(left, right, csst, score, trials)
    raise NoCandidatePair(_no_pair(candidates, True, min_separation_px, executable is not None))


def order_left_right(p: Candidate, q: Candidate) -> tuple[Candidate, Candidate]:
    return (p, q) if (p.x, p.y) <= (q.x, q.y) else (q, p)


def select_pair(
    candidates: list[Candidate],
    matrix: list[MatrixEntry],
    min_separation_px: float | None = None,
    executable: Executable | None = None,
) -> Selection:
    """The SIS choice: best-scored present CSST, then its most distant pair (a CSST with
    no pair ``min_separation_px`` apart, or none ``executable``, is passed over for the next)."""
    min_separation_px = _check_separation(min_separation_px)
    present = present_cssts(candidates)
    if not present:
        raise NoCandidatePair(_no_pair(candidates, False, min_separation_px))
    ranked = rank_cssts(present, matrix)
    return _first_separated(ranked, candidates, min_separation_px, executable)


def ucb_ranked(
    present: list[Csst], matrix: list[MatrixEntry], c: float = UCB_C
) -> list[tuple[Csst, float, float | None, int]]:
    """Present CSSTs by upper confidence bound, best first: (csst, bound, u_kl, M_kl).

    An untried CSST's bound is infinite; ties go to more trials, then the default order.
    """
    scored = {e.csst: e for e in matrix if e.trials > 0}
    total = sum(scored[k].trials for k in present if k in scored)
    rows: list[tuple[Csst, float, float | None, int]] = []
    for csst in present:
        entry = scored.get(csst)
        if entry is None:
            rows.append((csst, float("inf"), None, 0))
        else:
            bonus = c * float(np.sqrt(np.log(max(total, 1)) / entry.trials))
            rows.append((csst, entry.score + bonus, entry.score, entry.trials))
    rows.sort(key=lambda r: (-r[1], -r[3], _DEFAULT_RANK[r[0]]))
    return rows


def select_ucb(
    candidates: list[Candidate],
    matrix: list[MatrixEntry],
    c: float = UCB_C,
    min_separation_px: float | None = None,
    executable: Executable | None = None,
) -> Selection:
    """The ``sis-ucb`` choice: the present CSST of highest bound, then its most distant pair
    (a CSST with no pair ``min_separation_px`` apart is passed over for the next)."""
    min_separation_px = _check_separation(min_separation_px)
    present = present_cssts(candidates)
    if not present:
        raise NoCandidatePair(_no_pair(candidates, False, min_separation_px))
    ranked = [(csst, score, trials) for csst, _, score, trials in ucb_ranked(present, matrix, c)]
    return _first_separated(ranked, candidates, min_separation_px, executable)


def select_random(
    candidates: list[Candidate],
    matrix: list[MatrixEntry],
    rng: np.random.Generator,
    min_separation_px: float | None = None,
    executable: Executable | None = None,
) -> Selection:
    """The baseline: a uniformly random pair of distinct candidates, among the pairs at
    least ``min_separation_px`` apart (and ``executable``)."""
    min_separation_px = _check_separation(min_separation_px)
    if len(candidates) < 2:
        raise NoCandidatePair(f"no candidate pair: {len(candidates)} candidate(s), need two")
    points = np.array([[c.x, c.y] for c in candidates])
    d2 = ((points[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)
    allowed = d2 >= min_separation_px**2
    if executable is not None:
        allowed &= executable(points, points) | executable(points, points).T
    rows, cols = np.nonzero(np.triu(allowed, k=1))
    if not len(rows):
        raise NoCandidatePair(_no_pair(candidates, True, min_separation_px, executable is not None))
    pick = int(rng.integers(len(rows)))
    p, q = candidates[int(rows[pick])], candidates[int(cols[pick])]
    k, l = sorted((p.dm_type, q.dm_type), key=DM_INDEX.__getitem__)
    entry = next((e for e in matrix if e.csst == (k, l)), None)
    left, right = order_left_right(p, q)
    return Selection(
        left, right, (k, l), entry.score if entry else None, entry.trials if entry else 0
    )


def select_for_policy(
    policy: str,
    candidates: list[Candidate],
    matrix: list[MatrixEntry],
    seed: int | None = None,
    min_separation_px: float | None = None,
    executable: Executable | None = None,
) -> Selection:
    """The pair a candidate policy chooses: ``random`` a random pair (``seed``), ``sis-ucb``
    by the upper confidence bound, every other DMIM policy (``sis``, ``sis-init``,
    ``sis-no-seams``) the SIS choice on the matrix it is given
    (``service.dmim.policies.matrix_sources``); with ``executable``, among the pairs the
    cell can execute only."""
    if policy == "random":
        rng = np.random.default_rng(seed)
        return select_random(candidates, matrix, rng, min_separation_px, executable)
    if policy == "sis-ucb":
        return select_ucb(
            candidates, matrix, min_separation_px=min_separation_px, executable=executable
        )
    return select_pair(candidates, matrix, min_separation_px, executable)
