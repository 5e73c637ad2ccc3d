"""The grasp decision of ``POST /v1/grasp``: a DMIM policy on the candidates, or a mask
baseline on the garment mask.

The route parses the request, reads the cell's stored inputs (its background and reach)
and calls ``choose`` (a DMIM policy) or ``mask_decision`` (``mask-random``,
``mask-farthest``); an image's detections become the candidates through
``candidates_on_cloth``. A decision with no pair raises ``NoCandidatePair``; an image the
segmentation cannot read raises ``CoverageInputError``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from service.db import store
from service.dmim.baselines import mask_pair
from service.dmim.placement import GraspField, placed_candidates
from service.dmim.policies import matrix_sources, uses_seam_lines
from service.dmim.select import NoCandidatePair, candidates_from, select_for_policy
from service.dmim.types import Csst
from service.grasp.candidates import Offered, offered, on_cloth, placement_maps
from service.grasp.field import grasp_fields
from service.settings import Settings
from sis_contract.api import Point
from sis_contract.reach import CellReach


@dataclass(frozen=True)
class Choice:
    """A grasp pair and why it was chosen: the fields of ``GraspResponse`` a decision fills."""

    left: Point
    right: Point
    csst: Csst | None
    score: float | None
    trials: int
    policy: str
    matrix_version: int
    timing_ms: dict[str, float]
    moved_px: dict[str, float] | None = None
    # the candidates it was chosen among (``Offered.fallback`` when the first tier had no pair)
    among: Offered | None = None


def candidates_on_cloth(
    settings: Settings, detected: dict[str, Any], garment
) -> tuple[Offered, tuple | None]:
    """The typed candidates of an image's detections (``offered``) and the garment maps the
    points are placed on (``placement_maps``; None without a garment head). With a garment
    map, only the candidates on the map at ``grasp_garment_threshold`` and within reach of
    the cloth the points are placed on are kept (``on_cloth``)."""
    candidates = offered(detected["segments"], detected["crossings"])
    if detected.get("fallback_crossings"):
        candidates = replace(candidates, fallback=offered((), detected["fallback_crossings"]))
    if garment is None:
        return candidates, None
    offered_on = garment.at(settings.grasp_garment_threshold)
    maps = placement_maps(offered_on, settings.grasp_place_threshold)
    return on_cloth(candidates, offered_on, maps[0], settings.grasp_reach_cells), maps


def decide(
    session,
    policy: str,
    candidates: Offered,
    seed: int | None,
    attribution: str,
    field: GraspField | None = None,
    reach: CellReach | None = None,
) -> Choice:
    """Run DMIM on candidates for a policy (its rules: ``service.dmim.policies`` and
    ``select_for_policy``). Given ``field``, the candidates are first moved onto its
    graspable pixels (``placed_candidates``; ``moved_px`` says how far the chosen two
    moved); given ``reach``, only pairs the cell can execute are offered."""
    t0 = time.perf_counter()
    matrix = store.matrix_entries(session, attribution, matrix_sources(policy))
    version = store.matrix_version(session)
    segments = candidates.segments if uses_seam_lines(policy) else ()
    pool = candidates_from(segments, candidates.crossings)
    moved: dict[tuple[str, int], float] = {}
    if field is not None:
        pool, moved = placed_candidates(pool, field)
    executable = None if reach is None else reach.executable
    selection = select_for_policy(policy, pool, matrix, seed, executable=executable)
    moved_px = None
    if field is not None:
        moved_px = {
            side: round(moved[(c.kind, c.index)], 2)
            for side, c in (("left", selection.left), ("right", selection.right))
        }
    return Choice(
        left=Point(x=selection.left.x, y=selection.left.y),
        right=Point(x=selection.right.x, y=selection.right.y),
        csst=selection.csst,
        score=selection.score,
        trials=selection.trials,
        policy=policy,
        matrix_version=version,
        timing_ms={"dmim": (time.perf_counter() - t0) * 1000.0},
        moved_px=moved_px,
        among=candidates,
    )


def choose(
    session,
    settings: Settings,
    policy: str,
    candidates: Offered,
    seed: int | None,
    pixels: np.ndarray | None,
    background: np.ndarray | None,
    reach: CellReach | None,
    maps: tuple | None,
) -> Choice:
    """A DMIM policy's pair on the candidates. Without an image (``pixels`` None: JSON
    candidates) the points are the candidates' own. With one, the points are placed on the
    graspable cloth of the garment maps (``grasp_fields``), tried in turn: the sure map's
    field first, the offered map's when the sure cloth holds no pair (a garment the head is
    sure of in a patch); with no pair on any, the same with the candidates' second tier
    (``Offered.fallback``) when they have one, and then the first ``NoCandidatePair``."""
    attribution = settings.default_attribution
    tiers = [candidates] if candidates.fallback is None else [candidates, candidates.fallback]
    refused: NoCandidatePair | None = None
    # no image: one field, None (the candidates' own points); the fields are built as the
    # first tier asks for them, and a second tier goes through those built
    fields: Iterator[GraspField | None] = iter([None])
    if pixels is not None:
        fields = grasp_fields(settings, pixels, background, reach, maps or ())
    built: list[GraspField | None] = []
    for tier in tiers:
        for field in fields if tier is candidates else built:
            if tier is candidates:
                built.append(field)
            try:
                return decide(session, policy, tier, seed, attribution, field, reach)
            except NoCandidatePair as exc:
                refused = refused or exc
    assert refused is not None  # there is at least one field
    raise refused


def mask_decision(
    settings: Settings,
    policy: str,
    image: np.ndarray,
    background: np.ndarray | None,
    seed: int | None,
    reach: CellReach | None,
    matrix_version: int,
) -> Choice:
    """A mask baseline's pair (``service.dmim.baselines``) on the graspable part of the
    garment mask of the image (``grasp_fields``: segmented against the cell's empty-table
    background when it has one of this size, the gripper's half-width inside it, within the
    cell's ``reach``), a pair the cell can execute when it registered its reach."""
    t0 = time.perf_counter()
    field = next(grasp_fields(settings, image, background, reach))
    t1 = time.perf_counter()
    pair = mask_pair(policy, field.graspable, seed, None if reach is None else reach.executable)
    return Choice(
        left=Point(x=pair.left[0], y=pair.left[1]),
        right=Point(x=pair.right[0], y=pair.right[1]),
        csst=None,
        score=None,
        trials=0,
        policy=policy,
        matrix_version=matrix_version,
        timing_ms={
            "segmentation": (t1 - t0) * 1000.0,
            "dmim": (time.perf_counter() - t1) * 1000.0,
        },
    )
